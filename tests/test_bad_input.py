"""The bad-input probe's cases (`benchmarks.bad_input.CASES`, docs/reliability_cases.md) in the
default suite, one test per case id: each against the real CLI, in-process through
`btmg_oc.cli.main` where the case allows it (a subprocess where it needs a process of its own),
held as the probe holds it: the exit code, no traceback, one error line naming the field or
file, the case's own checks. The few cases that run trials in processes of their own are run
by the default-suite tests they name (`covered_by`); `make test-slow` runs the whole probe as
subprocesses."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import re
from pathlib import Path

import pytest

from benchmarks import bad_input
from benchmarks.bad_input import CASES, Result, Scratch, execute
from btmg_oc.cli import main

REPO = Path(__file__).resolve().parents[1]
HERE = [c for c in CASES if not c.covered_by]


def _main(args: list[str]) -> int:
    """`btmg-oc args` in this process: its exit status as the command's would be."""
    try:
        return main(args)
    except SystemExit as exc:  # argparse's errors (2) and --help (0) exit from parse_args
        return exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 1


def _setup_cli(args: list[str], cwd: Path) -> Result:
    """The shared files' commands, in this process (their output kept for a failure's message)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.chdir(cwd), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = _main(args)
    return Result(code, out.getvalue(), err.getvalue())


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Scratch:
    """One scratch folder for every case: its journal, CSV export and model made once."""
    return Scratch(tmp_path_factory.mktemp("bad-input"), cli=_setup_cli)


@pytest.mark.parametrize("case", HERE, ids=[c.id for c in HERE])
def test_the_case_holds(case, scratch, capfd, monkeypatch):
    monkeypatch.chdir(scratch.work)

    def in_process(args: list[str], cwd: Path) -> Result:
        capfd.readouterr()  # what came before (a shared file being made) is not the case's
        code = _main(args)
        out, err = capfd.readouterr()  # file descriptors: a library's own lines too
        return Result(code, out, err)

    outcome, result = execute(case, scratch, in_process)
    assert outcome.problems == (), f"{case.name}: {outcome.problems}\nstderr:\n{result.stderr[-3000:]}"


def _test_function(node: str):
    """The test function `path::name` of the default suite, or None; a slow-marked one is None too."""
    path, name = node.split("::")
    spec = importlib.util.spec_from_file_location(f"_covering_{Path(path).stem}", REPO / path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    function = getattr(module, name, None)
    marks = [*getattr(module, "pytestmark", []), *getattr(function, "pytestmark", [])]
    return None if function is None or any(m.name == "slow" for m in marks) else function


def test_every_case_runs_here_or_in_the_default_test_it_names():
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids)) == 58
    covering = {c.covered_by for c in CASES if c.covered_by}
    assert [node for node in sorted(covering) if _test_function(node) is None] == []
    # a case continued by another runs where that one does (a resume after its fault)
    assert [c.id for c in CASES if c.needs and bool(c.covered_by) != bool(bad_input.BY_ID[c.needs].covered_by)] == []


def test_the_docs_table_lists_every_case_held():
    """docs/reliability_cases.md is the probe's table of these cases, each held."""
    text = (REPO / "docs" / "reliability_cases.md").read_text()
    rows = re.findall(r"^\| [^|]+ \| (.+?) \| -?\d+ \| `.*` \| (yes|\*\*no\*\*) \|$", text, flags=re.M)
    assert [name for name, _ in rows] == [c.name for c in CASES]
    assert {held for _, held in rows} == {"yes"}
    for test in {c.covered_by for c in CASES if c.covered_by}:
        assert f"`{test}`" in text, test
