"""`python -m benchmarks.sim_sweep [--quick] [--rows ROW ...]`: the time-step / control-rate /
contact sweep behind the table "Time step, control rate and contact: how they were chosen" in
docs/runtime.md. Prints Markdown tables.

For each setting (plant step, control period, joint damping, contact model; DEFAULT_ROWS):

- reach + hold: the arm, tool down, sent from the ready posture to each of 20 targets on a
  grid (REACH_TARGETS) and held there for REACH_DURATION s (one episode per target). A target
  is held stably when the episode runs to its time limit (no divergence, no joint limit) and
  every joint is slower than STABLE_SPEED over the last REACH_WINDOW s; otherwise the peak
  joint speed in that window and the joint are reported (a limit cycle).
- push: the contact test of tests/test_sim_episode.py (`test_peg_pushes_box_along_the_table`,
  imported and called on a runner of this setting, with its assertions) on the 2.5 kg box
  of benchmarks/sim.py (COM 3 cm off centre in +x and +y), pushed 7 cm left (y = +0.07) and
  6 cm right (y = -0.06) of centre: the box's final x and yaw, and whether the test's
  assertions hold (the first failing one is named).
- wall time of the 12 s push episode of benchmarks/sim.py (`push_and_hold`, stepped
  controller, no contact recording), median of 3 runs after a warm-up, and the process's CPU
  time for it (less sensitive to other work on a shared machine).

And, for the support spheres under point contact (and hydroelastic contact beside them):
the resting height of that box over REST_DURATION s with the robot held clear (body-frame z,
nominal 35.0 mm), a centred push of a box with its COM at its centre (y = 0: should not
turn), and the 7 cm off-centre push, with and without support spheres.

Joint damping and the support spheres are `SimConfig.joint_damping` and
`SimConfig.support_spheres`; `make_runner` checks both on the built plant.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
import traceback
from dataclasses import dataclass

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RollPitchYaw

from benchmarks.harness import machine
from benchmarks.sim import PUSH_SCENE, push_and_hold
from btmg_oc.bt.motion_nodes import MoveTo
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.sim.config import SimConfig
from btmg_oc.sim.episode import EpisodeRunner
from btmg_oc.sim.scene import Box, FreeBody, Scene
from tests.test_sim_episode import push_tree, test_peg_pushes_box_along_the_table, yaw_deg

HYDRO = "hydroelastic_with_fallback"
# 20 targets: x in 5 steps over the table, left and right, low and high; tool down.
REACH_TARGETS = tuple((x, y, z) for x in (0.40, 0.48, 0.56, 0.64, 0.72) for y in (-0.25, 0.25) for z in (0.08, 0.35))
REACH_DURATION = 8.0  # s per target episode
REACH_WINDOW = 2.0  # s, the last part of it in which the arm must be still
STABLE_SPEED = 0.05  # rad/s
PUSHES = ((0.07, -1), (-0.06, +1))  # (y of the push, expected turn sign), as in the contact test
REST_DURATION = 2.0  # s
CENTRED_BOX = Scene(bodies=(FreeBody("box", Box((0.15, 0.15, 0.07)), mass=2.5, position=(0.6, 0.0, 0.035)),))
BOX_Z = 0.035  # m, the box frame's height when resting exactly on the table


@dataclass(frozen=True)
class Setting:
    key: str  # for --rows
    label: str
    config: SimConfig
    damping: float | None = None  # N*m*s/rad for every joint; None: the URDF's (1.0)


# Joint damping 1.0 N*m*s/rad (the URDF's) unless stated; point contact unless stated; SAP.
DEFAULT_ROWS = (
    Setting("1/2", "1 ms plant / 2 ms control", SimConfig(time_step=0.001, control_period=0.002)),
    Setting("2/2", "2 ms / 2 ms", SimConfig(time_step=0.002, control_period=0.002)),
    Setting(
        "4/4-d0.5", "4 ms / 4 ms, joint damping 0.5", SimConfig(time_step=0.004, control_period=0.004), damping=0.5
    ),
    Setting("4/4", "**4 ms / 4 ms, joint damping 1.0** (default)", SimConfig()),
    Setting("2/4", "2 ms plant / 4 ms control", SimConfig(time_step=0.002, control_period=0.004)),
    Setting(
        "2/4-d0.5",
        "2 ms plant / 4 ms control, joint damping 0.5",
        SimConfig(time_step=0.002, control_period=0.004),
        damping=0.5,
    ),
    Setting(
        "hydro-2/2",
        "hydroelastic, SAP, 2 ms / 2 ms",
        SimConfig(time_step=0.002, control_period=0.002, contact_model=HYDRO),
    ),
)
SUPPORTS_KEY = "supports"  # --rows key of the support-sphere table
ROW_KEYS = tuple(r.key for r in DEFAULT_ROWS) + (SUPPORTS_KEY,)
SUPPORT_ROWS = (
    ("1 ms / 2 ms", SimConfig(time_step=0.001, control_period=0.002)),
    ("2 ms / 2 ms", SimConfig(time_step=0.002, control_period=0.002)),
    ("4 ms / 4 ms", SimConfig()),
)


# -- building runners -----------------------------------------------------------------------
def make_runner(scene: Scene, config: SimConfig, damping: float | None = None, supports: bool = True) -> EpisodeRunner:
    """An `EpisodeRunner` of `scene`, with every robot joint's damping set to `damping`
    (N*m*s/rad, None: the URDF's) and, under point contact, with or without support spheres."""
    runner = EpisodeRunner(scene, dataclasses.replace(config, joint_damping=damping, support_spheres=supports))
    plant = runner.plant
    if damping is not None:
        for i in plant.GetJointIndices():
            joint = plant.get_joint(i)
            if joint.num_velocities() == 1 and not np.allclose(joint.default_damping_vector(), damping):
                raise RuntimeError(f"joint {joint.name()}: damping {joint.default_damping_vector()} != {damping}")
    for spec in scene.bodies:
        n = len(plant.GetCollisionGeometriesForBody(plant.GetBodyByName(spec.name)))
        expect_one = (not supports) or config.contact_model != "point"
        if (n == 1) != expect_one:
            raise RuntimeError(f"body {spec.name}: {n} collision geometries, supports={supports}")
    return runner


# -- measurements ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ReachOutcome:
    target: tuple[float, float, float]
    stable: bool
    ended: str  # the episode's failure reason ("time-out" is the expected end of a hold)
    peak_speed: float  # rad/s, fastest joint over the last REACH_WINDOW s
    peak_joint: int  # 1-based
    error: float  # m, largest TCP distance to the target over that window


def reach_and_hold(runner: EpisodeRunner, targets, duration: float) -> list[ReachOutcome]:
    out = []
    for target in targets:
        tree = BehaviorTree(MoveTo("hold", position=";".join(f"{c:g}" for c in target), rotation="down", hold=True))
        result = runner.run(tree, duration=duration)
        tr = result.trace
        window = tr.t >= tr.t[-1] - REACH_WINDOW
        speed = np.abs(tr.v[window])
        j = int(np.argmax(speed.max(axis=0)))
        error = float(np.linalg.norm(tr.tcp_position[window] - np.asarray(target), axis=1).max())
        ended = result.failure_reason or "success"
        stable = ended == "time-out" and tr.t[-1] >= duration - 1e-6 and float(speed.max()) < STABLE_SPEED
        out.append(ReachOutcome(target, stable, ended, float(speed.max()), j + 1, error))
    return out


def reach_summary(outcomes: list[ReachOutcome]) -> str:
    n = len(outcomes)
    good = [o for o in outcomes if o.stable]
    bad = [o for o in outcomes if not o.stable]
    if not bad:
        return (
            f"all {n} stable (last {REACH_WINDOW:g} s: ≤ {max(o.peak_speed for o in good):.1g} rad/s, "
            f"≤ {1e3 * max(o.error for o in good):.1f} mm from the target)"
        )
    ends = sorted({o.ended for o in bad if o.ended != "time-out"})
    joints = sorted({o.peak_joint for o in bad})
    speeds = [o.peak_speed for o in bad]
    lo, hi = f"{min(speeds):.2g}", f"{max(speeds):.2g}"
    text = (
        f"{len(bad)} of {n} not still: {lo if lo == hi else lo + '–' + hi} rad/s at the end "
        f"(fastest joint {', '.join(f'J{j}' for j in joints)})"
    )
    if ends:
        text += f"; ended: {', '.join(ends)}"
    return text


@dataclass(frozen=True)
class PushOutcome:
    y: float
    x: float | None  # m, final box x
    yaw: float | None  # deg, final box yaw
    sink: float | None  # m, largest |z - 0.035| of the box frame during the episode
    passed: bool
    failure: str  # the first failing assertion of the contact test, or the episode's end


class _Recording:
    """Stands in for the test's `push_runner` fixture and keeps the episode it ran."""

    def __init__(self, runner: EpisodeRunner) -> None:
        self.runner = runner
        self.result = None

    def run(self, tree, **kwargs):
        self.result = self.runner.run(tree, **kwargs)
        return self.result


def _box_outcome(result, y: float, passed: bool, failure: str) -> PushOutcome:
    P = result.trace.object_poses["box"]
    return PushOutcome(y, float(P[-1, 0]), yaw_deg(P[-1]), float(np.abs(P[:, 2] - BOX_Z).max()), passed, failure)


def contact_test_push(runner: EpisodeRunner, y: float, turn: int) -> PushOutcome:
    """Run the contact test of tests/test_sim_episode.py on `runner` (one episode)."""
    rec = _Recording(runner)
    try:
        test_peg_pushes_box_along_the_table(rec, y, turn)
        passed, failure = True, ""
    except AssertionError as exc:
        passed = False
        failure = (traceback.extract_tb(exc.__traceback__)[-1].line or "assert").strip()
        if rec.result is not None and not rec.result.success:
            failure = f"{failure} ({rec.result.detail})"
    if rec.result is None:
        return PushOutcome(y, None, None, None, passed, failure)
    return _box_outcome(rec.result, y, passed, failure)


def plain_push(runner: EpisodeRunner, y: float) -> PushOutcome:
    result = runner.run(push_tree(y), duration=12.0)
    return _box_outcome(result, y, result.success, "" if result.success else result.detail)


def push_wall_time(runner: EpisodeRunner, repeat: int) -> tuple[list[float], list[float]]:
    """Wall and CPU (this process) times (s) of `repeat` 12 s push episodes after a warm-up."""
    runner.run(push_and_hold(), duration=1.0)
    walls, cpus = [], []
    for _ in range(repeat):
        c0 = time.process_time()
        walls.append(runner.run(push_and_hold(), duration=12.0).wall_time)
        cpus.append(time.process_time() - c0)
    return walls, cpus


def resting(runner: EpisodeRunner, duration: float) -> tuple[float, float, float, str]:
    """Final and lowest box-frame height (m), largest tilt (deg) with the robot held clear,
    and how the episode ended if it ended before `duration` ("" otherwise)."""
    tree = BehaviorTree(MoveTo("wait", position="0.45;0.3;0.3", hold=True))
    result = runner.run(tree, duration=duration)
    P = result.trace.object_poses["box"]
    rpy = np.array([RollPitchYaw(Quaternion(r[3:] / np.linalg.norm(r[3:]))).vector() for r in P])
    ended = "" if result.failure_reason == "time-out" else result.detail
    return float(P[-1, 2]), float(P[:, 2].min()), float(np.degrees(np.abs(rpy[:, :2])).max()), ended


# -- formatting -----------------------------------------------------------------------------
def _push_cell(p: PushOutcome) -> str:
    if p.x is None:
        return f"no episode ({p.failure})"
    text = f"x {p.x:.3f} m, yaw {p.yaw:+.1f}°"
    if p.sink is not None and p.sink >= 1e-3:
        text += f", z off by {1e3 * p.sink:.1f} mm"
    return text


def _test_cell(pushes: list[PushOutcome]) -> str:
    failed = [p for p in pushes if not p.passed]
    if not failed:
        return "pass"
    return "; ".join(f"y {p.y:+.2f}: fails `{p.failure}`" for p in failed)


def _wall_cell(times: tuple[list[float], list[float]]) -> str:
    walls, cpus = times
    spread = "" if len(walls) == 1 else f" ({min(walls):.2f}–{max(walls):.2f})"
    return f"{np.median(walls):.2f} s{spread}, CPU {np.median(cpus):.2f} s"


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.sim_sweep")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run (2 targets held 3 s, too short to settle; one push; one timing run)",
    )
    parser.add_argument(
        "--rows",
        nargs="+",
        choices=ROW_KEYS,
        default=ROW_KEYS,
        metavar="ROW",
        help=f"run only these rows: {', '.join(ROW_KEYS)} (default: all)",
    )
    args = parser.parse_args()
    quick = args.quick
    targets = REACH_TARGETS[:: len(REACH_TARGETS) // 2] if quick else REACH_TARGETS
    reach_duration = 3.0 if quick else REACH_DURATION
    pushes = PUSHES[:1] if quick else PUSHES
    repeat = 1 if quick else 3
    rest_duration = 0.5 if quick else REST_DURATION

    t_start = time.perf_counter()
    load_start = os.getloadavg()
    print(
        f"Machine: {machine()}; load average at start {load_start[0]:.2f} (1 min), {load_start[1]:.2f} (5 min)",
        flush=True,
    )

    main_rows = []
    for s in (r for r in DEFAULT_ROWS if r.key in args.rows):
        t0 = time.perf_counter()
        free = make_runner(Scene(), s.config, s.damping)
        reach = reach_and_hold(free, targets, reach_duration)
        push_cfg = dataclasses.replace(s.config, record_contacts=True)
        push_runner = make_runner(PUSH_SCENE, push_cfg, s.damping)
        push = [contact_test_push(push_runner, y, turn) for y, turn in pushes]
        walls = push_wall_time(make_runner(PUSH_SCENE, s.config, s.damping), repeat)
        main_rows.append((s, reach, push, walls))
        print(
            f"[{s.label}: {time.perf_counter() - t0:.1f} s] {reach_summary(reach)}; "
            + "; ".join(_push_cell(p) for p in push)
            + f"; {_wall_cell(walls)}",
            flush=True,
        )
        for o in reach:
            if not o.stable:
                print(f"    target {o.target}: {o.ended}, {o.peak_speed:.3g} rad/s at J{o.peak_joint}", flush=True)

    support_rows = []
    for label, config in SUPPORT_ROWS if SUPPORTS_KEY in args.rows else ():
        for supports in (True, False):
            t0 = time.perf_counter()
            rest = resting(make_runner(PUSH_SCENE, config, supports=supports), rest_duration)
            centred = plain_push(make_runner(CENTRED_BOX, config, supports=supports), 0.0)
            off = plain_push(make_runner(PUSH_SCENE, config, supports=supports), PUSHES[0][0])
            support_rows.append((label, "with" if supports else "without", rest, centred, off))
            print(
                f"[{label}, {'with' if supports else 'without'} supports: {time.perf_counter() - t0:.1f} s]", flush=True
            )
    if SUPPORTS_KEY in args.rows:
        hydro = SimConfig(time_step=0.002, control_period=0.002, contact_model=HYDRO)
        rest = resting(make_runner(PUSH_SCENE, hydro), rest_duration)
        centred = plain_push(make_runner(CENTRED_BOX, hydro), 0.0)
        off = plain_push(make_runner(PUSH_SCENE, hydro), PUSHES[0][0])
        support_rows.append(("hydroelastic 2 ms / 2 ms", "none (not used)", rest, centred, off))

    total = time.perf_counter() - t_start
    load_end = os.getloadavg()
    push_names = " | ".join(
        f"push {abs(100 * y):.0f} cm {'left' if y > 0 else 'right'} of centre (y {y:+.2f} m)" for y, _ in pushes
    )
    print()
    rows = "" if tuple(args.rows) == ROW_KEYS else " --rows " + " ".join(args.rows)
    print(
        f"`python -m benchmarks.sim_sweep{' --quick' if quick else ''}{rows}`: {total:.0f} s; "
        f"load average at the end {load_end[0]:.2f} (1 min), {load_end[1]:.2f} (5 min) on {os.cpu_count()} cores"
    )
    if main_rows:
        print()
        print(
            f"| setting | reach + hold over {len(targets)} targets | {push_names} | contact test | "
            "12 s push episode: wall (range), CPU |"
        )
        print("|---|---|" + "---|" * len(pushes) + "---|---:|")
    for s, reach, push, walls in main_rows:
        print(
            f"| {s.label} | {reach_summary(reach)} | "
            + " | ".join(_push_cell(p) for p in push)
            + f" | {_test_cell(push)} | {_wall_cell(walls)} |"
        )
    if support_rows:
        _print_support_table(support_rows, rest_duration)
    med = {s.key: (np.median(w), np.median(c)) for s, _, _, (w, c) in main_rows}
    if "2/2" in med and "hydro-2/2" in med:
        point, hyd = med["2/2"], med["hydro-2/2"]
        print(
            f"\nHydroelastic / point contact at 2 ms, 12 s push: wall {hyd[0] / point[0]:.2f}x, "
            f"CPU {hyd[1] / point[1]:.2f}x"
        )
    if "2/2" in med and "4/4" in med:
        point, chosen = med["2/2"], med["4/4"]
        print(
            f"2 ms / 2 ms over 4 ms / 4 ms, 12 s push: wall {point[0] / chosen[0]:.2f}x, "
            f"CPU {point[1] / chosen[1]:.2f}x"
        )


def _print_support_table(support_rows, rest_duration: float) -> None:
    print()
    print("Box resting and pushed, point contact with and without support spheres (SAP):")
    print()
    print(
        f"| setting | support spheres | box z at rest, end / lowest ({rest_duration:g} s) | tilt at rest | "
        "centred box, centred push | off-centre box, pushed 7 cm left of centre |"
    )
    print("|---|---|---|---|---|---|")
    for label, sup, (z_end, z_min, tilt, ended), centred, off in support_rows:
        print(
            f"| {label} | {sup} | {1e3 * z_end:.2f} / {1e3 * z_min:.2f} mm{' — ' + ended if ended else ''} | "
            f"{tilt:.2f}° | "
            f"{_push_cell(centred)}{'' if centred.passed else ' — ' + centred.failure} | "
            f"{_push_cell(off)}{'' if off.passed else ' — ' + off.failure} |"
        )


if __name__ == "__main__":
    main()
