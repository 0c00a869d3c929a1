"""The PerF query: independent starts, the best evaluated point, the reward cap, mu's forms,
and the query-choice benchmark (on synthetic campaigns, no simulator)."""

import numpy as np
import pytest
from scipy.optimize import minimize
from synthetic import synthetic_dataset

import btmg_oc.perf.query_policy as perf_module
from benchmarks.perf import former_lbfgs
from btmg_oc import BtmgError
from btmg_oc.perf import PerF, RewardGP
from btmg_oc.perf.batch_lbfgsb import BatchResult
from btmg_oc.perf.query_policy import LBFGS_OPTIONS, Candidates, SurrogateQuery

FAST_GP = RewardGP(max_fit_points=300, n_restarts=0, clip_quantile=None)


def infeasible_peak(v):
    """The reward peaks at (0.5, 0.1), on the infeasible side of y >= 0.15 + 0.2 x."""
    return np.broadcast_to(np.array([0.5, 0.1]), np.shape(v)).copy()


@pytest.fixture(scope="module")
def data():
    return synthetic_dataset(n_variations=6, n_random=30, n_local=30)


# margin_threshold 0: these tests place points against the SVM's own boundary (margin 0).
@pytest.fixture(scope="module")
def perf(data):
    return PerF(reward_model=FAST_GP, margin_threshold=0.0).fit(data)


@pytest.fixture(scope="module")
def perf_boundary():
    return PerF(reward_model=FAST_GP, margin_threshold=0.0, mu="range").fit(
        synthetic_dataset(n_variations=6, n_random=30, n_local=30, optimum=infeasible_peak)
    )


def just_feasible(model: PerF, x: float, v_u: np.ndarray) -> np.ndarray:
    """A point at θ_x = x just above the SVM's boundary (bisection on θ_y)."""
    lo, hi = 0.0, 1.0
    assert model.margin([x, lo], v_u)[0] <= 0 < model.margin([x, hi], v_u)[0]
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if model.margin([x, mid], v_u)[0] > 0 else (mid, hi)
    return np.array([x, hi + 1e-3])


def summed_lbfgs(model: PerF, starts: np.ndarray, v_u: np.ndarray) -> np.ndarray:
    """The former query: one L-BFGS-B on the sum of all starts' paper-mode objectives."""
    evaluate, (n, d) = model.surrogate_query().evaluator(v_u), starts.shape
    unit = 1.0 / model.surrogate_.reward_range

    def f(x):
        value, grad, margin, _ = evaluate(x.reshape(n, d))
        return unit * float((value + model.mu_ * (margin <= 0)).sum()), unit * grad.ravel()

    return minimize(
        f, starts.ravel(), jac=True, method="L-BFGS-B", bounds=[(0.0, 1.0)] * (n * d), options=LBFGS_OPTIONS
    ).x.reshape(n, d)


def test_a_start_on_the_penalty_does_not_stall_the_others(perf_boundary):
    model, v_u = perf_boundary, np.array([0.5, 0.5])
    # B sits just inside the predicted-feasible side with r̂ rising across the boundary: any
    # step takes it across (+mu), so a shared line search stalls A, far inside.
    a, b = np.array([0.7, 0.55]), just_feasible(model, 0.5, v_u)
    starts = np.array([a, b])
    summed = summed_lbfgs(model, starts, v_u)
    c = model.surrogate_query().solve_lbfgs(starts, v_u)
    a_alone = c.theta_u[c.start == 0][-1]
    r_summed, r_alone = model.predict_reward(np.array([summed[0], a_alone]), v_u)
    assert model.margin(a_alone, v_u)[0] > 0 and model.margin(summed[0], v_u)[0] > 0
    assert r_alone > r_summed + 30.0, (r_summed, r_alone)  # (the reward peaks at 100)
    # Each start of the joint query is exactly that start run alone.
    for i, x0 in enumerate(starts):
        lone = model.surrogate_query().solve_lbfgs(x0[None], v_u)
        np.testing.assert_array_equal(c.theta_u[c.start == i], lone.theta_u)
        np.testing.assert_array_equal(c.estimate[c.start == i], lone.estimate)


