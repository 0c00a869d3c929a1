"""Storages that heal, writes that refuse bad places, and bad input as one line and exit 2:
through the real CLI (subprocesses), real journals and real Drake episodes."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from btmg_oc import BtmgError
from btmg_oc.learn import Dataset
from btmg_oc.learn.storage import campaign_lock, cut_partial_line, open_storage

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "btmg_oc.cli"]
SHIPPED = REPO / "problems" / "obstacle" / "datasets" / "campaign_20x120_seed0.parquet"
LEARN = ["learn", "obstacle", "--variations", "2", "--startup", "1", "--sampler", "random", "--workers", "1", "--quiet"]


def run(*args: str, timeout: float = 600, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout, cwd=REPO, **kwargs)


def one_error_line(out: subprocess.CompletedProcess) -> str:
    """The CLI's single error line (argparse's usage lines aside); no traceback."""
    assert "Traceback" not in out.stderr, out.stderr
    lines = [line for line in out.stderr.splitlines() if "error:" in line]
    assert len(lines) == 1, out.stderr
    return lines[0]


# ------------------------------------------------------------------------- torn files


def test_cut_partial_line(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_bytes(b'{"a": 1}\n{"b": 2}\n{"c": ')
    assert cut_partial_line(path) == 6
    assert path.read_bytes() == b'{"a": 1}\n{"b": 2}\n'
    assert cut_partial_line(path) == 0  # whole lines stay
    path.write_bytes(b"no newline at all")
    assert cut_partial_line(path) == 17 and path.read_bytes() == b""
    # A whole record whose newline is missing is kept, and gets its newline.
    path.write_bytes(b'{"a": 1}\n{"b": 2}')
    assert cut_partial_line(path) == 0 and path.read_bytes() == b'{"a": 1}\n{"b": 2}\n'


def test_a_journal_record_without_its_newline_is_kept_and_a_cut_one_is_dropped(tmp_path):
    """The last trial's records complete but the file's last newline lost: every trial kept.
    The last record cut at any of its last 200 bytes: that record alone dropped."""
    journal = tmp_path / "c.journal"
    first = run(*LEARN, "--iterations", "2", "--storage", str(journal))
    assert first.returncode == 0, first.stderr
    whole = journal.read_bytes()
    trials = len(Dataset.from_storage(journal).table)
    journal.write_bytes(whole[:-1])
    assert cut_partial_line(journal) == 0 and journal.read_bytes() == whole
    assert len(Dataset.from_storage(journal).table) == trials
    last = whole[:-1].rfind(b"\n") + 1
    for end in range(max(last + 1, len(whole) - 200), len(whole) - 1):
        journal.write_bytes(whole[:end])
        assert cut_partial_line(journal) == end - last
        assert journal.read_bytes() == whole[:last]


def test_a_torn_journal_tail_is_cut_and_the_campaign_resumes(tmp_path):
    journal = tmp_path / "c.journal"
    first = run(*LEARN, "--iterations", "2", "--storage", str(journal))
    assert first.returncode == 0, first.stderr
    before = Dataset.from_storage(journal).table
    with journal.open("ab") as f:  # a crash mid-append: a record without its newline
        f.write(b'{"op_code": 5, "worker_id": "x", "study_id": 0, "datetime_sta')
    again = run(*LEARN, "--iterations", "3", "--storage", str(journal))
    assert again.returncode == 0, again.stderr
    warnings = [line for line in again.stderr.splitlines() if "warning:" in line]
    assert len(warnings) == 1 and "cut a partial last record" in warnings[0], again.stderr
    after = Dataset.from_storage(journal).table
    assert len(after) == 6  # 2 variations x 3: the 4 trials from before kept, 2 new
    kept = after[after["trial_index"] < 2].reset_index(drop=True)
    cols = ["variation_index", "trial_index", "reward", "feasible"]
    assert kept[cols].equals(before[cols])


def test_a_journal_reaches_the_disk_when_a_trial_finishes_and_other_readers_see_every_record(tmp_path, monkeypatch):
    """A trial's details are on the file at once (a second storage on it reads them while the
    trial runs) and go to disk with its finish: one fsync per trial, not one per record."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    journal = tmp_path / "s.journal"
    study = optuna.create_study(storage=open_storage(journal), study_name="s", sampler=optuna.samplers.RandomSampler(0))
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.fstat(fd).st_size), real_fsync(fd))[1])
    trial = study.ask({f"x{i}": optuna.distributions.FloatDistribution(0.0, 1.0) for i in range(4)})
    for key in ("a", "b", "c"):
        trial.set_user_attr(key, key)
    assert synced == []  # 8 records written, none waited for
    other = optuna.load_study(study_name="s", storage=open_storage(journal))
    (running,) = other.get_trials()
    assert running.params == trial.params and running.user_attrs == {"a": "a", "b": "b", "c": "c"}
    study.tell(trial, 1.0)
    assert synced == [journal.stat().st_size]  # the finish, and all before it, on disk
    assert optuna.load_study(study_name="s", storage=open_storage(journal)).best_value == 1.0


