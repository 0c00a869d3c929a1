"""`python -m benchmarks.sim_against OTHER [--pairs N]`: this checkout's 12 s episodes against
another checkout's (e.g. a worktree of an earlier commit), in alternating fresh processes.

For the reach and push trees of `benchmarks.sim`, each process measures the CPU time
(`time.process_time`, steadier than wall time on a shared machine) of a 12 s episode, of
Drake alone holding a constant input, and of Drake replaying the torques the episode applied
(the same motion), the best of `--runs` each (interference only adds time). Prints the
medians over `--pairs` and the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

_CHILD = r"""
import json, sys, time
import numpy as np
import btmg_oc
assert btmg_oc.__file__.startswith(sys.argv[1]), btmg_oc.__file__
from benchmarks.sim import PUSH_SCENE, push_and_hold, reach_and_hold
from btmg_oc.sim.controller import ControlLaw
from btmg_oc.sim.episode import EpisodeRunner
from btmg_oc.sim.scene import Scene

def cpu(fn):
    t0 = time.process_time()
    fn()
    return time.process_time() - t0

out = {}
for label, scene, tree in (("reach", Scene(), reach_and_hold), ("push", PUSH_SCENE, push_and_hold)):
    r = EpisodeRunner(scene)
    r.run(tree(), duration=1.0)
    taus, step = [], ControlLaw.step
    def recording(self, t, q, v):
        tau = step(self, t, q, v)
        taus.append(np.array(tau))
        return tau
    ControlLaw.step = recording
    r.run(tree(), duration=12.0)
    ControlLaw.step = step
    sim, period = r._simulator, r.config.control_period

    def replay():
        root = sim.get_mutable_context()
        root.SetTimeStateAndParametersFrom(r._initial_context)
        context = r._plant.GetMyMutableContextFromRoot(root)
        port = r._plant.get_actuation_input_port(r._robot_instance).FixValue(context, taus[0])
        sim.Initialize()
        for k in range(1, len(taus) - 1):
            sim.AdvanceTo(k * period)
            port.GetMutableData().get_mutable_value().SetFromVector(taus[k])
        sim.AdvanceTo(12.0)

    n = int(sys.argv[2])
    out[label] = {
        "episode": min(cpu(lambda: r.run(tree(), duration=12.0)) for _ in range(n)),
        "constant": min(cpu(lambda: r.run_open_loop(12.0)) for _ in range(n)),
        "replay": min(cpu(replay) for _ in range(n)),
    }
print(json.dumps(out))
"""


def _measure(root: Path, runs: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(root))
    # Run outside both checkouts, so that neither is on sys.path by being the working folder.
    p = subprocess.run(
        [sys.executable, "-c", _CHILD, str(root), str(runs)],
        env=env,
        capture_output=True,
        text=True,
        cwd="/",
        check=False,
    )
    if p.returncode:
        raise RuntimeError(f"benchmarks.sim_against: the run in {root} failed:\n{p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.sim_against")
    parser.add_argument("other", type=Path, help="the other checkout (its btmg_oc and benchmarks are used)")
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--runs", type=int, default=5, help="runs of each measurement per process (the best counts)")
    args = parser.parse_args()
    roots = {"this": Path(__file__).resolve().parents[1], "other": args.other.resolve()}
    runs: dict[str, list[dict]] = {k: [] for k in roots}
    for _ in range(args.pairs):
        for key, root in roots.items():
            runs[key].append(_measure(root, args.runs))
    for task in ("reach", "push"):
        for key in roots:
            rows = [r[task] for r in runs[key]]
            med = {q: statistics.median(r[q] for r in rows) for q in ("episode", "constant", "replay")}
            ratio_c = statistics.median(r["episode"] / r["constant"] for r in rows)
            ratio_r = statistics.median(r["episode"] / r["replay"] for r in rows)
            print(
                f"{task} 12 s, {key}: episode {med['episode']:.3f} s CPU, Drake constant {med['constant']:.3f} s, "
                f"Drake replaying {med['replay']:.3f} s; episode / constant {ratio_c:.2f}x, / replay {ratio_r:.2f}x"
            )
        speedup = statistics.median(
            o[task]["episode"] / t[task]["episode"] for o, t in zip(runs["other"], runs["this"])
        )
        print(f"{task} 12 s: other / this episode CPU {speedup:.2f}x")


if __name__ == "__main__":
    main()
