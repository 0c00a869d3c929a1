"""PerF and the baselines on a synthetic contextual problem with a known optimum (no simulator)."""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.stats import qmc
from sklearn.utils.estimator_checks import parametrize_with_checks
from synthetic import synthetic_dataset, theta_star, theta_star_outside

from btmg_oc import BtmgError
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf import (
    Direct,
    FeasibilitySVM,
    NearestNeighbor,
    PerF,
    RewardGP,
    SinglePolicy,
)
from btmg_oc.perf.methods import fit_methods, make_method
from btmg_oc.perf.query_policy import Candidates, SurrogateQuery

FAST_GP = RewardGP(max_fit_points=300, n_restarts=0, clip_quantile=None)
ROOT = Path(__file__).resolve().parents[1]


@parametrize_with_checks(
    [
        RewardGP(max_fit_points=50, n_restarts=0),
        RewardGP(max_fit_points=50, n_restarts=0, inducing_points=15),
        FeasibilitySVM(),
    ]
)
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


@pytest.fixture(scope="module")
def data():
    return synthetic_dataset(seed=0)


@pytest.fixture(scope="module")
def perf(data):
    return PerF(reward_model=FAST_GP).fit(data)


@pytest.fixture(scope="module")
def perf_rbf(data):
    return PerF(reward_model=RewardGP(kernel="rbf", max_fit_points=300, n_restarts=0, clip_quantile=None)).fit(data)


@pytest.fixture(params=["matern52", "rbf"])
def perf_kernel(request, perf, perf_rbf):
    """The fitted PerF with either kernel of `RewardGP`."""
    model = perf if request.param == "matern52" else perf_rbf
    assert type(model.reward_model_.gp_.kernel_.k1.k2).__name__ == {"matern52": "Matern", "rbf": "RBF"}[request.param]
    return model


def casadi_derivatives(model: PerF) -> ca.Function:
    """(θ_u, v_u) -> mean, d mean/dθ, margin, d margin/dθ, smooth surrogate, its θ-gradient and
    θ-Hessian, all from the exported CasADi expressions."""
    d_th, d_v = len(model.theta_names_), len(model.variation_names_)
    th, v = ca.MX.sym("th", d_th), ca.MX.sym("v", d_v)
    mean, _, margin = model.surrogate_query().casadi_functions()[0](ca.vertcat(th, v))
    smooth, _ = model.surrogate_query().casadi_functions()[2](th, v)
    hess, grad = ca.hessian(smooth, th)
    return ca.Function(
        "derivatives", [th, v], [mean, ca.gradient(mean, th), margin, ca.gradient(margin, th), smooth, grad, hess]
    )


@pytest.fixture(scope="module")
def test_variations():
    return qmc.LatinHypercube(d=2, seed=9).random(12)


def test_casadi_export_matches_sklearn(perf_kernel):
    perf = perf_kernel
    X = np.random.default_rng(0).random((50, 4))
    mean, std = perf.reward_model_.predict(X, return_std=True)
    margin = perf.feasibility_model_.decision_function(X)
    smooth = PerF(reward_model=perf.reward_model, kappa=1.0).fit_like(perf)  # with the GP's std exported
    for i, x in enumerate(X):
        m, s, g = smooth.surrogate_query().casadi_functions()[0](x)
        assert abs(float(m) - mean[i]) < 1e-8 * max(1.0, abs(mean[i]))
        assert abs(float(s) - std[i]) < 1e-6
        assert abs(float(g) - margin[i]) < 1e-8
    # The exported gradient is the derivative of the exported value (central differences).
    v_u, th = np.array([0.3, 0.6]), np.array([0.4, 0.5])
    evaluate = perf.surrogate_query().casadi_functions()[1]
    _, grad, _, _, _ = evaluate(th, v_u)
    h = 1e-6
    fd = [(float(evaluate(th + h * e, v_u)[0]) - float(evaluate(th - h * e, v_u)[0])) / (2 * h) for e in np.eye(2)]
    np.testing.assert_allclose(np.asarray(grad).ravel(), fd, rtol=1e-5, atol=1e-6)


