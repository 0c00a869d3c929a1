"""Adding methods to a finished study: only the new methods' episodes run, the campaigns and the
other methods' episodes are reused, `study.json` records the addition; and Learned's curve
against trials (`--learned-curve`) from the same run folder."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest

from btmg_oc.cli import main
from btmg_oc.study.trials import INCUMBENTS_FILE, TRIALS_FILE, curve_points

MINI = """\
tasks = ["obstacle"]
repetitions = 1
seed = 5
n_train = 2
n_test = 2
n_iterations = 4
n_startup = 2
methods = ["learned", "perf", "nn"]
settings = ["nominal"]
"""


def _study(config: Path, out: Path, *extra: str) -> int:
    return main(["study", "obstacle", "--config", str(config), "--out", str(out), "--workers", "1", "--quiet", *extra])


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    root = tmp_path_factory.mktemp("study_add")
    config = root / "mini.toml"
    config.write_text(MINI)
    out = root / "run"
    assert _study(config, out) == 0
    return config, out


def _mtimes(folder: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in folder.iterdir() if p.suffix == ".journal"}


def test_add_methods_runs_only_the_new_episodes(finished, capsys):
    config, out = finished
    rep = out / "obstacle" / "rep0"
    before = (rep / "episodes.jsonl").read_text()
    journals = _mtimes(rep)
    assert _study(config, out, "--add-methods", "perf+3,perf+5") == 0
    after = (rep / "episodes.jsonl").read_text()
    assert after.startswith(before)  # the old episodes untouched, the new ones appended
    new = [json.loads(line) for line in after[len(before) :].splitlines()]
    assert sorted((r["method"], r["test_index"]) for r in new) == [(m, i) for m in ("perf+3", "perf+5") for i in (0, 1)]
    assert {k: v for k, v in _mtimes(rep).items() if k in journals} == journals  # campaigns untouched
    trials = rep / "perfk.journal"
    assert trials.is_file()
    record = json.loads((out / "study.json").read_text())
    assert record["config"]["methods"] == ["learned", "perf", "nn", "perf+3", "perf+5"]
    assert record["additions"][0]["methods"] == ["perf+3", "perf+5"] and record["additions"][0]["tasks"] == ["obstacle"]
    assert "PerF+3" in (out / "table1.md").read_text()
    fit = json.loads((rep / "fit.json").read_text())["fit_time_s"]
    assert {"perf", "nn", "perf+3", "perf+5"} <= set(fit)
    # Rerunning the addition, or the original command, runs nothing more.
    size = trials.stat().st_size
    assert _study(config, out, "--add-methods", "perf+3,perf+5") == 0
    assert _study(config, out) == 0
    assert (rep / "episodes.jsonl").read_text() == after and trials.stat().st_size == size
    capsys.readouterr()


def test_add_methods_refuses_bad_input(finished, tmp_path, capsys):
    config, out = finished
    for extra, message in [
        (("--add-methods", "magic"), "methods: unknown 'magic'"),
        (("--add-methods", ","), "--add-methods: expected method names"),
        (("--add-methods", "perf"), "already in the study"),
    ]:
        assert _study(config, out, *extra) == 2
        assert message in capsys.readouterr().err
    assert _study(config, tmp_path / "empty", "--add-methods", "perf+3") == 2
    assert "holds no study to add methods to" in capsys.readouterr().err
    other = tmp_path / "other.toml"
    other.write_text(MINI.replace("n_test = 2", "n_test = 3"))
    assert _study(other, out, "--add-methods", "perf+10") == 2
    assert re.search(r"n_test: 2 there, 3 now", capsys.readouterr().err)


def test_learned_curve(finished, capsys):
    config, out = finished
    assert _study(config, out, "--learned-curve") == 0
    rep = out / "obstacle" / "rep0"
    rows = [json.loads(line) for line in (rep / TRIALS_FILE).read_text().splitlines()]
    incumbents = json.loads((rep / INCUMBENTS_FILE).read_text())
    assert sorted(incumbents) == ["0", "1"] and all(len(v) == 4 for v in incumbents.values())
    assert {(r["test_index"], r["trial"]) for r in rows} == {(int(i), t) for i, v in incumbents.items() for t in v}
    # After all 4 trials the incumbent is Learned's answer: its recorded episode.
    episodes = pd.read_parquet(out / "episodes.parquet")
    learned = episodes[episodes["method"] == "learned"].set_index("test_index")["reward"]
    points = curve_points(out, "obstacle", 4)
    last = points[(points["method"] == "learned") & (points["n"] == 4)].set_index("test_index")["reward"]
    pd.testing.assert_series_equal(last.sort_index(), learned.sort_index(), check_names=False)
    assert set(points["method"]) >= {"learned", "perf"}
    assert "Learned" in (out / "trials.md").read_text() and (out / "obstacle_trials.png").stat().st_size > 0
    capsys.readouterr()


def test_active_campaign_adds_the_least_sure_variation(tmp_path):
    import dataclasses

    import numpy as np

    from btmg_oc.learn.bo import BOSettings
    from btmg_oc.learn.dataset import Dataset
    from btmg_oc.perf.methods import make_method
    from btmg_oc.seeds import SALT_POOL, derived_seed
    from btmg_oc.study.active import least_sure, run_active_campaign
    from btmg_oc.tasks import get_task

    settings = BOSettings(4, 2)
    storage = tmp_path / "active.journal"
    data = run_active_campaign("obstacle", 2, 3, settings, storage, seed=4, pool=6, progress=False)
    counts = data.table.groupby("variation_index").size()
    assert list(counts) == [4, 4, 4]
    task = get_task("obstacle")
    V = data.table.groupby("variation_index")[[f"v:{n}" for n in data.variation_names]].first().to_numpy()
    np.testing.assert_allclose(V[:2], task.sample_variations(2, "lhs", seed=4))  # the LHS start
    # The third is the pool point where PerF, fitted on the first two, is least sure.
    first = Dataset.from_storage(storage, task="obstacle")
    first = dataclasses.replace(first, table=first.table[first.table["variation_index"] < 2])
    pool = task.sample_variations(6, "lhs", seed=derived_seed(4, 2, SALT_POOL) % 2**31)
    best, std = least_sure(make_method("perf").fit(first), pool, seed=4)
    np.testing.assert_allclose(V[2], pool[best])
    assert std[best] == std.max() and np.all(std > 0)
    # Resuming keeps the campaign as it is.
    again = run_active_campaign("obstacle", 2, 3, settings, storage, seed=4, pool=6, progress=False)
    assert len(again.table) == len(data.table)
