"""The benchmark harness runs and reports finite, positive figures (no wall-time limits)."""

import math

from benchmarks import robot
from benchmarks.harness import format_table


def test_robot_benchmarks_report_figures():
    figures = robot.figures(quick=True)
    assert len(figures) == 7
    for f in figures:
        assert math.isfinite(f.median) and f.median > 0 and f.p25 <= f.median <= f.p75
    table = format_table(figures)
    assert table.count("\n") == len(figures) + 1
