"""Episodes: (tree, scene, duration, config, seed) -> EpisodeResult, simulated in Drake.

`EpisodeRunner` builds the diagram of a scene once (plant, scene graph, and a Meshcat
visualizer when asked) and runs any number of episodes on it, each from the scene's initial
state. The controller runs in one of two equivalent ways: "stepped" (default) calls the
`ControlLaw` once per control period and holds its torque on the plant's actuation port while
Drake advances; "system" wires a `BtmgController` into the diagram, the Drake-native form,
which is slightly slower in pydrake (a Python event per period; the figures are in
benchmarks/README.md). Both apply torque k, computed from the state at t_k = k *
control_period, over [t_k, t_k+1), and give the same trajectory (tested). An episode ends when
the tree succeeds or fails, when the simulation diverges (NaN, runaway joint velocities, deep
penetration) or reaches a joint limit, or at the time limit; it never raises out of `run` for
a physical failure, it reports it. A diverged state also ends the episode when something
downstream of it raises first (the tree reading a NaN TCP, the impedance law's linear
algebra, Drake refusing a NaN torque, a contact solver that did not converge); an exception
raised from a healthy, finite state is a genuine error and propagates.

pydrake and the controller are imported when a runner is built, so that the result types
(`Trace`, `EpisodeResult`) cost nothing to import (the CLI's task description needs them).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from py_trees.common import Status

from btmg_oc.errors import BtmgError
from btmg_oc.files import atomic_write_text
from btmg_oc.mg.impedance_c import ImpedanceLibrary
from btmg_oc.mg.ocp import OcpPlanner
from btmg_oc.robot.description import tool_links
from btmg_oc.sim.config import SimConfig
from btmg_oc.sim.recording import bounding_radius, compact_html, workspace_camera
from btmg_oc.sim.scene import Scene, add_scene_objects, apply_collision_filters, initial_body_pose

if TYPE_CHECKING:
    from pydrake.geometry import Meshcat

    from btmg_oc.bt.tree import BehaviorTree
    from btmg_oc.robot.model import Robot
    from btmg_oc.sim.controller import ControlLaw

FAILURE_REASONS = ("time-out", "diverged", "joint limit", "tree failure")
CONTROLLER_MODES = ("stepped", "system")


@dataclass(frozen=True)
class StartClearance:
    """The robot's closest approach to the rest of its scene at the start pose: `distance`
    (m, signed: negative is a penetration depth), between the robot's body `robot_body` and
    the scene item `other` (a prop or free body by its scene name)."""

    distance: float
    robot_body: str
    other: str

    @property
    def in_collision(self) -> bool:
        return self.distance < 0.0

    def describe(self) -> str:
        if self.in_collision:
            return f"{self.robot_body} starts {1e3 * -self.distance:.1f} mm inside {self.other}"
        return f"{self.robot_body} starts {1e3 * self.distance:.1f} mm from {self.other}"


@dataclass(frozen=True)
class Trace:
    """Samples at the tree period, index 0 at t = 0. Frames `world`; SI units.

    object_poses[name]: (N, 7) position (m) and quaternion (w, x, y, z);
    contact_forces[name]: (N, 3) net contact force on that body (N), when recorded.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tcp_position: np.ndarray
    tcp_rotation: np.ndarray
    setpoint_position: np.ndarray
    tree_status: tuple[str, ...]
    active_node: tuple[str | None, ...]
    object_poses: dict[str, np.ndarray]
    contact_forces: dict[str, np.ndarray] | None


@dataclass(frozen=True)
class EpisodeResult:
    """What happened in one episode."""

    success: bool
    finish_time: float | None  # s, when the tree succeeded; None otherwise
    failure_reason: str | None  # one of FAILURE_REASONS, None on success
    detail: str  # a sentence on how the episode ended
    duration: float  # s simulated
    wall_time: float  # s
    trace: Trace


