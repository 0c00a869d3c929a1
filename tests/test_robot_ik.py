"""Inverse kinematics: round trips, posture preference, limits, unreachable targets."""

import numpy as np
import pytest

from btmg_oc import BtmgError
from btmg_oc.robot import InverseKinematics, orientation_error


@pytest.fixture(scope="module")
def ik(robot):
    return InverseKinematics(robot)


def test_round_trip_full_orientation(robot, ik):
    rng = np.random.default_rng(10)
    for i in range(100):
        q_true = robot.random_configuration(rng)
        target = robot.frame_pose(q_true)
        result = ik.solve(target.translation, target.rotation, seed=i)
        pose = robot.frame_pose(result.q)
        assert np.linalg.norm(pose.translation - target.translation) < 1e-6
        assert orientation_error(pose.rotation, target.rotation) < 1e-6
        assert robot.limits.contains(result.q)
        assert result.position_error < 1e-6 and result.orientation_error < 1e-6


def test_round_trip_tool_down(robot, ik):
    rng = np.random.default_rng(11)
    for _ in range(30):
        target = np.array([rng.uniform(0.35, 0.75), rng.uniform(-0.35, 0.35), rng.uniform(0.02, 0.45)])
        result = ik.solve(target, "down")
        pose = robot.frame_pose(result.q)
        assert np.linalg.norm(pose.translation - target) < 1e-6
        assert pose.rotation[2, 2] < -1 + 1e-12
        assert robot.limits.contains(result.q)


def test_posture_preference_picks_nearest_of_the_redundant_solutions(robot):
    IIWA_READY_POSTURE = robot.ready_posture  # robots/iiwa14/robot.toml's
    target = robot.frame_pose(IIWA_READY_POSTURE)
    # The ready posture itself reaches the target, so it must be the answer when preferred.
    result = InverseKinematics(robot).solve(target.translation, target.rotation, q0=IIWA_READY_POSTURE + 0.2)
    np.testing.assert_allclose(result.q, IIWA_READY_POSTURE, atol=1e-6)
    # Another posture preference (elbow turned by J3) gives another arm shape, same pose.
    other = IIWA_READY_POSTURE + np.array([0.0, 0.0, 0.6, 0.0, 0.0, 0.0, 0.0])
    result2 = InverseKinematics(robot, posture=other).solve(target.translation, target.rotation)
    assert np.linalg.norm(result2.q - IIWA_READY_POSTURE) > 0.1
    assert result2.position_error < 1e-8 and result2.orientation_error < 1e-8


def test_warm_start_is_used(robot, ik):
    rng = np.random.default_rng(12)
    q_true = robot.random_configuration(rng, margin=0.3)
    target = robot.frame_pose(q_true)
    result = ik.solve(target.translation, target.rotation, q0=q_true + 1e-3)
    assert result.attempts == 1


def test_same_seed_same_answer(robot):
    target = robot.frame_pose(np.array([2.0, 1.0, -2.0, -1.5, 2.0, -1.0, 2.5]))
    a = InverseKinematics(robot).solve(target.translation, target.rotation, seed=5)
    b = InverseKinematics(robot).solve(target.translation, target.rotation, seed=5)
    np.testing.assert_array_equal(a.q, b.q)


@pytest.mark.parametrize(
    "position, rotation, fragment",
    [
        ([2.0, 0.0, 0.3], "down", "unreachable for iiwa14+peg45 (2.001 m from the shoulder, reach 1.046 m)"),
        # Within the reach sphere, but tool-down under the base needs J2/J4 beyond their limits.
        ([0.0, 0.0, -0.3], "down", "unreachable for iiwa14+peg45 within its joint limits"),
    ],
)
def test_unreachable_raises(ik, position, rotation, fragment):
    with pytest.raises(BtmgError) as info:
        ik.solve(position, rotation)
    assert fragment in str(info.value)


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"position": [0.5, 0.0]}, "position: expected 3 finite values (m)"),
        ({"position": [0.5, np.inf, 0.2]}, "position: expected 3 finite values (m), got NaN or inf"),
        ({"position": [0.5, 0.0, 0.2], "rotation": "up"}, "rotation: expected 'down' or a 3x3 rotation matrix"),
        (
            {"position": [0.5, 0.0, 0.2], "rotation": np.ones((3, 3))},
            "rotation: expected a 3x3 rotation matrix (orthonormal",
        ),
        ({"position": [0.5, 0.0, 0.2], "q0": np.zeros(3)}, "q0: expected 7 finite values (rad)"),
    ],
)
def test_bad_ik_input(ik, kwargs, fragment):
    with pytest.raises(BtmgError) as info:
        ik.solve(**kwargs)
    assert fragment in str(info.value)


def test_bad_ik_settings(robot):
    with pytest.raises(BtmgError, match="posture: expected 7 finite values"):
        InverseKinematics(robot, posture=[0.0] * 5)
    with pytest.raises(BtmgError, match="tolerance: expected a positive number"):
        InverseKinematics(robot, tolerance=-1.0)
