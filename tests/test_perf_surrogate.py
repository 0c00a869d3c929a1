"""PerF's reward-target and start settings (`reward_targets`, `n_nearest`) through real fits on
the synthetic campaign, and the surrogate benchmark's measures on it."""

import numpy as np
import pytest
from synthetic import feasible, reward, synthetic_dataset

from btmg_oc import BtmgError
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf import PerF, RewardGP
from btmg_oc.perf.perf import REWARD_TARGETS, reward_targets

GP = RewardGP(max_fit_points=200, clip_quantile=None)


@pytest.fixture(scope="module")
def data():
    """The synthetic campaign with a cliff at the feasibility boundary, as the tasks have one
    (obstacle: collisions; push: misses): infeasible rewards far below the feasible ones."""
    base = synthetic_dataset(n_variations=6, n_random=30, n_local=40, seed=3)
    rng = np.random.default_rng(3)
    low = -400.0 + 100.0 * rng.random(len(base.table))
    table = base.table.assign(reward=np.where(base.feasible, base.reward, low))
    return Dataset.from_table(
        base.task, base.variation_names, base.theta_names, table, base.variation_bounds, base.theta_bounds
    )


@pytest.fixture(scope="module")
def fitted(data):
    return {which: PerF(reward_model=GP, reward_targets=which).fit(data) for which in REWARD_TARGETS}


def test_reward_targets_pick_rows_and_targets():
    r = np.array([5.0, -100.0, 7.0, 1.0, 9.0])
    f = np.array([True, False, True, False, False])
    rows, y = reward_targets(r, f, "all")
    assert rows.tolist() == [0, 1, 2, 3, 4] and y.tolist() == r.tolist()
    rows, y = reward_targets(r, f, "feasible")
    assert rows.tolist() == [0, 2] and y.tolist() == [5.0, 7.0]
    rows, y = reward_targets(r, f, "floor")  # below the lowest feasible (5) raised to it; 9 kept
    assert rows.tolist() == [0, 1, 2, 3, 4] and y.tolist() == [5.0, 5.0, 7.0, 5.0, 9.0]
    # fewer than two feasible: every row as is (a GP needs points)
    for which in ("feasible", "floor"):
        rows, y = reward_targets(r, np.array([True, False, False, False, False]), which)
        assert rows.size == 5 and y.tolist() == r.tolist()


def test_the_reward_gp_sees_only_the_chosen_trials(data, fitted):
    f = data.feasible
    assert fitted["all"].reward_model_.gp_.X_train_.shape[0] == len(f)
    assert fitted["feasible"].reward_model_.gp_.X_train_.shape[0] == f.sum()
    # the floor moves the targets, not the points; every target at or above the lowest feasible
    floor = fitted["floor"].reward_model_.gp_
    assert floor.X_train_.shape[0] == len(f)
    y = floor.y_train_ * floor._y_train_std + floor._y_train_mean
    assert y.min() == pytest.approx(data.reward[f].min())
    # the query's scales stay those of every trial's reward
    for model in fitted.values():
        assert model.surrogate_.reward_max == data.reward.max() and model.surrogate_.reward_range == np.ptp(data.reward)
    # on the feasible trials the feasible-only GP fits their rewards better than the GP of all,
    # whose fit the cliff sets
    V, Th, r = data.K
    err = {w: np.mean(np.abs(m.predict_reward(Th[f], V[f]) - r[f])) for w, m in fitted.items()}
    assert err["feasible"] < err["all"]


def test_each_setting_answers_feasible_and_near_the_optimum(fitted):
    V = np.random.default_rng(0).random((12, 2))
    for which, model in fitted.items():
        theta = np.array([model.query(v).theta for v in V])
        assert feasible(theta, V).all(), which
        # the peak is 100, the noise's std 20; measured: all 76, feasible 80, floor 92
        assert reward(theta, V).mean() > 65.0, which


def test_n_nearest_sets_the_warm_starts(data, fitted):
    base = fitted["all"]
    v_u = np.array([0.4, 0.6])
    order = np.argsort(np.linalg.norm(base.surrogate_.train_variations - v_u, axis=1), kind="stable")
    for n in (0, 2, 6, 50):  # 50: all 6 training variations
        model = PerF(reward_model=GP, n_nearest=n).fit_like(base)
        starts = model.surrogate_query().starts(v_u, 4, seed=1)
        k = min(n, len(order))
        assert starts.shape == (k + 4, 2)
        np.testing.assert_array_equal(starts[:k], base.surrogate_.train_theta_star[order[:k]])
    # a query setting: the fitted models are shared, and fit_like accepts it
    assert PerF(reward_model=GP, n_nearest=6).fit_like(base).reward_model_ is base.reward_model_
    with pytest.raises(BtmgError, match="fitted: expected a PerF fitted with the same settings"):
        PerF(reward_model=GP, reward_targets="feasible").fit_like(base)


@pytest.mark.parametrize(
    ("settings", "fragment"),
    [
        ({"reward_targets": "good"}, "reward_targets: expected one of 'all', 'feasible', 'floor'"),
        ({"reward_targets": None}, "reward_targets: expected one of"),
        ({"n_nearest": -1}, "n_nearest: expected an integer >= 0"),
        ({"n_nearest": 2.5}, "n_nearest: expected an integer >= 0"),
        ({"n_nearest": True}, "n_nearest: expected an integer >= 0"),
    ],
)
def test_bad_settings_name_the_field(data, settings, fragment):
    with pytest.raises(BtmgError, match=fragment):
        PerF(reward_model=GP, **settings).fit(data)