# ------------------------------------------------------------------------- one campaign per journal


def test_a_second_campaign_on_a_busy_journal_is_refused(tmp_path):
    journal = tmp_path / "busy.journal"
    with campaign_lock(journal):
        out = run(*LEARN, "--iterations", "1", "--storage", str(journal))
    assert out.returncode == 2
    line = one_error_line(out)
    assert "a campaign is running on it" in line and f"process {os.getpid()}" in line


def test_the_campaign_lock_holds_through_links(tmp_path):
    """A symlink or a hard link to a journal in use is that journal: a second run is refused."""
    journal = tmp_path / "busy.journal"
    journal.write_bytes(b"")
    (tmp_path / "sym.journal").symlink_to(journal)
    os.link(journal, tmp_path / "hard.journal")
    with campaign_lock(journal):
        for other in ("sym.journal", "hard.journal"):
            with pytest.raises(BtmgError, match="a campaign is running on it"):
                with campaign_lock(tmp_path / other):
                    pass
    with campaign_lock(tmp_path / "hard.journal"):  # released: free again
        pass


def test_ctrl_c_exits_130_with_one_line_and_the_rerun_resumes(tmp_path):
    journal = tmp_path / "c.journal"
    proc = subprocess.Popen(
        [*CLI, *LEARN, "--iterations", "20", "--storage", str(journal)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if journal.is_file() and b'"op_code":6' in journal.read_bytes():
            break  # a trial finished (op_code 6: set trial state)
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "btmg-oc: interrupted; rerun the same command to resume"
    assert "Traceback" not in err
    again = run(*LEARN, "--iterations", "20", "--storage", str(journal))
    assert again.returncode == 0, again.stderr
    table = Dataset.from_storage(journal).table
    assert sorted(table.groupby("variation_index")["trial_index"].apply(list).sum()) == sorted(list(range(20)) * 2)


# ------------------------------------------------------------------------- datasets checked against their task


def _dataset_csv(tmp_path: Path, edit) -> Path:
    data = Dataset.load(SHIPPED).subset(lambda t: t["variation_index"] < 2)
    table = data.table.copy()
    edit(table)
    path = tmp_path / "edited.csv"
    meta = {
        "format": "btmg-oc dataset v1",
        "task": data.task,
        "variation_names": list(data.variation_names),
        "theta_names": list(data.theta_names),
        "variation_bounds": data.variation_bounds.tolist(),
        "theta_bounds": data.theta_bounds.tolist(),
    }
    with path.open("w") as f:
        f.write(f"# {json.dumps(meta)}\n")
        table.to_csv(f, index=False)
    return path


def test_a_csv_cut_at_a_row_boundary_is_refused(tmp_path):
    data = Dataset.load(SHIPPED).subset(lambda t: t["variation_index"] < 2)
    path = data.save(tmp_path / "d.csv")
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-5]))  # 5 whole rows gone
    with pytest.raises(BtmgError, match="its header says 240 rows, it holds 235: the file was cut short"):
        Dataset.load(path)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.__setitem__("reward", t["reward"].where(t.index != 3, np.inf)), "column reward: expected finite"),
        (lambda t: t.__setitem__("feasible", 0.7), "column feasible: expected True or False"),
    ],
    ids=["inf reward", "feasible not boolean"],
)
def test_fit_refuses_a_broken_dataset(tmp_path, edit, message):
    path = _dataset_csv(tmp_path, edit)
    out = run("fit", str(path), "--method", "nn", "--out", str(tmp_path / "m.model"))
    assert out.returncode == 2 and message in one_error_line(out)