def test_casadi_hessian_matches_differences_of_the_exact_gradient(data, perf_kernel):
    # The smooth surrogate with the LCB term: GP mean and standard deviation, sigmoid of the margin.
    model = PerF(reward_model=perf_kernel.reward_model, mode="smooth", kappa=0.5).fit_like(perf_kernel)
    F = casadi_derivatives(model)
    rng = np.random.default_rng(4)
    h = 1e-5
    for th, v_u in zip(rng.uniform(0.1, 0.9, (4, 2)), rng.random((4, 2))):
        out = F(th, v_u)
        value, hess = float(out[4]), np.asarray(out[6])
        assert value == pytest.approx(float(model.surrogate(th, v_u)[0]), rel=1e-8, abs=1e-8)
        fd = np.column_stack(
            [
                (np.asarray(F(th + h * e, v_u)[5]) - np.asarray(F(th - h * e, v_u)[5])).ravel() / (2 * h)
                for e in np.eye(2)
            ]
        )
        scale = max(1.0, np.abs(hess).max())
        np.testing.assert_allclose(hess, fd, rtol=1e-5, atol=1e-5 * scale)
        np.testing.assert_allclose(hess, hess.T, rtol=1e-10, atol=1e-10 * scale)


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


@pytest.fixture(scope="module")
def small_data():
    # 480 points: IPOPT with the GP's standard deviation in the objective (O(n^2) per
    # evaluation, exact Hessians) took about 15 s a query on the 1200 points of `data`.
    return synthetic_dataset(n_variations=8, n_random=20, n_local=40)


@pytest.mark.parametrize(
    "model, dataset",
    [
        (PerF(reward_model=FAST_GP, mode="smooth", optimizer="ipopt", constraint=True, kappa=0.5), "small_data"),
        (PerF(reward_model=FAST_GP, mode="smooth"), "data"),
    ],
)
def test_smooth_modes(request, model, dataset, test_variations):
    model.fit(request.getfixturevalue(dataset))
    assert mean_error(model, test_variations[:6]) < 0.15
    q = model.query(test_variations[0])
    assert q.margin > 0


def test_baselines_answer_within_bounds(perf, data):
    rng = np.random.default_rng(3)
    for v in rng.random((5, 2)):
        for model in (perf, Direct().fit(data), NearestNeighbor().fit(data), SinglePolicy().fit(data)):
            theta = model.query(v).theta
            assert np.all(theta >= 0.0) and np.all(theta <= 1.0)


@pytest.fixture(scope="module")
def perf_outside():
    """PerF on a problem whose reward peaks beyond the upper bound of x."""
    return PerF(reward_model=FAST_GP).fit(synthetic_dataset(seed=1, optimum=theta_star_outside))


@pytest.mark.parametrize("optimizer", ["lbfgs", "ipopt"])
def test_an_optimum_outside_the_box_is_answered_on_its_bound(perf_outside, monkeypatch, optimizer):
    import btmg_oc.perf.query_policy as perf_module

    model = perf_outside
    # Starts well inside the box only (not the training θ*, which sit on the bound here).
    interior = np.array([0.55, 0.2]) + np.array([0.3, 0.6]) * qmc.LatinHypercube(d=2, seed=2).random(6)
    monkeypatch.setattr(SurrogateQuery, "starts", lambda self, v_u, n_starts, seed: interior)
    raw = []  # the optimiser's own answers (unit box), before any clipping
    if optimizer == "lbfgs":
        real_minimize = perf_module.minimize_batched

        def recording_minimize(*args, **kwargs):
            res = real_minimize(*args, **kwargs)
            raw.append(res.x.reshape(-1, 2))
            return res

        monkeypatch.setattr(perf_module, "minimize_batched", recording_minimize)
    else:
        model.surrogate_query().solve_ipopt(interior, np.full(2, 0.5))  # builds the solver for these starts
        solver = model.surrogate_query().ipopt.solver

        def recording_solver(**kwargs):
            sol = solver(**kwargs)
            # x holds (θ, t) per start: θ is what the query answers from.
            raw.append(np.asarray(sol["x"]).reshape(len(interior), 3)[:, :2])
            return sol

        monkeypatch.setattr(model.surrogate_query().ipopt, "solver", recording_solver)
        monkeypatch.setattr(model.surrogate_query().ipopt.solver, "stats", solver.stats, raising=False)
    for v in ([0.2, 0.3], [0.8, 0.6]):
        raw.clear()
        q = model.query(v, optimizer=optimizer)
        raw_x = np.vstack(raw)
        assert raw_x.shape == interior.shape and np.all(interior[:, 0] <= 0.85)
        # The optimiser's results respect the box (L-BFGS-B exactly; IPOPT relaxes bounds by
        # 1e-8 by default, which the clip after it removes); the chosen one went to the x bound.
        tol = 0.0 if optimizer == "lbfgs" else 1e-7
        assert np.all(raw_x >= -tol) and np.all(raw_x <= 1.0 + tol), raw_x
        best = raw_x[np.argmin(np.linalg.norm(raw_x - q.theta, axis=1))]
        np.testing.assert_allclose(best, q.theta, rtol=0, atol=max(tol, 1e-12))
        assert abs(best[0] - 1.0) < 1e-7 and q.theta[0] > 1.0 - 1e-7, raw_x
        assert abs(q.theta[1] - theta_star_outside(np.asarray(v))[1]) < 0.1, q.theta
        assert np.all(q.theta >= 0.0) and np.all(q.theta <= 1.0)


