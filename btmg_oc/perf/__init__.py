"""PerF and the baselines: fit on a Dataset, query θ̂ for a new variation (no Drake, except
for PerF+K, whose queries run episodes of the task).

Names are imported on first use, so that the method registry (`btmg_oc.perf.methods`, read by
the CLI's parser) loads without scikit-learn and CasADi.
"""

from btmg_oc.lazy import lazy_exports

_EXPORTS = {
    "Direct": "baselines",
    "NearestNeighbor": "baselines",
    "SinglePolicy": "baselines",
    "FeasibilitySVM": "models",
    "RewardGP": "models",
    "MODES": "query_policy",
    "OPTIMIZERS": "query_policy",
    "PerF": "perf",
    "PerfSurrogate": "surrogate",
    "QueryPolicy": "query_policy",
    "PerFK": "perfk",
    "load_model": "persistence",
    "read_header": "persistence",
    "save_model": "persistence",
    "QueryResult": "btmg_oc.learn.method",
}

__all__ = sorted(_EXPORTS)

__getattr__ = lazy_exports(__name__, _EXPORTS)
