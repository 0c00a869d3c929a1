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


def test_data_efficiency_cuts_a_campaign_by_variations_and_bo_prefix():
    import numpy as np
    import pandas as pd

    from benchmarks import data_efficiency as de
    from btmg_oc.learn.dataset import Dataset

    data = Dataset.load(de.campaign_path("obstacle"))
    part = de.cut(data, 5, 30, subset=1, seed=0)
    assert part.table["variation_index"].nunique() == 5 and len(part.table) == 5 * 30
    assert part.table["trial_index"].max() == 29
    again, other = de.cut(data, 5, 30, subset=1, seed=0), de.cut(data, 5, 30, subset=2, seed=0)
    assert again.table.equals(part.table)  # seeded
    assert set(other.table["variation_index"]) != set(part.table["variation_index"])
    assert len(de.cut(data, 20, 120, subset=0, seed=0).table) == len(data.table)
    # The test variations are the study's own: away from every training variation.
    tests = de.study_test_variations("obstacle")
    assert tests.shape == (40, 3) and not (np.abs(tests[:, None] - data.V[None]).max(axis=2) < 1e-9).any()
    rows = pd.DataFrame(
        {
            "task": "obstacle",
            "n_variations": 5,
            "n_trials": 30,
            "subset": np.repeat([0, 1], 20),
            "test_index": np.tile(np.arange(20), 2),
            "feasible": np.r_[np.ones(20), np.arange(20) % 2 == 0],
        }
    )
    (row,) = de.summary(rows).itertuples()
    assert row.success == 75.0 and row.low < 75.0 < row.high and row.subsets == 2 and row.tests == 20


def test_the_scale_benchmark_fits_and_queries_a_campaign_file(tmp_path):
    from synthetic import synthetic_dataset

    from benchmarks.scale import measure

    path = synthetic_dataset(n_variations=4, n_random=10, n_local=10).save(tmp_path / "small.parquet")
    r = measure(path, n_queries=3, seed=0)
    assert r["points"] == 4 * 20 and r["fit_wall_s"] > 0 and r["fit_cpu_s"] > 0
    for mode in ("paper", "smooth"):
        median, q1, q3 = r[f"query_{mode}_ms"]
        assert 0 < q1 <= median <= q3
    assert measure(path, n_queries=2, seed=0, inducing=40)["points"] == 80


def test_the_scale_benchmark_compares_the_inducing_point_gp_on_held_out_variations(tmp_path):
    from synthetic import synthetic_dataset

    from benchmarks.scale import held_out_accuracy

    path = synthetic_dataset(n_variations=5, n_random=15, n_local=15).save(tmp_path / "small.parquet")
    a = held_out_accuracy(path, inducing=60)
    assert a["n"] > 0 and a["rmse_exact"] > 0 and a["rmse_approx"] > 0
    assert -1 <= a["spearman_approx"] <= 1 and a["gap"] >= 0


def test_study_failures_finds_the_panda_starting_inside_the_obstacle():
    """The committed Panda study's obstacle records, classed with real Drake start checks; the
    committed table beside them is what the benchmark writes."""
    from pathlib import Path

    from benchmarks.study_failures import analyse

    root = Path(__file__).resolve().parents[1] / "docs" / "results"
    text = analyse(root / "panda", "obstacle@panda", "nominal", ("learned", "perf", "direct"))
    assert "Test variations: 100; the robot starts inside the scene in 8." in text
    assert "| learned | 100 | 91 | 5 | 4 | 0 | 0 | 0 | 0 | 5.6 mm |" in text
    assert "the robot starts inside the scene in 9 of 100" in text
    full = (root / "panda" / "failures_obstacle@panda.md").read_text()
    assert text.splitlines()[4:8] == full.splitlines()[4:8]