def test_each_start_is_its_own_problem_in_a_query(perf, monkeypatch):
    calls = []
    real = perf_module.minimize_batched

    def recording(fun, x0, *args, **kwargs):
        res = real(fun, x0, *args, **kwargs)
        calls.append((np.array(x0), res))
        return res

    monkeypatch.setattr(perf_module, "minimize_batched", recording)
    v = np.array([0.3, 0.6])
    perf.query(v)
    starts = perf.surrogate_query().starts(v, perf.n_starts, perf.random_state)
    assert len(calls) == 1
    np.testing.assert_array_equal(calls[0][0], starts)


@pytest.mark.parametrize("mode", ["paper", "smooth"])
def test_batched_starts_give_the_points_of_each_start_alone_bit_for_bit(perf, mode):
    model = PerF(reward_model=FAST_GP, margin_threshold=0.0, mode=mode).fit_like(perf)
    for v in ([0.2, 0.8], [0.7, 0.4], [0.9, 0.1], [0.5, 0.5]):
        v_u = np.asarray(v)
        starts = model.surrogate_query().starts(v_u, 6, seed=3)
        batched, alone = model.surrogate_query().solve_lbfgs(starts, v_u), former_lbfgs(model, starts, v_u)
        for field in ("theta_u", "estimate", "margin", "start"):
            np.testing.assert_array_equal(getattr(batched, field), getattr(alone, field), err_msg=field)
        # `final` points at each start's last iterate: the start's best objective or near it.
        assert batched.final.shape == (len(starts),)
        np.testing.assert_array_equal(batched.start[batched.final], np.arange(len(starts)))


def test_batched_rows_equal_single_rows_bit_for_bit(perf):
    fast = perf.surrogate_query().batched
    rng = np.random.default_rng(4)
    fast.prepare(rng.random(2))
    X = rng.random((7, 2))
    together = fast(X)
    for s in range(len(X)):
        alone = fast(X[s : s + 1])
        for a, b in zip(together, alone):
            np.testing.assert_array_equal(a[s], b[0])


def test_the_answer_is_the_best_feasible_point_evaluated(perf, monkeypatch):
    recorded = []
    real = SurrogateQuery.solve_lbfgs

    def recording(self, starts, v_u):
        c = real(self, starts, v_u)
        recorded.append(c)
        return c

    monkeypatch.setattr(SurrogateQuery, "solve_lbfgs", recording)
    for v in ([0.2, 0.8], [0.7, 0.4], [0.9, 0.1]):
        q = perf.query(v)
        c = recorded[-1]
        # The starts themselves are candidates; and the recorded values are the model's.
        np.testing.assert_array_equal(
            c.theta_u[np.r_[True, np.diff(c.start) != 0]],
            perf.surrogate_query().starts(np.asarray(v), perf.n_starts, perf.random_state),
        )
        np.testing.assert_allclose(c.margin, perf.margin(c.theta_u, v), atol=1e-8)
        np.testing.assert_allclose(
            c.estimate, np.minimum(perf.predict_reward(c.theta_u, v), perf.cap_), rtol=1e-9, atol=1e-8
        )
        feasible = c.margin > 0
        assert feasible.any() and q.predicted_feasible
        best = c.estimate[feasible].max()
        assert min(q.predicted_reward, perf.cap_) == pytest.approx(best, rel=1e-9)
        # At least as good as the best final point of any start (the former rule).
        finals = np.array([c.theta_u[c.start == i][-1] for i in np.unique(c.start)])
        final_feasible = perf.margin(finals, v) > 0
        assert (
            min(q.predicted_reward, perf.cap_)
            >= np.minimum(perf.predict_reward(finals, v), perf.cap_)[final_feasible].max() - 1e-9
        )


