"""Campaigns on a PostgreSQL server (a throw-away one started by the `postgres` fixture of
tests/conftest.py): a Dask worker killed mid-campaign loses and duplicates no trial, and the
rerun's dataset is the uninterrupted run's; a study resumed while an earlier run of it still
goes (a Dask task whose client died runs on) finishes every evaluation index once; a server
stopped mid-campaign is one line, and the rerun after its restart resumes exactly."""

import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import optuna
import psutil  # a dependency of distributed
import pytest
from optuna.trial import TrialState

from btmg_oc import BtmgError
from btmg_oc.learn import BOSettings, Dataset, learn_variation, open_storage
from btmg_oc.tasks import get_task

CLI = [sys.executable, "-m", "btmg_oc.cli"]
N_VARIATIONS, N_ITERATIONS = 3, 6
ARGS = [
    "learn",
    "obstacle",
    "--variations",
    str(N_VARIATIONS),
    "--iterations",
    str(N_ITERATIONS),
    "--startup",
    "3",
    "--dask",
    "--workers",
    "2",
    "--seed",
    "0",
    "--quiet",
]
COMPARED = lambda d: d.table.drop(columns=["wall_time_s"])  # noqa: E731 - wall times differ run to run


def _trials(store: optuna.storages.BaseStorage) -> dict[str, list[optuna.trial.FrozenTrial]]:
    """Every trial of every study, by study name."""
    return {
        s.study_name: optuna.load_study(study_name=s.study_name, storage=store).get_trials(deepcopy=False)
        for s in optuna.get_all_study_summaries(store, include_best_trial=False)
    }


def _count(trials: dict[str, list[optuna.trial.FrozenTrial]], state: TrialState) -> int:
    return sum(t.state == state for ts in trials.values() for t in ts)


def _dask_workers(pid: int) -> list[psutil.Process]:
    """The Dask worker processes of the CLI process `pid`: a LocalCluster keeps its nannies in
    that process and spawns each worker as its child (multiprocessing's resource tracker, its
    other child, is no worker)."""
    return [p for p in psutil.Process(pid).children() if "spawn_main" in " ".join(p.cmdline())]


def _start(url: str, log: Path) -> subprocess.Popen:
    with log.open("w") as err:  # a file, not a pipe: nobody reads it while the run goes on
        return subprocess.Popen([*CLI, *ARGS, "--storage", url], stdout=subprocess.DEVNULL, stderr=err)


def _stop(proc: subprocess.Popen) -> None:
    """Kill a run still going (a failed test) and its worker processes."""
    if proc.poll() is None:
        for child in psutil.Process(proc.pid).children(recursive=True):
            child.kill()
        proc.kill()
    proc.wait()


# Slow (about 70 s): `make test-slow`. The default suite kills journal and PostgreSQL campaigns
# between and mid-trial (below) and a Dask campaign on a journal (test_learn.py).
@pytest.mark.slow
def test_dask_worker_sigkill_on_postgres_loses_and_duplicates_nothing(postgres, tmp_path):
    """`btmg-oc learn ... --storage postgresql://... --dask --workers 2`: one Dask worker is
    SIGKILLed mid-trial and the command rerun until it succeeds; every study then has each
    evaluation index once, and the dataset is that of an uninterrupted run of the same command
    (run meanwhile, into a database of its own)."""
    t0 = time.perf_counter()
    reference, url = postgres.database("uninterrupted"), postgres.database("killed")
    store = open_storage(url)  # the schema, made here: the polls below never race the CLI making it
    clean_run = _start(reference, tmp_path / "uninterrupted.log")
    killed_run = _start(url, tmp_path / "killed.log")
    try:
        # Kill once a trial is stored and both workers are mid-trial: the victim leaves one RUNNING.
        deadline = time.time() + 300
        while time.time() < deadline and killed_run.poll() is None:
            trials = _trials(store)
            if _count(trials, TrialState.COMPLETE) >= 1 and _count(trials, TrialState.RUNNING) >= 2:
                break
            time.sleep(0.2)
        assert killed_run.poll() is None, "the campaign ended before a worker could be killed"
        workers = _dask_workers(killed_run.pid)
        assert len(workers) == 2, workers
        workers[0].send_signal(signal.SIGKILL)
        workers[0].wait(timeout=30)
        # The nanny starts a new worker and the scheduler reruns the victim's study (or the
        # campaign fails); either way it ends.
        killed_rc = killed_run.wait(timeout=300)
        t_killed = time.perf_counter() - t0
        partial = _trials(store)
        assert _count(partial, TrialState.FAIL) + _count(partial, TrialState.RUNNING) >= 1, "no trial was cut off"
        # Rerun the same command until it succeeds (on a complete campaign it changes nothing).
        for _ in range(3):
            out = subprocess.run([*CLI, *ARGS, "--storage", url], capture_output=True, text=True, timeout=300)
            if out.returncode == 0:
                break
        assert out.returncode == 0, out.stderr
        t_rerun = time.perf_counter() - t0 - t_killed

        trials = _trials(store)
        assert len(trials) == N_VARIATIONS
        for name, ts in trials.items():
            done = [t for t in ts if t.state == TrialState.COMPLETE]
            # 0 lost, 0 duplicated: every evaluation index once.
            assert sorted(t.user_attrs["index"] for t in done) == list(range(N_ITERATIONS)), name
            assert all(t.state in (TrialState.COMPLETE, TrialState.FAIL) for t in ts), name
        # The victim's open trial was failed and redone, once.
        assert _count(trials, TrialState.FAIL) == 1, {n: [t.state.name for t in ts] for n, ts in trials.items()}

        assert clean_run.wait(timeout=300) == 0, (tmp_path / "uninterrupted.log").read_text()
        resumed, clean = Dataset.from_storage(url), Dataset.from_storage(reference)
        assert len(resumed.table) == N_VARIATIONS * N_ITERATIONS
        assert COMPARED(resumed).equals(COMPARED(clean))
        print(
            f"killed run {t_killed:.1f} s (exit {killed_rc}), rerun {t_rerun:.1f} s, "
            f"all {time.perf_counter() - t0:.1f} s"
        )
    finally:
        _stop(killed_run)
        _stop(clean_run)


