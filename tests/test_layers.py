"""The package's layers hold: no module imports a higher layer, lazy imports included.

The order, lowest first: the base modules (errors, validation, resources, seeds, rotations, files,
limits, progress, logs, planning, lazy)
-> robot -> bt -> mg -> sim -> tasks (and the task plugins in problems/) -> learn -> perf ->
study -> cli. Read from the source (AST), so an import inside a function counts too.
"""

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LAYERS = (
    (
        "errors",
        "validation",
        "resources",
        "seeds",
        "rotations",
        "files",
        "limits",
        "progress",
        "logs",
        "planning",
        "lazy",
    ),
    ("robot",),
    ("bt",),
    ("mg",),
    ("sim",),
    ("tasks",),
    ("learn",),
    ("perf",),
    ("study",),
    ("cli",),
)
RANK = {name: rank for rank, names in enumerate(LAYERS) for name in names}
TASKS_RANK = RANK["tasks"]


def _modules() -> list[tuple[Path, str, int]]:
    """(file, dotted module name, layer rank) of every module of the package and the tasks."""
    out = []
    for path in sorted((REPO / "btmg_oc").rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        if len(parts) == 2 and parts[1] == "__init__":
            continue  # the package's own __init__ imports only the base layer (checked below)
        out.append((path, ".".join(parts), RANK[parts[1]]))
    for path in sorted((REPO / "problems").glob("*/*.py")):
        out.append((path, f"problems.{path.parent.name}.{path.stem}", TASKS_RANK))
    return out


def _imports(path: Path, module: str) -> list[tuple[int, str]]:
    """(line, imported btmg_oc module) of every import in the file, at any depth."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module.split(".")[:-1] if path.name != "__init__.py" else module.split(".")
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((node.lineno, name))
            # `from btmg_oc import perf` imports a layer by its name
            if name == "btmg_oc":
                found += [(node.lineno, f"btmg_oc.{alias.name}") for alias in node.names]
    return [(line, name) for line, name in found if name.split(".")[0] == "btmg_oc"]


def _rank(imported: str) -> int | None:
    parts = imported.split(".")
    return RANK.get(parts[1]) if len(parts) > 1 else None


def test_every_module_has_a_layer():
    for path in (REPO / "btmg_oc").rglob("*.py"):
        parts = path.relative_to(REPO).with_suffix("").parts
        assert len(parts) == 2 and parts[1] == "__init__" or parts[1] in RANK, f"{path}: in no layer; add it to LAYERS"


@pytest.mark.parametrize("path, module, rank", _modules(), ids=lambda x: x if isinstance(x, str) else "")
def test_no_module_imports_a_higher_layer(path, module, rank):
    bad = [(line, name) for line, name in _imports(path, module) if (r := _rank(name)) is not None and r > rank]
    assert not bad, f"{path.relative_to(REPO)} imports a higher layer: " + ", ".join(f"line {l}: {n}" for l, n in bad)


def test_the_package_init_imports_only_the_base_layer():
    path = REPO / "btmg_oc" / "__init__.py"
    ranks = [_rank(name) for _, name in _imports(path, "btmg_oc")]
    assert all(r == 0 for r in ranks if r is not None)


def test_the_checker_sees_lazy_and_relative_imports(tmp_path):
    # A function-level import of a higher layer and a relative one are both found.
    source = "def f():\n    from btmg_oc.study import protocol\n\nfrom ..perf import perf\n"
    path = tmp_path / "x.py"
    path.write_text(source)
    names = [name for _, name in _imports(path, "btmg_oc.sim.x")]
    assert "btmg_oc.study" in names and "btmg_oc.perf" in names


def _module_graph() -> tuple[dict[str, set[str]], list[tuple[str, int, str]]]:
    """The package's import graph, lazy imports included (module -> the btmg_oc modules it
    imports, `from pkg import module` resolved to the module), and every private name imported
    from another module: (importing file, line, "module.name")."""
    names = {".".join(p.relative_to(REPO).with_suffix("").parts) for p in (REPO / "btmg_oc").rglob("*.py")}
    names = {n[: -len(".__init__")] if n.endswith(".__init__") else n for n in names}
    graph: dict[str, set[str]] = {n: set() for n in names}
    private = []
    for path in (REPO / "btmg_oc").rglob("*.py"):
        module = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                graph[module].update(a.name for a in node.names if a.name in names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                if source not in names:
                    continue
                for alias in node.names:
                    target = f"{source}.{alias.name}"
                    if target in names:
                        graph[module].add(target)
                        continue
                    graph[module].add(source)
                    if alias.name.startswith("_") and not alias.name.startswith("__") and source != module:
                        private.append((str(path.relative_to(REPO)), node.lineno, target))
    for module in graph:
        graph[module].discard(module)
    return graph, private


def test_no_import_cycle_lazy_imports_included():
    """A cycle hidden behind a function-level import still ties the modules together: each
    then needs the other to be understood, tested and changed."""
    graph, _ = _module_graph()
    # the packages' __init__ re-export their modules; an edge into a package is not a cycle of code
    packages = {m for m in graph if (REPO / Path(*m.split(".")) / "__init__.py").is_file()}
    edges = {m: {t for t in ts if t not in packages} for m, ts in graph.items() if m not in packages}
    cycles, state = [], {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = "open"
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == "open":
                cycles.append(path[path.index(nxt) :] + [nxt])
            elif nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = "done"

    for module in sorted(edges):
        if module not in state:
            visit(module, [module])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_no_private_name_is_imported_from_another_module():
    _, private = _module_graph()
    assert not private, "private names imported across modules: " + ", ".join(f"{f}:{l} {n}" for f, l, n in private)


def test_every_seed_salt_is_named_in_seeds():
    """`derived_seed(seed, index, salt)` takes its salt from btmg_oc.seeds' named constants,
    never a bare number, so that no two kinds of draw share a stream by accident."""
    bare = []
    for path in (REPO / "btmg_oc").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if (
                isinstance(node, ast.Call)
                and getattr(node.func, "id", getattr(node.func, "attr", "")) == "derived_seed"
            ):
                salt = node.args[2] if len(node.args) > 2 else None
                names = {n.id for n in ast.walk(salt) if isinstance(n, ast.Name)} if salt is not None else set()
                if salt is None or not any(n.startswith("SALT_") or n == "episode_salt" for n in names):
                    bare.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert not bare, "derived_seed with a salt not from btmg_oc.seeds: " + ", ".join(bare)


def _third_party_private_uses() -> set[tuple[str, str]]:
    """(file, name) of every private name of another library the package uses: a private module
    or name imported from a library, and an attribute `x._name` that btmg_oc itself never
    defines (no `def _name`, `class _name`, `_name = ...`, `self._name = ...` or tag
    `x._btmg_name = ...` of its own)."""
    trees = {p: ast.parse(p.read_text(), filename=str(p)) for p in (REPO / "btmg_oc").rglob("*.py")}
    own = set()
    for tree in trees.values():
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                own.add(node.name)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                own.add(node.id)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
                base = node.value
                # btmg-oc's own tags on other objects are named `_btmg_*`
                if isinstance(base, ast.Name) and base.id in ("self", "cls") or node.attr.startswith("_btmg_"):
                    own.add(node.attr)
            elif isinstance(node, ast.arg):
                own.add(node.arg)
    own.add("_exit")  # os._exit: public, documented, despite its name
    uses = set()

    def private(name: str) -> bool:
        return name.startswith("_") and not name.startswith("__")

    for path, tree in trees.items():
        rel = str(path.relative_to(REPO))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and not node.level and not (node.module or "").startswith("btmg_oc"):
                parts = (node.module or "").split(".") + [a.name for a in node.names]
                uses.update((rel, p) for p in parts if private(p))
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if not alias.name.startswith("btmg_oc"):
                        uses.update((rel, p) for p in alias.name.split(".") if private(p))
            elif isinstance(node, ast.Attribute) and private(node.attr) and node.attr not in own:
                uses.add((rel, node.attr))
    return uses


def test_the_package_uses_no_private_name_of_another_library():
    """A private name of Optuna, SciPy or scikit-learn can change in any release, silently."""
    assert _third_party_private_uses() == set(), "private names of other libraries in use"


def _complexity(function: ast.AST) -> int:
    """McCabe's count: 1 + one per branch (if, loop, comprehension, except, with, assert, and
    each extra operand of `and`/`or`)."""
    branches = (ast.If, ast.For, ast.AsyncFor, ast.While, ast.IfExp, ast.ExceptHandler, ast.With, ast.comprehension)
    count = 1
    for node in ast.walk(function):
        if isinstance(node, branches + (ast.Assert,)):
            count += 1
        elif isinstance(node, ast.BoolOp):
            count += len(node.values) - 1
    return count


def test_the_cli_is_a_shell_of_short_simple_functions():
    """cli.py parses, calls the library and prints: no function of it over 60 lines or of
    complexity over 15 (logic that grows belongs in the library, with its own tests)."""
    tree = ast.parse((REPO / "btmg_oc" / "cli.py").read_text())
    functions = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    too_long = [f"{f.name}: {f.end_lineno - f.lineno + 1} lines" for f in functions if f.end_lineno - f.lineno >= 60]
    too_complex = [f"{f.name}: {_complexity(f)}" for f in functions if _complexity(f) > 15]
    assert functions and not too_long and not too_complex, too_long + too_complex
    branchy = ast.parse("def f(a, b):\n    if a and b:\n        return [x for x in a if x]\n    return 0\n")
    assert _complexity(branchy.body[0]) == 4  # if, `and`, comprehension


def test_the_private_name_scan_sees_imports_and_attributes(tmp_path, monkeypatch):
    pkg = tmp_path / "btmg_oc"
    pkg.mkdir()
    (pkg / "m.py").write_text(
        "from scipy.optimize import _lbfgsb\nimport sklearn.svm._classes\n"
        "class A:\n    def __init__(self):\n        self._mine = 1\n"
        "def f(s, est):\n    s._mine\n    est._gamma\n"
    )
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    assert _third_party_private_uses() == {
        ("btmg_oc/m.py", "_lbfgsb"),
        ("btmg_oc/m.py", "_classes"),
        ("btmg_oc/m.py", "_gamma"),
    }
