"""CLI start-up and the everyday commands end to end, in fresh processes, each beside
`python -c pass` of the same run:

- the parser alone: `btmg-oc --version`, `--help`, `task obstacle`;
- `query` on the model of the shipped obstacle campaign (2,400 evaluations), end to end;
- `fit` of that campaign, its wall time less the fitting time it reports (`--json`);
- `episode obstacle`, its wall time less the episode's own (`--json`).

Budgets: the parser 0.3 s (`task obstacle` 1 s); `query` 1.5 s end to end; `fit` and
`episode` 1.5 s and 1 s beyond their own work.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.harness import Figure, samples_figure

# The budgets (s): the parser alone must not load the model or simulator stacks.
BUDGETS = {"--version": 0.3, "--help": 0.3, "task obstacle": 1.0}
QUERY_BUDGET, FIT_OVERHEAD_BUDGET, EPISODE_OVERHEAD_BUDGET = 1.5, 1.5, 1.0
SHIPPED = Path(__file__).resolve().parents[1] / "problems" / "obstacle" / "datasets" / "campaign_20x120_seed0.parquet"
VARIATION = ["obstacle_height=0.2", "obstacle_width=0.15", "obstacle_position=0.29"]


def _run(args: list[str]) -> tuple[float, str]:
    """(wall time s, stdout) of `btmg-oc ARGS` in a fresh process."""
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-m", "btmg_oc.cli", *args], capture_output=True, text=True, check=True, timeout=600
    )
    return time.perf_counter() - t0, out.stdout


def _wall(args: list[str]) -> float:
    return _run(args)[0]


def _fitting_time(report: dict) -> float:
    """The fitting time a `fit --json` reports: each fit once (a method that took another's
    fitted models reports that fit's time again)."""
    times, shared = report["fit_time_s"], report.get("shared")
    if shared is None:  # an older btmg-oc: the shared fits report the same float
        return float(sum(set(times.values())))
    return float(sum(t for name, t in times.items() if name not in shared))


def figures(quick: bool = False) -> list[Figure]:
    n = 3 if quick else 7
    out = []
    floor = [_wall_python() for _ in range(n)]
    out.append(samples_figure("cli", "python -c pass (the interpreter alone)", floor, "s"))
    for command, budget in BUDGETS.items():
        samples = [_wall(command.split()) for _ in range(n)]
        out.append(samples_figure("cli", f"btmg-oc {command}", samples, "s", f"budget {budget} s"))
    with tempfile.TemporaryDirectory() as tmp:
        model = str(Path(tmp) / "obstacle.model")
        beyond_fit = []
        for _ in range(1 if quick else 3):
            wall, stdout = _run(["fit", str(SHIPPED), "--out", model, "--json"])
            beyond_fit.append(wall - _fitting_time(json.loads(stdout)))
        note = f"budget {FIT_OVERHEAD_BUDGET} s"
        out.append(
            samples_figure("cli", "btmg-oc fit (shipped obstacle campaign), beyond fitting", beyond_fit, "s", note)
        )
        queries = [_wall(["query", model, "--variation", *VARIATION]) for _ in range(n)]
        note = f"budget {QUERY_BUDGET} s"
        out.append(samples_figure("cli", "btmg-oc query (its model), end to end", queries, "s", note))
    beyond_episode = []
    for _ in range(n):
        wall, stdout = _run(["episode", "obstacle", "--json"])
        beyond_episode.append(wall - json.loads(stdout)["episode"]["wall_time_s"])
    note = f"budget {EPISODE_OVERHEAD_BUDGET} s"
    out.append(samples_figure("cli", "btmg-oc episode obstacle, beyond the episode", beyond_episode, "s", note))
    return out


def _wall_python() -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], check=True, timeout=60)
    return time.perf_counter() - t0
