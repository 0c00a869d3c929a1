"""PerF+K: PerF's candidates as the first trials of a BO on the new variation (real Drake
episodes, real Optuna GP sampler), and `PerF.candidates`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import optuna
import pytest

from btmg_oc.errors import BtmgError
from btmg_oc.learn import Dataset
from btmg_oc.perf.methods import CAMPAIGN_METHODS, METHOD_NAMES, PAPER_METHODS, fit_methods, make_method
from btmg_oc.perf.perfk import PerFK, first_trials

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data():
    """The shipped obstacle campaign, cut to 6 variations x 40 trials (240 points: a fast fit)."""
    full = Dataset.load(ROOT / "problems" / "obstacle" / "datasets" / "campaign_20x120_seed0.parquet")
    table = full.table[(full.table["variation_index"] < 6) & (full.table["trial_index"] < 40)]
    return dataclasses.replace(full, table=table.reset_index(drop=True))


@pytest.fixture(scope="module")
def perf(data):
    return make_method("perf").fit(data)


@pytest.fixture(scope="module")
def v(data):
    return data.variation_bounds[:, 0] + 0.4 * np.ptp(data.variation_bounds, axis=1)


def test_candidates_start_with_the_query_answer_and_are_distinct(perf, data, v):
    q = perf.query(v, n_starts=5, seed=7)
    c = perf.candidates(v, 4, n_starts=5, seed=7)
    assert 1 <= len(c) <= 4 and c.shape[1] == len(data.theta_names)
    np.testing.assert_array_equal(c[0], q.theta)
    lo, hi = data.theta_bounds[:, 0], data.theta_bounds[:, 1]
    assert np.all(c >= lo) and np.all(c <= hi)
    u = (c - lo) / (hi - lo)
    gaps = [np.linalg.norm(a - b) for i, a in enumerate(u) for b in u[:i]]
    assert all(g > 0.02 * np.sqrt(len(lo)) for g in gaps)
    np.testing.assert_array_equal(perf.candidates(v, 4, n_starts=5, seed=7), c)  # same seed, same answer
    np.testing.assert_array_equal(perf.candidates(v, 1, n_starts=5, seed=7), c[:1])
    for bad in (0, 2.5, True):
        with pytest.raises(BtmgError, match="n: expected a positive integer"):
            perf.candidates(v, bad)


def test_registry_and_shared_fit(data):
    assert {"perf+3", "perf+5", "perf+10"} <= set(METHOD_NAMES)
    assert not set(CAMPAIGN_METHODS) & {"perf+3", "perf+5", "perf+10"}  # `fit --method all`: no trials
    assert "perf+3" not in PAPER_METHODS
    model = make_method("perf+5")
    assert isinstance(model, PerFK) and model.k == 5
    fitted = fit_methods(data, ["perf", "perf+3"])
    assert fitted.shared == {"perf+3": "perf"}
    assert fitted.get("perf+3").perf_.reward_model_ is fitted.get("perf").reward_model_
    with pytest.raises(BtmgError, match="k: expected a positive integer"):
        PerFK(k=0).fit(data)


def test_perfk_trials_start_with_the_candidates_and_k_are_prefixes(perf, v, tmp_path):
    storage = tmp_path / "perfk.journal"
    three = PerFK(k=3, n_candidates=2, storage=storage).fit_like(perf)
    a3 = three.query(v, n_starts=5, seed=11)
    five = PerFK(k=5, n_candidates=2, storage=storage).fit_like(perf)
    a5 = five.query(v, n_starts=5, seed=11)
    study = optuna.load_study(study_name=three.study_name(v, 11), storage=optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(storage))))  # fmt: skip
    trials = first_trials(study, 5)
    assert len(study.get_trials()) == 5  # K = 5 ran only the 2 trials K = 3 had not
    names = perf.theta_names_
    warm = perf.candidates(v, 2, n_starts=5, seed=11)
    for t, theta in zip(trials[:2], warm):
        np.testing.assert_array_equal([t.params[n] for n in names], theta)
    # The answer: the best feasible of the first K trials.
    for k, answer in ((3, a3), (5, a5)):
        pool = [t for t in trials[:k] if t.user_attrs["feasible"]] or trials[:k]
        best = max(pool, key=lambda t: t.value)
        np.testing.assert_array_equal(answer.theta, [best.params[n] for n in names])
        assert answer.method == f"perf+{k}" and answer.wall_time > 0
    # A fresh in-memory K = 3 run proposes the same 3 trials (the prefix property).
    again = PerFK(k=3, n_candidates=2).fit_like(perf).query(v, n_starts=5, seed=11)
    np.testing.assert_array_equal(again.theta, a3.theta)


def test_perfk_wraps_the_registrys_perf():
    """PerFK's default PerF is the registry's "perf" (built without importing the registry)."""
    from btmg_oc.perf.methods import make_method

    assert PerFK().base_perf().get_params() == make_method("perf").get_params()


def test_perf_settings_reach_the_perf_a_method_holds_and_no_other():
    from btmg_oc import BtmgError
    from btmg_oc.perf.methods import make_method

    assert make_method("perf").set_perf_params(margin_threshold=0.0).margin_threshold == 0.0
    assert make_method("perf+3").set_perf_params(margin_threshold=0.0).base_perf().margin_threshold == 0.0
    with pytest.raises(BtmgError, match="params: NearestNeighbor holds no PerF to take margin_threshold"):
        make_method("nn").set_perf_params(margin_threshold=0.0)
