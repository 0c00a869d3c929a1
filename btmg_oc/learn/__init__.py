"""Learning θ per variation by constrained BO (the paper's pipeline and its *Learned*
baseline): studies, campaigns, storage, the datasets K, E, T.

Names are imported on first use, so that `btmg_oc.learn.dataset` (which PerF needs) loads
without the simulator behind the BO studies.
"""

from btmg_oc.lazy import lazy_exports

_EXPORTS = {
    "BOSettings": "bo",
    "SAMPLERS": "bo",
    "VariationResult": "bo",
    "learn_variation": "bo",
    "NumpyGPSampler": "gp_sampler",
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

__getattr__ = lazy_exports(__name__, _EXPORTS)
