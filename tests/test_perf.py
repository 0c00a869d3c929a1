"""PerF and the baselines on a synthetic contextual problem with a known optimum (no simulator)."""

import numpy as np
import pytest
from scipy.stats import qmc
from sklearn.utils.estimator_checks import parametrize_with_checks

from btmg_oc import BtmgError
from btmg_oc.perf import Direct, FeasibilitySVM, NearestNeighbor, PerF, RewardGP, SinglePolicy, load_model, save_model
from btmg_oc.perf.methods import fit_methods
from synthetic import synthetic_dataset, theta_star

FAST_GP = RewardGP(max_fit_points=300, n_restarts=0)


@parametrize_with_checks([RewardGP(max_fit_points=50, n_restarts=0), FeasibilitySVM()])
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


@pytest.fixture(scope="module")
def data():
    return synthetic_dataset(seed=0)


@pytest.fixture(scope="module")
def perf(data):
    return PerF(reward_model=FAST_GP).fit(data)


@pytest.fixture(scope="module")
def test_variations():
    return qmc.LatinHypercube(d=2, seed=9).random(12)


def test_casadi_export_matches_sklearn(perf):
    X = np.random.default_rng(0).random((50, 4))
    mean, std = perf.reward_model_.predict(X, return_std=True)
    margin = perf.feasibility_model_.decision_function(X)
    smooth = PerF(reward_model=FAST_GP, kappa=1.0)  # with the GP's standard deviation exported
    smooth.__dict__.update({k: v for k, v in perf.__dict__.items() if k.endswith("_")})
    smooth._build()
    for i, x in enumerate(X):
        m, s, g = smooth._models(x)
        assert abs(float(m) - mean[i]) < 1e-8 * max(1.0, abs(mean[i]))
        assert abs(float(s) - std[i]) < 1e-6
        assert abs(float(g) - margin[i]) < 1e-8
    # The exported gradient is the derivative of the exported value (central differences).
    v_u, th = np.array([0.3, 0.6]), np.array([0.4, 0.5])
    _, grad, _ = perf._objective(th, v_u)
    h = 1e-6
    fd = [(float(perf._objective(th + h * e, v_u)[0]) - float(perf._objective(th - h * e, v_u)[0])) / (2 * h) for e in np.eye(2)]
    np.testing.assert_allclose(np.asarray(grad).ravel(), fd, rtol=1e-5, atol=1e-6)


def mean_error(model, variations) -> float:
    return float(np.mean([np.linalg.norm(model.query(v).theta - theta_star(v)) for v in variations]))


def test_perf_finds_the_optimum_and_beats_direct_and_nn(data, perf, test_variations):
    errors = {
        "perf": mean_error(perf, test_variations),
        "direct": mean_error(Direct().fit(data), test_variations),
        "nn": mean_error(NearestNeighbor().fit(data), test_variations),
    }
    assert errors["perf"] < 0.1, errors
    assert errors["perf"] < errors["direct"] and errors["perf"] < errors["nn"], errors


def test_query_selection_rule_and_feasibility(perf, test_variations):
    for v in test_variations:
        q = perf.query(v)
        assert q.predicted_feasible and q.margin > 0
        assert q.predicted_reward == pytest.approx(float(perf.predict_reward(q.theta, v)[0]))
        assert q.surrogate == pytest.approx(q.predicted_reward)  # no penalty when predicted feasible


@pytest.mark.parametrize("model", [PerF(reward_model=FAST_GP, mode="smooth", optimizer="ipopt", constraint=True, kappa=0.5), PerF(reward_model=FAST_GP, mode="smooth")])
def test_smooth_modes(data, model, test_variations):
    model.fit(data)
    assert mean_error(model, test_variations[:6]) < 0.15
    q = model.query(test_variations[0])
    assert q.margin > 0


def test_queries_respect_bounds_and_seed(perf, data):
    rng = np.random.default_rng(3)
    for v in rng.random((5, 2)):
        for model in (perf, Direct().fit(data), NearestNeighbor().fit(data), SinglePolicy().fit(data)):
            theta = model.query(v).theta
            assert np.all(theta >= 0.0) and np.all(theta <= 1.0)
    v = np.array([0.42, 0.17])
    np.testing.assert_array_equal(perf.query(v, seed=5).theta, perf.query(v, seed=5).theta)


