"""The study end to end at a miniature scale: config files, every output of a run folder, the
tables against the per-episode data, and resuming after a SIGKILL."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from btmg_oc.cli import main
from btmg_oc.errors import BtmgError
from btmg_oc.study.config import StudyConfig, config_from_dict, load_config
from btmg_oc.study.intervals import two_level_interval
from btmg_oc.study.protocol import plan_repetition, study_variations
from btmg_oc.study.report import METHOD_LABELS, SETTING_LABELS, metric_label
from btmg_oc.tasks import get_task

MINI = """\
tasks = ["obstacle"]
repetitions = 1
seed = 3
n_train = 2
n_test = 2
n_iterations = 4
n_startup = 2
"""
METHODS = ("learned", "perf", "perf-smooth", "direct", "nn", "single")
SETTINGS = ("nominal", "reality")


def _run(config: Path, out: Path, *extra: str) -> int:
    return main(["study", "obstacle", "--config", str(config), "--out", str(out), "--workers", "1", "--quiet", *extra])


@pytest.fixture(scope="module")
def mini(tmp_path_factory):
    """A finished miniature study: (config path, run folder)."""
    root = tmp_path_factory.mktemp("study")
    config = root / "mini.toml"
    config.write_text(MINI)
    out = root / "run"
    assert _run(config, out) == 0
    return config, out


def test_config_files_and_bad_input(tmp_path):
    toml = tmp_path / "a.toml"
    toml.write_text(MINI)
    yaml = tmp_path / "a.yaml"
    yaml.write_text(
        "tasks: [obstacle]\nrepetitions: 1\nseed: 3\nn_train: 2\nn_test: 2\nn_iterations: 4\nn_startup: 2\n"
    )
    assert (
        load_config(toml)
        == load_config(yaml)
        == StudyConfig(tasks=("obstacle",), repetitions=1, seed=3, n_train=2, n_test=2, n_iterations=4, n_startup=2)
    )
    assert StudyConfig() == StudyConfig(
        repetitions=5, n_train=20, n_test=20, n_iterations=120, methods=METHODS, settings=SETTINGS
    )
    for data, message in [
        ({"n_trains": 3}, "unknown key(s) n_trains"),
        ({"repetitions": "five"}, "repetitions: expected a positive integer, got 'five'"),
        ({"methods": ["perf", "magic"]}, "methods: unknown 'magic'"),
        ({"tasks": "stack"}, "tasks: unknown 'stack'"),
        ({"settings": []}, "settings: expected a non-empty list"),
        ({"seed": -1}, "seed: expected a non-negative integer"),
        ({"n_train": 1}, "n_train: expected at least 2"),
    ]:
        with pytest.raises(BtmgError, match=re.escape(message)):
            config_from_dict(data)
    bad = tmp_path / "bad.toml"
    bad.write_text("repetitions = [")
    with pytest.raises(BtmgError, match="not valid TOML"):
        load_config(bad)
    foreign = tmp_path / "a.json"
    foreign.write_text("{}")
    with pytest.raises(BtmgError, match="expected a .toml, .yaml or .yml file"):
        load_config(foreign)
    # The CLI: one line, exit 2, no traceback.
    proc = subprocess.run(
        [sys.executable, "-m", "btmg_oc.cli", "study", "obstacle", "--config", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "not valid TOML" in proc.stderr and "Traceback" not in proc.stderr


def test_test_variations_stay_away_from_training():
    task = get_task("push")
    config = StudyConfig(n_train=20, n_test=20)
    rep = plan_repetition(config, "push", 0, Path("unused"))
    # The training variations are those of `btmg-oc learn push --variations 20 --seed 0`.
    np.testing.assert_array_equal(rep.train, task.sample_variations(20, "lhs", seed=0))
    span = task.variation_space.upper - task.variation_space.lower
    gaps = np.linalg.norm((rep.test[:, None, :] - rep.train[None]) / span, axis=-1)
    assert rep.test.shape == (20, 4) and gaps.min() > 0.02 * np.sqrt(4)
    for v in rep.test:
        task.check_variation(v)  # inside the task's (non-box) domain
    train, test = study_variations(config, task)[0]
    np.testing.assert_array_equal(rep.train, train)
    np.testing.assert_array_equal(rep.test, test)
    # Another repetition: other seed, other variations.
    assert not np.allclose(plan_repetition(config, "push", 1, Path("unused")).train, rep.train)


def test_study_config_records_bo_and_query_settings(tmp_path):
    config = config_from_dict({"bo": {"gp_local_searches": 7}, "perf": {"margin_threshold": 0.5}})
    record = config.to_dict()
    assert record["bo"]["gp_local_searches"] == 7 and record["bo"]["gp_warm_start"] is True
    assert record["perf"]["margin_threshold"] == 0.5 and record["perf"]["reward_cap"] == "observed"
    settings = config.bo_settings(30)
    assert (settings.n_iterations, settings.gp_local_searches, settings.rollouts) == (30, 7, 1)
    for bad, message in (
        ({"bo": {"gp_local_searches": 1}}, "gp_local_searches: expected an integer >= 2"),
        ({"bo": {"speed": 1}}, "bo: unknown key"),
        ({"bo": 3}, "bo: expected a table"),
        ({"perf": {"margin_threshold": "x"}}, "margin_threshold: expected a finite number"),
        ({"perf": {"mode": "smooth"}}, "perf: unknown key"),
    ):
        with pytest.raises(BtmgError, match=message):
            config_from_dict(bad)


def test_mini_study_writes_every_output(mini):
    _, out = mini
    for name in (
        "episodes.parquet",
        "episodes.csv",
        "table1.md",
        "table1.tex",
        "obstacle_boxplots.png",
        "obstacle_boxplots.svg",
        "timing.md",
        "timing.csv",
        "machine.json",
        "study.json",
        "comparison.md",
        "differences.md",
    ):
        assert (out / name).stat().st_size > 0, name
    rep = out / "obstacle" / "rep0"
    for name in (
        "train.journal",
        "train.parquet",
        "learned.journal",
        "learned.parquet",
        "episodes.jsonl",
        "fit.json",
        "bo_learned.json",
    ):
        assert (rep / name).stat().st_size > 0, name
    episodes = pd.read_parquet(out / "episodes.parquet")
    csv = pd.read_csv(out / "episodes.csv")
    assert len(episodes) == len(csv) == 2 * len(METHODS) * len(SETTINGS)
    assert not episodes.duplicated(["repetition", "method", "setting", "test_index"]).any()
    assert set(episodes["method"]) == set(METHODS) and set(episodes["setting"]) == set(SETTINGS)
    np.testing.assert_allclose(csv["reward"], episodes["reward"])
    for column in (
        "theta:via_1_x",
        "v:obstacle_height",
        "metric:total_reward",
        "metric:finish_time_s",
        "feasible",
        "query_time_s",
        "episode_wall_time_s",
    ):
        assert column in episodes.columns, column
    # Every method's θ̂ lies in the parameter box; a method answers the same θ̂ in both settings.
    task = get_task("obstacle")
    theta = episodes[[f"theta:{n}" for n in task.parameter_space.names]].to_numpy()
    assert (theta >= task.parameter_space.lower - 1e-12).all() and (theta <= task.parameter_space.upper + 1e-12).all()
    paired = episodes.pivot_table(index=["method", "test_index"], columns="setting", values="theta:via_1_x")
    np.testing.assert_array_equal(paired["nominal"], paired["reality"])
    # Learned answers θ* of its own BO study of the test variation.
    from btmg_oc.learn import Dataset

    _, learned_theta, _ = Dataset.from_storage(rep / "learned.journal").T
    got = episodes[(episodes["method"] == "learned") & (episodes["setting"] == "nominal")].sort_values("test_index")
    np.testing.assert_allclose(got[[f"theta:{n}" for n in task.parameter_space.names]].to_numpy(), learned_theta)
    # Plots: a real PNG of a sensible size and a well-formed SVG.
    from PIL import Image

    width, height = Image.open(out / "obstacle_boxplots.png").size
    assert width > 600 and height > 400
    assert ET.parse(out / "obstacle_boxplots.svg").getroot().tag.endswith("svg")
    # The paper's Table I beside ours: its Learned obstacle reward in simulation, and our row.
    comparison = (out / "comparison.md").read_text()
    assert "| Learned | " in comparison and "5050 [4467, 5531]" in comparison
    machine = json.loads((out / "machine.json").read_text())
    assert machine["cores"] == os.cpu_count() and machine["versions"]["drake"]
    timing = pd.read_csv(out / "timing.csv")
    assert set(timing["quantity"]) == {"BO from scratch per variation", "PerF training", "PerF query"}
    bo = timing[timing["quantity"] == "BO from scratch per variation"].iloc[0]
    assert bo["n"] == 2 and bo["median"] > 0


def _markdown_rows(text: str) -> dict[str, list[str]]:
    rows = {}
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith("| Method"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = cells[1:]
    return rows


def test_tables_match_the_episodes(mini):
    _, out = mini
    episodes = pd.read_csv(out / "episodes.csv")
    rows = _markdown_rows((out / "table1.md").read_text())
    tex = (out / "table1.tex").read_text()
    metrics = get_task("obstacle").report_metrics
    header = next(line for line in (out / "table1.md").read_text().splitlines() if line.startswith("| Method"))
    for setting in SETTINGS:
        assert f"success % ({SETTING_LABELS[setting]})" in header
        for m in metrics:
            assert f"{metric_label(m)} ({SETTING_LABELS[setting]})" in header
    for method in METHODS:
        cells = rows[METHOD_LABELS[method]]
        tex_line = next(
            line for line in tex.splitlines() if line.startswith(METHOD_LABELS[method].replace("%", r"\%") + " &")
        )
        for s, setting in enumerate(SETTINGS):
            group = episodes[(episodes["method"] == method) & (episodes["setting"] == setting)]
            block = cells[s * (1 + len(metrics)) : (s + 1) * (1 + len(metrics))]
            success = 100.0 * group["feasible"].mean()
            ci = two_level_interval([g["feasible"].to_numpy(float) for _, g in group.groupby("repetition")])
            rate = f"{success:.0f} [{100 * ci.low:.0f}, {100 * ci.high:.0f}]"
            assert block[0] == f"{rate} (n={len(group)})"
            for cell, m in zip(block[1:], metrics):
                median, p25, p75 = (float(x) for x in re.match(r"(\S+) \[(\S+), (\S+)\]", cell).groups())
                q = group[f"metric:{m}"].quantile([0.25, 0.5, 0.75]).to_numpy()
                np.testing.assert_allclose([p25, median, p75], q, rtol=6e-3, atol=1e-3)
                assert cell in tex_line
            assert f"& {rate} &" in tex_line + " "
    # the paired differences PerF - each method, beside Table I
    differences = _markdown_rows((out / "differences.md").read_text())
    assert set(differences) == {METHOD_LABELS[m] for m in METHODS if m != "perf"}


def test_rerun_reuses_everything_and_refuses_other_settings(mini, tmp_path, capsys):
    config, out = mini
    before = (out / "obstacle" / "rep0" / "episodes.jsonl").read_text()
    from btmg_oc.learn import Dataset

    def trials():
        return [
            len(Dataset.from_storage(out / "obstacle" / "rep0" / f"{name}.journal").table)
            for name in ("train", "learned")
        ]

    counts = trials()
    assert counts == [2 * 4, 2 * 4]
    t0 = time.perf_counter()
    assert _run(config, out) == 0
    # Nothing re-run: no episode appended, no trial added (the fits are skipped too).
    assert (out / "obstacle" / "rep0" / "episodes.jsonl").read_text() == before
    assert trials() == counts
    assert time.perf_counter() - t0 < 60
    table = (out / "table1.md").read_text()
    (out / "table1.md").unlink()
    assert _run(config, out, "--report-only") == 0
    assert (out / "table1.md").read_text() == table
    other = tmp_path / "other.toml"
    other.write_text(MINI.replace("n_iterations = 4", "n_iterations = 5"))
    capsys.readouterr()
    assert _run(other, out) == 2
    assert (
        "holds a study with other settings (n_iterations: 4 there, 5 now); use another --out" in capsys.readouterr().err
    )


def test_campaigns_first_then_the_evaluation(mini, tmp_path, capsys):
    """--campaigns-only runs the BO of both campaigns and nothing else; the evaluation run
    may then bring other query settings, and gives the episodes of a study run in one go."""
    config, whole = mini
    out = tmp_path / "run"
    assert _run(config, out, "--campaigns-only") == 0
    rep = out / "obstacle" / "rep0"
    assert (rep / "train.journal").is_file() and (rep / "learned.journal").is_file()
    assert not (rep / "episodes.jsonl").exists() and not (rep / "fit.json").exists()
    other = tmp_path / "other.toml"
    other.write_text(MINI + "[perf]\nmargin_threshold = 0.5\n")
    assert _run(other, out) == 0
    recorded = json.loads((out / "study.json").read_text())["config"]
    assert recorded["perf"]["margin_threshold"] == 0.5
    # Sorted by (method, setting, test variation): the rows line up, and .loc needs no lexsort warning.
    keys = ["method", "setting", "test_index"]
    mine = pd.read_json(rep / "episodes.jsonl", lines=True).set_index(keys).sort_index()
    theirs = pd.read_json(whole / "obstacle" / "rep0" / "episodes.jsonl", lines=True).set_index(keys).sort_index()
    for method in ("learned", "direct", "nn", "single"):  # their numbers do not depend on [perf]
        np.testing.assert_allclose(mine.loc[method, "reward"].to_numpy(), theirs.loc[method, "reward"].to_numpy())
    # Once an episode is recorded the evaluation settings are the folder's too.
    capsys.readouterr()
    assert _run(config, out) == 2
    assert "margin_threshold" in capsys.readouterr().err


def test_query_settings_chosen_on_the_training_campaign(mini, tmp_path):
    """[select]: each repetition's PerF settings are chosen by held-out training variations
    (selection.json, study.json), and the paper's PerF keeps its own recipe."""
    config, whole = mini
    out = tmp_path / "run"
    shutil.copytree(whole / "obstacle", out / "obstacle", ignore=shutil.ignore_patterns("episodes.jsonl", "fit.json"))
    shutil.copy(whole / "study.json", out / "study.json")
    chosen = tmp_path / "select.toml"
    chosen.write_text(
        MINI + 'methods = ["perf", "perf-smooth", "perf-paper"]\n[select]\nmargin_threshold = [1.0, -50.0]\n'
    )
    assert _run(chosen, out) == 0
    record = json.loads((out / "obstacle" / "rep0" / "selection.json").read_text())
    assert [c["margin_threshold"] for c in record["candidates"]] == [1.0, -50.0]
    assert record["folds"] == 2 and record["n_held_out"] == 2
    assert set(record["successes"]) == {"paper", "smooth"}
    for mode, wins in record["successes"].items():
        assert all(0 <= w <= 2 for w in wins)
        best = record["candidates"][int(np.argmax(wins))]
        assert record["chosen"][mode] == best
    study = json.loads((out / "study.json").read_text())
    assert study["selection"]["obstacle"]["rep0"] == record["chosen"]
    assert study["config"]["select"] == {"folds": 2, "margin_threshold": [1.0, -50.0]}
    episodes = pd.read_json(out / "obstacle" / "rep0" / "episodes.jsonl", lines=True)
    assert set(episodes["method"]) == {"perf", "perf-smooth", "perf-paper"}
    # A rerun reads the choice instead of making it again.
    stamp = (out / "obstacle" / "rep0" / "selection.json").stat().st_mtime_ns
    assert _run(chosen, out) == 0
    assert (out / "obstacle" / "rep0" / "selection.json").stat().st_mtime_ns == stamp


