"""The push task (problems/push): object, regions, sampling, tree binding, reward and
feasibility on constructed final poses, reference θ in simulation, the reality shift, bad input."""

import numpy as np
import pytest

from btmg_oc import BtmgError
from btmg_oc.sim.episode import EpisodeResult, Trace
from btmg_oc.tasks import Shift, get_task


@pytest.fixture(scope="module")
def task():
    return get_task("push")


@pytest.fixture(scope="module")
def reference(task):
    """The reference θ on the nominal variation: nominal and shifted simulation."""
    nominal = task.evaluate(task.reference_theta, task.nominal_variation, seed=0)
    shifted = task.evaluate(task.reference_theta, task.nominal_variation, seed=0, shift="reality")
    return nominal, shifted


def yaw_pose(x: float, y: float, yaw_deg: float) -> np.ndarray:
    a = np.radians(yaw_deg)
    return np.array([x, y, 0.035, np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])


def episode_ending_at(task, pose: np.ndarray, success: bool = True) -> EpisodeResult:
    """An EpisodeResult whose trace starts at the nominal start and ends at `pose`."""
    v = task.nominal_variation
    poses = np.stack([yaw_pose(v[0], v[1], 0.0), pose])
    n = len(poses)
    trace = Trace(
        t=np.array([0.0, 4.0]),
        q=np.zeros((n, 7)),
        v=np.zeros((n, 7)),
        tcp_position=np.zeros((n, 3)),
        tcp_rotation=np.tile(np.eye(3), (n, 1, 1)),
        setpoint_position=np.zeros((n, 3)),
        tree_status=("RUNNING", "SUCCESS" if success else "FAILURE"),
        active_node=(None, None),
        object_poses={"prism": poses},
        contact_forces=None,
    )
    return EpisodeResult(
        success=success,
        finish_time=4.0 if success else None,
        failure_reason=None if success else "tree failure",
        detail="constructed",
        duration=4.0,
        wall_time=0.0,
        trace=trace,
    )


# -- the object and the spaces ----------------------------------------------------------------


def test_object_is_the_papers_prism_with_a_skewed_centre_of_mass(task):
    scene = task.scene(task.nominal_variation)
    (body,) = scene.bodies
    P = np.asarray(body.shape.polygon)
    assert np.ptp(P[:, 0]) == pytest.approx(0.30) and np.ptp(P[:, 1]) == pytest.approx(0.15)
    assert body.shape.height == pytest.approx(0.07) and body.mass == pytest.approx(2.5)
    np.testing.assert_allclose(body.shape.centroid(), 0.0, atol=1e-12)  # frame origin = centroid
    com = np.asarray(body.com)
    assert np.linalg.norm(com[:2]) > 0.025  # weight skewed with respect to its bounds
    # Resting on the table at the start pose, unturned.
    assert body.position == pytest.approx((task.nominal_variation[0], task.nominal_variation[1], 0.035))
    assert body.rpy == (0.0, 0.0, 0.0)
    # The composite inertia (uniform body + steel insert) against a Monte-Carlo estimate.
    rng = np.random.default_rng(0)
    cfg = task.config["object"]
    pts = rng.random((400_000, 3)) * [0.30, 0.15, 0.07] - [0.1, 0.05, 0.035]
    uv = (pts[:, :2] + [0.1, 0.05]) / [0.30, 0.15]
    pts = pts[uv.sum(axis=1) <= 1.0]
    ins = (rng.random((200_000, 3)) - 0.5) * cfg["insert_size"] + cfg["insert_center"]
    masses = np.r_[np.full(len(pts), cfg["body_mass"] / len(pts)), np.full(len(ins), cfg["insert_mass"] / len(ins))]
    X = np.r_[pts, ins]
    c = masses @ X / masses.sum()
    np.testing.assert_allclose(com, c, atol=5e-4)
    d = X - c
    I = np.eye(3) * (masses @ (d * d).sum(axis=1)) - (d * masses[:, None]).T @ d
    np.testing.assert_allclose(np.asarray(body.inertia), I, rtol=0.015, atol=1e-5)  # sampling error ~0.5 %
    assert scene.table.friction.static == pytest.approx(0.4) and body.friction.dynamic == pytest.approx(0.3)


