"""The committed training campaigns regenerate from HEAD: the first trials of a shipped
campaign's variation, re-run with the study config's BO settings and the campaign's seeds,
equal the stored ones to 1e-9 (θ and reward). Push's campaign is repetition 0's of
`studies/paper.toml` (the gp-numpy sampler); obstacle's was run with Optuna's GPSampler at its
own settings (`sampler = "gp"`), the ones a run folder without a [bo] table is read as.
Obstacle's replays to 1e-9 on any machine. Push's was made on an AMD EPYC with AVX-512 whose
OpenBLAS ran its Haswell kernels, and replays only on a machine of that kind (its contact
amplifies the last bits in which NumPy's SIMD levels and OpenBLAS's kernel sets differ)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import optuna
import pytest
from cpu_kind import EPYC_AVX512, describe, is_kind

from btmg_oc.learn import Dataset
from btmg_oc.learn.bo import learn_variation
from btmg_oc.learn.campaign import variation_seed
from btmg_oc.study.config import StudyConfig, load_config
from btmg_oc.study.protocol import RECORD_DEFAULTS
from btmg_oc.tasks import get_task

REPO = Path(__file__).resolve().parents[1]
N_TRIALS = 12  # the 10 random start-up trials and 2 of the GP sampler's


@pytest.mark.parametrize("name", ["push", "obstacle"])
def test_a_shipped_campaign_regenerates_from_head(name):
    if name == "push" and not is_kind(EPYC_AVX512):
        # Elsewhere the contact episode's last-bit differences grow in the reward within a few
        # trials (same θ) and the BO trials after them depart (docs/results/study/README.md).
        pytest.skip(
            f"the push campaign regenerates where it was made (NumPy X86_V4, OpenBLAS Haswell); here {describe()}"
        )
    paper = load_config(REPO / "studies" / "paper.toml")
    config = paper if name == "push" else StudyConfig(bo=RECORD_DEFAULTS["bo"])
    data = Dataset.load(REPO / "problems" / name / "datasets" / "campaign_20x120_seed0.parquet")
    task = get_task(name)
    index = 0
    rows = data.table[data.table["variation_index"] == index].sort_values("trial_index")
    columns = [f"theta:{n}" for n in task.parameter_space.names] + ["reward"]
    v = task.sample_variations(paper.n_train, "lhs", seed=paper.repetition_seed(0))[index]
    np.testing.assert_array_equal(v, rows[[f"v:{n}" for n in task.variation_space.names]].to_numpy(float)[0])
    storage = optuna.storages.InMemoryStorage()
    learn_variation(
        task, v, config.bo_settings(N_TRIALS), seed=variation_seed(0, index), storage=storage, study_name="replay"
    )
    replayed = Dataset.from_storage(storage).table.sort_values("trial_index")[columns].to_numpy(float)
    recorded = rows[columns].to_numpy(float)[:N_TRIALS]
    assert replayed.shape == recorded.shape == (N_TRIALS, len(columns))
    np.testing.assert_allclose(replayed, recorded, rtol=0, atol=1e-9)
    if name == "obstacle":  # HEAD's default settings make other GP trials: the settings are what decide
        other = optuna.storages.InMemoryStorage()
        learn_variation(
            task, v, paper.bo_settings(N_TRIALS), seed=variation_seed(0, index), storage=other, study_name="x"
        )
        theirs = Dataset.from_storage(other).table.sort_values("trial_index")[columns].to_numpy(float)
        np.testing.assert_allclose(theirs[:10], recorded[:10], rtol=0, atol=1e-9)  # the random start-up trials agree
        assert np.abs(theirs[10:] - recorded[10:]).max() > 1e-6
