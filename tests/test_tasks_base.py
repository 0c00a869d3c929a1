"""The task interface through a small real task: spaces, sampling, shifts, scored episodes."""

from pathlib import Path

import numpy as np
import pytest

from btmg_oc import BtmgError
from btmg_oc.bt import BehaviorTree, MoveTo, Sequence
from btmg_oc.sim.scene import Box, FreeBody, Friction, Scene
from btmg_oc.tasks import Shift, Task, get_task


class ReachTask(Task):
    """Reach a goal (v: x, y) over a via point at height θ_0 (plus a lateral offset θ_1)."""

    name = "reach"

    def scene(self, variation, shift=None):
        return Scene(
            bodies=(FreeBody("marker", Box((0.04, 0.04, 0.04)), 0.2, (0.3, -0.4, 0.02), friction=Friction(0.6, 0.5)),)
        )

    def tree(self, theta, variation):
        x, y = variation
        return BehaviorTree(
            Sequence(
                "reach",
                children=[
                    MoveTo("via", position=f"{0.85 * x};{y + theta[1]};{theta[0]}", rotation="down", tolerance=0.01),
                    MoveTo("goal", position=f"{x};{y};0.15", rotation="down", tolerance=0.003),
                ],
            )
        )

    def score(self, episode, variation, shift):
        error = float(np.linalg.norm(episode.trace.tcp_position[-1, :2] - variation))
        t = episode.finish_time if episode.success else self.duration
        return (
            -error - 0.01 * t,
            episode.success and error < 0.005 + shift.extra_position_tolerance,
            {"goal_error_m": error, "finish_time_s": t},
        )


CONFIG = {
    "variation": {"x": {"lower": 0.45, "upper": 0.7, "unit": "m"}, "y": {"lower": -0.2, "upper": 0.2, "unit": "m"}},
    "theta": {
        "via_height": {"lower": 0.15, "upper": 0.45, "unit": "m"},
        "via_offset": {"lower": -0.1, "upper": 0.1, "unit": "m"},
    },
    "episode": {"duration": 6.0},
    "nominal": {"variation": [0.6, 0.0], "theta": [0.3, 0.0]},
    "sim": {"tree_period": 0.02, "gains": {"translational_stiffness": 1500.0}},
    "shift": {
        "reality": {
            "friction_scale": 0.8,
            "object_mass_scale": 1.2,
            "com_offset": [0.01, 0.0, 0.0],
            "stiffness_scale": 0.8,
            "position_noise": 1e-4,
            "actuation_delay": 1,
            "extra_position_tolerance": 0.004,
        }
    },
}


@pytest.fixture(scope="module")
def task():
    return ReachTask(CONFIG, Path("."))


def test_spaces_and_describe(task):
    assert task.variation_space.names == ("x", "y") and task.parameter_space.dim == 2
    np.testing.assert_array_equal(task.parameter_space.bounds, [[0.15, 0.45], [-0.1, 0.1]])
    text = task.describe()
    assert "via_height" in text and "[0.15, 0.45] m" in text and "shifts: reality" in text


@pytest.mark.parametrize("n", [7, 20])
def test_lhs_stratifies_and_respects_bounds(task, n):
    for sampler, space in (
        (task.sample_variations, task.variation_space),
        (task.sample_parameters, task.parameter_space),
    ):
        X = sampler(n, "lhs", seed=3)
        assert X.shape == (n, space.dim)
        assert np.all(X >= space.lower) and np.all(X <= space.upper)
        u = (X - space.lower) / (space.upper - space.lower)
        for d in range(space.dim):  # one sample in each of the n equal bins
            assert sorted(np.floor(u[:, d] * n).astype(int)) == list(range(n))
    np.testing.assert_array_equal(task.sample_variations(5, seed=1), task.sample_variations(5, seed=1))
    assert not np.array_equal(task.sample_variations(5, seed=1), task.sample_variations(5, seed=2))
    U = task.sample_parameters(500, "uniform", seed=0)
    assert np.all(U >= task.parameter_space.lower) and np.all(U <= task.parameter_space.upper)


