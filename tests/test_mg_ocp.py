"""The optimal-control motion generator (btmg_oc.mg.ocp): plans that meet their constraints
(checked independently of the solver: Pinocchio kinematics, the obstacle task's exact box
distance), failures with reasons, warm starts, C code and the virtual machine agreeing."""

from __future__ import annotations

import numpy as np
import pytest

from btmg_oc.errors import BtmgError
from btmg_oc.mg.ocp import JointPlan, OcpPlanner, OcpSettings, OcpSolverCache, PlannedMotionGenerator, find_compiler
from btmg_oc.mg.trajectory import CartesianMotionGenerator
from btmg_oc.planning import BoxObstacle, PlanRequest
from btmg_oc.tasks import get_task


@pytest.fixture(scope="module")
def obstacle():
    return get_task("obstacle")


@pytest.fixture(scope="module")
def planner(robot):
    # generous wall-time limits: the shared test machine may be busy
    return OcpPlanner(robot, "peg45", OcpSettings(codegen="none", max_wall_time=60.0), cache=OcpSolverCache())


def request_for(task, v, clearance=0.07, **kw) -> PlanRequest:
    kw.setdefault("max_solve_time", 60.0)  # the shared test machine may be busy
    box = task.obstacle_box(v)
    return PlanRequest(
        task.goal, obstacles=(BoxObstacle(box.centre, box.rotation, box.half),), clearance=clearance, **kw
    )


def dense(plan: JointPlan, n: int = 400) -> np.ndarray:
    return np.array([plan.sample(t)[0] for t in np.linspace(0.0, plan.duration, n)])


def test_plan_meets_its_constraints(obstacle, planner, robot):
    v = np.array([0.28, 0.25, 0.30])  # a tall, wide obstacle: the plan must go over it
    req = request_for(obstacle, v, clearance=0.06)
    result = planner.plan(obstacle.start_q, req, warm=False)
    assert result.success, result.reason
    plan, s = result.plan, planner.settings
    # the goal reached at rest, the start kept
    assert np.linalg.norm(robot.frame_pose(plan.q[-1]).translation - obstacle.goal) < 1e-4
    assert np.allclose(plan.q[0], obstacle.start_q) and np.allclose(plan.qd[-1], 0, atol=1e-6)
    # the limits, with the plan sampled densely (between the check points too)
    q = dense(plan)
    assert np.all(q >= robot.limits.lower) and np.all(q <= robot.limits.upper)
    assert np.abs(plan.jerk).max() <= s.max_jerk + 1e-6
    assert np.abs(plan.qdd).max() <= s.max_acceleration + 1e-6
    poses = [robot.frame_pose(x) for x in q]
    p = np.array([x.translation for x in poses])
    R = np.array([x.rotation for x in poses])
    tilt = np.arccos(np.clip(-R[:, 2, 2], -1, 1))
    assert tilt.max() <= s.tilt_tolerance + 0.01  # checked at the check points, close between them
    # the clearance by the exact box distance along the whole motion: what was asked for,
    # to 2 mm (the check points keep the chord allowance), and the plan hugs it (active)
    clearance = obstacle.clearances(p, R, obstacle.obstacle_box(v))
    assert 0.06 - 0.002 <= clearance.min() <= 0.06 + 0.01
    assert clearance.min() >= result.min_clearance - 0.01
    assert p[:, 2].max() > 2 * obstacle.obstacle_box(v).half[2]  # it went over the top


def test_warm_start_is_faster_and_gives_the_same_plan(obstacle, planner):
    req = request_for(obstacle, obstacle.nominal_variation)
    cold = planner.plan(obstacle.start_q, req, warm=False)
    warm = planner.plan(obstacle.start_q, req, warm=True)
    assert cold.success and warm.success and warm.warm and not cold.warm
    assert warm.iterations < cold.iterations
    assert abs(warm.plan.duration - cold.plan.duration) < 1e-4
    assert np.abs(dense(warm.plan, 50) - dense(cold.plan, 50)).max() < 1e-3


def test_infeasible_request_fails_with_a_reason(obstacle, planner):
    # the goal itself lies within the clearance of an obstacle around it: no plan exists
    box = BoxObstacle(obstacle.goal - np.array([0, 0, 0.2]), np.eye(3), np.array([0.1, 0.1, 0.1]))
    req = PlanRequest(obstacle.goal, obstacles=(box,), clearance=0.15)
    result = planner.plan(obstacle.start_q, req, warm=False)
    assert not result.success and result.plan is None
    assert result.reason.startswith("the optimal-control plan failed")


