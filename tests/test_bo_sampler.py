"""The GP sampler's settings (warm-started kernel fits, acquisition effort) reach Optuna's
sampler, and a warm start is a function of what the study stores (so resuming is exact)."""

import numpy as np
import optuna
import pytest
from optuna.distributions import FloatDistribution

from btmg_oc import BtmgError
from btmg_oc.learn import BOSettings
from btmg_oc.learn.bo import fitted_kernels, make_sampler

DIST = {f"x{i}": FloatDistribution(0.0, 1.0) for i in range(3)}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One torch thread, as in a campaign's workers (several threads on a busy machine make
    each small GP fit far slower)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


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
    cold = optuna.create_study(direction="maximize")
    cold.add_trials(study.get_trials())
    cold.sampler = make_sampler(BOSettings(n_startup=3, gp_warm_start=False), 123, kernels)
    assert cold.sampler._gprs_cache_list is None  # warm start off: the kernels are not used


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
