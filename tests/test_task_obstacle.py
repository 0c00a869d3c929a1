"""The obstacle task: exact tool-obstacle distance, reward and feasibility on constructed traces,
the reference θ in simulation, sampling, input checks and the "reality" shift."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from btmg_oc.bt import ROTATION_DOWN, MoveTo, ReactiveFallback, ReactiveSequence, TcpAbove, TcpNear, TcpPast
from btmg_oc.errors import BtmgError
from btmg_oc.sim.episode import EpisodeResult, Trace
from btmg_oc.tasks import get_task


@pytest.fixture(scope="module")
def task():
    return get_task("obstacle")


@pytest.fixture(scope="module")
def geo(task):
    return sys.modules[type(task).__module__].geometry


@pytest.fixture(scope="module")
def reference(task):
    return task.evaluate(task.reference_theta, task.nominal_variation)


# ---------------------------------------------------------------- exact distance


def _surface_points(centre, R, half, n):
    """A grid of n x n points on each face of a box."""
    u = np.linspace(-1.0, 1.0, n)
    a, b = np.meshgrid(u, u)
    a, b = a.ravel(), b.ravel()
    faces = []
    for axis in range(3):
        others = [k for k in range(3) if k != axis]
        for sign in (-1.0, 1.0):
            local = np.zeros((a.size, 3))
            local[:, axis] = sign
            local[:, others[0]] = a
            local[:, others[1]] = b
            faces.append(local)
    local = np.concatenate(faces) * half
    return centre + local @ R.T


def _qp_distance(ca, Ra, ha, cb, Rb, hb, rng):
    """min |p - q| over p in A, q in B: a box-constrained QP in the boxes' coordinates."""
    M = np.hstack([Ra * ha, -Rb * hb])  # diff = M x + (ca - cb)
    r0 = ca - cb

    def objective(x):
        diff = M @ x + r0
        return diff @ diff, 2.0 * M.T @ diff

    best = min(
        minimize(
            objective,
            rng.uniform(-1, 1, 6),
            jac=True,
            bounds=[(-1, 1)] * 6,
            method="L-BFGS-B",
            options={"ftol": 1e-18, "gtol": 1e-14, "maxiter": 2000},
        ).fun
        for _ in range(3)  # convex: restarts only guard the solver
    )
    return np.sqrt(max(best, 0.0))


def _random_pair(rng, i):
    ha, hb = rng.uniform(0.01, 0.15, 3), rng.uniform(0.01, 0.15, 3)
    if i % 3 == 0:  # the task's case: tool down (yawed), obstacle axis-aligned
        Ra = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix() @ ROTATION_DOWN
        Rb = np.eye(3)
    else:
        Ra = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        Rb = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    return rng.uniform(-0.35, 0.35, 3), Ra, ha, np.zeros(3), Rb, hb


def test_box_distance_matches_brute_force_sampling(geo):
    rng = np.random.default_rng(3)
    n = 40
    checked = 0
    for i in range(24):
        ca, Ra, ha, cb, Rb, hb = _random_pair(rng, i)
        d = float(geo.box_distance(ca, Ra, ha, cb, Rb, hb))
        pa, pb = _surface_points(ca, Ra, ha, n), _surface_points(cb, Rb, hb, n)
        brute = float(cKDTree(pb).query(pa)[0].min())
        if d <= 0:
            continue
        # grid points are points of the boxes: brute >= exact; the grid is within half a
        # cell diagonal of every surface point of each box
        cell = lambda h: np.linalg.norm(2 * np.sort(h)[1:] / (n - 1)) / 2  # noqa: E731
        assert d <= brute + 1e-12
        assert brute - d <= cell(ha) + cell(hb) + 1e-12
        checked += 1
    assert checked >= 15


def test_box_distance_matches_a_qp_and_full_enumeration(geo):
    rng = np.random.default_rng(7)
    for i in range(40):
        ca, Ra, ha, cb, Rb, hb = _random_pair(rng, i)
        d = float(geo.box_distance(ca, Ra, ha, cb, Rb, hb))
        assert d == pytest.approx(float(geo.box_distance_enumerated(ca, Ra, ha, cb, Rb, hb)), abs=1e-12)
        qp = _qp_distance(ca, Ra, ha, cb, Rb, hb, rng)
        if d > 0:
            assert d == pytest.approx(qp, abs=1e-7)
        else:
            assert qp < 1e-6