def test_baselines_behave_as_defined(data):
    V, theta_star_t, _ = data.T
    nn = NearestNeighbor().fit(data)
    np.testing.assert_array_equal(nn.query(V[3] + 1e-3).theta, theta_star_t[3])
    single = SinglePolicy(index=2).fit(data)
    assert np.array_equal(single.query([0.1, 0.9]).theta, theta_star_t[2]) and np.array_equal(single.query([0.8, 0.2]).theta, theta_star_t[2])
    with pytest.raises(BtmgError, match="index: expected 'center' or an integer in"):
        SinglePolicy(index=99).fit(data)
    direct = Direct().fit(data)
    assert np.linalg.norm(direct.query(V[0]).theta - theta_star_t[0]) < 0.2


@pytest.mark.parametrize("v, fragment", [([0.5], "variation: expected 2 finite values"), ([0.5, 1.5], "variation[1] (b): expected a value in [0, 1], got 1.5"), ([np.nan, 0.5], "NaN or inf")])
def test_bad_variation(perf, data, v, fragment):
    for model in (perf, Direct().fit(data), NearestNeighbor().fit(data)):
        with pytest.raises(BtmgError) as info:
            model.query(v)
        assert fragment in str(info.value)


def test_persistence_round_trip_and_bad_files(tmp_path):
    methods = fit_methods(synthetic_dataset(n_variations=5, n_random=20, n_local=20), ("perf", "direct", "nn", "single"))
    path = save_model(methods, tmp_path / "m.btmg")
    loaded = load_model(path, task="synthetic")
    v = np.array([0.3, 0.7])
    for name in ("perf", "direct", "nn", "single"):
        np.testing.assert_array_equal(loaded.get(name).query(v).theta, methods.get(name).query(v).theta)
    with pytest.raises(BtmgError, match="fitted for task 'synthetic', not 'push'"):
        load_model(path, task="push")
    (tmp_path / "foreign.btmg").write_bytes(b"\x80\x04not ours")
    with pytest.raises(BtmgError, match="not a btmg-oc model file"):
        load_model(tmp_path / "foreign.btmg")
    broken = tmp_path / "broken.btmg"
    broken.write_bytes(path.read_bytes()[:200])
    with pytest.raises(BtmgError, match="corrupted"):
        load_model(broken)
    with pytest.raises(BtmgError, match="no such file"):
        load_model(tmp_path / "none.btmg")
    with pytest.raises(BtmgError, match="method: expected one of the fitted methods"):
        loaded.get("magic")


def test_batched_numpy_path_agrees_with_casadi(perf):
    rng = np.random.default_rng(1)
    v_u = rng.random(2)
    theta = rng.random((6, 2))
    perf._batched.prepare(v_u)
    mean, gmean, margin, _ = perf._batched(theta)
    for i, th in enumerate(theta):
        value, grad, m = perf._objective(th, v_u)
        assert abs(-float(value) - mean[i]) < 1e-8 * max(1.0, abs(mean[i]))
        np.testing.assert_allclose(-np.asarray(grad).ravel(), gmean[i], rtol=1e-8, atol=1e-8)
        assert abs(float(m) - margin[i]) < 1e-8


def test_theta_at_a_bound_stays_within_it(data, monkeypatch):
    # Bounds whose unit-box corner does not round-trip exactly: -0.2 + 1.0 * 0.3 > 0.1 in floats.
    import dataclasses

    table = data.table.copy()
    table[["theta:x", "theta:y"]] = -0.2 + 0.3 * table[["theta:x", "theta:y"]]
    shifted = dataclasses.replace(data, theta_bounds=np.array([[-0.2, 0.1], [-0.2, 0.1]]), table=table)
    model = PerF(reward_model=FAST_GP).fit(shifted)
    # Every start ends on the upper corner of the unit box.
    monkeypatch.setattr(model, "_solve_lbfgs", lambda starts, v_u: np.ones_like(starts))
    theta = model.query([0.5, 0.5]).theta
    assert np.all(theta <= 0.1) and np.allclose(theta, 0.1)
