"""A small timing harness: median and quartiles of repeated calls, printed as one table."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Figure:
    """One row of the table: a measured quantity with its spread."""

    group: str
    name: str
    median: float
    p25: float
    p75: float
    unit: str
    n: int
    note: str = ""


def samples_figure(group: str, name: str, samples, unit: str, note: str = "") -> Figure:
    """A row from measured samples: their median and quartiles, n their count."""
    x = np.asarray(samples, dtype=float)
    return Figure(
        group, name, float(np.median(x)), float(np.percentile(x, 25)), float(np.percentile(x, 75)), unit, x.size, note
    )


def time_calls(
    fn: Callable[[], object], repeat: int, warmup: int = 3, scale: float = 1e6
) -> tuple[float, float, float, int]:
    """Median, 25th and 75th percentile of `repeat` calls of `fn` (seconds * `scale`)."""
    for _ in range(warmup):
        fn()
    samples = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples[i] = time.perf_counter() - t0
    samples *= scale
    return float(np.median(samples)), float(np.percentile(samples, 25)), float(np.percentile(samples, 75)), repeat


def timed_figure(
    group: str, name: str, fn: Callable[[], object], repeat: int, unit: str = "us", note: str = ""
) -> Figure:
    scale = {"us": 1e6, "ms": 1e3, "s": 1.0}[unit]
    median, p25, p75, n = time_calls(fn, repeat, scale=scale)
    return Figure(group, name, median, p25, p75, unit, n, note)


def machine() -> str:
    """The CPU model, cores, memory, OS and Python (the study's `machine.json` summary)."""
    from btmg_oc.study.report import machine_info

    return machine_info()["summary"]


def format_table(figures: list[Figure]) -> str:
    lines = [
        "| group | figure | median | p25 | p75 | unit | n | note |",
        "|---|---|---:|---:|---:|---|---:|---|",
    ]
    for f in figures:
        lines.append(
            f"| {f.group} | {f.name} | {f.median:.4g} | {f.p25:.4g} | {f.p75:.4g} | {f.unit} | {f.n} | {f.note} |"
        )
    return "\n".join(lines)


def emit(text: str, out=None) -> None:
    """Print a benchmark's report and, with `out` (a path), also write it there."""
    print(text)
    if out:
        from pathlib import Path

        path = Path(out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
