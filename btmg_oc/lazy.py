"""Packages that name their parts on first use: importing one small module of a package does
not load the rest (a `btmg-oc query` loads neither the simulator nor scikit-learn)."""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module


def lazy_exports(package: str, exports: dict[str, str]) -> Callable[[str], object]:
    """A package's module-level `__getattr__` (PEP 562) giving each name of `exports` (name ->
    the module that defines it: a submodule's short name, or a full `btmg_oc.` module name)
    from that module, imported at the first use of the name."""

    def __getattr__(name: str) -> object:
        if name in exports:
            module = exports[name]
            return getattr(import_module(module if module.startswith("btmg_oc.") else f"{package}.{module}"), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