class EpisodeRunner:
    """Runs episodes of one scene; the Drake diagram is built once per runner.

    Parameters
    ----------
    scene: what is physically present. config: simulation and control settings.
    meshcat: a Meshcat instance to draw into (live view and recordings); None builds no
        visualizer (fastest).
    controller: "stepped" or "system" (see the module docstring).
    planner: an optimal-control planner (`btmg_oc.mg.ocp.OcpPlanner`) for the trees'
        `PlanMoveTo` nodes; its solver cache is shared by every episode of the runner.
    """

    def __init__(
        self,
        scene: Scene,
        config: SimConfig | None = None,
        meshcat: Meshcat | None = None,
        controller: str = "stepped",
        planner: OcpPlanner | None = None,
    ) -> None:
        if controller not in CONTROLLER_MODES:
            raise BtmgError(f"controller: expected one of {CONTROLLER_MODES}, got {controller!r}")
        self.controller_mode = controller
        self.scene = scene
        self.config = config or SimConfig()
        self.meshcat = meshcat
        self.planner = planner
        from btmg_oc.robot.model import load_robot

        self.robot: Robot = load_robot(scene.robot, scene.tool, scene.base_position, scene.base_rpy)
        if len(scene.q0) != self.robot.nq:
            raise BtmgError(f"scene.q0: expected {self.robot.nq} joint positions (rad), got {len(scene.q0)}")
        if not self.robot.limits.contains(np.asarray(scene.q0)):
            raise BtmgError("scene.q0: expected joint positions within the robot's limits")
        # The compiled law, for every episode of this runner (a C compiler needed: checked here).
        self._impedance_library = ImpedanceLibrary.build(self.robot) if self.config.impedance_code == "c" else None
        self._build()

    def _build(self) -> None:
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role
        from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
        from pydrake.systems.analysis import Simulator
        from pydrake.systems.framework import DiagramBuilder

        from btmg_oc.sim.controller import BtmgController
        from btmg_oc.sim.plant import add_robot

        cfg = self.config
        builder = DiagramBuilder()
        plant_config = MultibodyPlantConfig(
            time_step=cfg.time_step,
            contact_model=cfg.contact_model,
            discrete_contact_approximation=cfg.contact_approximation,
        )
        plant, scene_graph = AddMultibodyPlant(plant_config, builder)
        robot_instance = add_robot(plant, self.robot.description)
        if cfg.joint_damping is not None:
            for index in plant.GetJointIndices(robot_instance):
                joint = plant.get_mutable_joint(index)
                if joint.num_velocities() == 1:
                    joint.set_default_damping_vector([cfg.joint_damping])
        hydro = cfg.contact_model != "point"
        supports = not hydro and cfg.support_spheres
        handles = add_scene_objects(plant, self.scene, hydroelastic=hydro, supports=supports)
        self._bodies = handles.bodies
        plant.Finalize()
        apply_collision_filters(plant, scene_graph, robot_instance, handles, supports=supports)
        controller = None
        if self.controller_mode == "system":
            controller = builder.AddSystem(BtmgController(self.robot, cfg))
            controller.set_name("btmg_controller")
            builder.Connect(plant.get_state_output_port(robot_instance), controller.GetInputPort("robot_state"))
            builder.Connect(controller.GetOutputPort("joint_torque"), plant.get_actuation_input_port(robot_instance))
        self._visualizer = None
        if self.meshcat is not None:
            params = MeshcatVisualizerParams(role=Role.kIllustration, publish_period=1.0 / 30.0)
            self._visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, self.meshcat, params)
        self._diagram = builder.Build()
        self._plant, self._scene_graph, self._controller = plant, scene_graph, controller
        self._robot_instance = robot_instance
        self._simulator = Simulator(self._diagram)
        root = self._simulator.get_mutable_context()
        plant_context = plant.GetMyMutableContextFromRoot(root)
        plant.SetPositions(plant_context, robot_instance, np.asarray(self.scene.q0, dtype=float))
        for spec in self.scene.bodies:
            plant.SetFreeBodyPose(plant_context, self._bodies[spec.name], initial_body_pose(spec))
        self._initial_context = root.Clone()
        if self.meshcat is not None:
            self.meshcat.SetCameraPose(*workspace_camera(self._frame_points(plant_context)))
        self._tcp_frame = plant.GetFrameByName("tcp", robot_instance)
        self._handles = PlantHandles(
            plant,
            scene_graph,
            self._tcp_frame,
            dict(self._bodies),
            frozenset(
                plant.GetBodyByName(n, robot_instance).index()
                for n in tool_links(self.scene.tool)
                if plant.HasBodyNamed(n, robot_instance)
            ),
        )
        self._contact_check = bool(self.scene.props or self.scene.bodies)
        # The thresholds of `_check`, computed once.
        lim = self.robot.limits
        self._max_velocity = cfg.velocity_factor * lim.velocity
        self._low_q = lim.lower + cfg.joint_limit_margin
        self._high_q = lim.upper - cfg.joint_limit_margin

    def _frame_points(self, plant_context) -> np.ndarray:
        """Points (m, `world`) a recording's camera frames: the robot's link origins at its
        start pose, and the corners of cubes around the props and free bodies that hold them."""
        plant = self._plant
        robot_bodies = plant.GetBodyIndices(self._robot_instance)
        points = [plant.EvalBodyPoseInWorld(plant_context, plant.get_body(i)).translation() for i in robot_bodies]
        for item in (*self.scene.props, *self.scene.bodies):
            corners = bounding_radius(item.shape) * np.array(np.meshgrid(*([[-1.0, 1.0]] * 3))).reshape(3, -1).T
            points.extend(np.asarray(item.position, dtype=float) + corners)
        return np.asarray(points)

    @property
    def plant(self):
        return self._plant

    def _pair_names(self, inspector, id_a, id_b) -> tuple[str, str] | None:
        """(robot body, other item) of a geometry pair with exactly one side on the robot;
        None for any other pair."""
        names = []
        for geometry in (id_a, id_b):
            body = self._plant.GetBodyFromFrameId(inspector.GetFrameId(geometry))
            on_robot = body.model_instance() == self._robot_instance
            # A prop is welded to the world body: its geometry carries the scene's name.
            names.append((on_robot, body.name() if on_robot else inspector.GetName(geometry).split("::")[-1]))
        (robot_a, name_a), (robot_b, name_b) = names
        if robot_a == robot_b:
            return None
        return (name_a, name_b) if robot_a else (name_b, name_a)

    def start_clearance(self, q0: np.ndarray | None = None) -> StartClearance | None:
        """How close the robot, at `q0` (rad; None: the scene's start joints), comes to the
        props and free bodies of its scene, by Drake's signed distances over the collision
        geometry (the pairs an episode can touch); None when the scene holds nothing the
        robot can touch. Nothing is simulated."""
        context = self._initial_context.Clone()
        plant_context = self._plant.GetMyMutableContextFromRoot(context)
        if q0 is not None:
            self._plant.SetPositions(plant_context, self._robot_instance, self.robot.check_q(q0, "q0"))
        query = self._plant.get_geometry_query_input_port().Eval(plant_context)
        inspector = query.inspector()
        best: StartClearance | None = None
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(np.inf):
            names = self._pair_names(inspector, pair.id_A, pair.id_B)
            if names is not None and (best is None or pair.distance < best.distance):
                best = StartClearance(float(pair.distance), *names)
        return best

    def run(
        self,
        tree: BehaviorTree,
        duration: float = 12.0,
        seed: int = 0,
        record: str | Path | None = None,
        realtime: bool = False,
        q0: np.ndarray | None = None,
        body_positions: Mapping[str, Sequence[float]] | None = None,
    ) -> EpisodeResult:
        """Run one episode of `tree` for at most `duration` s of simulated time.

        `seed` drives the sensing noise; `record` writes a self-contained Meshcat HTML
        recording there (needs a runner built with a Meshcat); `realtime` paces the
        simulation at wall-clock speed for a live view. `q0` (rad) starts the robot there
        instead of at `scene.q0` (and is the impedance law's posture, as `scene.q0` is
        otherwise); `body_positions` {name: (x, y, z) m} moves free bodies' initial positions
        (orientation as in the scene): per-episode start randomisation on one built diagram.
        """
        if not (np.isfinite(duration) and duration > 0):
            raise BtmgError(f"duration: expected a positive number of seconds, got {duration!r}")
        if record is not None and self._visualizer is None:
            raise BtmgError("record: this runner has no Meshcat; build it with EpisodeRunner(..., meshcat=Meshcat())")
        from btmg_oc.sim.controller import ControlLaw

        start = self._start_overrides(q0, body_positions)
        posture = np.asarray(self.scene.q0 if q0 is None else start[0], dtype=float)
        law = ControlLaw(
            self.robot,
            self.config,
            tree,
            posture=posture,
            seed=seed,
            planner=self.planner,
            impedance_library=self._impedance_library,
        )
        root = self._reset(start, record is not None, realtime)
        wall0 = time.perf_counter()
        try:
            reason, detail, recorder = self._advance(law, root, duration)
        finally:
            if self._controller is not None:  # the context keeps no finished episode
                self._controller.set_law(self._controller.GetMyMutableContextFromRoot(root), None)
        wall = time.perf_counter() - wall0
        if record is not None:
            self._write_recording(Path(record))
        return EpisodeResult(
            success=reason is None,
            finish_time=law.finish_time if reason is None else None,
            failure_reason=reason,
            detail=detail,
            duration=float(root.get_time()),
            wall_time=wall,
            trace=recorder.trace(),
        )

    def _reset(self, start: tuple[np.ndarray | None, dict], recording: bool, realtime: bool):
        """The simulator's context back at the initial state, with the episode's start
        overrides applied and the recording (if any) begun; returns the root context."""
        sim = self._simulator
        root = sim.get_mutable_context()
        root.SetTimeStateAndParametersFrom(self._initial_context)
        q0, bodies = start
        if q0 is not None or bodies:
            start_context = self._plant.GetMyMutableContextFromRoot(root)
            if q0 is not None:
                self._plant.SetPositions(start_context, self._robot_instance, q0)
            for body, pose in bodies.items():
                self._plant.SetFreeBodyPose(start_context, body, pose)
        sim.set_target_realtime_rate(1.0 if realtime else 0.0)
        if self._visualizer is not None:
            self._visualizer.DeleteRecording()
            if recording:
                self._visualizer.StartRecording(set_transforms_while_recording=realtime)
        return root

    def _advance(self, law: ControlLaw, root, duration: float) -> tuple[str | None, str, _TraceRecorder]:
        """Simulate tick by tick until the tree ends, the episode fails or `duration` (s)
        passes: (failure reason or None on success, detail, the recorded trace)."""
        sim, cfg = self._simulator, self.config
        plant, instance = self._plant, self._robot_instance
        plant_context = plant.GetMyMutableContextFromRoot(root)
        stepped = self._controller is None
        if stepped:
            actuation = plant.get_actuation_input_port(instance).FixValue(plant_context, np.zeros(self.robot.nq))
        else:
            self._controller.set_law(self._controller.GetMyMutableContextFromRoot(root), law)
        sim.Initialize()
        recorder = _TraceRecorder(self._handles, record_contacts=cfg.record_contacts)
        nq = self.robot.nq
        period = cfg.control_period
        get_state = plant.GetPositionsAndVelocities
        x = None  # the robot's [q; v] last read by the stepped law

        def control(step: int) -> None:
            nonlocal x
            x = get_state(plant_context, instance)
            # GetMutableData marks the input as changed for Drake's caches.
            actuation.GetMutableData().get_mutable_value().SetFromVector(law.step(step * period, x[:nq], x[nq:]))

        def robot_state() -> tuple[np.ndarray, np.ndarray]:
            # The stepped law has just read the state at this time; the system mode reads it.
            y = x if stepped else get_state(plant_context, instance)
            return y[:nq], y[nq:]

        if stepped:
            control(0)
        recorder.sample(0.0, plant_context, law, *robot_state())
        per_tick = cfg.control_steps_per_tick
        n_steps = int(np.ceil(duration / period - 1e-9))
        for k in range(1, int(np.ceil(n_steps / per_tick)) + 1):
            last = min(k * per_tick, n_steps)
            try:
                if stepped:
                    for step in range((k - 1) * per_tick + 1, last + 1):
                        sim.AdvanceTo(step * period)
                        control(step)
                else:
                    sim.AdvanceTo(last * period)
            except Exception as exc:  # diverged, or a genuine error that is raised again
                problem = self._divergence(exc, plant_context)
                if problem is None:
                    raise
                return (*problem, recorder)
            q, v = robot_state()
            recorder.sample(last * period, plant_context, law, q, v)
            problem = self._check(plant_context, q, v)
            if problem is not None:
                return (*problem, recorder)
            if law.status == Status.SUCCESS:
                return None, f"the tree succeeded at t = {law.finish_time:.3f} s", recorder
            if law.status == Status.FAILURE:
                return (
                    "tree failure",
                    f"the tree failed at t = {root.get_time():.3f} s (last active node: {law.active_node})"
                    + "".join(f"; {why}" for why in law.plan_failures),
                    recorder,
                )
        return "time-out", f"the tree was still running at the time limit ({duration:g} s)", recorder

    def _write_recording(self, path: Path) -> None:
        self._visualizer.StopRecording()
        self._visualizer.PublishRecording()
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, compact_html(self.meshcat.StaticHtml()))

    def _start_overrides(self, q0, body_positions) -> tuple[np.ndarray | None, dict]:
        """Checked per-episode start overrides: (q0 or None, {body: RigidTransform})."""
        q = None
        if q0 is not None:
            q = np.asarray(q0, dtype=float).reshape(-1)
            if q.size != self.robot.nq or not np.all(np.isfinite(q)):
                raise BtmgError(f"q0: expected {self.robot.nq} finite joint positions (rad), got {q0!r}")
            if not self.robot.limits.contains(q):
                raise BtmgError("q0: expected joint positions within the robot's limits")
        poses = {}
        specs = {spec.name: spec for spec in self.scene.bodies}
        for name, position in (body_positions or {}).items():
            if name not in specs:
                raise BtmgError(f"body_positions: unknown free body {name!r}; expected some of {sorted(specs)}")
            p = np.asarray(position, dtype=float).reshape(-1)
            if p.size != 3 or not np.all(np.isfinite(p)):
                raise BtmgError(f"body_positions[{name!r}]: expected 3 finite numbers (m), got {position!r}")
            poses[self._bodies[name]] = initial_body_pose(replace(specs[name], position=tuple(p)))
        return q, poses

    def run_open_loop(self, duration: float, torque: np.ndarray | None = None) -> float:
        """Step the plant alone for `duration` s from the scene's initial state and return the
        wall time (s): the baseline that the controller's overhead is measured against.

        `torque` (N*m): None holds the gravity torques at `scene.q0`; an (nq,) array holds that
        torque; an (N, nq) array applies row k over [k, k + 1) control periods (the last row
        held after N periods), so the torques an episode applied replay its motion without
        the controller. Stepped runners only (a "system" runner's controller is part of the
        diagram)."""
        if self._controller is not None:
            raise BtmgError("run_open_loop: needs a runner built with controller='stepped'")
        nq = self.robot.nq
        tau = self.robot.gravity(np.asarray(self.scene.q0)) if torque is None else np.asarray(torque, dtype=float)
        if tau.ndim == 1:
            tau = tau.reshape(1, -1)
        if tau.ndim != 2 or tau.shape[1] != nq or tau.shape[0] < 1:
            raise BtmgError(f"torque: expected ({nq},) or (N, {nq}) joint torques (N*m), got shape {tau.shape}")
        sim = self._simulator
        root = sim.get_mutable_context()
        root.SetTimeStateAndParametersFrom(self._initial_context)
        plant_context = self._plant.GetMyMutableContextFromRoot(root)
        port = self._plant.get_actuation_input_port(self._robot_instance).FixValue(plant_context, tau[0])
        period = self.config.control_period
        wall0 = time.perf_counter()
        sim.Initialize()
        for k in range(1, tau.shape[0]):
            if k * period >= duration - 1e-12:
                break
            sim.AdvanceTo(k * period)
            port.GetMutableData().get_mutable_value().SetFromVector(tau[k])
        sim.AdvanceTo(duration)
        return time.perf_counter() - wall0

    def _divergence(self, exc: Exception, plant_context) -> tuple[str, str] | None:
        """("diverged", detail) when `exc`, raised while stepping, comes from a diverged
        simulation; None when it is a genuine error, to be raised.

        Diverged: the plant's state is NaN or inf (whatever raised, the tree reading the TCP,
        the impedance law's linear algebra or Drake refusing a NaN torque, only followed it), or
        Drake itself failed (a RuntimeError: a contact solver that did not converge, a NaN on
        an input port). Only the exceptional path reads the state here, so a normal episode
        computes exactly what it did without this check.
        """
        t = plant_context.get_time()
        text = str(exc).strip()
        message = f"{type(exc).__name__}: {text.splitlines()[0] if text else '(no message)'}"
        x = self._plant.GetPositionsAndVelocities(plant_context)
        if not np.all(np.isfinite(x)):
            return "diverged", f"the state became NaN or inf by t = {t:.3f} s, and stepping on from it raised {message}"
        if isinstance(exc, RuntimeError):  # Drake's own failure
            return "diverged", f"Drake stopped at t = {t:.3f} s: {text.splitlines()[0] if text else message}"
        return None

    def _check(self, plant_context, q: np.ndarray, v: np.ndarray) -> tuple[str, str] | None:
        """Why the episode must end at this state (the robot's `q` rad, `v` rad/s), or None."""
        cfg = self.config
        x = self._plant.GetPositionsAndVelocities(plant_context)
        t = plant_context.get_time()
        if not np.all(np.isfinite(x)):
            return "diverged", f"the state became NaN or inf at t = {t:.3f} s"
        over = np.abs(v) > self._max_velocity
        if np.any(over):
            j = int(np.argmax(over))
            return "diverged", f"joint {j + 1} ran away at t = {t:.3f} s ({v[j]:.2f} rad/s)"
        at_limit = (q < self._low_q) | (q > self._high_q)
        if np.any(at_limit):
            j = int(np.argmax(at_limit))
            return "joint limit", f"joint {j + 1} reached its limit at t = {t:.3f} s ({np.degrees(q[j]):.1f} deg)"
        if self._contact_check:
            query = self._plant.get_geometry_query_input_port().Eval(plant_context)
            pairs = query.ComputePointPairPenetration()
            deepest = max(pairs, key=lambda p: p.depth, default=None)
            if deepest is not None and deepest.depth > cfg.max_penetration:
                names = self._pair_names(query.inspector(), deepest.id_A, deepest.id_B)
                what = "bodies" if names is None else f"the robot's {names[0]} and {names[1]}"
                return "diverged", f"{what} interpenetrated by {1e3 * deepest.depth:.1f} mm at t = {t:.3f} s"
        return None