def test_evaluate_scores_an_episode(task):
    result = task.evaluate(task.reference_theta, task.nominal_variation, seed=0)
    assert result.success and result.feasible
    assert result.metrics["goal_error_m"] < 0.005
    assert result.reward == pytest.approx(-result.metrics["goal_error_m"] - 0.01 * result.metrics["finish_time_s"])
    # The runner of a scene is built once and reused.
    again = task.evaluate({"via_height": 0.2, "via_offset": 0.05}, {"x": 0.6, "y": 0.0})
    assert len(task.evaluator._runners) == 1 and again.success


def test_reality_shift_changes_scene_config_and_outcome(task):
    shift = task.shifts["reality"]
    scene = shift.apply_scene(task.scene(task.nominal_variation))
    body = scene.bodies[0]
    assert body.mass == pytest.approx(0.24) and body.friction == Friction(pytest.approx(0.48), pytest.approx(0.4))
    np.testing.assert_allclose(body.com, [0.01, 0.0, 0.0])
    assert scene.table.friction.static == pytest.approx(0.4)
    config = shift.apply_config(task.sim_config)
    assert config.gains.translational_stiffness == pytest.approx(1200.0) and config.actuation_delay == 1
    nominal = task.evaluate(task.reference_theta, task.nominal_variation, seed=0)
    shifted = task.evaluate(task.reference_theta, task.nominal_variation, seed=0, shift="reality")
    assert shifted.shift == "reality" and nominal.shift is None
    assert not np.array_equal(nominal.trace.q, shifted.trace.q)


@pytest.mark.parametrize(
    "theta, variation, fragment",
    [
        ([0.3], [0.6, 0.0], "theta: expected 2"),
        ([0.3, 0.5], [0.6, 0.0], "theta[1] (via_offset): expected a value in [-0.1, 0.1] m, got 0.5"),
        ([0.3, np.nan], [0.6, 0.0], "theta[1] (via_offset): expected a finite value"),
        ([0.3, 0.0], [0.6, 0.0, 1.0], "variation: expected 2"),
        ([0.3, 0.0], [0.9, 0.0], "variation[0] (x): expected a value in [0.45, 0.7] m, got 0.9"),
        ({"via_height": 0.3}, [0.6, 0.0], "theta: missing 'via_offset'"),
    ],
)
def test_bad_theta_and_variation(task, theta, variation, fragment):
    with pytest.raises(BtmgError) as info:
        task.evaluate(theta, variation)
    assert fragment in str(info.value)


def test_bad_sampling_and_shift(task):
    with pytest.raises(BtmgError, match="method: expected one of 'lhs', 'uniform'"):
        task.sample_variations(3, method="sobol")
    with pytest.raises(BtmgError, match="n: expected a positive integer"):
        task.sample_parameters(0)
    with pytest.raises(BtmgError, match="shift: expected None or one of"):
        task.evaluate(task.reference_theta, task.nominal_variation, shift="mars")
    with pytest.raises(BtmgError, match="unknown shift setting 'gravity_scale'"):
        Shift.from_mapping({"gravity_scale": 2.0}, "test")


def test_unknown_task():
    with pytest.raises(BtmgError, match="task: expected one of"):
        get_task("juggling")


def test_bad_config_names_the_field():
    broken = {k: v for k, v in CONFIG.items() if k != "nominal"}
    with pytest.raises(BtmgError, match="config.toml: missing 'nominal'"):
        ReachTask(broken, Path("."))
    broken = dict(CONFIG, theta={"via_height": {"lower": 0.1}})
    with pytest.raises(BtmgError, match=r"\[theta.via_height\]: missing 'upper'"):
        ReachTask(broken, Path("."))
