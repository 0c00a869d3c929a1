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
