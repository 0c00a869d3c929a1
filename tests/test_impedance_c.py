"""The impedance law as generated C (`SimConfig.impedance_code = "c"`): the same torques as the
NumPy law to 1e-10 N*m, step by step and through whole Drake episodes, on both robots."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from benchmarks.sim import reach_and_hold
from btmg_oc.errors import BtmgError
from btmg_oc.mg import codegen
from btmg_oc.mg.impedance import CartesianImpedanceController, ImpedanceGains
from btmg_oc.mg.impedance_c import CompiledImpedanceController, ImpedanceLibrary
from btmg_oc.robot.model import load_robot
from btmg_oc.robot.symbolic import gravity_function
from btmg_oc.sim.config import SimConfig
from btmg_oc.sim.episode import EpisodeRunner
from btmg_oc.sim.scene import Scene

pytestmark = pytest.mark.skipif(codegen.find_compiler() is None, reason="no C compiler")


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("BTMG_OC_CACHE", str(tmp_path / "cache"))


@pytest.mark.parametrize("name", ["iiwa14", "panda"])
def test_symbolic_gravity_is_pinocchios(name):
    robot = load_robot(name, "peg45")
    gravity = gravity_function(robot)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = robot.random_configuration(rng)
        np.testing.assert_allclose(np.asarray(gravity(q)).ravel(), robot.gravity(q), rtol=0, atol=1e-11)


@pytest.mark.parametrize("name", ["iiwa14", "panda"])
def test_the_c_law_gives_the_numpy_laws_torques(name):
    """A random walk of joint states and set points, with the rate limit, the torque limits,
    set-point velocities given or not, a rotation error near pi (the NumPy law's log3 then)
    and the damping refresh every 10 calls."""
    robot = load_robot(name, "peg45")
    library = ImpedanceLibrary.build(robot)
    gains = ImpedanceGains(max_torque_rate=200.0, torque_scale=0.5)
    numpy_law = CartesianImpedanceController(robot, gains, posture=robot.ready_posture)
    c_law = CompiledImpedanceController(robot, library, gains, posture=robot.ready_posture)
    rng = np.random.default_rng(7)
    q = robot.ready_posture.copy()
    clipped = 0
    for k in range(300):
        q = q + rng.normal(0.0, 0.01, robot.nq)
        v = rng.normal(0.0, 0.5, robot.nq)
        tcp = robot.frame_pose(q, "tcp")
        turn = np.array([0.0, 0.0, np.pi - 0.002]) if k % 50 == 25 else rng.normal(0.0, 0.3, 3)
        rotation = tcp.rotation @ pin.exp3(turn)
        position = tcp.translation + rng.normal(0.0, 0.05, 3)
        velocity = None if k % 3 == 0 else rng.normal(0.0, 0.1, 3)
        angular = None if k % 4 == 0 else rng.normal(0.0, 0.1, 3)
        dt = None if k % 7 == 0 else 0.004
        expected = numpy_law.torque(q, v, position, rotation, velocity, angular, dt)
        got = c_law.torque(q, v, position, rotation, velocity, angular, dt)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-10, err_msg=f"call {k}")
        clipped += int(np.any(np.abs(expected) >= numpy_law._tau_max - 1e-12))
    assert clipped > 0  # the torque limits were reached, and agree
    numpy_law.reset()
    c_law.reset()
    np.testing.assert_allclose(
        c_law.torque(q, v, position, rotation), numpy_law.torque(q, v, position, rotation), rtol=0, atol=1e-10
    )


def test_an_episode_with_the_c_law_follows_the_numpy_laws_trace():
    scene = Scene()
    numpy_runner = EpisodeRunner(scene, SimConfig())
    c_runner = EpisodeRunner(scene, SimConfig(impedance_code="c"))
    for controller in ("stepped", "system"):
        if controller == "system":
            c_runner = EpisodeRunner(scene, SimConfig(impedance_code="c"), controller="system")
        a = numpy_runner.run(reach_and_hold(), duration=3.0)
        b = c_runner.run(reach_and_hold(), duration=3.0)
        assert a.trace.q.shape == b.trace.q.shape
        np.testing.assert_allclose(b.trace.q, a.trace.q, rtol=0, atol=1e-9)
        assert np.abs(b.trace.q[-1] - b.trace.q[0]).max() > 0.1  # the arm moved


def test_a_compiled_law_is_reused_and_needs_no_compiler_then(monkeypatch):
    robot = load_robot("iiwa14", "peg45")
    first = ImpedanceLibrary.build(robot)
    stamp = first.path.stat().st_mtime_ns
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    again = ImpedanceLibrary.build(robot)
    assert again == first and again.path.stat().st_mtime_ns == stamp


def test_bad_input_names_the_field(monkeypatch, tmp_path):
    with pytest.raises(BtmgError, match=r"SimConfig.impedance_code: expected one of \('numpy', 'c'\), got 'C'"):
        SimConfig(impedance_code="C")
    monkeypatch.setenv("BTMG_OC_CACHE", str(tmp_path / "empty"))
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    with pytest.raises(BtmgError, match="SimConfig.impedance_code: needs a C compiler"):
        EpisodeRunner(Scene(), SimConfig(impedance_code="c"))
    EpisodeRunner(Scene(), replace(SimConfig(), impedance_code="numpy"))  # the default needs none
