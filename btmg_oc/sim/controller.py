"""The BTMG controller: the tree, the motion generator and the impedance law, one control step
at a time, and the same as a Drake system with named ports.

`ControlLaw.step(t, q, v)` is the whole controller for one control period: it measures the
state (with the configured sensing noise), ticks the tree every `SimConfig.control_steps_per_tick`
steps, advances the set point with Ruckig and returns the impedance torques (with the
configured actuation delay). `BtmgController` wraps a law as a Drake `LeafSystem`: input port
`robot_state` ([q; v], rad, rad/s), output port `joint_torque` (N*m) held in discrete state
and updated once per control period, a zero-order hold: exactly what `EpisodeRunner`'s
stepping loop does without a Python event per period (the tests check that both give the same
trajectory). The episode's law (its tree, noise generator and delay queue) is abstract state
of the system's context, not of the system: the system itself holds no episode.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pinocchio as pin
from py_trees.common import Status
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.mg.impedance import CartesianImpedanceController
from btmg_oc.mg.impedance_c import CompiledImpedanceController, ImpedanceLibrary
from btmg_oc.mg.ocp import OcpPlanner, PlannedMotionGenerator
from btmg_oc.mg.trajectory import CartesianMotionGenerator, SetPoint
from btmg_oc.planning import PlanOutcome, PlanRequest
from btmg_oc.robot.model import Robot
from btmg_oc.sim.config import SimConfig


class ControlLaw:
    """One episode's controller. Also the tree's `MotionInterface`: the TCP as measured.

    Parameters
    ----------
    robot, config: the robot and the simulation settings (periods, gains, limits, noise).
    tree: the behavior tree; its motion interface is set to this law.
    posture: the impedance law's null-space posture (rad).
    seed: drives the sensing noise.
    planner: an optimal-control planner (`btmg_oc.mg.ocp`) for `PlanMoveTo` nodes; None: the
        tree's plan requests fail with a message saying so.
    impedance_library: the compiled law where `config.impedance_code` is "c" (built here
        when None; an `EpisodeRunner` builds one for all its episodes).
    """

    def __init__(
        self,
        robot: Robot,
        config: SimConfig,
        tree: BehaviorTree,
        posture: np.ndarray,
        seed: int = 0,
        planner: OcpPlanner | None = None,
        impedance_library: ImpedanceLibrary | None = None,
    ) -> None:
        self.robot = robot
        self.config = config
        self.tree = tree
        tree.motion = self
        self.generator = CartesianMotionGenerator(config.control_period, config.limits)
        if planner is not None:  # plans of PlanMoveTo nodes, with Ruckig between them
            self.generator = PlannedMotionGenerator(planner, self.generator)
        self.plan_failures: list[str] = []  # why plans failed, for the episode's detail
        if config.impedance_code == "c":
            library = impedance_library or ImpedanceLibrary.build(robot)
            self.impedance = CompiledImpedanceController(robot, library, config.gains, posture=posture)
        else:
            self.impedance = CartesianImpedanceController(robot, config.gains, posture=posture)
        self.rng = np.random.default_rng(seed)
        self.steps = 0
        self.status = Status.INVALID
        self.finish_time: float | None = None
        self.active_node: str | None = None
        self.setpoint: SetPoint | None = None
        self._q = np.zeros(robot.nq)
        self._v = np.zeros(robot.nq)
        self._data = robot.create_data()
        self._pending: deque[np.ndarray] = deque()
        # Settings read at every call, looked up once.
        self._nq = robot.nq
        self._period = config.control_period
        self._per_tick = config.control_steps_per_tick
        self._position_noise = config.position_noise
        self._velocity_noise = config.velocity_noise
        self._delay = config.actuation_delay

    # -- MotionInterface -------------------------------------------------------------
    def tcp_position(self) -> np.ndarray:
        return self._tcp().translation.copy()

    def tcp_rotation(self) -> np.ndarray:
        return self._tcp().rotation.copy()

    def set_target(self, position: np.ndarray, rotation: np.ndarray | None) -> None:
        self.generator.set_target(position, rotation)

    # -- joint state (btmg_oc.bt.blackboard_io.JointStateSource) -----------------------
    def joint_positions(self) -> np.ndarray:
        """The measured joint positions (rad), sensing noise included."""
        return self._q.copy()

    def joint_velocities(self) -> np.ndarray:
        """The measured joint velocities (rad/s), sensing noise included."""
        return self._v.copy()

    # -- PlanningInterface (btmg_oc.planning) --------------------------------------
    def plan_motion(self, request: PlanRequest) -> PlanOutcome:
        if isinstance(self.generator, PlannedMotionGenerator):
            outcome = self.generator.plan(self._q, self._v, request)
        else:
            outcome = PlanOutcome(False, "this episode has no optimal-control planner (EpisodeRunner(planner=...))")
        if not outcome.success:
            self.plan_failures.append(f"{request.label or 'plan'} at t = {self.tree.now:.3f} s: {outcome.reason}")
        return outcome

    def plan_active(self) -> bool:
        return isinstance(self.generator, PlannedMotionGenerator) and self.generator.active

    def _tcp(self) -> pin.SE3:
        pin.forwardKinematics(self.robot.model, self._data, self._q)
        return pin.updateFramePlacement(self.robot.model, self._data, self.robot.tcp_frame_id)

    # -- control ---------------------------------------------------------------------
    def step(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Joint torques (N*m) to apply over [t, t + control_period) given the state at t.

        The tree is ticked at its own period (every `SimConfig.control_steps_per_tick` calls);
        the calls between ticks only advance the set point and the impedance law."""
        if self._position_noise > 0:
            q = q + self.rng.normal(0.0, self._position_noise, self._nq)
        if self._velocity_noise > 0:
            v = v + self.rng.normal(0.0, self._velocity_noise, self._nq)
        self._q = q
        self._v = v
        if self.steps == 0:
            tcp = self._tcp()
            self.generator.reset(tcp.translation, tcp.rotation)
            self.status = Status.RUNNING
        if self.status == Status.RUNNING and self.steps % self._per_tick == 0:
            self.status = self.tree.tick(now=t)
            self.active_node = self.tree.active_node
            if self.status == Status.SUCCESS:
                self.finish_time = t
        self.steps += 1
        sp = self.generator.step()
        self.setpoint = sp
        tau = self.impedance.torque(q, v, sp.position, sp.rotation, sp.velocity, sp.angular_velocity, self._period)
        if self._delay > 0:
            self._pending.append(tau)
            if len(self._pending) > self._delay:
                return self._pending.popleft()
            return pin.computeGeneralizedGravity(self.robot.model, self._data, q)
        return tau


