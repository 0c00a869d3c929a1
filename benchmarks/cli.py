"""CLI start-up: wall time of `btmg-oc --version`, `--help` and `task obstacle` (fresh
processes), with what the parser imports."""

from __future__ import annotations

import subprocess
import sys
import time

from benchmarks.harness import Figure, samples_figure

# The budgets (s): the parser alone must not load the model or simulator stacks.
BUDGETS = {"--version": 0.3, "--help": 0.3, "task obstacle": 1.0}


def _wall(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "btmg_oc.cli", *args], capture_output=True, check=True, timeout=120)
    return time.perf_counter() - t0


def figures(quick: bool = False) -> list[Figure]:
    n = 3 if quick else 7
    out = []
    floor = [_wall_python() for _ in range(n)]
    out.append(samples_figure("cli", "python -c pass (the interpreter alone)", floor, "s"))
    for command, budget in BUDGETS.items():
        samples = [_wall(command.split()) for _ in range(n)]
        out.append(samples_figure("cli", f"btmg-oc {command}", samples, "s", f"budget {budget} s"))
    return out


def _wall_python() -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], check=True, timeout=60)
    return time.perf_counter() - t0
