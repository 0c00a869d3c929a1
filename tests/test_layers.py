"""The package's layers hold: no module imports a higher layer, lazy imports included.

The order, lowest first: the base modules (errors, validation, resources, seeds, rotations, files,
limits, progress, logs)
-> robot -> bt -> mg -> sim -> tasks (and the task plugins in problems/) -> learn -> perf ->
study -> cli. Read from the source (AST), so an import inside a function counts too.
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LAYERS = (
    ("errors", "validation", "resources", "seeds", "rotations", "files", "limits", "progress", "logs"),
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
