"""The layout of btmg_oc.bt: no import cycles, and the core does not depend on cpp_compat."""

from __future__ import annotations

import ast
from pathlib import Path

import btmg_oc.bt

BT_DIR = Path(btmg_oc.bt.__file__).parent

# The modules that may import cpp_compat: the registry (to register its nodes for XML), the
# package's re-exports, and `leaves`, which keeps the old import path of the generic leaves.
CPP_COMPAT_USERS = {"registry", "__init__"}


def bt_imports(module: str) -> set[str]:
    """The btmg_oc.bt modules `module` imports, from every import statement in the file
    (those under `if TYPE_CHECKING:` or inside functions included)."""
    tree = ast.parse((BT_DIR / f"{module}.py").read_text())
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            if name.startswith("btmg_oc.bt."):
                part = name.split(".")[2]
                if (BT_DIR / f"{part}.py").exists():
                    found.add(part)
    found.discard(module)
    return found


def all_modules() -> list[str]:
    return sorted(p.stem for p in BT_DIR.glob("*.py") if p.stem != "__init__")


def test_bt_modules_import_each_other_without_cycles():
    graph = {m: bt_imports(m) for m in all_modules()}
    done: set[str] = set()

    def visit(module: str, path: tuple[str, ...]) -> None:
        if module in path:
            cycle = " -> ".join(path[path.index(module) :] + (module,))
            raise AssertionError(f"import cycle: {cycle}")
        if module in done:
            return
        for other in sorted(graph[module]):
            visit(other, (*path, module))
        done.add(module)

    for module in graph:
        visit(module, ())


def test_node_module_needs_no_tree_module():
    assert "tree" not in bt_imports("node")


def test_only_the_registry_and_re_exports_import_cpp_compat():
    users = {m for m in [*all_modules(), "__init__"] if "cpp_compat" in bt_imports(m)}
    assert users <= CPP_COMPAT_USERS