class BtmgController(LeafSystem):
    """A `ControlLaw` as a Drake system: `robot_state` in, `joint_torque` out (see module doc)."""

    def __init__(self, robot: Robot, config: SimConfig) -> None:
        super().__init__()
        self._nq = robot.nq
        self._state_port = self.DeclareVectorInputPort("robot_state", BasicVector(2 * robot.nq))
        self._tau_state = self.DeclareDiscreteState(robot.nq)
        self.DeclareStateOutputPort("joint_torque", self._tau_state)
        # The plant steps at t_k and reads the torque held then. Updating just before t_k (the
        # discrete plant's state is already x_k there) makes that torque the one computed from
        # x_k, as in the stepped loop; the initialization event provides the torque at t = 0.
        self._period = config.control_period
        self._eps = 1e-9 * config.control_period
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclarePeriodicDiscreteUpdateEvent(config.control_period, config.control_period - self._eps, self._update)
        self._law_index = self.DeclareAbstractState(AbstractValue.Make(None))  # None: no episode

    def law(self, context) -> ControlLaw | None:
        """The law of the episode in `context` (this system's context), None between episodes."""
        return context.get_abstract_state(self._law_index).get_value()

    def set_law(self, context, law: ControlLaw | None) -> None:
        """Run `law` from the next simulation of `context` on (one per episode); None ends it."""
        context.get_mutable_abstract_state(self._law_index).set_value(law)

    def _update(self, context, discrete_state) -> None:
        law = self.law(context)
        if law is None:
            raise RuntimeError("BtmgController: set_law(context, law) before simulating")
        x = self._state_port.Eval(context)
        t = round((context.get_time() + self._eps) / self._period) * self._period
        tau = law.step(t, x[: self._nq], x[self._nq :])
        discrete_state.get_mutable_vector(self._tau_state).SetFromVector(tau)
