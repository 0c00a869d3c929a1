"""The learning pipeline for real: Optuna studies over Drake episodes, campaigns on processes
and on a Dask LocalCluster, resumption after SIGKILL, datasets K, E, T."""

import os
import re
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


# push: slow (about 20 s); the default suite learns push in test_task_identity.py and test_task_push.py.
@pytest.mark.parametrize("task_name", ["obstacle", pytest.param("push", marks=pytest.mark.slow)])
def test_small_campaign_end_to_end(task_name, tmp_path):
    task = get_task(task_name)
    V = task.sample_variations(3, "lhs", seed=0)
    storage = tmp_path / "c.journal"
    result = run_campaign(
        task_name,
        V,
        storage=storage,
        executor="local",
        workers=2,
        seed=1,
        progress=False,
        settings=BOSettings(n_iterations=15, n_startup=5),
    )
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
    # Every trial kept the task's own metrics and its wall time.
    own = {"obstacle": ("finish_time_s",), "push": ("position_error_m", "orientation_error_deg")}[task_name]
    assert set(own) <= set(task.report_metrics)
    for m in ("total_reward", *own):
        column = data.table[f"metric:{m}"]
        assert column.notna().all(), m
    if task_name == "obstacle":
        assert (
            (data.table["metric:finish_time_s"] > 0) & (data.table["metric:finish_time_s"] <= task.duration + 1e-9)
        ).all()
    else:
        assert (data.table["metric:position_error_m"] >= 0).all()
        assert data.table["metric:orientation_error_deg"].between(0, 180).all()
    assert (data.table["wall_time_s"] > 0).all()
    for suffix in (".parquet", ".csv"):
        path = data.save(tmp_path / f"d{suffix}")
        assert Dataset.load(path).equals(data)


def _count_finished(storage) -> int:
    """Trials in the storage (the running ones too)."""
    import optuna

    total = 0
    for s in optuna.get_all_study_summaries(open_storage(storage), include_best_trial=False):
        total += s.n_trials
    return total


CLI = [sys.executable, "-m", "btmg_oc.cli"]
# The resume tests' campaign: 2 obstacle variations x 12 iterations.
SIGKILL_ARGS = [
    "learn",
    "obstacle",
    "--variations",
    "2",
    "--iterations",
    "12",
    "--startup",
    "4",
    "--seed",
    "5",
    "--quiet",
]


