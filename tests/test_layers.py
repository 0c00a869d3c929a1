"""The package's layers hold: no module imports a higher layer, lazy imports included.

The order, lowest first: the base modules (errors, validation, resources, seeds, rotations, files, limits)
-> robot -> bt -> mg -> sim -> tasks (and the task plugins in problems/) -> learn -> perf ->
study -> cli. Read from the source (AST), so an import inside a function counts too.
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LAYERS = (
    ("errors", "validation", "resources", "seeds", "rotations", "files", "limits"),
    ("robot",),
    ("bt",),
    ("mg",),
    ("sim",),
    ("tasks",),
    ("learn",),
    ("perf",),
    ("study",),
    ("cli", "__main__"),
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
