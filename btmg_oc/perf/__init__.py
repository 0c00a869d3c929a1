"""PerF and the baselines: fit on a Dataset, query θ̂ for a new variation (no Drake, except
for PerF+K, whose queries run episodes of the task).

Names are imported on first use, so that the method registry (`btmg_oc.perf.methods`, read by
the CLI's parser) loads without scikit-learn and CasADi.
"""

from importlib import import_module

_EXPORTS = {
    "Direct": "baselines",
    "NearestNeighbor": "baselines",
    "SinglePolicy": "baselines",
    "FeasibilitySVM": "models",
    "RewardGP": "models",
    "MODES": "perf",
    "OPTIMIZERS": "perf",
    "PerF": "perf",
    "PerFK": "perfk",
    "load_model": "persistence",
    "read_header": "persistence",
    "save_model": "persistence",
}

__all__ = sorted([*_EXPORTS, "QueryResult"])


def __getattr__(name: str):
    if name == "QueryResult":
        from btmg_oc.learn.method import QueryResult

        return QueryResult
    if name in _EXPORTS:
        return getattr(import_module(f"btmg_oc.perf.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'btmg_oc.perf' has no attribute {name!r}")
