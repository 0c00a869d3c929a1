"""Learning θ per variation by constrained BO (the paper's pipeline and its *Learned*
baseline): studies, campaigns, storage, the datasets K, E, T.

Names are imported on first use, so that `btmg_oc.learn.dataset` (which PerF needs) loads
without the simulator behind the BO studies.
"""

from importlib import import_module

_EXPORTS = {
    "BOSettings": "bo",
    "SAMPLERS": "bo",
    "VariationResult": "bo",
    "learn_variation": "bo",
    "study_name_for": "bo",
    "summarize_study": "bo",
    "CampaignResult": "campaign",
    "EXECUTORS": "campaign",
    "run_campaign": "campaign",
    "Dataset": "dataset",
    "open_storage": "storage",
    "Learned": "learned",
    "study_wall_times": "campaign",
    "AdaptationMethod": "method",
    "QueryResult": "method",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f"btmg_oc.learn.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'btmg_oc.learn' has no attribute {name!r}")