@pytest.mark.parametrize("when", ["between trials", "mid-trial"])
@pytest.mark.parametrize("kind", ["postgres", "journal"])
def test_study_resumed_while_an_earlier_run_goes_on(kind, when, postgres, tmp_path, monkeypatch):
    """Run A of a study is taken over by run B (B starts after A's tell and before its next ask,
    or while A evaluates): A stops before it finishes another trial, and the study holds every
    evaluation index once. Without the takeover mark, A would redo B's indices."""
    task = get_task("obstacle")
    v = task.sample_variations(1, "lhs", seed=0)[0]
    storage = postgres.database() if kind == "postgres" else str(tmp_path / "s.journal")
    settings = BOSettings(n_iterations=5, n_startup=5, sampler="random")
    calls = []

    def run_b() -> None:
        calls.append("B")
        learn_variation(task, v, settings, seed=0, storage=storage, study_name="s")

    def evaluate(theta, variation, seed=0, **_):  # no simulation: the protocol is what is tested
        calls.append("eval")
        if when == "mid-trial" and calls.count("eval") == 3 and "B" not in calls:
            run_b()  # A's trial of index 2 is open
        return SimpleNamespace(reward=float(np.sum(theta)), feasible=True, metrics={}, failure_reason=None, rollouts=())

    monkeypatch.setattr(task, "evaluate", evaluate)
    monkeypatch.setattr(task, "rollout_constraint", lambda result: -1.0)

    def on_trial(frozen: optuna.trial.FrozenTrial) -> None:
        if when == "between trials" and frozen.user_attrs["index"] == 1:
            run_b()

    with pytest.raises(BtmgError, match="resumed by another run meanwhile"):
        learn_variation(task, v, settings, seed=0, storage=storage, study_name="s", on_trial=on_trial)
    trials = optuna.load_study(study_name="s", storage=open_storage(storage)).get_trials()
    done = [t for t in trials if t.state == TrialState.COMPLETE]
    assert sorted(t.user_attrs["index"] for t in done) == list(range(5))
    assert [t.state for t in trials if t.state != TrialState.COMPLETE] == [TrialState.FAIL]  # A's last one


def test_a_server_stopped_mid_campaign_is_one_line_and_the_rerun_resumes(postgres_own, tmp_path):
    """learn on PostgreSQL, the server stopped at once (every connection cut) after a few
    trials: exit 2 with one line naming the storage and what to do, no traceback; after a
    restart the same command resumes, and its dataset is the uninterrupted run's."""
    args = ["learn", "obstacle", "--variations", "1", "--iterations", "7", "--startup", "3", "--seed", "0", "--quiet"]
    reference = postgres_own.database("uninterrupted")
    whole = subprocess.run([*CLI, *args, "--storage", reference], capture_output=True, text=True, timeout=600)
    assert whole.returncode == 0, whole.stderr
    url = postgres_own.database("stopped")
    log = tmp_path / "stderr.log"
    with log.open("w") as err:
        proc = subprocess.Popen([*CLI, *args, "--storage", url], stdout=subprocess.DEVNULL, stderr=err)
    try:
        store = open_storage(url)
        deadline = time.monotonic() + 300
        while _count(_trials(store), TrialState.COMPLETE) < 3:
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        assert postgres_own.stop().returncode == 0
        proc.wait(timeout=300)
    finally:
        _stop(proc)
    text = log.read_text()
    assert proc.returncode == 2, text
    assert "Traceback" not in text, text
    (line,) = [line for line in text.splitlines() if "error:" in line]
    assert line.startswith(f"btmg-oc: error: storage {url!r}: the database failed") and "rerun the same command" in line
    assert postgres_own.start().returncode == 0
    again = subprocess.run([*CLI, *args, "--storage", url], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    mine, theirs = (COMPARED(Dataset.from_storage(u)) for u in (url, reference))
    assert len(mine) == 7 and mine.equals(theirs)