def test_select_rule_on_made_up_candidates(perf):
    v_u = np.array([0.5, 0.5])
    theta = np.linspace(0.1, 0.9, 10)[:, None] * np.ones(2)
    estimate = np.array([5.0, 9.0, 7.0, 3.0, 8.0, 1.0, 2.0, 9.0, 0.0, 4.0])
    margin = np.array([1.0, -0.1, 0.5, 2.0, 0.2, 1.0, 1.0, 0.3, -1.0, 0.7])
    start = np.repeat(np.arange(5), 2)
    # Feasible points only: 9.0 at index 7 (index 1 is higher but predicted infeasible).
    assert perf.surrogate_query().select(Candidates(theta, estimate, margin, start), v_u) == 7
    # A tie (as at the cap) goes to the larger margin.
    assert perf.surrogate_query().select(Candidates(theta, np.where(margin > 0, 9.0, 10.0), margin, start), v_u) == 3
    # None feasible, paper mode: the largest margin (the most likely feasible), not the
    # highest estimate (index 1 or 7, 9.0).
    none = -np.abs(margin) - 0.01
    assert (
        perf.surrogate_query().select(Candidates(theta, estimate, none, start), v_u) == 1
    )  # margin -0.11, the largest
    none[4] = -0.05
    assert perf.surrogate_query().select(Candidates(theta, estimate, none, start), v_u) == 4
    # Smooth mode: the highest surrogate value, estimate - (1 - f) mu: the smooth f counts.
    smooth = PerF(reward_model=FAST_GP, mode="smooth", mu=100.0, tau=0.5).fit_like(perf)
    near = np.array([-3.0, -3.0, -0.02, -3.0, -3.0, -3.0, -3.0, -3.0, -3.0, -3.0])
    assert smooth.surrogate_query().select(Candidates(theta, estimate, near, start), v_u) == 2  # 7 - 51 beats 9 - 100


def test_kappa_select_ranks_each_starts_best_by_a_lower_bound(perf, monkeypatch):
    v_u = np.array([0.5, 0.5])
    theta = np.array([[0.5, 0.5], [0.45, 0.55], [0.02, 0.98], [0.0, 1.0]])
    # Start 1's best (index 3, a corner far from any data: large σ̂) ties start 0's.
    c = Candidates(theta, np.array([10.0, 9.0, 1.0, 10.0]), np.array([1.0, 1.0, 1.0, 0.5]), np.array([0, 0, 1, 1]))
    std = perf.reward_model_.predict(np.hstack([theta, np.repeat(v_u[None], 4, 0)]), return_std=True)[1]
    assert std[3] > std[0]
    assert perf.surrogate_query().select(c, v_u) == 0  # the tie goes to the larger margin anyway
    lcb = PerF(reward_model=FAST_GP, kappa_select=1.0).fit_like(perf)
    assert lcb.surrogate_query().select(c, v_u) == 0
    c2 = Candidates(theta, np.array([10.0, 9.0, 1.0, 10.0 + 0.5 * (std[3] - std[0])]), c.margin, c.start)
    assert perf.surrogate_query().select(c2, v_u) == 3 and lcb.surrogate_query().select(c2, v_u) == 0


