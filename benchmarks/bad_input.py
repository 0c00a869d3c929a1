"""`python -m benchmarks.bad_input [--out docs/reliability_cases.md]`: run every bad-input and
fault case against the real CLI and tabulate its exit code and message.

`CASES` is the one list of cases: this command runs each as a subprocess `python -m
btmg_oc.cli ...` in a scratch folder (a small journal, its CSV export and a model are made
first), and `tests/test_bad_input.py` runs the same list in the default suite (in-process
through `btmg_oc.cli.main` where a case allows it). The table says what was tried, the exit
code, the one line the CLI printed on stderr, and whether it held: the expected code, no
traceback, for bad input exactly one error line saying what the case expects (the field or
file it names), and the case's own checks (no code run from a file, the old file intact
where a write failed, the trials complete after a resume).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "btmg_oc.cli"]
SHIPPED = REPO / "problems" / "obstacle" / "datasets" / "campaign_20x120_seed0.parquet"
VARIATION = ["--variation", "obstacle_height=0.2", "obstacle_width=0.2", "obstacle_position=0.3"]
LEARN = ["learn", "obstacle", "--variations", "2", "--startup", "1", "--sampler", "random", "--workers", "1", "--quiet"]
PASSWORD_URL = "postgresql://btmg:S3cretPW@127.0.0.1:1/obstacle"
INTERRUPTED = "btmg-oc: interrupted; rerun the same command to resume"
# The cases of tests/test_bad_input.py, their wall time in all (measured, for the docs' paragraph).
CI_SECONDS = 13


@dataclass(frozen=True)
class Result:
    """How a command ended: its exit code and what it printed."""

    code: int
    stdout: str
    stderr: str


@dataclass
class Run:
    """A case's command and how it must end."""

    args: list[str]
    expect: int = 2
    # What the one error line must contain (every fragment): the field, option or file it
    # names. Required where the case expects exit 2.
    says: str | tuple[str, ...] = ()
    # The case's own checks: (what must hold, the test of it on the command's result).
    checks: Sequence[tuple[str, Callable[[Result], bool]]] = ()
    limit_bytes: int | None = None  # RLIMIT_FSIZE in the child: writes beyond it fail (EFBIG)
    prefix: Sequence[str] = ()  # run under this command (setpriv)
    interrupt: Path | None = None  # SIGINT once a trial has finished in this journal (Ctrl-C)
    after: Callable[[], None] | None = None  # run once the command ended, however it ended

    @property
    def own_process(self) -> bool:
        """Whether the case needs a process of its own (a limit, a signal, other privileges):
        otherwise `btmg_oc.cli.main(args)` in-process is the same command."""
        return self.limit_bytes is not None or bool(self.prefix) or self.interrupt is not None


@dataclass(frozen=True)
class Case:
    id: str  # the test's id
    kind: str
    name: str  # what was tried, as the table says it
    make: Callable[[Scratch, Path], Run]  # writes the case's files in its own folder; its command
    # A case whose end state this one continues (run first, in the same scratch, if it has not run).
    needs: str = ""
    # The default-suite test that runs this case's scenario (with checks at least as strict),
    # for a case too costly to run twice in CI (it runs a campaign's trials, most in processes of
    # their own).
    covered_by: str = ""


@dataclass(frozen=True)
class Outcome:
    id: str
    kind: str
    name: str
    code: int
    message: str
    problems: tuple[str, ...]  # what did not hold; none: the case held

    @property
    def held(self) -> bool:
        return not self.problems


Cli = Callable[[list[str], Path], Result]
T = TypeVar("T")


