"""The GP sampler's settings (warm-started kernel fits, acquisition effort) act on what it
proposes, a warm start is a function of what the study stores (so resuming is exact), and
Optuna's GPSampler ("gp") runs at its own settings only."""

import numpy as np
import optuna
import pytest
from optuna.distributions import FloatDistribution

from btmg_oc import BtmgError
from btmg_oc.learn import BOSettings
from btmg_oc.learn.bo import fitted_kernels, make_sampler

DIST = {f"x{i}": FloatDistribution(0.0, 1.0) for i in range(3)}


def _study(n: int, settings: BOSettings, seed: int = 0) -> tuple[optuna.Study, list]:
    """n trials of a cheap constrained objective, a new sampler per ask as learn_variation
    makes them; the kernels fitted at each ask."""
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    study = optuna.create_study(direction="maximize")
    kernels, history = None, []
    for k in range(n):
        study.sampler = make_sampler(settings, seed + k, kernels)
        trial = study.ask(DIST)
        kernels = fitted_kernels(study.sampler) or kernels
        history.append(kernels)
        x = np.array([trial.params[n] for n in DIST])
        trial.set_constraint("feasibility", float(x[0] - 0.8))
        study.tell(trial, float(-np.sum((x - 0.4) ** 2)))
    return study, history


def test_settings_reach_the_sampler():
    """Each acquisition setting changes what the sampler proposes on the same study and seed
    (the same settings propose the same θ): a setting the sampler ignored would not."""
    study, _ = _study(6, BOSettings(n_startup=4))

    def proposal(**settings) -> dict:
        copy = optuna.create_study(direction="maximize")
        copy.add_trials(study.get_trials())
        copy.sampler = make_sampler(BOSettings(n_startup=4, gp_warm_start=False, **settings), 7)
        return copy.ask(DIST).params

    base = proposal()
    assert proposal() == base
    assert proposal(gp_preliminary_samples=8) != base
    assert proposal(gp_local_searches=2, gp_preliminary_samples=8) != proposal(gp_preliminary_samples=8)


def test_kernels_round_trip_and_warm_start_is_reproducible():
    settings = BOSettings(n_startup=3)
    study, history = _study(6, settings)
    assert history[2] is None and history[3] is not None  # fitted from the first GP ask on
    kernels = history[-1]
    assert len(kernels["objective"]) == 1 and len(kernels["objective"][0]) == len(DIST) + 2
    assert len(kernels["constraints"]) == 1
    # A sampler built from the stored kernels (as after a resume) proposes what one built
    # from the same kernels in the uninterrupted run proposes.
    proposals = []
    for _ in range(2):
        copy = optuna.create_study(direction="maximize")
        copy.add_trials(study.get_trials())
        copy.sampler = make_sampler(settings, 123, kernels)
        proposals.append(copy.ask(DIST).params)
    assert proposals[0] == proposals[1]
    # Warm start off: the kernels are not used (the proposal is the cold fit's).
    cold = BOSettings(n_startup=3, gp_warm_start=False)
    proposals = []
    for given in (kernels, None):
        copy = optuna.create_study(direction="maximize")
        copy.add_trials(study.get_trials())
        copy.sampler = make_sampler(cold, 123, given)
        proposals.append(copy.ask(DIST).params)
    assert proposals[0] == proposals[1]


def test_optunas_gp_sampler_runs_at_its_own_settings_only():
    """ "gp" takes Optuna's own effort (the values it has no argument for), names a setting it
    cannot honour, and proposes as Optuna's GPSampler made the same way does."""
    settings = BOSettings(n_startup=3, sampler="gp")
    assert (settings.gp_warm_start, settings.gp_preliminary_samples, settings.gp_local_searches) == (False, 2048, 10)
    assert BOSettings(sampler="gp", gp_local_searches=10) == BOSettings(sampler="gp")
    with pytest.raises(BtmgError, match="gp_preliminary_samples: Optuna's GPSampler .* runs at 2048; got 512"):
        BOSettings(sampler="gp", gp_preliminary_samples=512)
    study, history = _study(5, settings)
    assert all(k is None for k in history)  # nothing to warm-start from
    ours = optuna.create_study(direction="maximize", sampler=make_sampler(settings, 9))
    plain = optuna.create_study(
        direction="maximize",
        sampler=optuna.samplers.GPSampler(seed=9, n_startup_trials=3, deterministic_objective=False),
    )
    for copy in (ours, plain):
        copy.add_trials(study.get_trials())
    assert ours.ask(DIST).params == plain.ask(DIST).params


@pytest.mark.parametrize(
    "field, value",
    [
        ("gp_warm_start", 1),
        ("gp_preliminary_samples", 0),
        ("gp_local_searches", 1),
        ("gp_acquisition_tolerance", 0.0),
        ("gp_acquisition_tolerance", float("nan")),
    ],
)
def test_bad_sampler_settings(field, value):
    with pytest.raises(BtmgError, match=field):
        BOSettings(**{field: value})