def test_the_seed_reaches_the_start_points(perf, monkeypatch):
    v = np.array([0.42, 0.17])
    real_starts = SurrogateQuery.starts
    seen = []

    def recording_starts(self, v_u, n_starts, seed):
        starts = real_starts(self, v_u, n_starts, seed)
        seen.append((seed, starts))
        return starts

    monkeypatch.setattr(SurrogateQuery, "starts", recording_starts)
    a, b, c, _ = perf.query(v, seed=5), perf.query(v, seed=5), perf.query(v, seed=6), perf.query(v)
    assert [s for s, _ in seen] == [5, 5, 6, perf.random_state]
    np.testing.assert_array_equal(seen[0][1], seen[1][1])
    np.testing.assert_array_equal(a.theta, b.theta)
    # The first 3 starts are the θ* of the nearest training variations, the rest drawn by the seed.
    np.testing.assert_array_equal(seen[0][1][:3], seen[2][1][:3])
    assert not np.allclose(seen[0][1][3:], seen[2][1][3:])
    assert not np.allclose(seen[0][1][3:], seen[3][1][3:])
    # Nothing else is random: a query with recorded starts answers the same.
    monkeypatch.setattr(SurrogateQuery, "starts", lambda self, v_u, n_starts, seed: seen[2][1])
    np.testing.assert_array_equal(perf.query(v, seed=123).theta, c.theta)


def test_baselines_behave_as_defined(data):
    V, theta_star_t, _ = data.T
    nn = NearestNeighbor().fit(data)
    np.testing.assert_array_equal(nn.query(V[3] + 1e-3).theta, theta_star_t[3])
    single = SinglePolicy(index=2).fit(data)
    assert np.array_equal(single.query([0.1, 0.9]).theta, theta_star_t[2]) and np.array_equal(
        single.query([0.8, 0.2]).theta, theta_star_t[2]
    )
    with pytest.raises(BtmgError, match="index: expected 'center' or an integer in"):
        SinglePolicy(index=99).fit(data)
    direct = Direct().fit(data)
    assert np.linalg.norm(direct.query(V[0]).theta - theta_star_t[0]) < 0.2


@pytest.mark.parametrize(
    "v, fragment",
    [
        ([0.5], "variation: expected 2 finite values"),
        ([0.5, 1.5], "variation[1] (b): expected a value in [0, 1], got 1.5"),
        ([np.nan, 0.5], "NaN or inf"),
    ],
)
def test_bad_variation(perf, data, v, fragment):
    for model in (perf, Direct().fit(data), NearestNeighbor().fit(data)):
        with pytest.raises(BtmgError) as info:
            model.query(v)
        assert fragment in str(info.value)