def test_the_reward_cap_clips_the_estimate(perf, data):
    assert perf.reward_cap == "observed" and perf.cap_ == data.reward.max()
    uncapped = PerF(reward_model=FAST_GP, reward_cap=None).fit_like(perf)
    v = np.array([0.4, 0.4])
    theta = np.random.default_rng(2).random((40, 2))
    raw = uncapped.surrogate(theta, v)
    cap = float(np.quantile(raw, 0.7))  # a cap that some points exceed
    capped = PerF(reward_model=FAST_GP, reward_cap=cap).fit_like(perf)
    above = raw > cap
    assert above.any() and (~above).any()
    feasible = perf.predict_feasible(theta, v)
    np.testing.assert_allclose(capped.surrogate(theta, v)[feasible], np.minimum(raw, cap)[feasible], rtol=1e-12)
    # The optimiser sees the cap: a flat estimate (zero gradient) above it, in both evaluators.
    v_u = perf._variation_unit(v)
    value, grad, _, estimate = capped.surrogate_query().evaluator(v_u)(theta)
    assert np.all(estimate <= cap) and np.all(grad[estimate == cap] == 0.0)
    with_std = PerF(reward_model=FAST_GP, reward_cap=cap, kappa=1e-9).fit_like(perf)
    _, grad_ca, _, estimate_ca = with_std.surrogate_query().evaluator(v_u)(theta)
    np.testing.assert_allclose(estimate_ca, estimate, rtol=1e-6)
    np.testing.assert_allclose(grad_ca[above], 0.0, atol=1e-12)
    # And the answer: never ranked above the cap; its reported reward is the GP's own mean.
    q = capped.query(v)
    assert q.surrogate <= cap and q.predicted_reward == pytest.approx(float(perf.predict_reward(q.theta, v)[0]))


def test_mu_forms(perf, data):
    r = data.reward
    for mu, expected in (
        (3.5, 3.5),
        ("range", np.ptp(r)),
        ("std", np.std(r)),
        ("0.5*std", 0.5 * np.std(r)),
        ("2*range", 2 * np.ptp(r)),
        ("auto", np.ptp(r) if perf_module.MU_AUTO == "range" else None),
    ):
        model = PerF(reward_model=FAST_GP, mu=mu).fit_like(perf)
        if expected is not None:
            assert model.mu_ == pytest.approx(expected)
        assert model.fit_settings() == perf.fit_settings()  # a query setting: the fit is shared


@pytest.mark.parametrize(
    "mu", [0.0, -1.0, np.nan, np.inf, True, None, "big", "2*foo", "x*std", "*std", "-1*std", "0*range", "std*2", [1.0]]
)
def test_bad_mu(perf, data, mu):
    with pytest.raises(
        BtmgError,
        match=r"^mu: expected a positive number \(reward units\), 'auto', 'range', 'std', or 'K\*range' / 'K\*std'",
    ):
        PerF(reward_model=FAST_GP, mu=mu).fit_like(perf)
    with pytest.raises(BtmgError, match="^mu: expected"):
        PerF(reward_model=FAST_GP, mu=mu).fit(data)


@pytest.mark.parametrize(
    "setting, value, fragment",
    [
        ("reward_cap", "max", "reward_cap: expected 'observed'"),
        ("reward_cap", np.nan, "reward_cap: expected"),
        ("reward_cap", True, "reward_cap: expected"),
        ("kappa_select", -1.0, "kappa_select: expected a number >= 0"),
        ("kappa", "big", "kappa: expected a number >= 0"),
    ],
)
def test_bad_query_settings(perf, setting, value, fragment):
    with pytest.raises(BtmgError, match=fragment):
        PerF(reward_model=FAST_GP, **{setting: value}).fit_like(perf)


def test_query_choice_benchmark_on_a_synthetic_campaign(tmp_path, monkeypatch):
    from benchmarks import query_choice

    data = synthetic_dataset(n_variations=4, n_random=15, n_local=15)
    path = data.save(tmp_path / "c.parquet")
    monkeypatch.setattr(query_choice, "PerF", lambda reward_model=None, **kw: PerF(reward_model=FAST_GP, **kw))
    settings = query_choice.settings_grid(
        mus=("range", "std"),
        guards={"off": {"reward_cap": None}, "cap": {"reward_cap": "observed"}},
        thresholds=(0.0, 1.0),
    )
    table = query_choice.main(
        [
            str(path),
            "--folds",
            "2",
            "--out",
            str(tmp_path / "t.md"),
            "--mus",
            "range",
            "std",
            "--guards",
            "off",
            "cap",
            "--thresholds",
            "0",
            "1",
        ]
    )
    assert (tmp_path / "t.md").read_text() == table
    assert "leave-2-variations-out x2" in table and "Held-out GP R2" in table
    lines = [line for line in table.splitlines() if line.startswith("| ")]
    assert len(lines) == 1 + len(settings) + len(query_choice.REFERENCES)
    assert sum("margin>1" in line for line in lines) == len(settings) // 2
    assert all(line.split(" | ")[1] == "4" for line in lines[1:])  # every variation answered once
    with pytest.raises(BtmgError, match=r"folds: expected an integer in \[2, 4\]"):
        query_choice.fold_of_variation(data, 5)