def test_box_distance_is_vectorised_and_signed(geo):
    rng = np.random.default_rng(11)
    pairs = [_random_pair(rng, i) for i in range(30)]
    stacked = [np.array([p[k] for p in pairs]) for k in (0, 1, 3, 4)]
    d = geo.box_distance(stacked[0], stacked[1], pairs[0][2], stacked[2], stacked[3], pairs[0][5])
    one = [float(geo.box_distance(p[0], p[1], pairs[0][2], p[3], p[4], pairs[0][5])) for p in pairs]
    np.testing.assert_allclose(d, one, atol=1e-14)
    # axis-aligned: face gap, edge diagonal, vertex diagonal, and penetration depth
    I, h = np.eye(3), np.array([0.1, 0.1, 0.1])
    assert float(geo.box_distance([0.3, 0, 0], I, h, [0, 0, 0], I, h)) == pytest.approx(0.1)
    assert float(geo.box_distance([0.3, 0.3, 0], I, h, [0, 0, 0], I, h)) == pytest.approx(0.1 * np.sqrt(2))
    assert float(geo.box_distance([0.3, 0.3, 0.3], I, h, [0, 0, 0], I, h)) == pytest.approx(0.1 * np.sqrt(3))
    assert float(geo.box_distance([0.17, 0.05, 0], I, h, [0, 0, 0], I, h)) == pytest.approx(-0.03)
    # crossed edges: a box turned 45 deg about x above another turned 45 deg about y
    Rx, Ry = (
        Rotation.from_euler("x", 45, degrees=True).as_matrix(),
        Rotation.from_euler("y", 45, degrees=True).as_matrix(),
    )
    d = float(geo.box_distance([0, 0, 0.4], Rx, h, [0, 0, 0], Ry, h))
    assert d == pytest.approx(0.4 - 2 * 0.1 * np.sqrt(2))


@pytest.mark.parametrize("scale", [1.0, 0.03])  # a 0.36 m and an 11 mm chord
def test_swept_distance_finds_the_closest_approach_between_samples(geo, scale):
    I, h, peg = np.eye(3), np.array([0.1, 0.1, 0.1]), np.array([0.02, 0.02, 0.05])
    # a peg passing diagonally by a vertical edge of the box, off-centre: the ends are
    # farther than the closest approach in between
    mid = np.array([0.16, 0.16, 0.0])
    a, b = np.array([0.13, -0.12, 0.01]), np.array([-0.10, 0.11, -0.01])
    start, end = (mid + scale * a)[None], (mid + scale * b)[None]
    swept = float(geo.swept_min_distance(start, end, I[None], peg, np.zeros(3), I, h)[0])
    s = np.linspace(0, 1, 200001)[:, None]
    dense = geo.box_distance(start + s * (end - start), I, peg, np.zeros(3), I, h).min()
    chord = np.linalg.norm(end - start)
    assert dense <= swept <= dense + max(1e-4 * chord, 1e-9)
    ends = geo.box_distance(np.r_[start, end], I, peg, np.zeros(3), I, h).min()
    assert ends - swept > (0.01 if scale == 1.0 else 1e-4)


# ---------------------------------------------------------------- constructed traces


def _episode(task, positions, success=True, dt=0.02):
    """An EpisodeResult of a hand-made trace: the TCP at `positions` (N, 3), tool down."""
    p = np.asarray(positions, dtype=float)
    n = len(p)
    status = ["RUNNING"] * n
    if success:
        status[-1] = "SUCCESS"
    trace = Trace(
        t=dt * np.arange(n),
        q=np.zeros((n, 7)),
        v=np.zeros((n, 7)),
        tcp_position=p,
        tcp_rotation=np.broadcast_to(ROTATION_DOWN, (n, 3, 3)).copy(),
        setpoint_position=p,
        tree_status=tuple(status),
        active_node=(None,) * n,
        object_poses={},
        contact_forces=None,
    )
    t_end = dt * (n - 1)
    return EpisodeResult(
        success=success,
        finish_time=t_end if success else None,
        failure_reason=None if success else "time-out",
        detail="constructed",
        duration=t_end,
        wall_time=0.0,
        trace=trace,
    )