def test_repeated_trials_and_columns_are_refused_by_name(tmp_path):
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    twice = _dataset_csv(tmp_path, lambda t: None)
    lines = twice.read_text().splitlines(keepends=True)
    twice.write_text("".join([*lines, lines[5]]))  # a trial's row again at the end
    with pytest.raises(BtmgError, match=r"edited\.csv'.*trial 3 of variation 0 appears more than once"):
        Dataset.load(twice)
    header, names, *rows = _dataset_csv(tmp_path, lambda t: None).read_text().splitlines(keepends=True)
    repeated = tmp_path / "repeated.csv"  # pandas alone would read the second "reward" as "reward.1"
    repeated.write_text(header + names.rstrip("\n") + ",reward\n" + "".join(r.rstrip("\n") + ",0.0\n" for r in rows))
    with pytest.raises(BtmgError, match=r"repeated\.csv'.*the column 'reward' appears more than once"):
        Dataset.load(repeated)
    data = Dataset.load(SHIPPED).subset(lambda t: t["variation_index"] < 1)
    saved = pq.read_table(data.save(tmp_path / "d.parquet"))
    doubled = pa.Table.from_arrays([*saved.columns, saved.column("reward")], names=[*saved.schema.names, "reward"])
    pq.write_table(doubled.replace_schema_metadata(saved.schema.metadata), tmp_path / "doubled.parquet")
    with pytest.raises(BtmgError, match=r"doubled\.parquet'.*the column 'reward' appears more than once"):
        Dataset.load(tmp_path / "doubled.parquet")
    table = pd.concat([data.table, data.table.iloc[[7]]])
    with pytest.raises(BtmgError, match="table: trial 7 of variation 0 appears more than once"):
        Dataset.from_table(
            data.task, data.variation_names, data.theta_names, table, data.variation_bounds, data.theta_bounds
        )


def test_fit_refuses_a_task_that_disagrees_with_the_dataset(tmp_path):
    out = run("fit", str(SHIPPED), "--method", "nn", "--task", "push", "--out", str(tmp_path / "m.model"))
    assert out.returncode == 2
    assert "--task: 'push', but STORAGE" in one_error_line(out)


def test_fit_refuses_a_dataset_outside_its_task(tmp_path):
    path = _dataset_csv(tmp_path, lambda t: t.__setitem__("theta:via_1_z", t["theta:via_1_z"] + 1.0))
    out = run("fit", str(path), "--method", "nn", "--out", str(tmp_path / "m.model"))
    assert out.returncode == 2 and "outside the bounds of task 'obstacle'" in one_error_line(out)


def test_a_dataset_outside_its_task_is_refused(tmp_path):
    from btmg_oc.tasks import get_task

    obstacle = get_task("obstacle")
    data = Dataset.load(SHIPPED).subset(lambda t: t["variation_index"] < 2)
    data.check_against(obstacle)
    with pytest.raises(BtmgError, match="holds evaluations of task 'obstacle', not 'push'"):
        data.check_against(get_task("push"))
    table = data.table.copy()
    table.loc[5, "theta:via_1_z"] = 0.9  # above the task's bound 0.55
    outside = Dataset.from_table(
        data.task, data.variation_names, data.theta_names, table, data.variation_bounds, data.theta_bounds
    )
    with pytest.raises(
        BtmgError, match=r"row 5 has theta via_1_z = 0.9, outside the bounds of task 'obstacle': \[-0.05, 0.55\]"
    ):
        outside.check_against(obstacle)


# ------------------------------------------------------------------------- bad input: one line, exit 2


def _binary_config(tmp_path: Path) -> str:
    path = tmp_path / "bin.toml"
    path.write_bytes(bytes(range(256)))
    return str(path)


BAD = [
    (("episode", "obstacle", "--seed", "-1"), "argument --seed: expected a seed"),
    (("learn", "obstacle", "--variations", "1000000000000000", "--storage", "x.journal"), "argument --variations"),
    (("learn", "obstacle", "--variations", "2", "--storage", "x.journal", "--scheduler", "notaurl"), "--scheduler"),
    (("learn", "obstacle", "--variations", "2", "--storage", "sqlite://"), "in-memory SQLite"),
    (("learn", "obstacle", "--variations", "2", "--storage", "/proc/x.journal"), "not writable"),
    (("demo", "--workers", "0"), "argument --workers: expected a number of processes in [1, 256], got 0"),
    (("episode", "obstacle", "--rollouts", "100000000000000000000"), "--rollouts: expected an integer in [1, 1000]"),
    (("episode", "obstacle", "--variation", "obstacle_height=0.1", "obstacle_height=0.2"), "given twice"),
    (("episode", "obstacle", "--theta", "via_1_z=nan"), "expected a finite number"),
    (("episode", "obstacle", "--record", "/proc/x.html"), "is not writable"),
    (("episode", "obstacle", "--record", "."), "it is a folder"),
    (("dataset", "x.journal", "--export", "/proc/d.csv"), "is not writable"),
    (("dataset", "x.journal", "--export", "d.txt"), "expected a .parquet or .csv file path"),
    (("study", "obstacle", "--out", "/proc/study"), "is not writable"),
    (("fit", str(SHIPPED), "--method", "nn", "--out", "/proc/m.model"), "is not writable"),
    (("study", "obstacle", "--config", "BINARY", "--out", "OUT"), "expected a text file"),
    (("ik",), "the following arguments are required"),
]