def test_an_iterate_better_than_every_final_point_is_the_answer(perf, monkeypatch):
    v = np.array([0.5, 0.5])
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 41)), -1).reshape(-1, 2)
    score = np.where(perf.margin(grid, v) > 0, np.minimum(perf.predict_reward(grid, v), perf.cap_), -np.inf)
    peak = grid[np.argmax(score)]  # the best predicted-feasible point of the grid
    starts = perf.surrogate_query().starts(v, perf.n_starts, perf.random_state)
    assert score.max() > np.minimum(perf.predict_reward(starts, v), perf.cap_).max() + 1.0

    def wandering(fun, x0, *args, **kwargs):
        """An optimiser that passes the peak on the way and ends where it started."""
        owner = np.arange(len(x0))
        for x in (x0, np.repeat(peak[None], len(x0), 0), x0):
            fun(np.array(x, dtype=float), owner)
        return BatchResult(x0, np.zeros(len(x0)), np.ones(len(x0)), np.ones(len(x0), bool), 2 + owner * 0)

    monkeypatch.setattr(perf_module, "minimize_batched", wandering)
    q = perf.query(v)
    np.testing.assert_allclose(q.theta, peak, rtol=0, atol=1e-12)
    assert q.predicted_feasible


def test_a_margin_threshold_keeps_the_answer_inside_the_predicted_feasible_region(perf_boundary, data):
    # The reward peaks on the infeasible side: with threshold 0 the answer sits near the SVM's
    # boundary; with a threshold it must lie at least that far inside, and its reported
    # feasibility follows the threshold.
    v = data.T[0][0]
    on_edge = PerF(reward_model=FAST_GP, margin_threshold=0.0).fit_like(perf_boundary).query(v)
    inside = PerF(reward_model=FAST_GP, margin_threshold=1.0).fit_like(perf_boundary).query(v)
    assert on_edge.predicted_feasible and inside.predicted_feasible
    assert inside.margin > 1.0 > on_edge.margin > 0.0
    assert inside.predicted_reward < on_edge.predicted_reward  # the price of the margin
    # the threshold shifts the margin everywhere the query uses it: surrogate, evaluators
    model = PerF(reward_model=FAST_GP, mode="smooth", margin_threshold=1.0).fit_like(perf_boundary)
    theta = on_edge.theta
    X = model._inputs(theta, v)
    decision = model.feasibility_model_.decision_function(X)
    mean = np.minimum(model.reward_model_.predict(X), model.cap_)
    expected = mean - (1.0 - 1.0 / (1.0 + np.exp(-(decision - 1.0) / model.tau))) * model.mu_
    np.testing.assert_allclose(model.surrogate(theta, v), expected, rtol=1e-9)


@pytest.mark.parametrize("value", [np.nan, "0.5", True])
def test_bad_margin_threshold(perf, value):
    with pytest.raises(BtmgError, match="margin_threshold: expected a finite number"):
        PerF(reward_model=FAST_GP, margin_threshold=value).fit_like(perf)


@pytest.fixture(scope="module")
def obstacle_model_file(tmp_path_factory):
    """PerF and the baselines on a slice of the shipped obstacle campaign (6 variations x 30
    trials), saved as `btmg-oc fit` saves them."""
    from btmg_oc.learn import Dataset
    from btmg_oc.perf.methods import fit_methods
    from btmg_oc.perf.persistence import save_model
    from btmg_oc.study.demo import shipped_dataset_path

    data = Dataset.load(shipped_dataset_path("obstacle"))
    table = data.table
    train = data.subset(
        table["variation_index"].isin(sorted(table["variation_index"].unique())[:6]) & (table["trial_index"] < 30)
    )
    return save_model(fit_methods(train, ("perf", "perf-smooth", "nn")), tmp_path_factory.mktemp("m") / "m.model")