def test_spaces_have_the_papers_dimensions_and_the_reference_is_in_bounds(task):
    assert task.variation_space.names == ("start_x", "start_y", "goal_x", "goal_y")
    assert task.parameter_space.names == ("start_offset_x", "start_offset_y", "goal_offset_x", "goal_offset_y")
    assert task.parameter_space.keys == (
        "push_start_offset[0]",
        "push_start_offset[1]",
        "push_goal_offset[0]",
        "push_goal_offset[1]",
    )
    assert task.duration == 12.0 and 2 * task.start_radius == pytest.approx(0.16)
    assert np.all(task.reference_theta >= task.parameter_space.lower) and np.all(
        task.reference_theta <= task.parameter_space.upper
    )
    text = task.describe()
    assert "start_offset_x" in text and "shifts: reality" in text


@pytest.mark.parametrize("method", ["lhs", "uniform"])
def test_samples_lie_in_the_circle_and_the_triangle(task, method):
    V = task.sample_variations(2000, method, seed=5)
    assert V.shape == (2000, 4)
    assert np.all(V >= task.variation_space.lower) and np.all(V <= task.variation_space.upper)
    r = np.linalg.norm(V[:, :2] - task.start_center, axis=1)
    assert r.max() <= task.start_radius + 1e-12
    lam = np.array([task.barycentric(g) for g in V[:, 2:]])
    assert lam.min() >= -1e-9
    for v in V[:50]:
        task.check_variation(v)  # every sample passes the domain check
    # Uniform over the areas: E[r^2] = R^2 / 2 in the circle, mean = centroid in the triangle.
    assert np.mean(r**2) == pytest.approx(task.start_radius**2 / 2, rel=0.05)
    np.testing.assert_allclose(V[:, 2:].mean(axis=0), task.goal_triangle.mean(axis=0), atol=2e-3)
    np.testing.assert_allclose(V[:, :2].mean(axis=0), task.start_center, atol=3e-3)


@pytest.mark.parametrize("n", [10, 20])
def test_lhs_stratifies_in_the_unit_square_and_maps_through_the_domain(task, n):
    U = task._unit_samples(n, 4, "lhs", seed=1)
    for d in range(4):  # one sample in each of the n equal bins, per dimension
        assert sorted(np.floor(U[:, d] * n).astype(int)) == list(range(n))
    np.testing.assert_array_equal(task.sample_variations(n, "lhs", seed=1), task.variation_from_unit(U))
    # Stratified radius^2 and angle in the circle: the radial map is monotonic.
    V = task.variation_from_unit(U)
    r2 = np.sum((V[:, :2] - task.start_center) ** 2, axis=1) / task.start_radius**2
    assert sorted(np.floor(r2 * n - 1e-9).astype(int)) == list(range(n))
    np.testing.assert_array_equal(task.sample_variations(5, seed=1), task.sample_variations(5, seed=1))
    assert not np.array_equal(task.sample_variations(5, seed=1), task.sample_variations(5, seed=2))
    TH = task.sample_parameters(300, "uniform", seed=0)
    assert np.all(TH >= task.parameter_space.lower) and np.all(TH <= task.parameter_space.upper)


def test_tree_binds_the_push_vector(task):
    v, th = task.nominal_variation, np.array([-0.03, -0.09, -0.02, -0.07])
    tree = task.tree(th, v)
    board = tree.blackboard
    np.testing.assert_allclose(board.get("push_start_offset"), [-0.03, -0.09, 0.0])
    np.testing.assert_allclose(board.get("push_goal_offset"), [-0.02, -0.07, 0.0])
    np.testing.assert_allclose(board.get("object_start_low"), [v[0], v[1], 0.025])
    np.testing.assert_allclose(board.get("object_goal_low"), [v[2], v[3], 0.025])
    assert [c.name for c in tree.root.children] == ["approach", "descend", "push", "retreat"]


