"""Build the API reference of `btmg_oc` from its docstrings with pdoc.

    python docs/api/build.py            # writes out/api/ (open out/api/index.html)
    python docs/api/build.py DIR        # writes DIR/ instead

Documents the `btmg_oc` of the checkout this file is in (its root goes first on `sys.path`):
one page per public module (`btmg_oc/bt.html`, `btmg_oc/perf/perf.html`, ...), found on disk
rather than through `__all__` (pdoc follows a package's `__all__`, which in `btmg_oc` and
several subpackages names classes and functions, not submodules), and an index page listing
them all (`templates/index.html.jinja2`). Names a package exports lazily, through a
module-level `__getattr__`, are resolved first so that pdoc documents them like the others.
Docstrings are read as Markdown. Needs pdoc (the `dev` extra).

Any warning raised during the build, by pdoc (an annotation it cannot resolve, a docstring it
cannot process, ...) or by the modules it imports, fails it, and so does a module that does
not import or whose page does not render: each is printed and the exit status is 1. The pages
that could be built are written in either case, for inspection. `tests/test_api_docs.py` runs
this script.
"""

from __future__ import annotations

import argparse
import sys
import traceback
import types
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PACKAGE = "btmg_oc"
DEFAULT_OUT = REPO / "out" / "api"
TEMPLATES = Path(__file__).resolve().parent / "templates"


def module_names(package_dir: Path) -> list[str]:
    """Every public module of the package in `package_dir`, sorted (a package before its
    modules): no part of the name may start with `_`, and every folder on the way must be a
    package (hold an `__init__.py`)."""
    top = package_dir.parent
    names = []
    for path in package_dir.rglob("*.py"):
        rel = path.relative_to(top).with_suffix("")
        if not all((top.joinpath(*rel.parts[:i]) / "__init__.py").is_file() for i in range(1, len(rel.parts))):
            continue
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        if not any(p.startswith("_") for p in parts):
            names.append(".".join(parts))
    return sorted(names)


def resolve_lazy_exports(module: types.ModuleType) -> list[str]:
    """Put the names of `module.__all__` that its module-level `__getattr__` provides (PEP 562,
    as `btmg_oc.learn` does so that its dataset loads without the simulator) into the module's
    namespace, where pdoc looks for them; return a problem for each one that does not resolve.
    This changes the imported module in this process only."""
    namespace = vars(module)
    if "__getattr__" not in namespace:
        return []
    problems = []
    for name in getattr(module, "__all__", ()):
        if name not in namespace:
            try:
                namespace[name] = getattr(module, name)
            except Exception:
                problems.append(
                    f"{module.__name__}.__all__ names {name!r}, which does not resolve:\n{traceback.format_exc()}"
                )
    return problems


def build(out_dir: Path, package: str = PACKAGE, root: Path = REPO) -> list[str]:
    """Write the HTML pages of `package` (the folder `root / package`, imported from `root`)
    into `out_dir`; return the problems met (warnings, modules that do not import or render),
    one string each: empty when the build is clean."""
    if sys.path[:1] != [str(root)]:
        sys.path.insert(0, str(root))
    import pdoc.doc
    import pdoc.render

    pdoc.render.configure(docformat="markdown", template_directory=TEMPLATES, footer_text="btmg-oc")
    out_dir.mkdir(parents=True, exist_ok=True)
    problems: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        modules: dict[str, pdoc.doc.Module] = {}
        for name in module_names(root / package):
            try:
                modules[name] = pdoc.doc.Module.from_name(name)
            except Exception:  # pdoc raises RuntimeError, with the import's error as its cause
                problems.append(f"{name} does not import:\n{traceback.format_exc()}")
        for module in modules.values():
            problems += resolve_lazy_exports(module.obj)
        top = modules.get(package)
        if top is not None and not Path(top.obj.__file__).resolve().is_relative_to(root.resolve()):
            problems.append(f"{package} was imported from {top.obj.__file__}, not from {root}")
        for name, module in modules.items():
            try:
                html = pdoc.render.html_module(module, modules)
            except Exception:  # e.g. a lazily imported member that fails to import
                problems.append(f"{name} does not render:\n{traceback.format_exc()}")
                continue
            page = out_dir / f"{name.replace('.', '/')}.html"
            page.parent.mkdir(parents=True, exist_ok=True)
            page.write_text(html, encoding="utf-8")
        (out_dir / "index.html").write_text(pdoc.render.html_index(modules), encoding="utf-8")
        (out_dir / "search.js").write_text(pdoc.render.search_index(modules), encoding="utf-8")
    problems += [f"{w.filename}:{w.lineno}: {w.category.__name__}: {w.message}" for w in caught]
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Build the btmg_oc API reference with pdoc.")
    parser.add_argument(
        "out",
        nargs="?",
        type=Path,
        default=DEFAULT_OUT,
        help=f"output folder (default: {DEFAULT_OUT.relative_to(REPO)}/)",
    )
    args = parser.parse_args(argv)
    problems = build(args.out)
    for problem in problems:
        print(f"error: {problem}", file=sys.stderr)
    if problems:
        print(f"API reference: {len(problems)} problem(s), failing (pages in {args.out})", file=sys.stderr)
        return 1
    print(f"API reference: {args.out / 'index.html'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