def run_subprocess(run: Run, cwd: Path, timeout: float = 600) -> Result:
    """`run` as `python -m btmg_oc.cli ...` in `cwd`."""
    limit_bytes = run.limit_bytes

    def limit() -> None:  # in the child: writes beyond the limit fail (EFBIG) instead of killing it
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    command = [*run.prefix, *CLI, *run.args]
    if run.interrupt is not None:
        proc = subprocess.Popen(command, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _wait_for_a_trial(run.interrupt, proc)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
        return Result(proc.returncode, out, err)
    done = subprocess.run(
        command,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=limit if limit_bytes is not None else None,
    )
    return Result(done.returncode, done.stdout, done.stderr)


def _subprocess_cli(args: list[str], cwd: Path) -> Result:
    return run_subprocess(Run(args), cwd)


def _wait_for_a_trial(journal: Path, proc: subprocess.Popen, timeout: float = 300) -> None:
    """Until a trial has finished in `journal` (op_code 6: a trial's state set) or `proc` ended."""
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if journal.is_file() and b'"op_code":6' in journal.read_bytes():
            return
        time.sleep(0.2)


class Scratch:
    """The scratch folder of a run of the cases and what the cases share, each made once on
    first use by `cli` (which must succeed): a small obstacle journal, its CSV export, an nn
    model, the user's task folders. A case writes in its own folder and leaves these intact."""

    def __init__(self, work: Path, cli: Cli = _subprocess_cli) -> None:
        self.work = work
        self._cli = cli
        self._made: dict[str, object] = {}
        self.ran: set[str] = set()  # the cases run so far

    def once(self, key: str, make: Callable[[], T]) -> T:
        if key not in self._made:
            self._made[key] = make()
        return self._made[key]  # type: ignore[return-value]

    def cli(self, args: list[str]) -> Result:
        """A command that sets up a case: it must succeed."""
        result = self._cli(args, self.work)
        if result.code != 0:
            raise RuntimeError(f"setting up: {' '.join(args)} exited {result.code}:\n{result.stderr[-2000:]}")
        return result

    def _made_by(self, key: str, path: Path, args: list[str]) -> Path:
        def make() -> Path:
            self.cli(args)
            return path

        return self.once(key, make)

    @property
    def journal(self) -> Path:
        """An obstacle campaign: 2 variations x 2 random trials."""
        path = self.work / "c.journal"
        return self._made_by("journal", path, [*LEARN, "--iterations", "2", "--storage", str(path)])

    @property
    def dataset(self) -> Path:
        """The journal's CSV export."""
        path = self.work / "d.csv"
        return self._made_by("dataset", path, ["dataset", str(self.journal), "--export", str(path)])

    @property
    def model(self) -> Path:
        """An nn model of the shipped campaign."""
        path = self.work / "nn.model"
        return self._made_by("model", path, ["fit", str(SHIPPED), "--method", "nn", "--out", str(path)])

    @property
    def tasks(self) -> Path:
        """The user's task folders (`_write_user_tasks`)."""
        return self.once("tasks", lambda: _write_user_tasks(self.work))

    def background(self, args: list[str], journal: Path) -> Callable[[], None]:
        """Start `btmg-oc args` (a campaign on `journal`), wait for its first trial; a function
        that stops it (Ctrl-C)."""
        proc = subprocess.Popen([*CLI, *args], cwd=self.work, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _wait_for_a_trial(journal, proc)

        def stop() -> None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.communicate(timeout=120)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()

        return stop


def _line(out: Result) -> str:
    lines = [ln for ln in out.stderr.splitlines() if "error:" in ln or "warning:" in ln or "interrupted" in ln]
    return (lines[-1] if lines else (out.stdout.strip().splitlines() or [""])[-1])[:160]


def verdict(run: Run, res: Result) -> tuple[str, ...]:
    """What did not hold of `run`'s result `res` (none: the case held)."""
    problems = []
    if res.code != run.expect:
        problems.append(f"exit {res.code}, expected {run.expect}")
    if "Traceback" in res.stderr:
        problems.append("a traceback on stderr")
    if run.expect == 2:
        says = (run.says,) if isinstance(run.says, str) else run.says
        lines = [ln for ln in res.stderr.splitlines() if "error:" in ln]
        if not says:
            problems.append("the case says nothing its error line must name")
        if len(lines) != 1:
            problems.append(f"{len(lines)} error lines on stderr, expected one")
        else:
            problems += [f"the error line does not say {s!r}" for s in says if s not in lines[0]]
    for what, holds in run.checks:
        try:
            if not holds(res):
                problems.append(f"not so: {what}")
        except Exception as exc:  # a check on what the command left (a storage it did not make)
            problems.append(f"not so: {what} ({type(exc).__name__}: {exc})")
    return tuple(problems)


def execute(case: Case, scratch: Scratch, in_process: Cli | None = None) -> tuple[Outcome, Result]:
    """Run `case` in `scratch` (the case it continues first, if that has not run): through
    `in_process` where given and the case needs no process of its own, else a subprocess."""
    if case.needs and case.needs not in scratch.ran:
        execute(BY_ID[case.needs], scratch, in_process)
    folder = scratch.work / case.id
    folder.mkdir(exist_ok=True)
    run = case.make(scratch, folder)
    try:
        if in_process is not None and not run.own_process:
            res = in_process(run.args, scratch.work)
        else:
            res = run_subprocess(run, scratch.work)
    finally:
        if run.after is not None:
            run.after()
    scratch.ran.add(case.id)
    return Outcome(case.id, case.kind, case.name, res.code, _line(res), verdict(run, res)), res


# ------------------------------------------------------------------------- the cases

CASES: list[Case] = []


def case(id: str, kind: str, name: str, needs: str = "", covered_by: str = ""):
    """Add the decorated `make(scratch, folder) -> Run` to CASES."""

    def add(make: Callable[[Scratch, Path], Run]) -> Callable[[Scratch, Path], Run]:
        CASES.append(Case(id, kind, name, make, needs, covered_by))
        return make

    return add


def simple(id: str, kind: str, name: str, args: list[str], says: str | tuple[str, ...] = (), **run) -> None:
    """A case whose command needs no files of its own."""
    CASES.append(Case(id, kind, name, lambda s, f: Run(list(args), says=says, **run)))


def _trials_complete(storage: str | Path, per_variation: int) -> Callable[[Result], bool]:
    """The storage holds each of LEARN's 2 variations' trials 0..per_variation-1 once."""

    def holds(_res: Result) -> bool:
        from btmg_oc.learn import Dataset

        table = Dataset.from_storage(storage).table
        got = table.groupby("variation_index")["trial_index"].apply(sorted).tolist()
        return got == [list(range(per_variation))] * 2

    return holds


class _Hostile:
    """Unpickled, it creates the file `marker` (a pickle's __reduce__ may name any callable)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').close()",))


@case("hostile-pickle", "code execution", "query on a model file holding a hostile pickle")
def _(s: Scratch, f: Path) -> Run:
    marker, hostile = f / "ran-code", f / "hostile.model"
    hostile.write_bytes(b"BTMGOC-MODEL\n" + pickle.dumps({"header": {}, "model": _Hostile(marker)}, protocol=5))
    return Run(
        ["query", str(hostile), *VARIATION],
        says=f"model {str(hostile)!r}: an old btmg-oc model file (pickle, format v1)",
        checks=[("no code ran from the file", lambda r: not marker.exists())],
    )


@case(
    "torn-journal-learn",
    "torn journal",
    "learn again after a crash left a partial last record",
    covered_by="tests/test_reliability.py::test_a_torn_journal_tail_is_cut_and_the_campaign_resumes",
)
def _(s: Scratch, f: Path) -> Run:
    from btmg_oc.learn import Dataset

    journal = f / "c.journal"
    shutil.copyfile(s.journal, journal)
    cols = ["variation_index", "trial_index", "reward", "feasible"]
    before = Dataset.from_storage(journal).table[cols]
    with journal.open("ab") as out:
        out.write(b'{"op_code":4,"worker_id":"x","study_id":0,"datetime_sta')

    def kept(_res: Result) -> bool:
        after = Dataset.from_storage(journal).table[cols]
        return after[after["trial_index"] < 2].reset_index(drop=True).equals(before.reset_index(drop=True))

    return Run(
        [*LEARN, "--iterations", "3", "--storage", str(journal)],
        expect=0,
        checks=[
            ("a warning that the partial record was cut", lambda r: "cut a partial last record" in r.stderr),
            ("2 x 3 trials", _trials_complete(journal, 3)),
            ("the trials from before kept as they were", kept),
        ],
    )


@case("fit-over-its-journal", "overwrite", "fit X.journal --out X.journal")
def _(s: Scratch, f: Path) -> Run:
    journal = f / "c.journal"
    shutil.copyfile(s.journal, journal)
    before = journal.read_bytes()
    return Run(
        ["fit", str(journal), "--out", str(journal)],
        says=f"--out: expected a file other than the campaign STORAGE; --out {str(journal)!r} is the same file",
        checks=[("the journal unchanged", lambda r: journal.read_bytes() == before)],
    )


@case("export-disk-full", "overwrite", "dataset --export over an old file, the disk full mid-write (RLIMIT_FSIZE)")
def _(s: Scratch, f: Path) -> Run:
    old = f / "d.csv"
    old.write_bytes(b"# the old file, unlike the export\n" + s.dataset.read_bytes())
    before = old.read_bytes()
    return Run(
        ["dataset", str(s.journal), "--export", str(old)],
        says=f"path {str(old)!r}: could not write it (File too large); the file there before, if any, is unchanged",
        limit_bytes=s.dataset.stat().st_size // 2,
        checks=[("the old file intact", lambda r: old.read_bytes() == before)],
    )


@case("csv-cut-at-a-row", "overwrite", "fit on a CSV cut at a row boundary")
def _(s: Scratch, f: Path) -> Run:
    cut = f / "cut.csv"
    cut.write_text("".join(s.dataset.read_text().splitlines(keepends=True)[:-2]))
    return Run(["fit", str(cut), "--out", str(f / "m.model")], says=(f"dataset {str(cut)!r}", "the file was cut short"))


# -- paths: each option given a place it cannot write (in /proc) and a folder or file instead.
_PATHS = {
    "--record": (
        ["episode", "obstacle", "--record"],
        "/proc/x.html",
        "--record: expected a writable file path for the HTML recording",
    ),
    "--export": (["dataset", "JOURNAL", "--export"], "/proc/x.csv", "--export: expected a .parquet or .csv file path"),
    "fit --out": (
        ["fit", str(SHIPPED), "--method", "nn", "--out"],
        "/proc/x",
        "--out: expected a model file path in an existing folder",
    ),
    "study --out": (
        ["study", "obstacle", "--out"],
        "/proc/x",
        "--out: expected a folder path where files can be written",
    ),
}


def _path_case(option: str, where: str) -> None:
    args, proc, expected = _PATHS[option]

    def make(s: Scratch, f: Path) -> Run:
        command = [str(s.journal) if a == "JOURNAL" else a for a in args]
        if where == "in /proc":
            return Run([*command, proc], says=(expected, f"got {proc!r}: folder '/proc' is not writable"))
        if option == "study --out":  # a file where the folder would go
            afile = f / "afile"
            afile.write_text("x")
            return Run([*command, str(afile)], says=(expected, f"got {str(afile)!r}: it is a file"))
        return Run([*command, str(f)], says=(expected, f"got {str(f)!r}: it is a folder"))

    slug = option.replace("--", "").replace(" ", "-")
    name = f"{option} {where}"
    CASES.append(Case(f"{slug}-{where.split()[-1].strip('/')}", "paths", name, make))


for _option in _PATHS:
    _path_case(_option, "in /proc")
    _path_case(_option, "a file" if _option == "study --out" else "a folder")

simple(
    "learn-storage-in-proc",
    "paths",
    "learn --storage in /proc (not writable)",
    [*LEARN, "--iterations", "1", "--storage", "/proc/x.journal"],
    says="storage '/proc/x.journal': not writable",
)
# -- options
simple(
    "seed-negative",
    "options",
    "--seed -1",
    ["episode", "obstacle", "--seed", "-1"],
    says="argument --seed: expected a seed (an integer) in [0, 4294967295], got -1",
)
simple(
    "ik-no-arguments", "options", "ik with no arguments", ["ik"], says="the following arguments are required: X, Y, Z"
)
simple(
    "ik-help",
    "options",
    "ik --help",
    ["ik", "--help"],
    expect=0,
    checks=[("the help on stdout", lambda r: "TCP x in world (m)" in r.stdout)],
)


@case("variations-huge", "options", "learn --variations 1000000000000000")
def _(s: Scratch, f: Path) -> Run:
    journal = f / "n.journal"
    return Run(
        ["learn", "obstacle", "--variations", "1000000000000000", "--storage", str(journal)],
        says="argument --variations: expected an integer in [1, 100000], got 1000000000000000",
        checks=[("no journal made", lambda r: not journal.exists())],
    )


@case("scheduler-not-a-url", "options", "--scheduler notaurl")
def _(s: Scratch, f: Path) -> Run:
    return Run(
        [*LEARN, "--storage", str(f / "n.journal"), "--scheduler", "notaurl"],
        says="argument --scheduler: expected a Dask scheduler address such as tcp://host:8786, got 'notaurl'",
    )


@case("config-binary", "options", "a binary --config")
def _(s: Scratch, f: Path) -> Run:
    binary = f / "bin.toml"
    binary.write_bytes(bytes(range(256)))
    return Run(
        ["study", "obstacle", "--config", str(binary), "--out", str(f / "s")],
        says=f"--config {binary}: expected a text file (TOML or YAML, UTF-8), got binary data",
    )


simple(
    "storage-in-memory",
    "options",
    "learn --storage sqlite:// (in memory)",
    [*LEARN, "--iterations", "1", "--storage", "sqlite://"],
    says="storage 'sqlite://': an in-memory SQLite database keeps nothing after the process ends",
)
simple(
    "demo-workers-0",
    "options",
    "demo --workers 0",
    ["demo", "--workers", "0"],
    says="argument --workers: expected a number of processes in [1, 256], got 0",
)
simple(
    "variation-name-twice",
    "options",
    "duplicated --variation names",
    ["episode", "obstacle", "--variation", "obstacle_height=0.1", "obstacle_height=0.2"],
    says="--variation obstacle_height: given twice; expected each name once",
)


@case("optimizer-for-nn", "options", "query --method nn --optimizer ipopt")
def _(s: Scratch, f: Path) -> Run:
    return Run(
        ["query", str(s.model), "--method", "nn", "--optimizer", "ipopt", *VARIATION],
        says="--optimizer: only for the PerF methods (perf, perf-paper, perf-smooth), not --method nn",
    )


# -- datasets against their task: the CSV export with its first row (or header) edited.
def _edited(s: Scratch, path: Path, column: str, value: str | None = None, **meta) -> Path:
    """The journal's CSV export with `column` of its first row set to `value` (kept if None)
    and its header's entries replaced by `meta`."""
    text = s.dataset.read_text().splitlines(keepends=True)
    header = {**json.loads(text[0][2:]), **meta}
    columns = text[1].rstrip("\n").split(",")
    rows = [r.rstrip("\n").split(",") for r in text[2:]]
    if value is not None:
        rows[0][columns.index(column)] = value
    path.write_text(f"# {json.dumps(header)}\n" + text[1] + "".join(",".join(r) + "\n" for r in rows))
    return path


for _id, _what, _column, _value, _says in (
    ("csv-inf-reward", "a reward of inf", "reward", "inf", "column reward: expected finite numbers, got inf in row 0"),
    (
        "csv-theta-outside",
        "θ outside the task's bounds",
        "theta:via_1_z",
        "0.9",
        "row 0 has theta via_1_z = 0.9, outside the bounds of task 'obstacle': [-0.05, 0.55]",
    ),
    (
        "csv-feasible-not-bool",
        "a feasible column that is not boolean",
        "feasible",
        "0.7",
        "column feasible: expected True or False in every row",
    ),
):

    def _make(s: Scratch, f: Path, column: str = _column, value: str = _value, says: str = _says) -> Run:
        path = _edited(s, f / "edited.csv", column, value)
        # θ outside the task is checked against the task, after the file was read whole
        named = () if column.startswith("theta:") else (f"dataset {str(path)!r}",)
        return Run(["fit", str(path), "--out", str(f / "m.model")], says=(*named, says))

    CASES.append(Case(_id, "datasets", f"fit on a CSV holding {_what}", _make))


@case("csv-other-task", "datasets", "fit on a CSV whose header names another task")
def _(s: Scratch, f: Path) -> Run:
    path = _edited(s, f / "other.csv", "reward", task="push")
    return Run(
        ["fit", str(path), "--out", str(f / "m.model")],
        says=(f"dataset {str(path)!r}", "its task 'push' is not its task_id's 'obstacle'"),
    )


@case("fit-task-push-on-obstacle", "datasets", "fit ... --task push on an obstacle journal")
def _(s: Scratch, f: Path) -> Run:
    return Run(
        ["fit", str(s.journal), "--task", "push", "--out", str(f / "m.model")],
        says=(f"storage {str(s.journal)!r}", "holds no btmg-oc study of task 'push'"),
    )


# -- secrets, bounds, journals, repeated options and faults (the second reliability round)
for _id, _name, _args, _json in (
    ("password-dataset", "dataset", ["dataset", PASSWORD_URL], False),
    ("password-learn-json", "learn --json", [*LEARN, "--iterations", "1", "--storage", PASSWORD_URL, "--json"], True),
):
    _checks = [("the password nowhere in the output", lambda r: "S3cretPW" not in r.stderr + r.stdout)]
    if _json:
        _checks.append(("the error on stdout as JSON too", lambda r: '"exit_status": 2' in r.stdout))
    simple(
        _id,
        "secrets",
        f"{_name} on a storage URL with a password",
        _args,
        says="storage 'postgresql://btmg:***@127.0.0.1:1/obstacle': cannot open the database",
        checks=_checks,
    )


@case("journal-without-last-newline", "torn journal", "dataset on a journal whose last record lacks its newline")
def _(s: Scratch, f: Path) -> Run:
    whole = s.journal.read_bytes()
    journal = f / "nl.journal"
    journal.write_bytes(whole[:-1])
    return Run(
        ["dataset", str(journal)],
        expect=0,
        checks=[
            ("the record kept, its newline back", lambda r: journal.read_bytes() == whole),
            ("the trials listed", lambda r: "obstacle-v001" in r.stdout),
        ],
    )


@case("journal-nested-deep", "bounds", "dataset on a journal whose first record is 100,000 [ deep")
def _(s: Scratch, f: Path) -> Run:
    nested = f / "nested.journal"
    nested.write_text("[" * 100_000 + "\n")
    return Run(
        ["dataset", str(nested)],
        says=f"storage {str(nested)!r}: not an Optuna journal (its first record is nested too deep)",
    )


@case("journal-sparse-8gib", "bounds", "dataset on an 8 GiB sparse journal")
def _(s: Scratch, f: Path) -> Run:
    sparse = f / "sparse.journal"
    with sparse.open("wb") as out:
        out.truncate(8 * 2**30)
    return Run(
        ["dataset", str(sparse)],
        says=(f"storage {str(sparse)!r}: not an Optuna journal", "the first record is over 16777216 bytes long"),
        after=sparse.unlink,
    )


simple(
    "rollouts-huge",
    "bounds",
    "episode --rollouts 10^20",
    ["episode", "obstacle", "--rollouts", "100000000000000000000"],
    says="argument --rollouts: expected an integer in [1, 1000], got 100000000000000000000",
)
simple(
    "variation-options-add-up",
    "options",
    "--variation a=... --variation b=... (both kept)",
    ["tree", "export", "obstacle", "--variation", "obstacle_height=0.2", "--variation", "obstacle_width=0.2"],
    expect=0,
    checks=[("both entries", lambda r: "obstacle_height=0.2, obstacle_width=0.2," in r.stdout)],
)
simple(
    "json-bad-theta",
    "options",
    "--json on a bad θ (the error on stdout too)",
    ["episode", "obstacle", "--theta", "via_1_x=9", "--json"],
    says="theta[2] (via_1_x): expected a value in [-0.65, 0.05] m, got 9",
    checks=[("the error on stdout as JSON too", lambda r: '"exit_status": 2' in r.stdout)],
)


@case("demo-out-a-file", "paths", "demo --out a file")
def _(s: Scratch, f: Path) -> Run:
    afile = f / "afile"
    afile.write_text("x")
    return Run(
        ["demo", "--out", str(afile)],
        says=f"--out: expected a folder path where files can be written, got {str(afile)!r}: it is a file",
    )


@case("study-binary-records", "datasets", "study --report-only on a binary episodes.jsonl")
def _(s: Scratch, f: Path) -> Run:
    records = f / "binstudy" / "obstacle" / "rep0" / "episodes.jsonl"
    records.parent.mkdir(parents=True)
    (f / "binstudy" / "study.json").write_text("{}")
    records.write_bytes(bytes(range(256)) * 10)
    return Run(
        ["study", "all", "--report-only", "--out", str(f / "binstudy")],
        says=f"{records}: expected a study's episode records (JSON lines, UTF-8), got binary data",
    )


_FSIZE = "tests/test_reliability.py::test_a_file_size_limit_mid_campaign_is_one_line_and_the_rerun_resumes"


def _full_journal(s: Scratch) -> Path:
    return s.work / "learn-file-size-limit" / "full.journal"


@case("learn-file-size-limit", "faults", "learn under a file-size limit (RLIMIT_FSIZE) mid-campaign", covered_by=_FSIZE)
def _(s: Scratch, f: Path) -> Run:
    journal = _full_journal(s)
    return Run(
        [*LEARN, "--iterations", "6", "--storage", str(journal)],
        says=(f"writing {str(journal)!r}: File too large; raise the file-size limit", "rerun the same command"),
        limit_bytes=20_000,
    )


@case(
    "learn-file-size-limit-rerun",
    "faults",
    "the same learn rerun without the limit",
    needs="learn-file-size-limit",
    covered_by=_FSIZE,
)
def _(s: Scratch, f: Path) -> Run:
    journal = _full_journal(s)
    return Run(
        [*LEARN, "--iterations", "6", "--storage", str(journal)],
        expect=0,
        checks=[("every trial of the command, once", _trials_complete(journal, 6))],
    )


_READ_ONLY = "tests/test_reliability.py::test_a_read_only_sqlite_database_is_read_and_a_campaign_on_it_refused"


def _permissions_bind() -> list[str]:
    """A command prefix under which file permissions bind: none for an ordinary user; as root
    (which passes every permission bit) setpriv dropping the capabilities that bypass them."""
    if os.geteuid() != 0:
        return []
    caps = "-dac_override,-dac_read_search,-fowner"
    return ["setpriv", f"--bounding-set={caps}", f"--inh-caps={caps}"]


def _read_only_sqlite(s: Scratch) -> tuple[str, Callable[[], None], Callable[[], bool]]:
    """An SQLite campaign (2 x 2 trials) made read-only, file and folder: its URL, the function
    that makes it writable again, and whether the file is unchanged."""

    def make() -> tuple[str, Path]:
        folder = s.work / "read-only"
        folder.mkdir()
        url = f"sqlite:///{folder / 'c.db'}"
        s.cli([*LEARN, "--iterations", "2", "--storage", url])
        return url, folder

    url, folder = s.once("read-only sqlite", make)
    db = folder / "c.db"
    before = db.read_bytes()
    db.chmod(0o444)
    folder.chmod(0o555)

    def unlock() -> None:
        folder.chmod(0o755)
        db.chmod(0o644)

    return url, unlock, lambda: db.read_bytes() == before


@case(
    "read-only-sqlite-dataset",
    "faults",
    "dataset on a read-only SQLite file in a read-only folder",
    covered_by=_READ_ONLY,
)
def _(s: Scratch, f: Path) -> Run:
    url, unlock, unchanged = _read_only_sqlite(s)
    return Run(
        ["dataset", url],
        expect=0,
        prefix=_permissions_bind(),
        after=unlock,
        checks=[
            ("the trials listed", lambda r: "obstacle-v001" in r.stdout),
            ("the file unchanged", lambda r: unchanged()),
        ],
    )


@case(
    "read-only-sqlite-learn", "faults", "learn on a read-only SQLite file in a read-only folder", covered_by=_READ_ONLY
)
def _(s: Scratch, f: Path) -> Run:
    url, unlock, unchanged = _read_only_sqlite(s)
    return Run(
        [*LEARN, "--iterations", "4", "--storage", url],
        says=(f"storage {url!r}: the SQLite file or its folder is read-only", "rerun the same command"),
        prefix=_permissions_bind(),
        after=unlock,
        checks=[("the file unchanged", lambda r: unchanged())],
    )


# -- repeated options, rows and columns, and a model's method, optimizer or versions checked
# from its header (the third round)
@case("seed-twice", "options", "--seed given twice")
def _(s: Scratch, f: Path) -> Run:
    return Run(
        [*LEARN, "--storage", str(f / "s.journal"), "--seed", "1", "--seed", "2"],
        says="--seed: given more than once; give it once",
    )


@case("csv-trial-twice", "datasets", "fit on a CSV holding a trial twice")
def _(s: Scratch, f: Path) -> Run:
    header, names, *rows = s.dataset.read_text().splitlines(keepends=True)
    meta = json.loads(header[2:])
    meta["rows"] = len(rows) + 1  # the row count agrees: the repeated trial is what is wrong
    twice = f / "twice.csv"
    twice.write_text(f"# {json.dumps(meta)}\n" + names + "".join(rows) + rows[0])
    return Run(
        ["fit", str(twice), "--out", str(f / "m.model")],
        says=(f"dataset {str(twice)!r}", "trial 0 of variation 0 appears more than once"),
    )


@case("csv-column-twice", "datasets", "fit on a CSV with a column twice")
def _(s: Scratch, f: Path) -> Run:
    header, names, *rows = s.dataset.read_text().splitlines(keepends=True)
    doubled = f / "doubled.csv"
    doubled.write_text(header + names.rstrip("\n") + ",reward\n" + "".join(r.rstrip("\n") + ",0\n" for r in rows))
    return Run(
        ["fit", str(doubled), "--out", str(f / "m.model")],
        says=(f"dataset {str(doubled)!r}", "the column 'reward' appears more than once"),
    )


@case("method-not-fitted", "model", "query --method perf+3 on a model without it")
def _(s: Scratch, f: Path) -> Run:
    return Run(
        ["query", str(s.model), "--method", "perf+3", *VARIATION],
        says="method: expected one of the fitted methods nn, got 'perf+3'",
    )


@case("model-other-sklearn", "model", "query on a model written with another scikit-learn")
def _(s: Scratch, f: Path) -> Run:
    magic, meta, payload = s.model.read_bytes().split(b"\n", 2)
    other = json.loads(meta)
    other["versions"]["scikit-learn"] = "0.24.2"
    foreign = f / "foreign.model"
    foreign.write_bytes(magic + b"\n" + json.dumps(other).encode() + b"\n" + payload)
    return Run(
        ["query", str(foreign), "--method", "nn", *VARIATION],
        says=f"model {str(foreign)!r}: written with scikit-learn 0.24.2",
    )


# -- the user's task folders and tree files: an unknown folder, a module without a Task, a Task
# missing a method, a tree model whose port type is not the node's, a score() returning NaN
_TREE = (
    '<root BTCPP_format="4"><BehaviorTree ID="T"><TcpNear point="0;0;0" distance="0.1"/></BehaviorTree>\n'
    '<TreeNodesModel><Condition ID="TcpNear"><input_port name="distance" type="bool"/></Condition>'
    "</TreeNodesModel></root>"
)
_CONFIG = (
    "[episode]\nduration = 1.0\n[variation.x]\nlower = 0.0\nupper = 1.0\n[theta.y]\nlower = 0.0\n"
    "upper = 1.0\n[nominal]\nvariation = [0.5]\ntheta = [0.5]\n"
)


def _tree_task(tree: Path, score: str = "0.0") -> str:
    return (
        "from btmg_oc.bt import load_tree\nfrom btmg_oc.tasks import Task\nfrom btmg_oc.sim.scene import Scene\n\n"
        "class TreeTask(Task):\n    def scene(self, v, shift=None):\n        return Scene()\n\n"
        f"    def tree(self, theta, v):\n        return load_tree({str(tree)!r})\n\n"
        f"    def score(self, episode, v, shift):\n        return {score}, True, {{}}\n"
    )


def _write_user_tasks(work: Path) -> Path:
    """`work/my_tasks`: no_task (no Task subclass), half (a Task without scene and score),
    tree_task (a tree model typing a float port bool), unknown_type (a port of an unknown
    type), bad_score (a good tree, score() returning NaN)."""
    root = work / "my_tasks"
    trees = {
        "model.xml": _TREE,
        "unknown_type.xml": _TREE.replace('type="bool"', 'type="geometry_msgs::Point"'),
        "good.xml": _TREE.replace('<input_port name="distance" type="bool"/>', ""),
    }
    for name, text in trees.items():
        (work / name).write_text(text)
    sources = {
        "no_task": "import numpy as np\n",
        "half": "from btmg_oc.tasks import Task\n\nclass Half(Task):\n    def tree(self, theta, v):\n        pass\n",
        "tree_task": _tree_task(work / "model.xml"),
        "unknown_type": _tree_task(work / "unknown_type.xml"),
        "bad_score": _tree_task(work / "good.xml", score="float('nan')"),
    }
    for name, source in sources.items():
        (root / name).mkdir(parents=True)
        (root / name / "task.py").write_text(source)
        (root / name / "config.toml").write_text("" if name in ("no_task", "half") else _CONFIG)
    return root


@case("problems-dir-missing", "tasks", "--problems-dir of a missing folder")
def _(s: Scratch, f: Path) -> Run:
    nowhere = f / "nowhere"
    return Run(
        ["--problems-dir", str(nowhere), "task", "x"],
        says=f"--problems-dir {str(nowhere)!r}: no such folder; expected a folder of task folders",
    )


@case("task-folder-missing", "tasks", "a task folder path that does not exist")
def _(s: Scratch, f: Path) -> Run:
    path = f / "nowhere" / "x"
    return Run(["episode", str(path)], says=f"task {str(path)!r}: no such folder")


for _id, _name, _task, _says in (
    ("task-py-without-task", "a task.py without a Task subclass", "no_task", "{root}/no_task/task.py: no Task found"),
    (
        "task-without-methods",
        "a Task subclass without scene and score",
        "half",
        "{root}/half/task.py: Half does not define scene, score",
    ),
    (
        "tree-port-type-mismatch",
        "a tree model port typed bool for a float port",
        "tree_task",
        "{work}/model.xml: line 2: <TreeNodesModel> node 'TcpNear', port 'distance': type 'bool' does not match",
    ),
    (
        "tree-port-type-unknown",
        "a tree model port of an unknown type",
        "unknown_type",
        "{work}/unknown_type.xml: line 2: <TreeNodesModel> node 'TcpNear', port 'distance': unknown type "
        "'geometry_msgs::Point'",
    ),
):

    def _make(s: Scratch, f: Path, task: str = _task, says: str = _says) -> Run:
        root = s.tasks
        return Run(["--problems-dir", str(root), "task" if task in ("no_task", "half") else "episode", task],
                   says=says.format(root=root, work=s.work))  # fmt: skip

    CASES.append(Case(_id, "tasks", _name, _make))


@case("score-returns-nan", "tasks", "learn on a task whose score() returns a NaN reward")
def _(s: Scratch, f: Path) -> Run:
    root = s.tasks
    learn = ["learn", "bad_score", "--variations", "1", "--iterations", "1", "--startup", "1", "--quiet"]
    return Run(
        ["--problems-dir", str(root), *learn, "--storage", str(f / "bad.journal")],
        says=(f"task 'bad_score' ({root / 'bad_score' / 'task.py'}): score(), variation [", "returned the reward nan"),
    )


# -- a campaign running: a second one on its journal, Ctrl-C, the same command again
@case(
    "journal-busy",
    "storage",
    "a second learn on the journal of a running one",
    covered_by="tests/test_reliability.py::test_a_second_campaign_on_a_busy_journal_is_refused",
)
def _(s: Scratch, f: Path) -> Run:
    journal = f / "busy.journal"
    args = [*LEARN, "--iterations", "20", "--storage", str(journal)]
    return Run(args, says=f"storage {str(journal)!r}: a campaign is running on it", after=s.background(args, journal))


_CTRL_C = "tests/test_reliability.py::test_ctrl_c_exits_130_with_one_line_and_the_rerun_resumes"


def _interrupted_journal(s: Scratch) -> Path:
    return s.work / "ctrl-c" / "i.journal"


@case("ctrl-c", "storage", "Ctrl-C during learn", covered_by=_CTRL_C)
def _(s: Scratch, f: Path) -> Run:
    journal = _interrupted_journal(s)
    return Run(
        [*LEARN, "--iterations", "20", "--storage", str(journal)],
        expect=130,
        interrupt=journal,
        checks=[("its last line says how to resume", lambda r: r.stderr.strip().splitlines()[-1:] == [INTERRUPTED])],
    )


@case("ctrl-c-rerun", "storage", "the same learn command after Ctrl-C", needs="ctrl-c", covered_by=_CTRL_C)
def _(s: Scratch, f: Path) -> Run:
    journal = _interrupted_journal(s)
    return Run(
        [*LEARN, "--iterations", "20", "--storage", str(journal)],
        expect=0,
        checks=[("every trial of the command, once", _trials_complete(journal, 20))],
    )


BY_ID = {c.id: c for c in CASES}


# ------------------------------------------------------------------------- the table


def all_cases(work: Path) -> list[Outcome]:
    """Every case, in order, as a subprocess in the scratch folder `work`."""
    scratch = Scratch(work)
    out = []
    for c in CASES:
        t0 = time.perf_counter()
        outcome, _ = execute(c, scratch)
        out.append(outcome)
        mark = "ok " if outcome.held else "BAD"
        print(f"{mark} {outcome.code:>3} {time.perf_counter() - t0:5.1f} s  {c.name}", flush=True)
        for problem in outcome.problems:
            print(f"      {problem}", flush=True)
    return out


def table(outcomes: list[Outcome]) -> str:
    lines = ["| kind | case | exit | message (stderr) | held |", "|---|---|---|---|---|"]
    for o in outcomes:
        message = o.message.replace("|", "\\|")
        lines.append(f"| {o.kind} | {o.name} | {o.code} | `{message}` | {'yes' if o.held else '**no**'} |")
    return "\n".join(lines) + "\n"


def in_ci() -> str:
    """How the cases run in CI (the paragraph in docs/reliability_cases.md)."""
    here = [c for c in CASES if not c.covered_by]
    elsewhere = sorted({c.covered_by for c in CASES if c.covered_by})
    lines = [
        "## In CI",
        "",
        "The default suite (`make test`, which CI runs) runs the same list, `CASES` in "
        "`benchmarks/bad_input.py`: `tests/test_bad_input.py::test_the_case_holds[<case id>]` holds each "
        f"of {len(here)} cases as this table does, in-process through `btmg_oc.cli.main` where the case "
        "allows it and as a subprocess where it needs a process of its own (a file-size limit), the "
        "cases sharing one small journal, its CSV export and one model. They took "
        f"{CI_SECONDS} s in all (`pytest --durations`, on a 2-core machine busy with another run). The "
        f"other {len(CASES) - len(here)} cases run trials in processes of their own (a resume after a torn "
        "record, a file-size limit or Ctrl-C; permissions bound by setpriv; a campaign beside a running "
        "one), which the default suite runs already: each names its test (`covered_by`), whose checks are "
        "at least as strict (a resumed campaign equals an uninterrupted one; for the busy journal the "
        "lock is held by the test's own process rather than by a running campaign), and "
        "`tests/test_bad_input.py` checks that each named test exists and is not marked slow. "
        "`make test-slow` runs this whole probe, every case a subprocess.",
        "",
    ]
    for test in elsewhere:
        names = "; ".join(c.name for c in CASES if c.covered_by == test)
        lines.append(f"- `{test}`: {names}")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bad_input")
    parser.add_argument("--out", type=Path, help="also write the table to this Markdown file")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        outcomes = all_cases(Path(tmp))
    text = table(outcomes)
    held = sum(o.held for o in outcomes)
    summary = f"{held} of {len(outcomes)} cases held.\n"
    print(text + "\n" + summary)
    if args.out:
        args.out.write_text(
            "# Bad input and faults: what the CLI does\n\n"
            "Made by `python -m benchmarks.bad_input --out docs/reliability_cases.md`: each case is run against "
            "the real CLI in a scratch folder (a small obstacle journal, its CSV export and a model are made "
            "first). *Held* means the expected exit code (2 for bad input, 130 for Ctrl-C, 0 where the command "
            "must succeed), no traceback, for bad input exactly one error line naming what the case expects "
            "(the option, field or file), and the case's own checks: no code run from a file, the old file "
            "intact where a write failed, every trial once after a resume.\n\n" + text + "\n" + summary + "\n" + in_ci()
        )


if __name__ == "__main__":
    main()
