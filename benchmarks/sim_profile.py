"""`python -m benchmarks.sim_profile [--repeat N] [--impedance-code c]`: where the wall time of
a 12 s episode goes (with the NumPy impedance law, or with the generated-C one).

Three episodes whose trees keep running to the time limit (the reach and push of
`benchmarks.sim`, and the obstacle task's reference θ with its goal never reached, as in
`benchmarks.tasks`). Each part is timed by wrapping it (a few 0.1 µs per call): Drake's
`AdvanceTo`, the law's call (`ControlLaw.step`) and, inside it, the tree tick, the set point
and the impedance torque; "per-tick checks and trace" is the rest of the episode (the
divergence checks, the trace, the loop). The medians over `--repeat` episodes per part.
"""

from __future__ import annotations

import argparse
import time
from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from benchmarks.harness import Figure, emit, format_table
from benchmarks.sim import PUSH_SCENE, push_and_hold, reach_and_hold
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.mg.impedance import CartesianImpedanceController
from btmg_oc.mg.impedance_c import CompiledImpedanceController
from btmg_oc.mg.trajectory import CartesianMotionGenerator
from btmg_oc.sim.config import IMPEDANCE_CODES, SimConfig
from btmg_oc.sim.controller import ControlLaw
from btmg_oc.sim.episode import EpisodeRunner
from btmg_oc.sim.scene import Scene

PARTS = {
    "tree tick": (BehaviorTree, "tick"),
    "set point (Ruckig)": (CartesianMotionGenerator, "step"),
    "impedance torque": (CartesianImpedanceController, "torque"),
    "ControlLaw.step": (ControlLaw, "step"),
}
IMPEDANCE_CLASSES = {"numpy": CartesianImpedanceController, "c": CompiledImpedanceController}


@contextmanager
def _timed(totals: dict[str, float], parts: dict[str, tuple[type, str]]):
    """Wrap the parts to add their wall time into `totals` (restored on exit)."""
    saved = []
    for key, (owner, name) in parts.items():
        fn = getattr(owner, name)
        saved.append((owner, name, fn))

        def timed(*args, _fn=fn, _key=key, **kwargs):
            t0 = time.perf_counter()
            try:
                return _fn(*args, **kwargs)
            finally:
                totals[_key] += time.perf_counter() - t0

        setattr(owner, name, timed)
    try:
        yield
    finally:
        for owner, name, fn in saved:
            setattr(owner, name, fn)


def _cases(impedance_code: str = "numpy"):
    from benchmarks.tasks import full_length

    task = full_length("obstacle")
    v = task.nominal_variation
    obstacle = EpisodeRunner(task.scene(v), replace(task.sim_config, impedance_code=impedance_code))
    config = SimConfig(impedance_code=impedance_code)
    return {
        "reach 12 s": (EpisodeRunner(Scene(), config), reach_and_hold),
        "push 12 s": (EpisodeRunner(PUSH_SCENE, config), push_and_hold),
        "obstacle 12 s": (obstacle, lambda: task.tree(task.reference_theta, v)),
    }


def profile(repeat: int = 3, impedance_code: str = "numpy") -> list[Figure]:
    parts_timed = {**PARTS, "impedance torque": (IMPEDANCE_CLASSES[impedance_code], "torque")}
    rows = []
    for label, (runner, tree) in _cases(impedance_code).items():
        runner.run(tree(), duration=1.0)
        samples: dict[str, list[float]] = {}
        for _ in range(repeat):
            totals = dict.fromkeys(["Drake AdvanceTo", *PARTS], 0.0)
            sim = runner._simulator
            runner._simulator = _Proxy(sim, totals)  # a pybind object: its method cannot be wrapped
            try:
                with _timed(totals, parts_timed):
                    wall = runner.run(tree(), duration=12.0).wall_time
            finally:
                runner._simulator = sim
            law = totals["ControlLaw.step"]
            inner = totals["tree tick"] + totals["set point (Ruckig)"] + totals["impedance torque"]
            parts = {
                "episode": wall,
                "Drake AdvanceTo": totals["Drake AdvanceTo"],
                "ControlLaw.step": law,
                "  tree tick": totals["tree tick"],
                "  set point (Ruckig)": totals["set point (Ruckig)"],
                "  impedance torque": totals["impedance torque"],
                "  rest of the law (noise, delay, bookkeeping)": law - inner,
                "per-tick checks and trace, loop": wall - totals["Drake AdvanceTo"] - law,
            }
            for key, value in parts.items():
                samples.setdefault(key, []).append(value)
        episode = float(np.median(samples["episode"]))
        for key, values in samples.items():
            med = float(np.median(values))
            share = f"{100 * med / episode:.0f} % of the episode"
            rows.append(
                Figure(
                    "sim profile",
                    f"{label}: {key}",
                    med,
                    float(np.min(values)),
                    float(np.max(values)),
                    "s",
                    repeat,
                    share,
                )
            )
    return rows


class _Proxy:
    """A stand-in for the runner's simulator whose AdvanceTo adds its wall time to `totals`."""

    def __init__(self, simulator, totals: dict[str, float]) -> None:
        self._sim = simulator
        self._totals = totals

    def AdvanceTo(self, t):  # noqa: N802 (Drake's name)
        t0 = time.perf_counter()
        try:
            return self._sim.AdvanceTo(t)
        finally:
            self._totals["Drake AdvanceTo"] += time.perf_counter() - t0

    def __getattr__(self, name):
        return getattr(self._sim, name)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.sim_profile")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--impedance-code", choices=IMPEDANCE_CODES, default="numpy")
    parser.add_argument("--out")
    args = parser.parse_args()
    emit(format_table(profile(args.repeat, args.impedance_code)), args.out)


if __name__ == "__main__":
    main()