def _over_the_top(task, v, clearance, n=200):
    """A path at constant height passing over the obstacle with the peg tip `clearance` above
    its top, then straight down to the goal."""
    height = float(v[0])
    z_world = height + clearance
    xs = np.linspace(-0.6, -0.02, n)
    path = [task.goal + x * task.ex + (z_world - task.goal[2]) * task.ez for x in xs]
    drop = np.linspace(z_world - task.goal[2], 0.0, 40)[1:]
    path += [task.goal + z * task.ez + (-0.02) * task.ex for z in drop]
    path.append(task.goal)
    return np.array(path)


def test_clearance_of_39_mm_is_infeasible_and_41_mm_feasible(task):
    v = task.nominal_variation
    for clearance, feasible in ((0.039, False), (0.041, True)):
        ep = _episode(task, _over_the_top(task, v, clearance))
        reward, ok, metrics = task.score(ep, v, None)
        assert metrics["min_clearance_m"] == pytest.approx(clearance, abs=1e-9)
        assert ok is feasible
        assert set(metrics) >= {"total_reward", "finish_time_s", "min_clearance_m"}
        assert metrics["total_reward"] == reward


def test_closest_approach_between_samples_counts(task):
    """Two samples 60 mm from the obstacle's top edge whose straight chord passes 39 mm from it."""
    v = task.nominal_variation
    box = task.obstacle_box(v)
    edge = box.centre + box.half[0] * task.ex + box.half[2] * task.ez  # the top edge at the goal side
    # the peg's bottom-front edge must pass 39 mm above-and-beyond the top edge: the peg's
    # closest feature is its corner at (-22.5 mm, tip) relative to the tcp along x.
    u = (task.ex + task.ez) / np.sqrt(2)  # diagonal away from the corner
    w = (task.ex - task.ez) / np.sqrt(2)  # along the chord
    corner_mid = edge + 0.039 * u
    tcp_mid = corner_mid + 0.0225 * task.ex
    a, b = tcp_mid - 0.045 * w, tcp_mid + 0.045 * w
    ep = _episode(task, np.array([a, b]), success=True)
    sample_only = task.clearances(ep.trace.tcp_position, ep.trace.tcp_rotation, box)
    assert sample_only.min() > 0.045
    _, ok, metrics = task.score(ep, v, None)
    assert metrics["min_clearance_m"] == pytest.approx(0.039, abs=1e-6)
    assert not ok


def test_reward_terms(task):
    v = task.nominal_variation
    near = task.score(_episode(task, _over_the_top(task, v, 0.045)), v, None)
    far = task.score(_episode(task, _over_the_top(task, v, 0.12)), v, None)
    assert near[0] < far[0]  # the obstacle term punishes getting close
    path = _over_the_top(task, v, 0.12)
    failed = task.score(_episode(task, path, success=False), v, None)
    assert not failed[1] and failed[2]["finish_time_s"] == task.duration
    # success: the rest of the 12 s horizon held at the final pose, each step with the finish reward
    _, d = task.min_clearance_of(path, np.broadcast_to(ROTATION_DOWN, (len(path), 3, 3)), task.obstacle_box(v))
    g, o, tb = task.step_rewards(path, d)
    remaining = 600 - (len(path) - 1)
    assert far[0] == pytest.approx(failed[0] + remaining * (g[-1] + o[-1] + tb[-1] + task.finish_reward))
    assert far[2]["finish_time_s"] == pytest.approx(0.02 * (len(path) - 1))
    # finishing earlier earns more: the same path, with the tree succeeding 1 s (50 samples
    # held at the goal) later, misses 50 finish rewards
    late = np.vstack([path, np.repeat(path[-1:], 50, axis=0)])
    late_reward = task.score(_episode(task, late), v, None)[0]
    assert far[0] - late_reward == pytest.approx(50 * task.finish_reward)
    # shapes: Gaussian goal term, inverse-square obstacle and table terms
    g0, o0, t0 = task.step_rewards(task.goal[None], np.array([0.0]))
    assert g0[0] == pytest.approx(task.goal_weight)
    assert o0[0] == pytest.approx(-task.obstacle_weight / task.obstacle_offset**2)
    assert t0[0] == pytest.approx(-task.table_weight / (task.goal[2] + task.table_offset) ** 2)
    _, o1, _ = task.step_rewards(task.goal[None], np.array([0.07]))
    assert o1[0] == pytest.approx(-task.obstacle_weight / 0.1**2)