@pytest.mark.parametrize("args, message", BAD, ids=[" ".join(a)[:60] for a, _ in BAD])
def test_bad_input_gives_one_line_and_exit_2(tmp_path, args, message):
    args = [_binary_config(tmp_path) if a == "BINARY" else str(tmp_path / "out") if a == "OUT" else a for a in args]
    out = run(*args, timeout=120)
    assert out.returncode == 2, out.stderr
    assert message in one_error_line(out)


def test_ik_help_prints_and_exits_0():
    out = run("ik", "--help", timeout=60)
    assert out.returncode == 0 and "TCP x in world (m)" in out.stdout


def test_query_refuses_an_optimizer_for_a_method_without_one(tmp_path):
    model = tmp_path / "nn.model"
    fit = run("fit", str(SHIPPED), "--method", "nn", "--out", str(model))
    assert fit.returncode == 0, fit.stderr
    out = run(
        "query",
        str(model),
        "--method",
        "nn",
        "--optimizer",
        "ipopt",
        "--variation",
        "obstacle_height=0.2",
        "obstacle_width=0.2",
        "obstacle_position=0.3",
    )
    assert out.returncode == 2
    line = one_error_line(out)
    assert "--optimizer" in line and "--method nn" in line
    # Checked from the header, before the model loads: with its data replaced by garbage (its
    # size and checksum in the header made to match), the answers are the same.
    import hashlib

    magic, header, _ = model.read_bytes().split(b"\n", 2)
    garbage = b"not a model's data"
    meta = dict(json.loads(header)["payload"], bytes=len(garbage), sha256=hashlib.sha256(garbage).hexdigest())
    header = json.dumps(dict(json.loads(header), payload=meta)).encode()
    model.write_bytes(magic + b"\n" + header + b"\n" + garbage)
    variation = ["--variation", "obstacle_height=0.2", "obstacle_width=0.2", "obstacle_position=0.3"]
    for args, expected in (
        (["--method", "nn", "--optimizer", "ipopt", *variation], "--optimizer: only for the PerF methods"),
        (["--method", "perf+3", *variation], "got 'perf+3' (fit it with `btmg-oc fit STORAGE --method perf+3`)"),
        (["--method", "nn", *variation[:3]], "--variation: expected values for obstacle_height, obstacle_width"),
        (["--method", "nn", *variation], "corrupted"),
    ):
        out = run("query", str(model), *args)
        assert out.returncode == 2 and expected in one_error_line(out), (args, out.stderr)


def test_storage_errors_are_checked_before_any_work(tmp_path):
    with pytest.raises(BtmgError, match="in-memory SQLite"):
        open_storage("sqlite:///:memory:")
    with pytest.raises(BtmgError, match="not writable"):
        open_storage("/proc/c.journal")


# ------------------------------------------------------------------------- secrets


def test_a_storage_password_is_never_printed(tmp_path):
    from btmg_oc.errors import BtmgError, mask_secrets

    url = "postgresql://btmg:S3cretPW@127.0.0.1:1/obstacle"
    assert mask_secrets(f"storage {url!r}: x") == "storage 'postgresql://btmg:***@127.0.0.1:1/obstacle': x"
    assert mask_secrets("runs/a.journal and sqlite:///x.db") == "runs/a.journal and sqlite:///x.db"
    assert "S3cretPW" not in str(BtmgError(f"storage {url}: cannot open"))
    for args in (
        ("dataset", url),
        ("fit", url, "--out", str(tmp_path / "m.model")),
        ("learn", "obstacle", "--variations", "1", "--iterations", "1", "--storage", url, "--quiet"),
        ("learn", "obstacle", "--variations", "1", "--iterations", "1", "--storage", url, "--quiet", "--json"),
    ):
        out = run(*args)
        assert out.returncode == 2, (args, out.stderr)
        assert "S3cretPW" not in out.stderr + out.stdout, (args, out.stderr)
        assert "btmg:***@127.0.0.1" in one_error_line(out), out.stderr