def test_cli_query_ipopt_labels_and_options(obstacle_model_file, capsys):
    from btmg_oc.cli import main
    from btmg_oc.perf.persistence import load_methods

    perf = load_methods(obstacle_model_file).get("perf")
    names, bounds = perf.variation_names_, perf.variation_bounds_
    variation = ["--variation", *(f"{n}={b.mean():g}" for n, b in zip(names, bounds))]
    assert (
        main(["query", str(obstacle_model_file), *variation, "--optimizer", "ipopt", "--ipopt-option", "max_iter=20"])
        == 0
    )
    assert capsys.readouterr().out.startswith("perf-paper-ipopt-constrained: theta for")
    assert main(["query", str(obstacle_model_file), "--method", "perf-smooth", *variation, "--optimizer", "ipopt"]) == 0
    assert capsys.readouterr().out.startswith("perf-smooth-ipopt: theta for")
    assert main(["query", str(obstacle_model_file), *variation, "--ipopt-option", "tol=1e-6"]) == 2
    assert "--ipopt-option: only with --optimizer ipopt" in capsys.readouterr().err
    assert main(["query", str(obstacle_model_file), *variation, "--optimizer", "ipopt", "--ipopt-option", "tol"]) == 2
    assert "--ipopt-option: expected name=value" in capsys.readouterr().err
    code = main(["query", str(obstacle_model_file), *variation, "--optimizer", "ipopt", "--ipopt-option", "no_such=1"])
    err = capsys.readouterr().err
    assert code == 2 and "No such IPOPT option: no_such" in err and "Traceback" not in err


def test_the_batched_std_is_the_gps_own(perf):
    """σ̂ and its θ-gradient in the batched evaluator (cached precision matrix) against
    scikit-learn's standard deviation and central differences."""
    import pickle

    fast = perf.surrogate_query().batched
    fast.enable_std(perf.surrogate_.reward)
    # The cached factor is not saved with the model, and saving does not drop it.
    assert "_precision" not in pickle.loads(pickle.dumps(perf.surrogate_.reward)).__dict__
    assert perf.surrogate_.reward.precision() is fast.precision
    rng = np.random.default_rng(6)
    v_u = rng.random(2)
    fast.prepare(v_u)
    X = rng.random((9, 2))
    mean, gmean, margin, gmargin, std, gstd = fast(X, with_std=True)
    exact_mean, exact_std = perf.reward_model_.predict(np.hstack([X, np.repeat(v_u[None], len(X), 0)]), return_std=True)
    np.testing.assert_allclose(std, exact_std, rtol=1e-9)
    np.testing.assert_allclose(mean, exact_mean, rtol=1e-9)
    h = 1e-6
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (fast(X + e, with_std=True)[4] - fast(X - e, with_std=True)[4]) / (2 * h)
        np.testing.assert_allclose(gstd[:, j], fd, rtol=1e-4, atol=1e-6 * np.abs(gstd).max())
    # The LCB query uses it: the optimised objective is the capped r̂ - kappa σ̂.
    lcb = PerF(reward_model=FAST_GP, kappa=2.0, mode="smooth", reward_cap=None).fit_like(perf)
    _, _, _, estimate = lcb.surrogate_query().evaluator(v_u)(X)
    np.testing.assert_allclose(estimate, exact_mean - 2.0 * exact_std, rtol=1e-9)
    q = lcb.query(v_u)
    assert lcb.query_label() == "perf-smooth-lbfgs" and q.predicted_reward is not None