@pytest.fixture(scope="module")
def uninterrupted_12(tmp_path_factory):
    """The resume tests' campaign run without interruption (on 2 workers: the executor does not
    change the trials)."""
    clean = tmp_path_factory.mktemp("clean") / "clean.journal"
    out = subprocess.run(
        [*CLI, *SIGKILL_ARGS, "--workers", "2", "--storage", str(clean)], capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr
    return Dataset.from_storage(clean)


def _children(pid: int) -> list[int]:
    """Living child processes of `pid` (Linux /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(entry))
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has stopped for good
    except OSError:
        return False


def _kill_part_way(args, storage, at_least: int, sig: int = signal.SIGKILL) -> list[int]:
    """Start the CLI campaign, send it `sig` (SIGKILL) once `at_least` trials are in `storage`;
    its child processes at that moment."""
    proc = subprocess.Popen(
        [*CLI, *args, "--storage", str(storage)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        # A shell's background job ignores SIGINT, and a child inherits that: Ctrl-C's default.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 300
    while (
        time.time() < deadline and proc.poll() is None and (not storage.exists() or _count_finished(storage) < at_least)
    ):
        time.sleep(0.2)
    assert proc.poll() is None, "the campaign ended before it could be killed"
    children = _children(proc.pid)
    os.kill(proc.pid, sig)
    proc.wait(timeout=60)
    return children


def _check_resumed(partial: Dataset, resumed: Dataset, uninterrupted: Dataset, n_trials: int) -> None:
    assert len(resumed.table) == n_trials
    assert not resumed.table.duplicated(["variation_index", "trial_index"]).any()
    # Nothing finished before the kill was re-run or lost: the resumed dataset starts with it.
    keys = ["variation_index", "trial_index"]
    head = resumed.table.merge(partial.table[keys], on=keys)
    assert head.equals(partial.table)  # the very same records, wall times included
    assert COMPARED(resumed).equals(COMPARED(uninterrupted))


# The small campaign of the executor tests: 2 obstacle variations x 6 iterations.
V6 = np.array([[0.20, 0.30, 0.285], [0.10, 0.15, 0.295]])  # obstacle_height, _width, _position
SETTINGS6 = BOSettings(n_iterations=6, n_startup=3)
ARGS6 = ["learn", "obstacle", "--iterations", "6", "--startup", "3", "--seed", "0", "--quiet"]


@pytest.fixture(scope="module")
def serial_6(tmp_path_factory):
    """The executor tests' campaign, run in this process: what every executor must give."""
    storage = tmp_path_factory.mktemp("serial") / "serial.journal"
    run_campaign("obstacle", V6, storage=storage, executor="serial", seed=0, progress=False, settings=SETTINGS6)
    return Dataset.from_storage(storage)


def test_cli_variations_csv_on_an_rdb_url(tmp_path, serial_6):
    """`btmg-oc learn --variations-file FILE.csv` with 2 local workers writing to an SQLite URL,
    then `btmg-oc dataset URL --export`: the serial run's trials."""
    import pandas as pd

    names = get_task("obstacle").variation_space.names
    csv = tmp_path / "variations.csv"
    pd.DataFrame(V6, columns=list(names)).to_csv(csv, index=False, float_format="%.17g")
    url = f"sqlite:///{tmp_path / 'campaign.db'}"
    out = subprocess.run(
        [*CLI, *ARGS6, "--variations-file", str(csv), "--workers", "2", "--storage", url],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    assert "obstacle-v000" in out.stdout and "obstacle-v001" in out.stdout
    data = Dataset.from_storage(url)
    assert COMPARED(data).equals(COMPARED(serial_6))
    export = tmp_path / "k.csv"
    out = subprocess.run([*CLI, "dataset", url, "--export", str(export)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "12 evaluations over 2 variations" in out.stdout
    assert Dataset.load(export).equals(data)


def test_dask_local_cluster_campaign_from_cli_and_json(tmp_path, serial_6):
    """`btmg-oc learn --variations-file FILE.json --dask --workers 2`: a real LocalCluster on
    loopback (in the CLI's process) runs the campaign; the serial run's trials."""
    import json

    names = get_task("obstacle").variation_space.names
    spec = tmp_path / "variations.json"
    spec.write_text(json.dumps([dict(zip(names, row)) for row in V6.tolist()]))
    storage = tmp_path / "dask.journal"
    out = subprocess.run(
        [*CLI, *ARGS6, "--variations-file", str(spec), "--dask", "--workers", "2", "--storage", str(storage)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    assert re.search(r"obstacle-v000 +\d+/6 ", out.stdout) and re.search(r"obstacle-v001 +\d+/6 ", out.stdout), (
        out.stdout
    )
    assert COMPARED(Dataset.from_storage(storage)).equals(COMPARED(serial_6))


def _bar_counts(err: str, desc: str, total: int) -> list[tuple[int, str]]:
    """(count, line) of every rendering of the tqdm bar `desc` in captured stderr."""
    out = []
    for seg in err.replace("\n", "\r").split("\r"):
        m = re.match(rf"{re.escape(desc)}:.*\| (\d+)/{total} \[", seg)
        if m:
            out.append((int(m.group(1)), seg))
    return out


def test_serial_progress_moves_with_every_trial(tmp_path, capsys, monkeypatch):
    """On a terminal (stderr says it is one): the campaign's bar and one bar per variation."""
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    run_campaign(
        "obstacle",
        V6,
        storage=tmp_path / "p.journal",
        executor="serial",
        seed=0,
        progress=True,
        settings=BOSettings(n_iterations=3, n_startup=1, sampler="random"),
    )
    err = capsys.readouterr().err
    for name in ("obstacle-v000", "obstacle-v001"):  # a bar of its own, trial by trial
        seen = _bar_counts(err, name, 3)
        counts = [c for c, _ in seen]
        assert {1, 2, 3} <= set(counts) and counts == sorted(counts), (name, err)
        assert any(
            re.search(r"trial/s|s/trial", line) and "best_feasible=" in line and "feasible=" in line
            for c, line in seen
            if c > 1
        )
    counts = [c for c, _ in _bar_counts(err, "obstacle campaign", 6)]
    assert {2, 4, 5, 6} <= set(counts) and counts == sorted(counts), err  # not only once per variation


def test_orphaned_worker_exits():
    """The portable half of "workers die with the campaign": a worker whose parent is not the
    campaign process any more exits (after its trial; Linux kills it at once besides)."""
    code = "import btmg_oc.learn.workers as c; c._PARENT_PID = {pid}; c.exit_if_orphaned(); print('alive')"
    out = subprocess.run(
        [sys.executable, "-c", code.format(pid=os.getpid())], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0 and out.stdout.strip() == "alive", out.stderr  # its parent is this process
    out = subprocess.run([sys.executable, "-c", code.format(pid=1)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and out.stdout == "", out.stderr


def test_workers_must_be_a_positive_integer(tmp_path):
    storage = tmp_path / "w.journal"
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(
            BtmgError, match=r"workers: expected a positive integer \(or None: the number of cores\), got"
        ):
            run_campaign("obstacle", V6, settings=BOSettings(2), storage=storage, workers=bad, progress=False)
    assert not storage.exists()  # refused before anything was written
    out = subprocess.run(
        [*CLI, *ARGS6, "--variations", "1", "--workers", "0", "--storage", str(storage)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert (
        out.returncode == 2
        and "workers: expected a number of processes in [1, 256]" in out.stderr
        and "Traceback" not in out.stderr
    )


def test_resume_after_sigkill_matches_uninterrupted_run(tmp_path, uninterrupted_12):
    args = [*SIGKILL_ARGS, "--workers", "1"]
    killed = tmp_path / "killed.journal"
    _kill_part_way(args, killed, 8)
    partial = Dataset.from_storage(killed)
    assert 5 <= len(partial.table) < 24  # killed part-way through the campaign
    out = subprocess.run([*CLI, *args, "--storage", str(killed)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    _check_resumed(partial, Dataset.from_storage(killed), uninterrupted_12, 24)


@pytest.mark.slow  # about 20 s; the one-worker SIGKILL resume above and the concurrent one below stay
def test_resume_after_sigkill_with_two_workers(tmp_path, uninterrupted_12):
    """SIGKILL of a campaign on 2 local worker processes: the workers die with it (none goes on
    writing to the journal to race the rerun), and the rerun completes the same trials."""
    args = [*SIGKILL_ARGS, "--workers", "2"]
    killed = tmp_path / "killed.journal"
    children = _kill_part_way(args, killed, 8)
    assert len(children) >= 2  # the two workers (and multiprocessing's resource tracker)
    deadline = time.time() + 10
    while time.time() < deadline and any(map(_alive, children)):
        time.sleep(0.1)
    assert not [pid for pid in children if _alive(pid)], "worker processes outlived the killed campaign"
    size = killed.stat().st_size
    time.sleep(1.0)
    assert killed.stat().st_size == size  # nobody writes any more
    partial = Dataset.from_storage(killed)
    assert 2 <= len(partial.table) < 24
    out = subprocess.run([*CLI, *args, "--storage", str(killed)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    _check_resumed(partial, Dataset.from_storage(killed), uninterrupted_12, 24)


def test_study_missing_attributes_is_refused_then_repaired(tmp_path):
    """A kill while a study's attributes were written one by one (the former order wrote the
    variation index last): the dataset refuses such a study, naming it; rerunning the
    campaign writes what is missing and gives the uninterrupted run's trials."""
    import optuna

    from btmg_oc.seeds import derived_seed

    task = get_task("obstacle")
    V = task.sample_variations(3, "lhs", seed=7)
    settings = BOSettings(n_iterations=1, n_startup=1, sampler="random")
    storage = tmp_path / "c.journal"
    run_campaign("obstacle", V[:1], storage=storage, executor="serial", seed=0, progress=False, settings=settings)
    # obstacle-v001: everything but its index, with a finished trial.
    learn_variation(
        task, V[1], seed=derived_seed(0, 1, 3), storage=storage, study_name="obstacle-v001", settings=settings
    )
    # obstacle-v002: killed right after its first attributes, no trial.
    half = optuna.create_study(storage=open_storage(storage), study_name="obstacle-v002", direction="maximize")
    half.set_user_attr("task", "obstacle")
    half.set_user_attr("variation", V[2].tolist())
    with pytest.raises(BtmgError, match="study 'obstacle-v001': has no variation index"):
        Dataset.from_storage(storage)
    run_campaign("obstacle", V, storage=storage, executor="serial", seed=0, progress=False, settings=settings)
    attrs = [
        optuna.load_study(study_name=f"obstacle-v00{i}", storage=open_storage(storage)).user_attrs for i in range(3)
    ]
    assert [a["index"] for a in attrs] == [0, 1, 2]
    assert all(a.keys() == attrs[0].keys() for a in attrs)
    repaired = Dataset.from_storage(storage)
    assert repaired.table["variation_index"].tolist() == [0, 1, 2]
    clean = tmp_path / "clean.journal"
    run_campaign("obstacle", V, storage=clean, executor="serial", seed=0, progress=False, settings=settings)
    assert COMPARED(repaired).equals(COMPARED(Dataset.from_storage(clean)))
    # A half-written study is left out while it has no finished trial, and refused, named, once it has.
    other = open_storage(tmp_path / "other.journal")
    half = optuna.create_study(storage=other, study_name="obstacle-v000", direction="maximize")
    half.set_user_attr("task", "obstacle")
    with pytest.raises(BtmgError, match="holds no btmg-oc study"):
        Dataset.from_storage(other)
    half.add_trial(optuna.trial.create_trial(params={}, distributions={}, value=1.0))
    with pytest.raises(BtmgError, match="study 'obstacle-v000': lacks the attribute.*variation, variation_names"):
        Dataset.from_storage(other)
    # A study without its index and without trials, beside indexed ones, is left out.
    lone = open_storage(tmp_path / "lone.journal")
    first = optuna.create_study(storage=lone, study_name="obstacle-v000", direction="maximize")
    for key, value in attrs[0].items():
        first.set_user_attr(key, value)
    for t in optuna.load_study(study_name="obstacle-v000", storage=open_storage(storage)).get_trials():
        first.add_trial(t)
    empty = optuna.create_study(storage=lone, study_name="obstacle-v001", direction="maximize")
    for key, value in attrs[1].items():
        if key != "index":
            empty.set_user_attr(key, value)
    assert Dataset.from_storage(lone).table.equals(repaired.table.iloc[:1])
    # Two studies of one index.
    twice = open_storage(tmp_path / "twice.journal")
    for name in ("obstacle-v000", "obstacle-v000-copy"):
        copy = optuna.create_study(storage=twice, study_name=name, direction="maximize")
        for key, value in attrs[0].items():
            copy.set_user_attr(key, value)
    with pytest.raises(
        BtmgError, match="study 'obstacle-v000-copy': variation index 0 is also that of study 'obstacle-v000'"
    ):
        Dataset.from_storage(twice)


def test_same_seed_same_dataset_and_seed_matters(tmp_path):
    task = get_task("obstacle")
    v = task.nominal_variation
    runs = []
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        storage = open_storage(tmp_path / f"{name}.journal")
        learn_variation(task, v, seed=seed, storage=storage, settings=BOSettings(n_iterations=8, n_startup=3))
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
        run_campaign("obstacle", [[0.1, 0.2]], settings=BOSettings(2), storage=tmp_path / "x.journal", progress=False)


def test_cli_learn_and_dataset(tmp_path):
    storage = tmp_path / "cli.journal"
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "btmg_oc.cli",
            "learn",
            "obstacle",
            "--variations",
            "1",
            "--iterations",
            "4",
            "--startup",
            "2",
            "--workers",
            "1",
            "--storage",
            str(storage),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert "obstacle-v000" in out.stdout
    export = tmp_path / "k.parquet"
    out = subprocess.run(
        [sys.executable, "-m", "btmg_oc.cli", "dataset", str(storage), "--export", str(export)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0 and "feasible_fraction" in out.stdout and export.exists()
    out = subprocess.run(
        [sys.executable, "-m", "btmg_oc.cli", "dataset", str(tmp_path / "nope.journal")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and "no such file" in out.stderr and "Traceback" not in out.stderr


# Slow (about 60 s: four CLI processes): `make test-slow`. The default suite fits and queries
# through the CLI in test_reliability.py, test_persistence.py and test_cli.py.
@pytest.mark.slow
def test_cli_fit_and_query_on_a_campaign(tmp_path):
    storage = tmp_path / "c.journal"
    V = get_task("obstacle").sample_variations(3, "lhs", seed=4)
    run_campaign(
        "obstacle",
        V,
        storage=storage,
        executor="serial",
        seed=0,
        progress=False,
        settings=BOSettings(n_iterations=8, n_startup=4),
    )
    model = tmp_path / "obstacle.model"
    cli = [sys.executable, "-m", "btmg_oc.cli"]
    out = subprocess.run([*cli, "fit", str(storage), "--out", str(model)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "fitted perf" in out.stdout and "fitted nn" in out.stdout and model.stat().st_size > 0
    query = [
        *cli,
        "query",
        str(model),
        "--variation",
        "obstacle_height=0.2",
        "obstacle_width=0.15",
        "obstacle_position=0.29",
    ]
    out = subprocess.run([*query, "--simulate"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "predicted reward" in out.stdout and "simulated:" in out.stdout and "threshold_1" in out.stdout
    out = subprocess.run([*query, "--method", "nn"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and "nn: theta for" in out.stdout
    out = subprocess.run(
        [
            *cli,
            "query",
            str(model),
            "--variation",
            "obstacle_height=2.0",
            "obstacle_width=0.15",
            "obstacle_position=0.29",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 2 and "variation[0] (obstacle_height): expected a value in" in out.stderr


# The concurrent-trials tests: one obstacle variation, trials two at a time.
CONCURRENT_ARGS = [*SIGKILL_ARGS[:3], "1", *SIGKILL_ARGS[4:], "--workers", "1", "--concurrent-trials", "2"]


@pytest.fixture(scope="module")
def concurrent_12(tmp_path_factory):
    clean = tmp_path_factory.mktemp("concurrent") / "clean.journal"
    out = subprocess.run([*CLI, *CONCURRENT_ARGS, "--storage", str(clean)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return Dataset.from_storage(clean)


def test_concurrent_trials_overlap_and_repeat(tmp_path, concurrent_12):
    """Two trials of one variation really run at once (each trial's episode overlaps the next
    one's), and the fixed schedule gives the same trials to the same seed: in this process as
    from the CLI; a sequential study proposes others."""
    task = get_task("obstacle")
    v = concurrent_12.V[0]
    storage = tmp_path / "again.journal"
    settings = BOSettings(n_iterations=12, n_startup=4, concurrent_trials=2)
    from btmg_oc.seeds import derived_seed

    learn_variation(task, v, settings, seed=derived_seed(5, 0, 3), storage=storage, study_name="obstacle-v000", index=0)
    again = Dataset.from_storage(storage)
    assert COMPARED(again).equals(COMPARED(concurrent_12))
    import optuna

    trials = optuna.load_study(study_name="obstacle-v000", storage=open_storage(storage)).get_trials()
    overlaps = sum(b.datetime_start < a.datetime_complete for a, b in zip(trials, trials[1:]))
    assert overlaps >= 6  # evaluation k + 1 is asked before k is told
    sequential = tmp_path / "sequential.journal"
    learn_variation(task, v, BOSettings(n_iterations=12, n_startup=4), seed=derived_seed(5, 0, 3), storage=sequential)
    assert not np.allclose(Dataset.from_storage(sequential).Theta, concurrent_12.Theta)


def test_concurrent_studies_share_a_callers_episode_pool(tmp_path, concurrent_12):
    """`learn_variation(episodes=...)`: two studies in turn on one pool the caller keeps (as a
    campaign's worker does) give the trials of a pool of their own; a pool of another task's
    workers is refused by name."""
    from btmg_oc.learn.workers import episode_pool
    from btmg_oc.seeds import derived_seed
    from btmg_oc.tasks.registry import task_ref

    task = get_task("obstacle")
    settings = BOSettings(n_iterations=12, n_startup=4, concurrent_trials=2)
    with episode_pool(task_ref(task), 2) as pool:
        for k in range(2):
            storage = tmp_path / f"shared{k}.journal"
            learn_variation(
                task,
                concurrent_12.V[0],
                settings,
                seed=derived_seed(5, 0, 3),
                storage=storage,
                study_name="obstacle-v000",
                index=0,
                episodes=pool,
            )
            assert COMPARED(Dataset.from_storage(storage)).equals(COMPARED(concurrent_12))
    with episode_pool(task_ref(get_task("push")), 1) as other:
        with pytest.raises(BtmgError, match=r"episodes: expected a pool of episode workers for task 'obstacle'"):
            learn_variation(task, concurrent_12.V[0], settings, seed=1, storage=tmp_path / "x.journal", episodes=other)


# SIGINT: slow (about 20 s); Ctrl-C on a campaign is also tested in test_reliability.py.
@pytest.mark.parametrize(
    "sig", [signal.SIGKILL, pytest.param(signal.SIGINT, marks=pytest.mark.slow)], ids=["SIGKILL", "SIGINT"]
)
def test_concurrent_resume_after_a_kill_matches_uninterrupted_run(tmp_path, concurrent_12, sig):
    """Killed with trials running (SIGKILL, or Ctrl-C's SIGINT): the episode processes die with
    the campaign, and the rerun redoes the running ones with their θ, so it ends with the
    uninterrupted run's trials."""
    killed = tmp_path / "killed.journal"
    children = _kill_part_way(CONCURRENT_ARGS, killed, 8, sig)
    deadline = time.time() + 10
    while time.time() < deadline and any(map(_alive, children)):
        time.sleep(0.1)
    assert not [pid for pid in children if _alive(pid)], "episode processes outlived the killed campaign"
    partial = Dataset.from_storage(killed)
    assert 5 <= len(partial.table) < 12
    import optuna

    left = optuna.load_study(study_name="obstacle-v000", storage=open_storage(killed)).get_trials()
    assert any(t.state.name == "RUNNING" and t.params for t in left)  # the rerun has θ to redo
    out = subprocess.run(
        [*CLI, *CONCURRENT_ARGS, "--storage", str(killed)], capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr
    _check_resumed(partial, Dataset.from_storage(killed), concurrent_12, 12)
    if sig == signal.SIGKILL:  # resuming with another number of concurrent trials is refused, by name
        other = [*CONCURRENT_ARGS[:-1], "3"]
        other[other.index("--iterations") + 1] = "14"
        out = subprocess.run([*CLI, *other, "--storage", str(killed)], capture_output=True, text=True, timeout=120)
        assert out.returncode == 2 and "asked 2 at a time, not 3" in out.stderr and "Traceback" not in out.stderr


def test_resume_fails_a_trial_left_waiting(tmp_path):
    """A run killed between enqueueing θ and asking for it leaves a WAITING trial (Optuna's
    `tell` refuses those): the rerun fails it and ends with the uninterrupted run's trials."""
    import optuna

    task = get_task("obstacle")
    short, settings = BOSettings(n_iterations=3, n_startup=3), SETTINGS6
    learn_variation(task, V6[0], short, seed=0, storage=tmp_path / "k.journal", study_name="s")
    study = optuna.load_study(study_name="s", storage=open_storage(tmp_path / "k.journal"))
    study.enqueue_trial(dict(zip(task.parameter_space.names, task.parameter_space.lower)))
    resumed = learn_variation(task, V6[0], settings, seed=0, storage=tmp_path / "k.journal", study_name="s")
    whole = learn_variation(task, V6[0], settings, seed=0, storage=tmp_path / "u.journal", study_name="s")
    states = [t.state.name for t in study.get_trials()]
    assert states.count("FAIL") == 1 and states.count("COMPLETE") == 6 and "WAITING" not in states
    assert np.array_equal(resumed.best_theta, whole.best_theta) and resumed.n_trials == whole.n_trials == 6
    assert COMPARED(Dataset.from_storage(tmp_path / "k.journal")).equals(
        COMPARED(Dataset.from_storage(tmp_path / "u.journal"))
    )


def test_concurrent_trials_bad_values(tmp_path):
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(BtmgError, match=r"concurrent_trials: expected a positive integer, got"):
            BOSettings(concurrent_trials=bad)
    settings = BOSettings(n_iterations=4, n_startup=2, concurrent_trials=2)
    with pytest.raises(BtmgError, match=r"concurrent_trials: expected 1 on executor 'dask'"):
        run_campaign("obstacle", V6, settings=settings, storage=tmp_path / "d.journal", executor="dask", progress=False)
    out = subprocess.run(
        [*CLI, *ARGS6, "--variations", "1", "--concurrent-trials", "0", "--storage", str(tmp_path / "c.journal")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and "--concurrent-trials" in out.stderr and "Traceback" not in out.stderr