def test_benchmark_measures_on_the_synthetic_campaign(data):
    from benchmarks.surrogate_choice import CANDIDATES, Candidate, held_out_scores

    chosen = {
        "baseline": Candidate({"reward_model": GP}),
        "feasible-only": Candidate({"reward_model": GP, "reward_targets": "feasible"}),
    }
    assert set(CANDIDATES) >= {"baseline", "feasible-only", "floor"}
    scores, rows = held_out_scores(data, chosen, folds=3, task=None, progress=False)
    assert len(rows) == 2 * 6 and {r["setting"] for r in rows} == set(chosen)
    for s in scores.values():
        assert -1.0 <= s["rank_median"] <= 1.0 and s["n_ranked"] == 6
        assert s["mae_iqr"] > 0 and 0.5 < s["balanced_accuracy"] <= 1.0
    assert scores["feasible-only"]["mae_iqr"] < scores["baseline"]["mae_iqr"]


def test_rank_warp_fits_normal_scores_and_maps_back(data):
    from scipy.stats import norm

    from btmg_oc.perf.perf import warp_knots

    knots = warp_knots(np.array([3.0, 1.0, 2.0, 2.0]), "rank")
    np.testing.assert_array_equal(knots[0], [1.0, 2.0, 3.0])  # ties averaged: ranks 1, 2.5, 4 of 4
    np.testing.assert_allclose(knots[1], norm.ppf((np.array([1.0, 2.5, 4.0]) - 0.5) / 4))
    assert warp_knots(np.array([1.0, 2.0]), "none") is None
    gap = warp_knots(np.array([3.0, 1.0, 2.0, 2.0]), "log-gap")  # delta = 1 % of the range 2
    np.testing.assert_allclose(gap, [[1.0, 2.0, 3.0], -np.log([2.02, 1.02, 0.02])])

    warped = PerF(reward_model=GP, reward_warp="rank").fit(data)
    plain = PerF(reward_model=GP).fit(data)
    gp = warped.reward_model_.gp_
    y = gp.y_train_ * gp._y_train_std + gp._y_train_mean  # what the GP saw: normal scores
    assert abs(np.mean(y)) < 1e-9 and 0.9 < np.std(y) < 1.1
    np.testing.assert_allclose(warped.surrogate_.unwarp(y), data.reward, rtol=1e-12)
    # the cap and the named mu in the warped units; the predictions back in reward units
    assert warped.cap_ == pytest.approx(np.max(y)) and warped.mu_ == pytest.approx(2 * np.std(y))
    V, Th, r = data.K
    pred, std = warped.predict_reward(Th, V, return_std=True)
    assert pred.min() >= r.min() - 1e-9 and pred.max() <= r.max() + 1e-9 and np.all(std >= 0)
    q = warped.query(np.array([0.5, 0.5]))
    assert q.predicted_reward == pytest.approx(warped.predict_reward(q.theta, [0.5, 0.5])[0])
    assert q.surrogate == pytest.approx(warped.surrogate(q.theta, [0.5, 0.5])[0])
    # a numeric cap is given in reward units and warped
    capped = PerF(reward_model=GP, reward_warp="rank", reward_cap=float(np.median(r))).fit_like(warped)
    assert capped.cap_ == pytest.approx(warped.surrogate_.warp_reward(np.array([np.median(r)]))[0])
    # the ranking is the GP's: the warp is monotone, so it orders held-in points as the GP does
    mean_z = warped.reward_model_.predict(warped._scale(Th, V))
    assert np.all(np.diff(pred[np.argsort(mean_z)]) >= -1e-9)
    # on the cliff the warped GP fits the feasible rewards better than the plain one
    f = data.feasible
    err = [np.mean(np.abs(m.predict_reward(Th[f], V[f]) - r[f])) for m in (warped, plain)]
    assert err[0] < err[1]
    with pytest.raises(BtmgError, match="reward_warp: expected one of 'none', 'rank', 'log-gap'"):
        PerF(reward_model=GP, reward_warp="log").fit(data)


def test_the_shipped_push_campaign_and_its_metrics():
    """The push campaign the surrogate was chosen on: 20 x 120 trials of the current task, its
    reward and feasibility the task's formulas of the two stored metrics (the reward to 1e-15)."""
    from pathlib import Path

    from btmg_oc.tasks import get_task

    task = get_task("push")
    data = Dataset.load(Path(__file__).resolve().parents[1] / "problems/push/datasets/surrogate_choice_20x120.parquet")
    data.check_against(task)
    assert len(data.table) == 2400 and data.table["variation_index"].nunique() == 20
    assert int(data.feasible.sum()) == 1711
    pos = data.table["metric:position_error_m"].to_numpy()
    ori = data.table["metric:orientation_error_deg"].to_numpy()
    # To the last bits: the campaign was made where NumPy's AVX-512 exp ran, which differs
    # from the C library's (NumPy's elsewhere) by up to an ulp.
    np.testing.assert_allclose([task.reward_of(p, o) for p, o in zip(pos, ori)], data.reward, rtol=1e-15, atol=0)
    limits = (pos < task.max_position_error) & (ori < task.max_orientation_error)
    np.testing.assert_array_equal(limits, data.feasible)
