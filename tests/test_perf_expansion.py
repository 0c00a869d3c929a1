"""PerF's fitted state, the kernel expansions of `btmg_oc.perf.surrogate`, predicts what the
scikit-learn estimators it came from predict."""

import numpy as np
import pytest

from btmg_oc.perf.models import FeasibilitySVM, RewardGP


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    X = rng.random((120, 3))
    y = np.sin(4 * X[:, 0]) + X[:, 1] ** 2 - 0.5 * X[:, 2] + 0.05 * rng.standard_normal(120)
    return X, y, (X[:, 0] + 0.3 * X[:, 1] > 0.6).astype(int)


@pytest.mark.parametrize("kernel", ["matern52", "rbf"])
def test_the_gp_expansion_predicts_as_the_gp(data, kernel):
    X, y, _ = data
    model = RewardGP(kernel=kernel, max_fit_points=60, clip_quantile=None).fit(X, y)
    expansion = model.expansion()
    Z = np.vstack([np.random.default_rng(1).random((40, 3)), X[:5]])  # training points too
    mean, std = model.predict(Z, return_std=True)
    ours_mean, ours_std = expansion.predict(Z, return_std=True)
    np.testing.assert_allclose(ours_mean, mean, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ours_std, std, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(expansion.predict(Z), mean, rtol=1e-10, atol=1e-12)
    assert expansion.kernel == kernel and expansion.X.shape == (120, 3)


def test_the_precision_is_cached_and_not_saved(data):
    import pickle

    X, y, _ = data
    expansion = RewardGP(max_fit_points=60).fit(X, y).expansion()
    P = expansion.precision()
    assert expansion.precision() is P
    np.testing.assert_allclose(P @ (expansion.L @ expansion.L.T), np.eye(len(X)), atol=1e-6)
    again = pickle.loads(pickle.dumps(expansion))
    assert "_precision" not in again.__dict__
    np.testing.assert_array_equal(again.alpha, expansion.alpha)


def test_the_svm_expansion_is_the_decision_function(data):
    X, _, labels = data
    model = FeasibilitySVM().fit(X, labels)
    Z = np.random.default_rng(2).random((50, 3))
    np.testing.assert_allclose(
        model.expansion().decision_function(Z), model.decision_function(Z), rtol=1e-10, atol=1e-12
    )
    one = FeasibilitySVM().fit(X, np.ones(len(X), dtype=int))
    np.testing.assert_array_equal(one.expansion().decision_function(Z), one.decision_function(Z))


def test_an_unknown_kernel_is_refused_by_name():
    from btmg_oc.perf.surrogate import GPExpansion

    with pytest.raises(ValueError, match="kernel: expected one of"):
        GPExpansion("matern32", np.zeros((1, 1)), np.ones(1), 1.0, 0.0, np.zeros(1), np.ones((1, 1)), 0.0, 1.0)


def test_inducing_points_approximate_the_gp_and_stay_exact_below_their_count(data):
    X, y, _ = data
    exact = RewardGP(max_fit_points=60, clip_quantile=None).fit(X, y)
    same = RewardGP(max_fit_points=60, clip_quantile=None, inducing_points=len(X)).fit(X, y)
    assert same.sparse_ is None and same.expansion().P is None  # no more training points than m: exact
    Z = np.random.default_rng(3).random((30, 3))
    np.testing.assert_array_equal(same.predict(Z), exact.predict(Z))
    approx = RewardGP(max_fit_points=60, clip_quantile=None, inducing_points=60).fit(X, y)
    expansion = approx.expansion()
    assert expansion.X.shape == (60, 3) and expansion.L is None and expansion.P.shape == (60, 60)
    mean, std = approx.predict(Z, return_std=True)
    exact_mean, exact_std = exact.predict(Z, return_std=True)
    # 60 of 120 points on a smooth function: within a tenth of the targets' spread of the exact GP
    assert np.abs(mean - exact_mean).max() < 0.1 * np.std(y)
    assert (std > 0).all() and np.abs(std - exact_std).max() < 0.5 * exact_std.max()
    with pytest.raises(ValueError, match="inducing_points: expected None or a positive integer"):
        RewardGP(inducing_points=0).fit(X, y)


def test_perf_on_inducing_points_saves_queries_and_exports(data, tmp_path):
    from synthetic import synthetic_dataset

    from btmg_oc.perf import PerF
    from btmg_oc.perf.persistence import load_model, save_model

    campaign = synthetic_dataset(n_variations=6, n_random=30, n_local=30)
    model = PerF(reward_model=RewardGP(max_fit_points=100, inducing_points=120), kappa=1.0, mode="smooth")
    model.fit(campaign)
    assert model.surrogate_.reward.X.shape[0] == 120
    loaded = load_model(save_model(model, tmp_path / "sparse.model"))
    v = np.array([0.4, 0.6])
    np.testing.assert_array_equal(loaded.query(v).theta, model.query(v).theta)
    theta = np.random.default_rng(4).random((5, 2))
    mean, std = model.predict_reward(theta, v, return_std=True)
    F = model.casadi_function(v, with_std=True)
    for t, m, s in zip(theta, mean, std):
        reward, sd, _ = (float(x) for x in F(t))
        assert reward == pytest.approx(m, rel=1e-9) and sd == pytest.approx(s, rel=1e-5)