# -- reward and feasibility on constructed final poses -------------------------------------------


def test_feasibility_thresholds_on_final_poses(task):
    g = task.nominal_variation[2:]
    nominal, reality = Shift(), task.shifts["reality"]

    def score(dx, yaw, shift=nominal, success=True):
        return task.score(
            episode_ending_at(task, yaw_pose(g[0] + dx, g[1], yaw), success), task.nominal_variation, shift
        )

    r, f, m = score(0.0109, 0.0)
    assert (
        f
        and m["position_error_m"] == pytest.approx(0.0109)
        and m["orientation_error_deg"] == pytest.approx(0.0, abs=1e-6)
    )
    assert not score(0.0111, 0.0)[1]
    assert score(0.0, 29.0)[1] and not score(0.0, 31.0)[1]
    assert score(0.0, -29.0)[2]["orientation_error_deg"] == pytest.approx(29.0)
    # The shifted setting allows 4 mm more position error, the same angle.
    assert reality.extra_position_tolerance == pytest.approx(0.004)
    assert score(0.0149, 0.0, reality)[1] and not score(0.0151, 0.0, reality)[1]
    assert not score(0.0, 31.0, reality)[1]
    # A failed tree is infeasible even at the goal.
    assert not score(0.0, 0.0, success=False)[1]
    assert r == pytest.approx(m["total_reward"])


def test_reward_weights_position_ten_times_orientation(task):
    rw = task.config["reward"]
    assert rw["position_weight"] == 10 * rw["orientation_weight"]
    g = task.nominal_variation[2:]

    def reward(dx, yaw):
        return task.score(episode_ending_at(task, yaw_pose(g[0] + dx, g[1], yaw)), task.nominal_variation, Shift())[0]

    assert reward(0.0, 0.0) == pytest.approx(11.0)
    # Shapes: w_p exp(-d / (2 w^2)) + w_o exp(-alpha / (2 w^2)).
    wp, wa = rw["position_width"], rw["orientation_width"]
    assert reward(0.02, 0.0) == pytest.approx(10 * np.exp(-0.02 / (2 * wp**2)) + 1.0)
    assert reward(0.0, 20.0) == pytest.approx(10.0 + np.exp(-np.radians(20.0) / (2 * wa**2)))
    # Monotonic in both errors; the position term dominates.
    assert reward(0.0, 0.0) > reward(0.005, 0.0) > reward(0.02, 0.0) > reward(0.1, 0.0)
    assert reward(0.0, 0.0) > reward(0.0, 10.0) > reward(0.0, 45.0)
    assert reward(0.0, 90.0) > reward(0.03, 0.0)
    # Displacement in any direction in the table plane counts, height does not.
    pose = yaw_pose(g[0], g[1] - 0.01, 0.0)
    assert task.final_errors(pose, task.nominal_variation)[0] == pytest.approx(0.01)


def test_orientation_error_counts_a_tilt(task):
    a = np.radians(40.0)
    tilted = np.array([*task.nominal_variation[2:], 0.035, np.cos(a / 2), np.sin(a / 2), 0.0, 0.0])
    assert task.final_errors(tilted, task.nominal_variation)[1] == pytest.approx(40.0)


# -- in simulation -------------------------------------------------------------------------------


