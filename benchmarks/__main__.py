"""`python -m benchmarks [--quick] [--only GROUP ...] [--out FILE.md]`: print the figures table."""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path

from benchmarks.harness import format_table, machine

# Each module has `figures(quick: bool) -> list[Figure]`; later layers add theirs here.
GROUPS = ("robot", "sim", "tasks", "ocp", "learn", "perf", "cli", "recording")


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    parser.add_argument("--only", nargs="+", choices=GROUPS, help="run only these groups")
    parser.add_argument("--out", type=Path, help="also write the table to this Markdown file")
    args = parser.parse_args()
    figures = []
    groups = args.only or GROUPS
    start = time.perf_counter()
    for i, group in enumerate(groups, 1):
        print(f"[{i}/{len(groups)}] {group}: measuring ...", flush=True)
        t0 = time.perf_counter()
        new = importlib.import_module(f"benchmarks.{group}").figures(quick=args.quick)
        figures.extend(new)
        elapsed = time.perf_counter() - start
        left = elapsed / i * (len(groups) - i)  # at the mean time of a group so far
        print(
            f"[{i}/{len(groups)}] {group}: {len(new)} figures in {time.perf_counter() - t0:.1f} s; "
            f"{elapsed:.0f} s so far, about {left:.0f} s left",
            flush=True,
        )
    table = f"Machine: {machine()}\n\n{format_table(figures)}\n"
    print(table)
    if args.out:
        args.out.write_text(table)


if __name__ == "__main__":
    main()