def test_feasible_needs_the_tree_to_succeed(task):
    v = task.nominal_variation
    reward, ok, metrics = task.score(_episode(task, _over_the_top(task, v, 0.1), success=False), v, None)
    assert not ok and metrics["min_clearance_m"] > 0.04


# ---------------------------------------------------------------- simulation


def test_reference_theta_is_feasible_on_the_nominal_variation(task, reference):
    r = reference
    assert r.success and r.feasible, r.episode.detail
    assert r.metrics["min_clearance_m"] >= 0.04
    assert r.metrics["finish_time_s"] < 6.0
    assert 3000 < r.reward < 8000
    assert task.constraint(r) <= 0
    # the tree went through all three phases, in order
    phases = [n for i, n in enumerate(r.trace.active_node) if n and (i == 0 or n != r.trace.active_node[i - 1])]
    assert phases == ["obstacle_root/to_via_1", "obstacle_root/2-traverse/to_via_2", "obstacle_root/3-descend/to_goal"]
    # the motion stays in the vertical plane of the task
    X = task.to_task(r.trace.tcp_position)
    assert np.abs(X[:, 1]).max() < 0.01
    assert np.linalg.norm(r.trace.tcp_position[0] - task.start) < 1e-3


def test_via_points_through_the_obstacle_are_infeasible(task):
    # threshold 1 below the start: straight to via 2, which lies inside a tall obstacle
    tall = [0.3, 0.3, 0.29]
    box = task.obstacle_box(tall)
    via_2 = task.to_world(-0.2, 0.10)
    assert np.all(np.abs((via_2 - box.centre) @ box.rotation) < box.half)
    r = task.evaluate([-0.05, 0.0, -0.5, 0.25, -0.2, 0.10], tall)
    assert not r.feasible
    assert r.metrics["min_clearance_m"] < 0.01
    assert task.constraint(r) > 0
    # on the nominal obstacle: descending while still above it cuts its far top edge
    r = task.evaluate([0.1, -0.3, -0.42, 0.20, 0.0, 0.20], task.nominal_variation)
    assert not r.feasible and r.metrics["min_clearance_m"] < 0.03
    assert task.constraint(r) > 0


def test_reality_shift_runs_and_changes_the_episode(task, reference):
    shifted = task.evaluate(task.reference_theta, task.nominal_variation, shift="reality")
    assert shifted.shift == "reality"
    assert shifted.feasible
    n = min(len(shifted.trace.t), len(reference.trace.t))
    assert np.abs(shifted.trace.tcp_position[:n] - reference.trace.tcp_position[:n]).max() > 1e-4
    assert shifted.metrics["min_clearance_m"] != reference.metrics["min_clearance_m"]
    real = task.obstacle_box(task.nominal_variation, task.obstacle_shifts["reality"])
    nominal = task.obstacle_box(task.nominal_variation)
    np.testing.assert_allclose(2 * (real.half - nominal.half), [0.004, 0.004, 0.003])
    # The scene of the shifted setting holds the real obstacle; the task object keeps no state.
    (prop,) = task.scene(task.nominal_variation, task.shifts["reality"]).props
    np.testing.assert_allclose(prop.shape.size, 2 * real.half)
    np.testing.assert_allclose(prop.position, real.centre)
    (prop,) = task.scene(task.nominal_variation).props
    np.testing.assert_allclose(prop.shape.size, 2 * nominal.half)