def test_the_papers_perf_is_one_start_on_the_svms_boundary():
    from btmg_oc.perf.methods import make_method

    model = make_method("perf-paper")
    assert (model.mode, model.n_starts, model.n_nearest, model.margin_threshold, model.reward_cap) == (
        "paper",
        0,
        1,
        0.0,
        None,
    )
    with pytest.raises(BtmgError, match="at least one start"):
        model.set_params(n_nearest=0).check_query_settings()


def test_records_regenerate_from_the_study_config(mini, tmp_path, capsys):
    """The trials and episodes a study folder records are made again from its study.json and
    the code alone, to 1e-9; another BO setting in study.json makes other trials."""
    from btmg_oc.study.replay import main as replay_main
    from btmg_oc.study.replay import replay_episode, replay_trials

    _, out = mini
    for learned in (False, True):
        replay = replay_trials(out, "obstacle", 0, 1, 4, learned=learned)
        assert replay.recorded.shape == (4, 7) and replay.equal, replay
    for method in METHODS:
        replay = replay_episode(out, "obstacle", 0, method, "reality", 1)
        assert replay.equal, replay
    assert replay_main([str(out), "--task", "obstacle", "--rep", "0", "--episode", "perf:nominal:0"]) == 0
    assert "(equal)" in capsys.readouterr().out
    other = tmp_path / "other"
    shutil.copytree(out, other)
    record = json.loads((other / "study.json").read_text())
    record["config"]["bo"]["gp_warm_start"] = False
    record["config"]["bo"]["gp_preliminary_samples"] = 64
    (other / "study.json").write_text(json.dumps(record))
    assert not replay_trials(other, "obstacle", 0, 1, 4).equal
    assert replay_main([str(other), "--task", "obstacle", "--rep", "0", "--variation", "1", "--trials", "4"]) == 1
    assert replay_main([str(other), "--task", "push", "--rep", "0", "--variation", "1"]) == 2
    assert "expected one of the study's tasks obstacle" in capsys.readouterr().err