def test_fit_methods_fits_perf_once_for_both_modes():
    data = synthetic_dataset(n_variations=5, n_random=20, n_local=20)
    methods = fit_methods(data, ("perf", "perf-smooth", "nn"))
    paper, smooth = methods.get("perf"), methods.get("perf-smooth")
    assert methods.shared == {"perf-smooth": "perf"} and methods.fit_times["perf-smooth"] == methods.fit_times["perf"]
    assert smooth.reward_model_ is paper.reward_model_ and smooth.feasibility_model_ is paper.feasibility_model_
    assert (paper.mode, smooth.mode) == ("paper", "smooth")
    # Exactly what fitting perf-smooth on its own gives.
    alone = make_method("perf-smooth").fit(data)
    for v in ([0.3, 0.7], [0.9, 0.1]):
        np.testing.assert_array_equal(smooth.query(v).theta, alone.query(v).theta)
        np.testing.assert_array_equal(smooth.surrogate([0.5, 0.5], v), alone.surrogate([0.5, 0.5], v))
    with pytest.raises(BtmgError, match="fitted: expected a PerF fitted with the same settings"):
        PerF(random_state=1, mode="smooth").fit_like(paper)
    # What a method holds of PerF, by its own interface: the mode a study chooses settings for,
    # and the fitted PerF whose models another can share.
    nn = methods.get("nn")
    assert (paper.perf_mode(), smooth.perf_mode(), nn.perf_mode()) == ("paper", "smooth", None)
    assert make_method("perf+3").perf_mode() == "paper" and make_method("perf+3").fitted_perf() is None
    assert paper.fitted_perf() is paper and nn.fitted_perf() is None and PerF().fitted_perf() is None
    for source in (nn, PerF()):
        with pytest.raises(BtmgError, match="fitted: expected a fitted PerF or a method holding one"):
            PerF().fit_like(source)
    # mu, reward_cap and kappa_select act only at query time: they share the fit too.
    shared = PerF(mu="0.5*std", reward_cap=None, kappa_select=1.0).fit_like(paper)
    assert (
        shared.reward_model_ is paper.reward_model_
        and shared.mu_ == pytest.approx(0.5 * np.std(data.reward))
        and shared.cap_ is None
    )


def test_learned_runs_a_short_study_on_the_variation(tmp_path):
    from btmg_oc.learn import Dataset
    from btmg_oc.learn.learned import Learned

    data = Dataset.load(ROOT / "problems" / "obstacle" / "datasets" / "campaign_20x120_seed0.parquet")
    model = make_method("learned")
    assert isinstance(model, Learned)
    model.set_params(n_iterations=4, n_startup=2).fit(data)
    v = data.variation_bounds.mean(axis=1)
    q = model.query(v)
    lo, hi = data.theta_bounds[:, 0], data.theta_bounds[:, 1]
    assert q.method == "learned" and q.theta.shape == (len(data.theta_names),)
    assert np.all(q.theta >= lo) and np.all(q.theta <= hi)
    assert q.predicted_reward is None and q.predicted_feasible is None  # Learned has no model
    with pytest.raises(BtmgError, match="variation: expected 3 finite values"):
        model.query(v[:2])
    # A batch is one campaign: the answers are its studies' θ*, timed by their trials.
    with pytest.raises(BtmgError, match="storage: Learned.query_batch needs a storage"):
        model.query_batch([v])
    storage = tmp_path / "learned.journal"
    V = np.array([v, data.variation_bounds[:, 0] + 0.25 * np.ptp(data.variation_bounds, axis=1)])
    answers = model.set_params(storage=storage, n_iterations=3).query_batch(V)
    _, theta_star, _ = Dataset.from_storage(storage, task="obstacle").T
    assert [a.method for a in answers] == ["learned", "learned"]
    assert np.array_equal(np.array([a.theta for a in answers]), theta_star)
    assert all(a.wall_time > 0 for a in answers)


@pytest.mark.parametrize("name", ["perf", "perf-smooth", "direct", "nn", "single", "learned"])
def test_an_unfitted_method_raises_not_fitted_error(name):
    from sklearn.exceptions import NotFittedError

    with pytest.raises(NotFittedError, match="not fitted yet"):
        make_method(name).query([0.0, 0.0, 0.0])


