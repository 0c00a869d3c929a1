"""Learning θ per variation by constrained BO (the paper's pipeline and its *Learned*
baseline): studies, campaigns, storage, the datasets K, E, T."""

from btmg_oc.learn.bo import SAMPLERS, BOSettings, VariationResult, learn_variation, study_name_for, summarize_study
from btmg_oc.learn.campaign import EXECUTORS, CampaignResult, run_campaign
from btmg_oc.learn.dataset import Dataset
from btmg_oc.learn.storage import open_storage

__all__ = [
    "BOSettings", "CampaignResult", "Dataset", "EXECUTORS", "SAMPLERS", "VariationResult",
    "learn_variation", "open_storage", "run_campaign", "study_name_for", "summarize_study",
]