def test_a_finished_campaign_is_read_from_its_parquet_without_the_journal(mini, tmp_path):
    """A run folder whose campaigns are done needs no journal: with the journals, the
    episodes and the fits removed, the same command refits, requeries and resimulates from
    train.parquet and learned.parquet alone, runs no BO trial, and records the same episodes."""
    config, whole = mini
    out = tmp_path / "run"
    shutil.copytree(whole, out)
    rep = out / "obstacle" / "rep0"
    for name in ("train.journal", "learned.journal", "episodes.jsonl", "fit.json"):
        (rep / name).unlink()
    assert _run(config, out) == 0
    assert not (rep / "train.journal").exists() and not (rep / "learned.journal").exists()
    key = ["method", "setting", "test_index"]
    mine = pd.read_json(rep / "episodes.jsonl", lines=True).sort_values(key).reset_index(drop=True)
    theirs = pd.read_json(whole / "obstacle" / "rep0" / "episodes.jsonl", lines=True)
    theirs = theirs.sort_values(key).reset_index(drop=True)
    columns = [c for c in theirs.columns if c.startswith("theta:") or c in ("reward", "feasible", *key)]
    pd.testing.assert_frame_equal(mine[columns], theirs[columns])


def test_study_resumes_after_sigkill(mini, tmp_path):
    """Kill the study process while it simulates the test episodes; rerun; the results equal
    the uninterrupted run's and nothing is duplicated."""
    config, reference = mini
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "btmg_oc.cli",
        "study",
        "obstacle",
        "--config",
        str(config),
        "--out",
        str(out),
        "--workers",
        "1",
        "--quiet",
    ]
    log = out / "obstacle" / "rep0" / "episodes.jsonl"
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if log.is_file() and log.read_text().count("\n") >= 5:
                os.killpg(proc.pid, signal.SIGKILL)
                break
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the study finished before it could be interrupted"
    partial = log.read_text().count("\n")
    assert 5 <= partial < 24
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    got = pd.read_parquet(out / "episodes.parquet")
    want = pd.read_parquet(reference / "episodes.parquet")
    assert len(got) == len(want) == 24 and not got.duplicated(["method", "setting", "test_index"]).any()
    keys = ["method", "setting", "test_index"]
    got, want = got.sort_values(keys).reset_index(drop=True), want.sort_values(keys).reset_index(drop=True)
    columns = [
        c for c in want.columns if c.startswith(("v:", "theta:", "metric:")) or c in ("reward", "feasible", *keys)
    ]
    pd.testing.assert_frame_equal(got[columns], want[columns])
    assert (out / "table1.md").read_text() == (reference / "table1.md").read_text()


@pytest.mark.slow  # about 35 s; the default suite runs a Dask campaign from the CLI (test_learn.py)
def test_study_campaigns_on_a_dask_cluster(mini, tmp_path):
    """`--scheduler`: the BO campaigns run on a real Dask cluster on loopback; the study's
    results equal those of local processes."""
    from distributed import LocalCluster

    config, reference = mini
    out = tmp_path / "run"
    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        assert _run(config, out, "--scheduler", cluster.scheduler_address) == 0
    keys = ["method", "setting", "test_index"]
    got = pd.read_parquet(out / "episodes.parquet").sort_values(keys).reset_index(drop=True)
    want = pd.read_parquet(reference / "episodes.parquet").sort_values(keys).reset_index(drop=True)
    columns = [c for c in want.columns if c.startswith(("theta:", "metric:")) or c in ("reward", "feasible", *keys)]
    pd.testing.assert_frame_equal(got[columns], want[columns])