def test_the_std_a_row_at_a_time_is_the_batched_one(perf):
    """Up to `SYMV_ROWS` rows, σ̂ takes the symmetric product a row at a time: the same σ̂ and
    θ-gradient as the general product over many rows, and as scikit-learn's."""
    from btmg_oc.perf.fast import SYMV_ROWS

    fast = perf.surrogate_query().batched
    fast.enable_std(perf.surrogate_.reward)
    rng = np.random.default_rng(8)
    v_u = rng.random(2)
    fast.prepare(v_u)
    X = rng.random((2 * SYMV_ROWS + 2, 2))
    _, _, _, _, std, gstd = fast(X, with_std=True)  # the general product
    exact = perf.reward_model_.predict(np.hstack([X, np.repeat(v_u[None], len(X), 0)]), return_std=True)[1]
    np.testing.assert_allclose(std, exact, rtol=1e-9)
    for rows in range(1, SYMV_ROWS + 1):
        _, _, _, _, s, g = fast(X[:rows], with_std=True)
        np.testing.assert_allclose(s, std[:rows], rtol=1e-10)
        np.testing.assert_allclose(g, gstd[:rows], rtol=1e-8, atol=1e-10 * np.abs(gstd).max())


@pytest.fixture(scope="module")
def lcb_models(perf):
    params = {"reward_model": FAST_GP, "mode": "smooth", "kappa": 1.0, "margin_threshold": 0.0}
    return (
        PerF(**params).fit_like(perf),
        PerF(**params, kappa_refine=1).fit_like(perf),
        PerF(**params, kappa_refine=3).fit_like(perf),
    )


def test_kappa_refine_scores_every_candidate_by_the_exact_lcb(lcb_models):
    """The refined query's candidates: each refined start's L-BFGS-B points from its kappa = 0
    answer, every other start's kappa = 0 answer alone, all with the exact capped r̂ - σ̂."""
    exact, refined, _ = lcb_models
    v_u = np.array([0.35, 0.6])
    starts = refined.surrogate_query().starts(v_u, refined.n_starts, refined.random_state)
    c = refined.surrogate_query().solve_lbfgs(starts, v_u)
    mean, std = refined.reward_model_.predict(np.hstack([c.theta_u, np.repeat(v_u[None], len(c.start), 0)]), True)
    np.testing.assert_allclose(c.estimate, np.fmin(mean - std, refined.cap_), rtol=1e-9)
    np.testing.assert_array_equal(np.unique(c.start), np.arange(len(starts)))
    assert np.all(np.diff(c.start) >= 0) and np.all(c.start[c.final] == np.arange(len(starts)))
    counts = np.bincount(c.start)
    assert (counts > 1).sum() == 1  # one start refined, the others their kappa = 0 answer alone
    # Those answers are the kappa = 0 query's, each start's best point by the query's rule.
    plain = PerF(**{**refined.get_params(deep=False), "kappa": 0.0}).fit_like(refined)
    c0 = plain.surrogate_query().solve_lbfgs(starts, v_u)
    for s in range(len(starts)):
        mask = c0.start == s
        answer = c0.theta_u[np.flatnonzero(mask)[plain.surrogate_query().rule_best(c0, mask)]]
        np.testing.assert_array_equal(c.theta_u[np.flatnonzero(c.start == s)[0]], answer)
    # The refined start is the one whose answer had the best lower bound, and refining it
    # never lowers it.
    first = np.array([np.flatnonzero(c.start == s)[0] for s in range(len(starts))])
    refined_start = int(np.argmax(counts))
    score = refined.surrogate_query().rule_score(c.estimate[first], c.margin[first])
    assert refined_start == np.lexsort((c.margin[first], score))[-1]
    assert c.estimate[c.start == refined_start].max() >= c.estimate[first[refined_start]]
    # A query setting only: kappa = 0 ignores it, and the fit is shared.
    assert refined.fit_settings() == exact.fit_settings()
    v = np.array([0.4, 0.4])
    np.testing.assert_array_equal(
        PerF(**{**refined.get_params(deep=False), "kappa": 0.0}).fit_like(refined).query(v).theta, plain.query(v).theta
    )