def test_batched_numpy_path_agrees_with_casadi(perf_kernel):
    perf = perf_kernel
    assert (
        perf.surrogate_query().batched is not None and perf.surrogate_query().batched.kind == perf.reward_model.kernel
    )
    F = casadi_derivatives(perf)
    rng = np.random.default_rng(1)
    v_u = rng.random(2)
    theta = rng.random((6, 2))
    perf.surrogate_query().batched.prepare(v_u)
    # The batched path gives the SVM's own decision value; the objective's margin is that less
    # margin_threshold (default 1, so the two differ), as the query's evaluator applies it.
    assert perf.margin_threshold == 1.0
    mean, gmean, margin, gmargin = perf.surrogate_query().batched(theta)
    for i, th in enumerate(theta):
        value, grad, m, _, _ = perf.surrogate_query().casadi_functions()[1](th, v_u)
        assert abs(-float(value) - mean[i]) < 1e-8 * max(1.0, abs(mean[i]))
        np.testing.assert_allclose(-np.asarray(grad).ravel(), gmean[i], rtol=1e-8, atol=1e-8)
        assert abs(float(m) - (margin[i] - perf.margin_threshold)) < 1e-8
        out = F(th, v_u)
        assert abs(float(out[2]) - margin[i]) < 1e-8
        np.testing.assert_allclose(np.asarray(out[1]).ravel(), gmean[i], rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(np.asarray(out[3]).ravel(), gmargin[i], rtol=1e-8, atol=1e-8)
    assert np.abs(gmargin).max() > 1e-3  # the margin's gradient is not trivially zero here


def test_batched_hessians_agree_with_casadi(perf_kernel):
    # The IPOPT query's Newton steps use these second derivatives: each kernel's, against
    # CasADi's algorithmic differentiation of the exported expansions.
    perf = perf_kernel
    d_th, d_v = len(perf.theta_names_), len(perf.variation_names_)
    th, v = ca.MX.sym("th", d_th), ca.MX.sym("v", d_v)
    mean, _, margin = perf.surrogate_query().casadi_functions()[0](ca.vertcat(th, v))
    F = ca.Function("h", [th, v], [ca.hessian(mean, th)[0], ca.hessian(margin, th)[0]])
    rng = np.random.default_rng(4)
    v_u, theta = rng.random(d_v), rng.random((5, d_th))
    perf.surrogate_query().batched.prepare(v_u)
    hmean, hmargin = perf.surrogate_query().batched.hessians(theta)
    for i, x in enumerate(theta):
        exact_mean, exact_margin = (np.asarray(h) for h in F(x, v_u))
        np.testing.assert_allclose(hmean[i], exact_mean, rtol=1e-8, atol=1e-8 * np.abs(exact_mean).max())
        np.testing.assert_allclose(hmargin[i], exact_margin, rtol=1e-8, atol=1e-8 * np.abs(exact_margin).max())
    assert np.abs(hmean).max() > 1e-3 and np.abs(hmargin).max() > 1e-3


@pytest.mark.parametrize("mode", ["paper", "smooth"])
def test_the_ipopt_nlp_derivatives_are_its_values_derivatives(perf, mode):
    # The NLP's gradient, constraint Jacobian and Lagrangian Hessian (before the per-start
    # convexification) against central differences of its own values.
    from btmg_oc.perf.ipopt_query import IpoptQuery, QueryProblem

    model = PerF(reward_model=FAST_GP, mode=mode, optimizer="ipopt").fit_like(perf)
    v_u = np.array([0.3, 0.6])
    parts, exact = model.surrogate_query().ipopt_parts(v_u), model.kappa == 0
    problem = QueryProblem(2, mode == "smooth", mode == "paper", model.mu_, model.tau, model.cap_, 0.1, exact)
    oracle = IpoptQuery(problem, 3).oracle
    oracle.convexify = False
    oracle.cache.set(parts)
    rng = np.random.default_rng(5)
    x = rng.random(oracle.nx)
    lam_f, lam_g = 0.7, rng.random(oracle.ng)
    h = 1e-6

    def lagrangian_gradient(y):
        J = np.zeros((oracle.ng, oracle.nx))
        J[oracle._jac_index] = oracle.jac_g(y)
        return lam_f * oracle.grad_f(y) + lam_g @ J

    J = np.zeros((oracle.ng, oracle.nx))
    J[oracle._jac_index] = oracle.jac_g(x)
    H = np.zeros((oracle.nx, oracle.nx))
    H[oracle._hess_index] = oracle.hess_lag(x, lam_f, lam_g)
    H = np.triu(H) + np.triu(H, 1).T
    for j in range(oracle.nx):
        e = np.zeros(oracle.nx)
        e[j] = h
        assert abs((oracle.f(x + e) - oracle.f(x - e)) / (2 * h) - oracle.grad_f(x)[j]) < 1e-5
        np.testing.assert_allclose((oracle.g(x + e) - oracle.g(x - e)) / (2 * h), J[:, j], atol=1e-5)
        column = (lagrangian_gradient(x + e) - lagrangian_gradient(x - e)) / (2 * h)
        np.testing.assert_allclose(column, H[:, j], atol=1e-4 * max(1.0, np.abs(H).max()))


def test_ipopt_converges_on_answers_at_the_reward_cap(perf):
    # At the cap the reward estimate has a kink, where IPOPT ran to its iteration limit; the
    # epigraph form is smooth there. A cap below every prediction makes every answer lie on it.
    model = PerF(reward_model=FAST_GP, mode="smooth", optimizer="ipopt", reward_cap=0.0).fit_like(perf)
    assert model.cap_ is not None
    for v in ([0.2, 0.3], [0.7, 0.5]):
        model.query(v)
        (stats,) = model.surrogate_query().ipopt.stats
        assert stats["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level"), stats["return_status"]
        assert stats["iter_count"] < model.surrogate_query().ipopt.options["max_iter"]


def test_theta_at_a_bound_stays_within_it(data, monkeypatch):
    # Bounds whose unit-box corner does not round-trip exactly: -0.2 + 1.0 * 0.3 > 0.1 in floats.
    import dataclasses

    table = data.table.copy()
    table[["theta:x", "theta:y"]] = -0.2 + 0.3 * table[["theta:x", "theta:y"]]
    shifted = dataclasses.replace(data, theta_bounds=np.array([[-0.2, 0.1], [-0.2, 0.1]]), table=table)
    model = PerF(reward_model=FAST_GP).fit(shifted)
    # Every evaluated point lies on the upper corner of the unit box.
    monkeypatch.setattr(
        model.surrogate_query(),
        "solve_lbfgs",
        lambda starts, v_u: Candidates(
            np.ones_like(starts), np.zeros(len(starts)), np.ones(len(starts)), np.arange(len(starts))
        ),
    )
    theta = model.query([0.5, 0.5]).theta
    assert np.all(theta <= 0.1) and np.allclose(theta, 0.1)


def test_dataset_subset_and_from_table():
    data = synthetic_dataset(n_variations=4, n_random=5, n_local=5, seed=3)
    early = data.subset(lambda t: t["trial_index"] < 4)
    assert len(early.table) == 16 and early.table["trial_index"].max() == 3
    assert early.task == data.task and np.array_equal(early.theta_bounds, data.theta_bounds)
    same = data.subset(np.ones(len(data.table), dtype=bool))
    assert same.equals(data)
    with pytest.raises(BtmgError, match="rows: expected a boolean mask of 40 rows"):
        data.subset(np.arange(3))
    # from_table orders the columns and rows whatever order they come in.
    shuffled = data.table.sample(frac=1.0, random_state=0)[list(reversed(data.table.columns))]
    rebuilt = Dataset.from_table(
        data.task, data.variation_names, data.theta_names, shuffled, data.variation_bounds, data.theta_bounds
    )
    assert rebuilt.equals(data)
    with pytest.raises(BtmgError, match="table: missing column"):
        Dataset.from_table(
            data.task,
            data.variation_names,
            data.theta_names,
            data.table.drop(columns="reward"),
            data.variation_bounds,
            data.theta_bounds,
        )


def test_casadi_function_matches_the_predictions(perf_kernel):
    perf = perf_kernel
    rng = np.random.default_rng(5)
    lo, hi = perf.theta_bounds_[:, 0], perf.theta_bounds_[:, 1]
    theta = lo + rng.random((8, 2)) * (hi - lo)
    v = perf.variation_bounds_[:, 0] + rng.random(2) * np.ptp(perf.variation_bounds_, axis=1)
    mean, std = perf.predict_reward(theta, v, return_std=True)
    margin = perf.margin(theta, v)
    free = perf.casadi_function(with_std=True)  # theta and v as inputs, task units
    fixed = perf.casadi_function(v)  # v fixed
    assert free.name_in() == ["theta", "v"] and free.name_out() == ["reward", "std", "margin"]
    assert fixed.name_in() == ["theta"] and fixed.name_out() == ["reward", "margin"]
    for i, th in enumerate(theta):
        r, s, m = (float(x) for x in free(th, v))
        r2, m2 = (float(x) for x in fixed(th))
        assert r == pytest.approx(mean[i], rel=1e-9, abs=1e-9) and r2 == pytest.approx(mean[i], rel=1e-9, abs=1e-9)
        assert s == pytest.approx(std[i], rel=1e-9, abs=1e-9)
        assert m == pytest.approx(margin[i], rel=1e-9, abs=1e-9) and m2 == pytest.approx(margin[i], rel=1e-9, abs=1e-9)
    # Exact derivatives, in the task's units: against the batched NumPy gradients on the
    # unit box (d/dθ = d/dθ_u / span).
    x = ca.MX.sym("x", 2)
    reward, mg = fixed(x)
    J = ca.Function("J", [x], [ca.gradient(reward, x), ca.gradient(mg, x)])
    fast = perf.surrogate_query().batched
    fast.prepare(perf._variation_unit(v))
    mean_u, gmean_u, _, gmargin_u = fast(perf._theta_unit(theta))
    span = hi - lo
    for i, th in enumerate(theta):
        gr, gm = (np.asarray(a).ravel() for a in J(th))
        np.testing.assert_allclose(gr, gmean_u[i] / span, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(gm, gmargin_u[i] / span, rtol=1e-8, atol=1e-8)
    with pytest.raises(BtmgError, match="variation"):
        perf.casadi_function(v=[0.1, 0.2, 0.3])


def test_ipopt_honours_the_mode_and_says_what_it_solved(perf, data):
    v = np.array([0.35, 0.55])
    paper = PerF(reward_model=FAST_GP, optimizer="ipopt").fit_like(perf)
    smooth = PerF(reward_model=FAST_GP, optimizer="ipopt", mode="smooth").fit_like(perf)
    constrained = PerF(reward_model=FAST_GP, optimizer="ipopt", mode="smooth", constraint=True).fit_like(perf)
    qp, qs, qc = paper.query(v), smooth.query(v), constrained.query(v)
    assert qp.method == "perf-paper-ipopt-constrained" and paper.surrogate_query().ipopt.problem.constrained
    assert qs.method == "perf-smooth-ipopt" and not smooth.surrogate_query().ipopt.problem.constrained
    assert qc.method == "perf-smooth-ipopt-constrained" and constrained.surrogate_query().ipopt.problem.constrained
    # Paper mode solves max capped r̂ s.t. margin >= threshold: its answer is predicted
    # feasible and no worse (capped estimate) than L-BFGS's paper answer, up to IPOPT's tolerance.
    lbfgs = perf.query(v)
    assert qp.predicted_feasible and qp.margin >= paper.margin_threshold - 1e-6
    assert min(qp.predicted_reward, perf.cap_) >= min(lbfgs.predicted_reward, perf.cap_) - 0.01 * np.ptp(data.reward)
    # The problem is built once and reused across queries (and rebuilt for other options).
    solver = paper.surrogate_query().ipopt
    paper.query([0.6, 0.2])
    assert paper.surrogate_query().ipopt is solver
    paper.query(v, ipopt_options={"max_iter": 3})
    assert paper.surrogate_query().ipopt is not solver and paper.surrogate_query().ipopt.options["max_iter"] == 3
    assert all(s["iter_count"] <= 3 for s in paper.surrogate_query().ipopt.stats)


def test_ipopt_options_are_checked(perf):
    with pytest.raises(BtmgError, match="ipopt_options: expected a dict"):
        PerF(reward_model=FAST_GP, optimizer="ipopt", ipopt_options={"tol": [1]}).fit_like(perf)
    model = PerF(reward_model=FAST_GP, optimizer="ipopt").fit_like(perf)
    with pytest.raises(BtmgError, match="No such IPOPT option: no_such_option"):
        model.query([0.5, 0.5], ipopt_options={"no_such_option": 1})
    with pytest.raises(BtmgError, match="only for the IPOPT query"):
        perf.query([0.5, 0.5], ipopt_options={"tol": 1e-6})
