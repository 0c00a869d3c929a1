"""The API reference (`docs/api/build.py`, pdoc) builds from the docstrings without a warning."""

import html
import importlib.util
import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pdoc", reason="pdoc is in the dev extra")

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "docs" / "api" / "build.py"
SUBPACKAGES = ["bt", "perf", "learn", "sim", "tasks", "study", "robot", "mg"]


def _load_build_module():
    spec = importlib.util.spec_from_file_location("btmg_api_build", BUILD)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _text(fragment: str) -> str:
    return " ".join(html.unescape(re.sub(r"<[^>]+>", "", fragment)).split())


def test_api_reference_builds_without_warnings(tmp_path):
    out = tmp_path / "api"
    run = subprocess.run(
        [sys.executable, str(BUILD), str(out)], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stderr
    assert "error:" not in run.stderr and "warning" not in run.stderr.lower(), run.stderr

    index = (out / "index.html").read_text(encoding="utf-8")
    for name in SUBPACKAGES:
        page = out / "btmg_oc" / f"{name}.html"
        assert page.is_file(), f"no page for btmg_oc.{name}"
        assert f'href="btmg_oc/{name}.html"' in index, f"the index does not link btmg_oc.{name}"
    assert (out / "btmg_oc.html").is_file()
    assert (out / "btmg_oc" / "perf" / "perf.html").is_file()  # modules too, not only packages

    from btmg_oc.perf import PerF

    perf_page = (out / "btmg_oc" / "perf.html").read_text(encoding="utf-8")
    section = perf_page.split('<section id="PerF">', 1)
    assert len(section) == 2, "no PerF class on the btmg_oc.perf page"
    docstring = section[1].split('<div class="docstring">', 1)[1].split("</div>", 1)[0]
    first_line = inspect.getdoc(PerF).splitlines()[0].replace("`", "")
    assert " ".join(first_line.split()) in _text(docstring)


def test_warnings_and_import_failures_fail_the_build(tmp_path, monkeypatch):
    build = _load_build_module()
    name = "btmg_apidocs_fixture"
    pkg = tmp_path / name
    (pkg / "lazy").mkdir(parents=True)
    (pkg / "__init__.py").write_text('"""A package for the test."""\n')
    (pkg / "clean.py").write_text('"""Clean."""\n\n\ndef f(x: int) -> int:\n    """Twice `x`."""\n    return 2 * x\n')
    (pkg / "noisy.py").write_text('"""Warns on import."""\nimport warnings\n\nwarnings.warn("noisy import")\n')
    (pkg / "broken.py").write_text('"""Fails on import."""\nimport btmg_apidocs_no_such_module\n')
    (pkg / "_private.py").write_text('raise RuntimeError("private modules are not documented")\n')
    (pkg / "lazy" / "__init__.py").write_text(
        '"""Lazy exports."""\n__all__ = ["here", "missing"]\n\n\n'
        'def __getattr__(attr):\n    if attr == "here":\n        return 1\n    raise AttributeError(attr)\n'
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        assert build.module_names(pkg) == [name, f"{name}.broken", f"{name}.clean", f"{name}.lazy", f"{name}.noisy"]
        problems = build.build(tmp_path / "out", package=name, root=tmp_path)
    finally:
        for mod in [m for m in sys.modules if m == name or m.startswith(name + ".")]:
            del sys.modules[mod]

    text = "\n".join(problems)
    assert f"{name}.broken does not import" in text
    assert "noisy import" in text
    assert "'missing', which does not resolve" in text
    # pdoc reports the same faults again in its own words (a submodule it cannot import, a
    # name of __all__ it cannot find); nothing else is a problem.
    assert all(any(k in p for k in ("broken", "noisy import", "missing")) for p in problems), text
    assert (tmp_path / "out" / name / "clean.html").is_file()
    assert (tmp_path / "out" / "index.html").is_file()