# ---------------------------------------------------------------- structure, sampling, input


def test_tree_and_blackboard(task):
    th = task.reference_theta
    tree = task.tree(th, task.nominal_variation)
    root = tree.root
    assert isinstance(root, ReactiveFallback)
    assert [type(c) for c in root.children] == [TcpNear, ReactiveSequence, ReactiveSequence, MoveTo]
    assert [type(c) for c in root.children[1].children] == [TcpPast, MoveTo]
    assert [type(c) for c in root.children[2].children] == [TcpAbove, MoveTo]
    assert all(
        m.get_input("hold") for m in (root.children[3], root.children[1].children[1], root.children[2].children[1])
    )
    bb = tree.blackboard
    np.testing.assert_allclose(bb.get("via_1"), task.to_world(th[2], th[3]))
    np.testing.assert_allclose(bb.get("via_2"), task.to_world(th[4], th[5]))
    assert bb.get("threshold_1") == th[0] and bb.get("threshold_2") == th[1]
    # task frame: right-handed, x along world +y, origin at the goal
    assert np.allclose(task.frame @ task.frame.T, np.eye(3)) and np.linalg.det(task.frame) == pytest.approx(1.0)
    np.testing.assert_allclose(task.to_task(task.goal), 0.0, atol=1e-15)


def test_start_configuration_reaches_the_start_pose(task):
    from btmg_oc.robot import load_robot

    np.testing.assert_array_equal(task.start_q, task.config["robots"]["iiwa14"]["start_q"])  # no IK at load
    pose = load_robot("iiwa14", "peg45").frame_pose(task.start_q)
    assert np.linalg.norm(pose.translation - task.start) < 1e-3
    assert np.abs(pose.rotation - ROTATION_DOWN).max() < 1e-2
    np.testing.assert_allclose(task.to_task(task.start), [-0.574, 0.0, 0.048], atol=1e-12)


@pytest.mark.parametrize("n", [10, 20])
def test_lhs_variations_stay_in_bounds_and_stratify(task, n):
    vs = task.sample_variations(n, "lhs", seed=5)
    lo, hi = task.variation_space.lower, task.variation_space.upper
    assert vs.shape == (n, 3)
    assert np.all(vs >= lo) and np.all(vs <= hi)
    bins = np.floor((vs - lo) / (hi - lo) * n).astype(int)
    for dim in range(3):
        assert sorted(bins[:, dim]) == list(range(n))
    for v in vs:
        task.check_variation(v)
    th = task.sample_parameters(50, "uniform", seed=1)
    assert np.all(th >= task.parameter_space.lower) and np.all(th <= task.parameter_space.upper)


def test_bad_theta_and_variation_name_the_field(task):
    v, th = task.nominal_variation, task.reference_theta
    with pytest.raises(BtmgError, match=r"theta: expected 6 values"):
        task.evaluate(th[:5], v)
    with pytest.raises(BtmgError, match=r"theta\[2\] \(via_1_x\): expected a value in \[-0\.65, 0\.05\] m"):
        task.evaluate(np.r_[th[:2], 0.5, th[3:]], v)
    with pytest.raises(BtmgError, match=r"theta\[0\] \(threshold_1\): expected a finite value"):
        task.evaluate(np.r_[np.nan, th[1:]], v)
    with pytest.raises(BtmgError, match=r"variation: expected 3 values"):
        task.evaluate(th, v[:2])
    with pytest.raises(
        BtmgError, match=r"variation\[0\] \(obstacle_height\): expected a value in \[0\.049, 0\.331\] m"
    ):
        task.evaluate(th, [0.5, 0.2, 0.3])
    with pytest.raises(BtmgError, match=r"variation\[2\] \(obstacle_position\)"):
        task.scene(np.array([0.1, 0.2, 0.2]))
    with pytest.raises(BtmgError, match=r"shift: expected None or one of \['reality', 'reality-no-geometry'\]"):
        task.evaluate(th, v, shift="mars")
    with pytest.raises(BtmgError, match=r"theta\[5\] \(via_2_z\)"):
        task.tree(np.r_[th[:5], 9.0], v)