def test_kappa_refine_answers_as_the_exact_path(lcb_models):
    """On the synthetic campaign (one basin per variation) the refined queries answer as the
    exact path (every start on r̂ - σ̂) on 8 variations: the capped r̂ - σ̂ at θ̂ to 1e-4 of the
    reward range and θ̂ to 1e-2 of the unit box (measured: 5e-5 and 1.4e-3 at most)."""
    exact, one, three = lcb_models
    span = exact.surrogate_.reward_range
    for v in np.random.default_rng(11).random((8, 2)):
        answers = []
        for model in (exact, one, three):
            q = model.query(v)
            mean, std = model.predict_reward(q.theta, v, return_std=True)
            score = float(np.fmin(mean[0] - std[0], model.cap_))
            answers.append((score, q.predicted_feasible, model._theta_unit(q.theta[None])[0]))
        (e, fe, te), *refined = answers
        for a, fa, ta in refined:
            assert fa == fe and abs(a - e) <= 1e-4 * span and np.abs(ta - te).max() <= 1e-2, (v, e, a, te, ta)


@pytest.mark.parametrize("value", [0, -1, 1.5, True, "1", np.nan])
def test_bad_kappa_refine(perf, value):
    with pytest.raises(BtmgError, match=r"^kappa_refine: expected None \(every start optimises"):
        PerF(reward_model=FAST_GP, kappa_refine=value).fit_like(perf)


def test_query_choice_grid_with_kappa_refine():
    from benchmarks import query_choice

    grid = query_choice.settings_grid(("2*std",), {"cap": {}}, ("smooth",), (1.0,), (0.0, 1.0), (None, 1))
    assert list(grid) == [
        "smooth, mu=2*std, guard=cap, margin>1, kappa=0",
        "smooth, mu=2*std, guard=cap, margin>1, kappa=1, kappa_refine=None",
        "smooth, mu=2*std, guard=cap, margin>1, kappa=1, kappa_refine=1",
    ]
    assert grid["smooth, mu=2*std, guard=cap, margin>1, kappa=1, kappa_refine=1"]["kappa_refine"] == 1
    assert grid["smooth, mu=2*std, guard=cap, margin>1, kappa=0"]["kappa_refine"] is None
    assert query_choice._refine("none") is None and query_choice._refine("2") == 2


def test_kappa_refine_is_saved_with_the_model(lcb_models, tmp_path):
    from btmg_oc.perf.persistence import load_model, save_model

    _, refined, _ = lcb_models
    loaded = load_model(save_model(refined, tmp_path / "lcb.model"))
    assert loaded.kappa_refine == 1
    v = np.array([0.3, 0.7])
    np.testing.assert_array_equal(loaded.query(v).theta, refined.query(v).theta)


def test_the_refined_bound_benchmark_row(perf):
    from benchmarks.perf import refine_figures

    (figure,) = refine_figures(perf, "synthetic", 3, seed=0)
    assert figure.n == 3 and figure.unit == "ms" and "kappa_refine=1" in figure.name
    assert "exact path (kappa_refine=None)" in figure.note and "predicted feasible" in figure.note


def test_an_objective_error_stops_every_start_and_reaches_the_caller():
    from btmg_oc.perf.batch_lbfgsb import minimize_batched

    rounds = []

    def objective(X, owner):
        rounds.append(owner.copy())
        if len(rounds) == 3:
            raise ValueError("evaluation failed")
        return np.sum((X - 0.3) ** 2, axis=1), 2.0 * (X - 0.3)

    with pytest.raises(ValueError, match="evaluation failed"):
        minimize_batched(objective, np.random.default_rng(0).random((4, 2)), 0.0, 1.0)
    assert len(rounds) == 3  # no start went on alone after the failed round
    # and the next batched run is unaffected
    result = minimize_batched(
        lambda X, o: (np.sum((X - 0.3) ** 2, axis=1), 2.0 * (X - 0.3)), np.full((3, 2), 0.9), 0.0, 1.0
    )
    np.testing.assert_allclose(result.x, 0.3, atol=1e-6)
    assert result.converged.all()
