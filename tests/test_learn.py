"""The learning pipeline for real: Optuna studies over Drake episodes, campaigns on processes
and on a Dask LocalCluster, resumption after SIGKILL, datasets K, E, T."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from btmg_oc import BtmgError
from btmg_oc.learn import BOSettings, Dataset, learn_variation, open_storage, run_campaign
from btmg_oc.tasks import get_task

COMPARED = lambda d: d.table.drop(columns=["wall_time_s"])  # noqa: E731 - wall times differ run to run


@pytest.mark.parametrize("task_name", ["obstacle", "push"])
def test_small_campaign_end_to_end(task_name, tmp_path):
    task = get_task(task_name)
    V = task.sample_variations(3, "lhs", seed=0)
    storage = tmp_path / "c.journal"
    result = run_campaign(task_name, V, n_iterations=15, storage=storage, executor="local", workers=2, seed=1, progress=False,
                          settings=BOSettings(n_iterations=15, n_startup=5))
    assert [r.n_trials for r in result.variations] == [15, 15, 15]
    data = Dataset.from_storage(storage)
    assert len(data.table) == 45 and data.task == task_name
    Vk, Th, r = data.K
    assert Vk.shape == (45, task.variation_space.dim) and Th.shape == (45, task.parameter_space.dim)
    assert np.all(Th >= task.parameter_space.lower) and np.all(Th <= task.parameter_space.upper)
    np.testing.assert_allclose(np.unique(Vk, axis=0), np.unique(V, axis=0))
    _, _, f = data.E
    assert f.dtype == bool
    Vt, theta_star, flags = data.T
    assert Vt.shape == (3, task.variation_space.dim)
    for i, res in enumerate(result.variations):
        np.testing.assert_allclose(theta_star[i], res.best_theta)
        assert flags[i] == res.best_feasible
    # Every trial kept its metrics and wall time.
    assert all(f"metric:{m}" in data.table for m in ("total_reward",))
    assert (data.table["wall_time_s"] > 0).all()
    for suffix in (".parquet", ".csv"):
        path = data.save(tmp_path / f"d{suffix}")
        assert Dataset.load(path).equals(data)


def _count_finished(storage) -> int:
    import optuna

    total = 0
    for s in optuna.get_all_study_summaries(open_storage(storage), include_best_trial=False):
        total += s.n_trials
    return total


def test_resume_after_sigkill_matches_uninterrupted_run(tmp_path):
    args = ["learn", "obstacle", "--variations", "2", "--iterations", "12", "--startup", "4", "--workers", "1", "--seed", "5", "--quiet"]
    killed = tmp_path / "killed.journal"
    proc = subprocess.Popen([sys.executable, "-m", "btmg_oc.cli", *args, "--storage", str(killed)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 300
    while time.time() < deadline and (not killed.exists() or _count_finished(killed) < 8):
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = Dataset.from_storage(killed)
    assert 5 <= len(partial.table) < 24  # killed part-way through the campaign
    out = subprocess.run([sys.executable, "-m", "btmg_oc.cli", *args, "--storage", str(killed)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    resumed = Dataset.from_storage(killed)
    clean = tmp_path / "clean.journal"
    out = subprocess.run([sys.executable, "-m", "btmg_oc.cli", *args, "--storage", str(clean)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    uninterrupted = Dataset.from_storage(clean)
    assert len(resumed.table) == 24
    # Nothing finished before the kill was re-run or lost: the resumed dataset starts with it.
    head = resumed.table.merge(partial.table[["variation_index", "trial_index"]], on=["variation_index", "trial_index"])
    assert len(head) == len(partial.table)
    assert COMPARED(resumed).equals(COMPARED(uninterrupted))


def test_dask_local_cluster_campaign(tmp_path):
    storage = tmp_path / "dask.journal"
    V = get_task("obstacle").sample_variations(2, "lhs", seed=2)
    result = run_campaign("obstacle", V, n_iterations=6, storage=storage, executor="dask", workers=2, seed=0, progress=False,
                          settings=BOSettings(n_iterations=6, n_startup=3))
    assert [r.n_trials for r in result.variations] == [6, 6]
    serial = tmp_path / "serial.journal"
    run_campaign("obstacle", V, n_iterations=6, storage=serial, executor="serial", seed=0, progress=False,
                 settings=BOSettings(n_iterations=6, n_startup=3))
    assert COMPARED(Dataset.from_storage(storage)).equals(COMPARED(Dataset.from_storage(serial)))


def test_same_seed_same_dataset_and_seed_matters(tmp_path):
    task = get_task("obstacle")
    v = task.nominal_variation
    runs = []
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        storage = open_storage(tmp_path / f"{name}.journal")
        learn_variation(task, v, n_iterations=8, seed=seed, storage=storage, settings=BOSettings(n_iterations=8, n_startup=3))
        runs.append(Dataset.from_storage(storage))
    assert COMPARED(runs[0]).equals(COMPARED(runs[1]))
    assert not np.array_equal(runs[0].Theta, runs[2].Theta)


def test_bad_storage_and_datasets(tmp_path):
    with pytest.raises(BtmgError, match="storage: expected a journal file path, got the folder"):
        open_storage(tmp_path)
    with pytest.raises(BtmgError, match="does not exist"):
        open_storage(tmp_path / "missing" / "x.journal")
    with pytest.raises(BtmgError, match="storage: expected a journal file path or an RDB URL"):
        open_storage("ftp://example/x")
    with pytest.raises(BtmgError, match="cannot open the database"):
        open_storage("postgresql://nobody@127.0.0.1:1/none")
    foreign = tmp_path / "foreign.journal"
    foreign.write_text("this is not an optuna journal\n")
    with pytest.raises(BtmgError, match="not an Optuna journal"):
        open_storage(foreign)
    with pytest.raises(BtmgError, match="holds no btmg-oc study"):
        Dataset.from_storage(open_storage(tmp_path / "empty.journal"))
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"PAR1 garbage")
    with pytest.raises(BtmgError, match="not a btmg-oc dataset or corrupted"):
        Dataset.load(bad)
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(BtmgError, match="not a btmg-oc dataset or corrupted"):
        Dataset.load(other)
    with pytest.raises(BtmgError, match="variations: expected rows of 3 values"):
        run_campaign("obstacle", [[0.1, 0.2]], n_iterations=2, storage=tmp_path / "x.journal", progress=False)


def test_cli_learn_and_dataset(tmp_path):
    storage = tmp_path / "cli.journal"
    out = subprocess.run([sys.executable, "-m", "btmg_oc.cli", "learn", "obstacle", "--variations", "1", "--iterations", "4", "--startup", "2",
                          "--workers", "1", "--storage", str(storage), "--quiet"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "obstacle-v000" in out.stdout
    export = tmp_path / "k.parquet"
    out = subprocess.run([sys.executable, "-m", "btmg_oc.cli", "dataset", str(storage), "--export", str(export)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "feasible_fraction" in out.stdout and export.exists()
    out = subprocess.run([sys.executable, "-m", "btmg_oc.cli", "dataset", str(tmp_path / "nope.journal")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "no such file" in out.stderr and "Traceback" not in out.stderr


def test_cli_fit_and_query_on_a_campaign(tmp_path):
    storage = tmp_path / "c.journal"
    V = get_task("obstacle").sample_variations(3, "lhs", seed=4)
    run_campaign("obstacle", V, n_iterations=8, storage=storage, executor="serial", seed=0, progress=False,
                 settings=BOSettings(n_iterations=8, n_startup=4))
    model = tmp_path / "obstacle.model"
    cli = [sys.executable, "-m", "btmg_oc.cli"]
    out = subprocess.run([*cli, "fit", str(storage), "--out", str(model)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "fitted perf" in out.stdout and "fitted nn" in out.stdout and model.stat().st_size > 0
    query = [*cli, "query", str(model), "--variation", "obstacle_height=0.2", "obstacle_width=0.15", "obstacle_position=0.29"]
    out = subprocess.run([*query, "--simulate"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "predicted reward" in out.stdout and "simulated:" in out.stdout and "threshold_1" in out.stdout
    out = subprocess.run([*query, "--method", "nn"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and "nn: theta for" in out.stdout
    out = subprocess.run([*cli, "query", str(model), "--variation", "obstacle_height=2.0", "obstacle_width=0.15", "obstacle_position=0.29"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 2 and "variation[0] (obstacle_height): expected a value in" in out.stderr