def test_a_journal_that_cannot_be_written_is_still_read(tmp_path, monkeypatch):
    """`dataset` and `fit` only read: a journal in a folder this user cannot write to (a
    read-only mount; root passes every permission bit, so the probe is what is replaced here)
    is read from a private copy, torn tail and all, and left as it is."""
    import btmg_oc.learn.storage as storage

    journal = tmp_path / "c.journal"
    first = run(*LEARN, "--iterations", "2", "--storage", str(journal))
    assert first.returncode == 0, first.stderr
    expected = Dataset.from_storage(journal).table
    with journal.open("ab") as f:
        f.write(b'{"op_code": 5, "worker_id": "x", "stu')
    before = journal.read_bytes()
    monkeypatch.setattr(storage, "writable_folder", lambda folder: False)
    got = Dataset.from_storage(journal).table
    assert got.drop(columns="wall_time_s").equals(expected.drop(columns="wall_time_s"))
    assert journal.read_bytes() == before
    with pytest.raises(BtmgError, match="not writable"):
        storage.open_storage(journal)  # a campaign would append: refused by name


def _permissions_hold() -> list[str]:
    """A command prefix under which file permissions bind: none for an ordinary user; as root
    (which passes every permission bit) setpriv dropping the capabilities that bypass them."""
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.fail("running as root without setpriv (util-linux): file permissions cannot be made to bind")
    caps = "-dac_override,-dac_read_search,-fowner"
    return [setpriv, f"--bounding-set={caps}", f"--inh-caps={caps}"]


def test_a_read_only_sqlite_database_is_read_and_a_campaign_on_it_refused(tmp_path):
    """A read-only SQLite file in a read-only folder: `dataset` reads it; `learn` on it stops
    before any trial with one line naming the storage and what to do, the file untouched; made
    writable again, the same command resumes and ends as an uninterrupted run."""
    folder = tmp_path / "ro"
    folder.mkdir()
    db = folder / "c.db"
    url = f"sqlite:///{db}"
    assert run(*LEARN, "--iterations", "2", "--storage", url).returncode == 0
    args = [*LEARN, "--iterations", "4", "--storage", url]
    before = db.read_bytes()
    db.chmod(0o444)
    folder.chmod(0o555)
    try:
        bound = _permissions_hold()
        read = subprocess.run([*bound, *CLI, "dataset", url], capture_output=True, text=True, cwd=REPO, timeout=300)
        assert read.returncode == 0 and "obstacle-v001" in read.stdout, read.stderr
        write = subprocess.run([*bound, *CLI, *args], capture_output=True, text=True, cwd=REPO, timeout=300)
        assert write.returncode == 2, write.stderr
        line = one_error_line(write)
        assert (
            f"storage {url!r}: the SQLite file or its folder is read-only" in line and "rerun the same command" in line
        )
        assert db.read_bytes() == before
    finally:
        folder.chmod(0o755)
        db.chmod(0o644)
    _rerun_equals_uninterrupted(args, url, f"sqlite:///{tmp_path / 'whole.db'}", 4)


def test_repeated_name_value_options_add_up():
    """`--variation a=… --variation b=…` gives both entries (it used to keep the last option);
    one name twice is refused by name."""
    both = run("tree", "export", "obstacle", "--variation", "obstacle_height=0.2", "--variation", "obstacle_width=0.2")
    one = run("tree", "export", "obstacle", "--variation", "obstacle_height=0.2", "obstacle_width=0.2")
    assert both.returncode == one.returncode == 0, both.stderr
    assert both.stdout == one.stdout and "variation: obstacle_height=0.2, obstacle_width=0.2," in both.stdout
    twice = run("episode", "obstacle", "--theta", "via_1_x=0.1", "--theta", "via_1_x=0.2")
    assert twice.returncode == 2 and "--theta via_1_x: given twice" in one_error_line(twice)


def test_a_hostile_journal_is_refused_by_name(tmp_path):
    """A first record nested 100,000 deep, and an 8 GiB sparse file with no newline: one
    error line each, no RecursionError or MemoryError."""
    nested = tmp_path / "nested.journal"
    nested.write_text("[" * 100_000 + "\n")
    sparse = tmp_path / "sparse.journal"
    with sparse.open("wb") as f:
        f.truncate(8 * 2**30)
    for path in (nested, sparse):
        out = run("dataset", str(path))
        assert out.returncode == 2 and "not an Optuna journal" in one_error_line(out), out.stderr