def test_time_out_fails_with_a_reason(obstacle, planner):
    req = request_for(obstacle, obstacle.nominal_variation, max_solve_time=1e-6)
    result = planner.plan(obstacle.start_q, req, warm=False)
    assert not result.success and result.status == "time-out" and "timed out" in result.reason
    assert result.plan is None


def test_generator_follows_the_plan_and_holds_on_failure(obstacle, planner, robot):
    gen = PlannedMotionGenerator(planner, CartesianMotionGenerator(0.004))
    start = robot.frame_pose(obstacle.start_q)
    gen.reset(start.translation, start.rotation)
    outcome = gen.plan(obstacle.start_q, np.zeros(7), request_for(obstacle, obstacle.nominal_variation))
    assert outcome.success and gen.active
    first = gen.step()
    assert np.linalg.norm(first.position - start.translation) < 0.002  # continuous at the start
    steps = [gen.step() for _ in range(int(outcome.duration / 0.004) + 5)]
    assert steps[-1].done and not gen.active
    assert np.linalg.norm(steps[-1].position - obstacle.goal) < 1e-4
    speeds = np.array([np.linalg.norm(sp.velocity) for sp in steps])
    assert speeds.max() <= planner.settings.max_tcp_speed * 1.2
    # a failed plan starts no motion: the set point stays at the goal
    late = request_for(obstacle, obstacle.nominal_variation, max_solve_time=1e-6)
    failed = gen.plan(obstacle.start_q, np.zeros(7), late)
    assert not failed.success and "timed out" in failed.reason
    after = [gen.step() for _ in range(50)]
    assert max(np.linalg.norm(sp.position - obstacle.goal) for sp in after) < 1e-6


def test_bad_input_names_the_field(robot):
    with pytest.raises(BtmgError, match="OcpSettings.knots"):
        OcpSettings(knots=0)
    with pytest.raises(BtmgError, match="OcpSettings.codegen"):
        OcpSettings(codegen="jit")
    with pytest.raises(BtmgError, match="PlanRequest.goal"):
        PlanRequest([0.0, 1.0])
    with pytest.raises(BtmgError, match="BoxObstacle.half"):
        BoxObstacle(np.zeros(3), np.eye(3), np.array([0.1, -0.1, 0.1]))
    with pytest.raises(BtmgError, match="PlanRequest.clearance"):
        PlanRequest(np.zeros(3), clearance=-1.0)


@pytest.mark.slow  # compiling the generated C takes minutes on a busy 2-core machine
@pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
def test_c_code_and_virtual_machine_give_the_same_plan(obstacle, robot, tmp_path):
    settings = dict(knots=6, samples=0, cache_dir=str(tmp_path), max_wall_time=60.0)  # small: compiles sooner
    req = request_for(obstacle, obstacle.nominal_variation)
    plans = {}
    for mode in ("none", "c"):
        planner = OcpPlanner(robot, "peg45", OcpSettings(codegen=mode, **settings))
        result = planner.plan(obstacle.start_q, req, warm=False)
        assert result.success, (mode, result.reason)
        plans[mode] = result.plan
    assert list(tmp_path.glob("ocp_*.so"))  # the C solver was compiled into the cache folder
    assert abs(plans["c"].duration - plans["none"].duration) < 1e-5
    assert np.abs(plans["c"].q - plans["none"].q).max() < 1e-5


def test_ruckig_takes_over_mid_plan_without_a_velocity_step(obstacle, planner, robot):
    gen = PlannedMotionGenerator(planner, CartesianMotionGenerator(0.004))
    start = robot.frame_pose(obstacle.start_q)
    gen.reset(start.translation, start.rotation)
    outcome = gen.plan(obstacle.start_q, np.zeros(7), request_for(obstacle, obstacle.nominal_variation))
    assert outcome.success
    steps = [gen.step() for _ in range(int(0.4 * outcome.duration / 0.004))]
    before = steps[-1]
    assert np.linalg.norm(before.velocity) > 0.05  # moving when the new target comes
    gen.set_target(before.position + np.array([0.0, 0.0, 0.05]), None)
    after = [gen.step() for _ in range(1500)]
    limits = gen.ruckig.limits
    dv = np.linalg.norm(after[0].velocity - before.velocity)
    assert dv <= 2 * limits.max_acceleration * 0.004 * np.sqrt(3)  # continuous: one period's change
    assert after[-1].done and np.linalg.norm(after[-1].position - before.position - [0, 0, 0.05]) < 1e-6


def test_without_warm_starts_every_solve_is_cold_and_the_same(obstacle, robot):
    planner = OcpPlanner(robot, "peg45", OcpSettings(codegen="none", warm_start=False, max_wall_time=60.0))
    req = request_for(obstacle, obstacle.nominal_variation)
    first, second = planner.plan(obstacle.start_q, req), planner.plan(obstacle.start_q, req)
    assert first.success and second.success and not second.warm
    assert first.iterations == second.iterations and np.array_equal(first.plan.q, second.plan.q)
    with pytest.raises(BtmgError, match="OcpSettings.warm_start"):
        OcpSettings(warm_start="yes")