def test_reference_theta_is_feasible_on_the_nominal_variation(task, reference):
    nominal, _ = reference
    assert nominal.success, nominal.detail
    assert nominal.feasible
    assert nominal.metrics["position_error_m"] < 0.005 and nominal.metrics["orientation_error_deg"] < 5.0
    P = nominal.trace.object_poses["prism"]
    assert np.abs(P[:, 2] - 0.035).max() < 2e-3  # stayed on the table, no sinking
    moved = np.linalg.norm(P[-1, :2] - P[0, :2])
    assert moved == pytest.approx(np.linalg.norm(task.nominal_variation[2:] - task.nominal_variation[:2]), abs=0.01)
    assert set(filter(None, nominal.trace.active_node)) == {
        f"push_skill/{n}" for n in ("approach", "descend", "push", "retreat")
    }


@pytest.mark.parametrize(
    "theta, why",
    [
        ([0.0, -0.10, 0.0, -0.075], "pushes 3 cm beside the centre of mass: the prism turns"),
        ([-0.07, -0.10, 0.02, -0.075], "pushes diagonally across the centre of mass: it slides off the line"),
    ],
)
def test_bad_theta_is_infeasible(task, theta, why):
    result = task.evaluate(theta, task.nominal_variation)
    assert not result.feasible, why
    assert result.metrics["position_error_m"] > 0.011


def test_reality_shift_runs_and_changes_the_outcome(task, reference):
    nominal, shifted = reference
    assert shifted.shift == "reality" and nominal.shift is None
    assert shifted.success
    assert not np.array_equal(nominal.trace.q, shifted.trace.q)
    assert shifted.metrics["position_error_m"] != nominal.metrics["position_error_m"]
    shift = task.shifts["reality"]
    body = shift.apply_scene(task.scene(task.nominal_variation)).bodies[0]
    assert body.mass == pytest.approx(2.5 * shift.object_mass_scale)
    np.testing.assert_allclose(body.com, task.object_com + np.asarray(shift.com_offset))
    # The same θ pushed beside the nominal centre of mass lands differently under the shift.
    off = [0.0, -0.10, 0.0, -0.075]
    a, b = task.evaluate(off, task.nominal_variation), task.evaluate(off, task.nominal_variation, shift="reality")
    assert abs(a.metrics["orientation_error_deg"] - b.metrics["orientation_error_deg"]) > 2.0


# -- bad input -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "theta, variation, fragment",
    [
        ([-0.03, -0.1, -0.03], None, "theta: expected 4 values"),
        ([-0.03, -0.1, 0.5, -0.075], None, "theta[2] (goal_offset_x): expected a value in [-0.085, 0.02] m, got 0.5"),
        ([-0.03, np.nan, -0.03, -0.075], None, "theta[1] (start_offset_y): expected a finite value"),
        ({"start_offset_x": -0.03}, None, "theta: missing 'start_offset_y'"),
        (None, [0.55, -0.14, 0.55], "variation: expected 4 values"),
        (None, [0.9, -0.14, 0.55, 0.19], "variation[0] (start_x): expected a value in"),
        (None, [0.55, -0.14, 0.55, np.inf], "variation[3] (goal_y): expected a finite value"),
        # Inside the bounds, outside the regions: a corner of the circle's bounding box, and
        # a corner of the triangle's.
        (None, [0.62, -0.07, 0.55, 0.19], "variation[0:2] (start_x, start_y): expected a point within 0.08 m"),
        (None, [0.55, -0.14, 0.505, 0.235], "variation[2:4] (goal_x, goal_y): expected a point in the goal triangle"),
    ],
)
def test_bad_theta_and_variation_name_the_field(task, theta, variation, fragment):
    theta = task.reference_theta if theta is None else theta
    variation = task.nominal_variation if variation is None else variation
    with pytest.raises(BtmgError) as info:
        task.evaluate(theta, variation)
    assert fragment in str(info.value)


def test_domain_boundary_points_are_accepted(task):
    A, B, C = task.goal_triangle
    task.check_variation([0.63, -0.14, *A])  # the circle's rightmost point, a vertex
    task.check_variation([0.55, -0.22, *(0.5 * (B + C))])  # its lowest point, an edge's midpoint