def test_demo_out_and_binary_records_are_refused_by_name(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    out = run("demo", "--out", str(afile))
    assert out.returncode == 2 and "--out: expected a folder path where files can be written" in one_error_line(out)
    study = tmp_path / "study"
    (study / "obstacle" / "rep0").mkdir(parents=True)
    (study / "study.json").write_text("{}")
    (study / "obstacle" / "rep0" / "episodes.jsonl").write_bytes(bytes(range(256)) * 10)
    out = run("study", "all", "--report-only", "--out", str(study))
    assert out.returncode == 2 and "got binary data" in one_error_line(out)


def _rerun_equals_uninterrupted(args: list[str], storage, whole, iterations: int) -> None:
    """The same `learn` command rerun after a fault ends with the trials of an uninterrupted
    run of `iterations` on `whole` (LEARN's 2 variations)."""
    again = run(*args)
    assert again.returncode == 0, again.stderr
    assert run(*LEARN, "--iterations", str(iterations), "--storage", str(whole)).returncode == 0
    cols = ["variation_index", "trial_index", "reward", "feasible"]
    mine, theirs = (Dataset.from_storage(p).table[cols] for p in (storage, whole))
    assert len(mine) == 2 * iterations and mine.equals(theirs)


def test_a_file_size_limit_mid_campaign_is_one_line_and_the_rerun_resumes(tmp_path):
    """learn under RLIMIT_FSIZE: the journal cannot grow past the limit, the command stops
    with one line (exit 2) saying what to do, and the rerun without the limit ends with every
    trial of an uninterrupted run."""
    import resource

    journal = tmp_path / "c.journal"
    args = [*LEARN, "--iterations", "6", "--storage", str(journal)]

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    out = run(*args, preexec_fn=small_files)
    assert out.returncode == 2, out.stderr
    line = one_error_line(out)
    assert (
        f"writing {str(journal)!r}: File too large; raise the file-size limit" in line
        and "rerun the same command" in line
    )
    _rerun_equals_uninterrupted(args, journal, tmp_path / "whole.journal", 6)


def test_a_full_disk_mid_campaign_is_one_line_and_the_rerun_resumes(tmp_path):
    """learn with its journal on a 16 kB tmpfs: the disk fills mid-campaign (ENOSPC), the
    command stops with one line (exit 2) saying what to do; the file system grown, the same
    command resumes and ends with every trial of an uninterrupted run."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(disk)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (root with CAP_SYS_ADMIN needed): {mounted.stderr.decode().strip()}")
    try:
        journal = disk / "c.journal"
        args = [*LEARN, "--iterations", "6", "--storage", str(journal)]
        out = run(*args)
        assert out.returncode == 2, out.stderr
        line = one_error_line(out)
        assert f"writing {str(journal)!r}: No space left on device; free some space" in line
        assert "rerun the same command" in line
        assert subprocess.run(["mount", "-o", "remount,size=10m", str(disk)]).returncode == 0
        _rerun_equals_uninterrupted(args, journal, tmp_path / "whole.journal", 6)
    finally:
        subprocess.run(["umount", str(disk)])


def test_study_under_a_file_size_limit_is_one_line(tmp_path):
    """A study that cannot write its files (RLIMIT_FSIZE) stops with one line saying what to do."""
    import resource

    def small_files():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (2_000, 2_000))

    out = run(
        "study", "obstacle", "--config", str(REPO / "studies" / "paper.toml"), "--out", str(tmp_path / "s"),
        preexec_fn=small_files,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    line = one_error_line(out)
    assert "File too large; raise the file-size limit (ulimit -f)" in line and "rerun the same command" in line


def test_an_sqlite_database_under_a_file_size_limit_is_one_line_and_the_rerun_resumes(tmp_path):
    """SQLite's file cannot grow past RLIMIT_FSIZE (100 kB: less than its tables need): one
    line naming the storage and what to do (exit 2); the rerun without the limit ends as an
    uninterrupted run."""
    import resource

    url = f"sqlite:///{tmp_path / 'c.db'}"
    args = [*LEARN, "--iterations", "4", "--storage", url]

    def small_files():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))

    out = run(*args, preexec_fn=small_files)
    assert out.returncode == 2, out.stderr
    line = one_error_line(out)
    assert f"storage {url!r}:" in line and "raise the file-size limit" in line and "rerun the same command" in line
    _rerun_equals_uninterrupted(args, url, f"sqlite:///{tmp_path / 'whole.db'}", 4)