def test_plan_passes_through_via_targets(obstacle, planner, robot):
    v = obstacle.nominal_variation
    top = 2 * obstacle.obstacle_box(v).half[2]
    via = obstacle.to_world(-0.35, top + 0.15 - obstacle.goal[2])  # above the obstacle, before it
    req = request_for(obstacle, v, vias=(via,), via_tolerance=0.01)
    result = planner.plan(obstacle.start_q, req, warm=False)
    assert result.success, result.reason
    k = planner.via_knot(0, 1)
    reached = robot.frame_pose(result.plan.q[k]).translation
    assert np.linalg.norm(reached - via) <= 0.01 + 1e-6


@pytest.fixture(scope="module")
def task_settings():
    # the obstacle-ocp task's structure (10 knots, the knots only as check points), with
    # generous wall-time limits for the shared test machine
    from dataclasses import replace

    return replace(get_task("obstacle-ocp").ocp_settings, codegen="none", max_wall_time=60.0)


def test_knot_variables_give_the_former_plan_with_sparser_derivatives(obstacle, robot, task_settings):
    # the check point at each interval's end evaluated at the knot's variables: the same
    # constraints at a feasible point, so the same optimum, with sparser derivatives
    from dataclasses import replace

    req = request_for(obstacle, np.array([0.28, 0.25, 0.30]), clearance=0.06)
    plans, hessians = {}, {}
    for knots_direct in (False, True):
        settings = replace(task_settings, knot_variables_at_knots=knots_direct)
        planner = OcpPlanner(robot, "peg45", settings, cache=OcpSolverCache())
        result = planner.plan(obstacle.start_q, req, warm=False)
        assert result.success, (knots_direct, result.reason)
        assert result.max_violation < 1e-6
        plans[knots_direct] = result
        built, _ = planner.solver_for(1, 0)
        hessians[knots_direct] = built.solver.get_function("nlp_hess_l").sparsity_out(0).nnz()
    assert abs(plans[True].plan.duration - plans[False].plan.duration) < 1e-4
    assert np.abs(dense(plans[True].plan, 50) - dense(plans[False].plan, 50)).max() < 1e-3
    assert abs(plans[True].min_clearance - plans[False].min_clearance) < 1e-4
    assert hessians[True] < 0.25 * hessians[False]  # 7 variables a check point, not 29
    with pytest.raises(BtmgError, match="OcpSettings.knot_variables_at_knots"):
        OcpSettings(knot_variables_at_knots=1)


def test_warm_start_from_another_scene_uses_the_multipliers(obstacle, robot, task_settings):
    # warm from the previous scene's plan along a chain of scenes: the default warm options
    # (multipliers, small pushes, monotone barrier from 3e-3, tol 1e-7) take fewer iterations
    # in all than the former ones (primal point only, adaptive barrier, tol 1e-6), and reach
    # the cold solve's plan, as accurately, with the separating planes certifying the
    # chord-inflated distance
    from dataclasses import replace

    from btmg_oc.mg.ocp import FORMER_WARM_START_OPTIONS

    requests = [request_for(obstacle, v) for v in obstacle.sample_variations(6, method="lhs", seed=7)]
    iterations = {}
    for name, warm_options in (("former", FORMER_WARM_START_OPTIONS), ("default", ())):
        planner = OcpPlanner(robot, "peg45", replace(task_settings, warm_options=warm_options), cache=OcpSolverCache())
        assert planner.plan(obstacle.start_q, requests[0], warm=False).success
        iterations[name] = 0
        for req in requests[1:]:
            warm = planner.plan(obstacle.start_q, req, warm=True)
            assert warm.success and warm.warm, (name, warm.reason)
            iterations[name] += warm.iterations
            if name == "default":
                cold = OcpPlanner(robot, "peg45", task_settings, cache=OcpSolverCache()).plan(
                    obstacle.start_q, req, warm=False
                )
                assert cold.success
                assert abs(warm.plan.duration - cold.plan.duration) < 1e-4
                assert np.abs(dense(warm.plan, 50) - dense(cold.plan, 50)).max() < 1e-3
                assert warm.max_violation <= 1e-6
                s = task_settings
                chord = s.max_tcp_speed * warm.plan.duration / s.knots / (s.samples + 1)
                assert warm.min_clearance >= np.sqrt(req.clearance**2 + chord**2 / 4) - 1e-6
    assert iterations["default"] < 0.85 * iterations["former"]  # measured: 101 against 148
