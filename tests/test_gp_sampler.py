"""The constrained GP sampler on Optuna's public API (`BOSettings(sampler="gp-numpy")`): exact
gradients, better than random search on a constrained problem, its settings and warm start
acting on what it proposes, and the same θ for the same seed, through a real task's BO."""

from __future__ import annotations

import numpy as np
import optuna
import pytest
from optuna.distributions import FloatDistribution

from btmg_oc.learn import BOSettings, Dataset
from btmg_oc.learn.bo import believer_ask, fitted_kernels, learn_variation, make_sampler
from btmg_oc.learn.gp_sampler import _GP, _acquisition
from btmg_oc.tasks import get_task

DIST = {f"x{i}": FloatDistribution(0.0, 1.0) for i in range(3)}


def _central(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    out = np.empty_like(x)
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        out[i] = (f(x + e) - f(x - e)) / (2 * h)
    return out


def test_the_gradients_are_exact():
    rng = np.random.default_rng(0)
    X = rng.random((30, 3))
    y = np.sin(3 * X[:, 0]) + X[:, 1] ** 2 + 0.1 * rng.normal(size=30)
    gp = _GP(X, y, None)
    constraint = _GP(X, X[:, 2] - 0.6 + 0.05 * rng.normal(size=30), None)
    phi = gp.phi + 0.2 * rng.normal(size=gp.phi.size)
    np.testing.assert_allclose(
        gp._objective(phi)[1], _central(lambda p: gp._objective(p)[0], phi), rtol=1e-5, atol=1e-5
    )
    best = float(np.max(gp.y))
    for x in rng.random((5, 3)):
        _, grad = _acquisition(gp, [constraint], best, x[None], gradient=True)
        numeric = _central(lambda z: _acquisition(gp, [constraint], best, z[None])[0][0], x)
        np.testing.assert_allclose(grad[0], numeric, rtol=1e-4, atol=1e-4)


def _run(sampler_name: str, n: int, seed: int, **settings) -> optuna.Study:
    """n asks of a constrained quadratic (optimum 0 at x = 0.4, feasible where x0 <= 0.3 or
    x0 >= 0.35), a sampler per ask as learn_variation makes them."""
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    bo = BOSettings(n_startup=8, sampler=sampler_name, **settings)
    study = optuna.create_study(direction="maximize")
    kernels = None
    for k in range(n):
        study.sampler = make_sampler(bo, seed * 1000 + k, kernels)
        trial = study.ask(DIST)
        kernels = fitted_kernels(study.sampler) or kernels
        x = np.array([trial.params[name] for name in DIST])
        trial.set_constraint("feasibility", float(0.025**2 - (x[0] - 0.325) ** 2))
        study.tell(trial, float(-np.sum((x - 0.4) ** 2)))
    return study


def _best_feasible(study: optuna.Study) -> float:
    values = [t.value for t in study.trials if abs(t.params["x0"] - 0.325) >= 0.025]
    return max(values, default=-np.inf)


def test_it_finds_the_constrained_optimum_where_random_search_does_not():
    gp = [_best_feasible(_run("gp-numpy", 30, seed)) for seed in range(2)]
    rnd = [_best_feasible(_run("random", 30, seed)) for seed in range(2)]
    assert min(gp) > -0.005, gp
    assert all(g > r for g, r in zip(gp, rnd)), (gp, rnd)


def test_settings_and_warm_start_act_on_the_proposal():
    study = _run("gp-numpy", 12, 0)

    def proposal(kernels=None, **settings) -> dict:
        copy = optuna.create_study(direction="maximize")
        copy.add_trials(study.get_trials())
        copy.sampler = make_sampler(BOSettings(n_startup=8, sampler="gp-numpy", **settings), 7, kernels)
        params = copy.ask(DIST).params
        return params, copy.sampler.kernels_

    base, kernels = proposal()
    assert proposal()[0] == base  # the same seed and trials: the same θ
    assert len(kernels["objective"][0]) == len(DIST) + 2 and len(kernels["constraints"]) == 1
    assert proposal(gp_preliminary_samples=8, gp_local_searches=2)[0] != base
    far = {
        "objective": [[2.0, 2.0, 2.0, 0.0, -14.0]],
        "constraints": [[2.0, 2.0, 2.0, 0.0, -14.0]],
        "sampler": "gp-numpy",
    }
    assert proposal(far)[1] != kernels  # the fit starts where it is told
    assert proposal(far, gp_warm_start=False) == (base, kernels)  # unless warm starts are off


def test_a_real_tasks_bo_with_it_is_reproducible():
    task = get_task("obstacle")
    v = task.sample_variations(1, "lhs", seed=5)[0]
    settings = BOSettings(n_iterations=11, n_startup=10, sampler="gp-numpy")
    tables = []
    for _ in range(2):
        storage = optuna.storages.InMemoryStorage()
        learn_variation(task, v, settings, seed=3, storage=storage, study_name="s")
        tables.append(Dataset.from_storage(storage).table.sort_values("trial_index"))
        kernels = [
            t.system_attrs.get("btmg_oc:gp_kernels") for t in optuna.load_study(study_name="s", storage=storage).trials
        ]
        assert kernels[9] is None and kernels[10] is not None  # fitted from the first GP ask on
    columns = [f"theta:{n}" for n in task.parameter_space.names] + ["reward"]
    np.testing.assert_array_equal(tables[0][columns].to_numpy(float), tables[1][columns].to_numpy(float))


@pytest.mark.parametrize("direction", ["minimize", "maximize"])
def test_the_direction_is_honoured(direction):
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    study = optuna.create_study(
        direction=direction, sampler=make_sampler(BOSettings(n_startup=5, sampler="gp-numpy"), 0)
    )
    sign = 1.0 if direction == "minimize" else -1.0
    study.optimize(lambda t: sign * (t.suggest_float("x", -2.0, 2.0) - 1.0) ** 2, n_trials=20)
    assert abs(study.best_params["x"] - 1.0) < 0.05


def test_a_fit_stored_by_another_sampler_is_not_a_warm_start():
    """A study resumed with another sampler: a stored fit that does not name gp-numpy (an
    older record, another sampler's form) is not where its fit starts, and Optuna's GPSampler
    ("gp", which has no warm start) proposes the same with or without one."""
    study = _run("gp-numpy", 10, 0)
    ours = fitted_kernels(_asked(study, make_sampler(BOSettings(n_startup=8), 1)))
    assert ours["sampler"] == "gp-numpy"
    assert make_sampler(BOSettings(n_startup=8), 1, ours).kernels == ours
    unnamed = {k: v for k, v in ours.items() if k != "sampler"}
    assert make_sampler(BOSettings(n_startup=8), 1, unnamed).kernels is None
    optunas = BOSettings(n_startup=8, sampler="gp")
    proposals = []
    for given in (ours, None):
        copy = optuna.create_study(direction="maximize", sampler=make_sampler(optunas, 1, given))
        copy.add_trials(study.get_trials())
        proposals.append(copy.ask(DIST).params)
        assert fitted_kernels(copy.sampler) is None
    assert proposals[0] == proposals[1]


def _asked(study: optuna.Study, sampler) -> optuna.samplers.BaseSampler:
    copy = optuna.create_study(direction="maximize", sampler=sampler)
    copy.add_trials(study.get_trials())
    copy.ask(DIST)
    return sampler


def test_the_believer_proposes_what_a_study_holding_the_believers_would():
    """Concurrent trials' believer (`believer_ask`): gp-numpy proposes from the trials directly
    (`NumpyGPSampler.propose`, no study copy); the θ and the fit are what the sampler's own ask
    gives in a study that holds the finished trials and the believers, for either direction."""
    for direction in ("maximize", "minimize"):
        study = _run("gp-numpy", 12, 0)
        if direction == "minimize":
            flipped = optuna.create_study(direction="minimize")
            flipped.add_trials(study.get_trials())
            study = flipped
        for seed in (1, 2):  # two running trials at random θ
            study.sampler = optuna.samplers.RandomSampler(seed)
            study.ask(DIST)
        settings = BOSettings(n_startup=8, sampler="gp-numpy")
        direct = make_sampler(settings, 5)
        proposed = believer_ask(study, direct, DIST, settings.n_startup)
        done = study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
        copy = optuna.create_study(direction=direction, sampler=make_sampler(settings, 5))
        copy.add_trials(done)
        finished = np.array([[t.params[n] for n in DIST] for t in done])
        for t in study.get_trials(states=(optuna.trial.TrialState.RUNNING,)):
            nearest = done[int(np.argmin(np.sum((finished - [t.params[n] for n in DIST]) ** 2, axis=1)))]
            copy.add_trial(
                optuna.trial.create_trial(
                    params=t.params,
                    distributions=t.distributions,
                    value=nearest.value,
                    system_attrs=nearest.system_attrs,
                )
            )
        assert proposed == copy.ask(DIST).params
        assert direct.kernels_ == copy.sampler.kernels_
        assert proposed not in ({n: t.params[n] for n in DIST} for t in study.trials)