@dataclass(frozen=True)
class PlantHandles:
    """What a trace is read from, in a built diagram: the plant and scene graph, the robot's
    `tcp` frame, the free bodies by name and the indices of the tool's bodies."""

    plant: object
    scene_graph: object
    tcp_frame: object
    bodies: Mapping[str, object]
    tool_bodies: frozenset


class _TraceRecorder:
    """Collects the trace at the tree period."""

    def __init__(self, handles: PlantHandles, record_contacts: bool) -> None:
        self.handles = handles
        self.record_contacts = record_contacts
        self.rows: dict[str, list] = {k: [] for k in ("t", "q", "v", "p", "R", "sp", "status", "node")}
        self.poses: dict[str, list] = {name: [] for name in handles.bodies}
        self.forces: dict[str, list] = {name: [] for name in (*handles.bodies, "tool")} if record_contacts else {}

    def sample(self, t: float, plant_context, law: ControlLaw, q: np.ndarray, v: np.ndarray) -> None:
        """One row at time `t` (s): the robot's `q` (rad) and `v` (rad/s), read by the caller."""
        h, plant = self.handles, self.handles.plant
        X = h.tcp_frame.CalcPoseInWorld(plant_context)
        rows = self.rows
        p = X.translation()
        rows["t"].append(t)
        rows["q"].append(q)
        rows["v"].append(v)
        rows["p"].append(p)
        rows["R"].append(X.rotation().matrix())
        sp = law.setpoint
        rows["sp"].append(p if sp is None else sp.position)
        rows["status"].append(law.status.name)
        rows["node"].append(law.active_node)
        for name, body in h.bodies.items():
            Xb = plant.EvalBodyPoseInWorld(plant_context, body)
            self.poses[name].append(np.concatenate((Xb.translation(), Xb.rotation().ToQuaternion().wxyz())))
        if self.record_contacts:
            self._sample_contacts(plant_context)

    def _sample_contacts(self, plant_context) -> None:
        h, plant = self.handles, self.handles.plant
        results = plant.get_contact_results_output_port().Eval(plant_context)
        totals = {name: np.zeros(3) for name in self.forces}
        index = {body.index(): name for name, body in h.bodies.items()}
        tool_bodies = h.tool_bodies
        inspector = h.scene_graph.model_inspector()

        def add(body_index, force):
            if body_index in index:
                totals[index[body_index]] += force
            if body_index in tool_bodies:
                totals["tool"] += force

        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            f = info.contact_force()  # on body B, world frame
            add(info.bodyB_index(), f)
            add(info.bodyA_index(), -f)
        for i in range(results.num_hydroelastic_contacts()):
            info = results.hydroelastic_contact_info(i)
            f = info.F_Ac_W().translational()  # on the body of geometry M
            surface = info.contact_surface()
            body_M = plant.GetBodyFromFrameId(inspector.GetFrameId(surface.id_M())).index()
            body_N = plant.GetBodyFromFrameId(inspector.GetFrameId(surface.id_N())).index()
            add(body_M, f)
            add(body_N, -f)
        for name in self.forces:
            self.forces[name].append(totals[name])

    def trace(self) -> Trace:
        rows = self.rows
        return Trace(
            t=np.asarray(rows["t"]),
            q=np.asarray(rows["q"]),
            v=np.asarray(rows["v"]),
            tcp_position=np.asarray(rows["p"]),
            tcp_rotation=np.asarray(rows["R"]),
            setpoint_position=np.asarray(rows["sp"]),
            tree_status=tuple(rows["status"]),
            active_node=tuple(rows["node"]),
            object_poses={k: np.asarray(v) for k, v in self.poses.items()},
            contact_forces={k: np.asarray(v) for k, v in self.forces.items()} if self.record_contacts else None,
        )
