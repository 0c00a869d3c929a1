"""`python -m benchmarks.bad_input [--out docs/reliability_cases.md]`: run every bad-input and
fault case against the real CLI and tabulate its exit code and message.

Each case is a subprocess `python -m btmg_oc.cli ...` in a scratch folder (a small journal and
dataset are made first); the table says what was tried, the exit code, the one line the CLI
printed on stderr, and whether it held (the expected code, no traceback, no code run from a
file, the old file intact where a write failed).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "btmg_oc.cli"]
SHIPPED = REPO / "problems" / "obstacle" / "datasets" / "campaign_20x120_seed0.parquet"
VARIATION = ["--variation", "obstacle_height=0.2", "obstacle_width=0.2", "obstacle_position=0.3"]
LEARN = ["learn", "obstacle", "--variations", "2", "--startup", "1", "--sampler", "random", "--workers", "1", "--quiet"]


@dataclass(frozen=True)
class Outcome:
    kind: str
    case: str
    code: int
    message: str
    held: bool


class _Hostile:
    """Unpickled, it creates the file `marker` (a pickle's __reduce__ may name any callable)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').close()",))


def _permissions_bind() -> list[str]:
    """A command prefix under which file permissions bind: none for an ordinary user; as root
    (which passes every permission bit) setpriv dropping the capabilities that bypass them."""
    if os.geteuid() != 0:
        return []
    caps = "-dac_override,-dac_read_search,-fowner"
    return ["setpriv", f"--bounding-set={caps}", f"--inh-caps={caps}"]


def _run(
    args: list[str], cwd: Path, limit_bytes: int | None = None, timeout: float = 600, prefix: list[str] | None = None
) -> subprocess.CompletedProcess:
    def limit() -> None:  # in the child: writes beyond the limit fail (EFBIG) instead of killing it
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return subprocess.run(
        [*(prefix or []), *CLI, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=limit if limit_bytes is not None else None,
    )


def _line(out: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in out.stderr.splitlines() if "error:" in ln or "warning:" in ln or "interrupted" in ln]
    return (lines[-1] if lines else (out.stdout.strip().splitlines() or [""])[-1])[:160]


def cases(work: Path) -> list[Outcome]:
    out: list[Outcome] = []

    def case(kind: str, name: str, args: list[str], expect: int = 2, check=None, **kw) -> None:
        t0 = time.perf_counter()
        res = _run(args, work, **kw)
        held = res.returncode == expect and "Traceback" not in res.stderr and (check is None or check(res))
        out.append(Outcome(kind, name, res.returncode, _line(res), bool(held)))
        print(f"{'ok ' if held else 'BAD'} {res.returncode:>3} {time.perf_counter() - t0:5.1f} s  {name}", flush=True)

    journal = work / "c.journal"
    assert _run([*LEARN, "--iterations", "2", "--storage", str(journal)], work).returncode == 0
    dataset = work / "d.csv"
    assert _run(["dataset", str(journal), "--export", str(dataset)], work).returncode == 0
    model = work / "nn.model"
    assert _run(["fit", str(SHIPPED), "--method", "nn", "--out", str(model)], work).returncode == 0

    # -- code execution
    marker = work / "ran-code"
    hostile = work / "hostile.model"
    hostile.write_bytes(b"BTMGOC-MODEL\n" + pickle.dumps({"header": {}, "model": _Hostile(marker)}, protocol=5))
    case(
        "code execution",
        "query on a model file holding a hostile pickle",
        ["query", str(hostile), *VARIATION],
        check=lambda r: not marker.exists(),
    )
    # -- torn files, overwrites
    with journal.open("ab") as f:
        f.write(b'{"op_code":4,"worker_id":"x","study_id":0,"datetime_sta')
    case(
        "torn journal",
        "learn again after a crash left a partial last record",
        [*LEARN, "--iterations", "3", "--storage", str(journal)],
        expect=0,
        check=lambda r: "cut a partial last record" in r.stderr,
    )
    case("overwrite", "fit X.journal --out X.journal", ["fit", str(journal), "--out", str(journal)])
    before = dataset.read_bytes()
    case(
        "overwrite",
        "dataset --export over an old file, the disk full mid-write (RLIMIT_FSIZE)",
        ["dataset", str(journal), "--export", str(dataset)],
        limit_bytes=len(before) // 2,
        check=lambda r: dataset.read_bytes() == before,
    )
    cut = work / "cut.csv"
    cut.write_text("".join(dataset.read_text().splitlines(keepends=True)[:-2]))
    case("overwrite", "fit on a CSV cut at a row boundary", ["fit", str(cut), "--out", str(work / "m.model")])
    # -- paths
    for option, args in (
        ("--record", ["episode", "obstacle", "--record"]),
        ("--export", ["dataset", str(journal), "--export"]),
        ("fit --out", ["fit", str(SHIPPED), "--method", "nn", "--out"]),
        ("study --out", ["study", "obstacle", "--out"]),
    ):
        target = "/proc/x.csv" if option == "--export" else "/proc/x.html" if option == "--record" else "/proc/x"
        case("paths", f"{option} in /proc", [*args, target])
        case("paths", f"{option} a folder", [*args, str(work)] if option != "study --out" else [*args, str(dataset)])
    case(
        "paths",
        "learn --storage in /proc (not writable)",
        [*LEARN, "--iterations", "1", "--storage", "/proc/x.journal"],
    )
    # -- options
    case("options", "--seed -1", ["episode", "obstacle", "--seed", "-1"])
    case("options", "ik with no arguments", ["ik"])
    case("options", "ik --help", ["ik", "--help"], expect=0)
    case(
        "options",
        "learn --variations 1000000000000000",
        ["learn", "obstacle", "--variations", "1000000000000000", "--storage", str(work / "n.journal")],
    )
    case("options", "--scheduler notaurl", [*LEARN, "--storage", str(work / "n.journal"), "--scheduler", "notaurl"])
    binary = work / "bin.toml"
    binary.write_bytes(bytes(range(256)))
    case("options", "a binary --config", ["study", "obstacle", "--config", str(binary), "--out", str(work / "s")])
    case("options", "learn --storage sqlite:// (in memory)", [*LEARN, "--iterations", "1", "--storage", "sqlite://"])
    case("options", "demo --workers 0", ["demo", "--workers", "0"])
    case(
        "options",
        "duplicated --variation names",
        ["episode", "obstacle", "--variation", "obstacle_height=0.1", "obstacle_height=0.2"],
    )
    case(
        "options",
        "query --method nn --optimizer ipopt",
        ["query", str(model), "--method", "nn", "--optimizer", "ipopt", *VARIATION],
    )
    # -- datasets against their task
    text = dataset.read_text().splitlines(keepends=True)
    header = json.loads(text[0][2:])
    columns = text[1].rstrip("\n").split(",")

    def edited(name: str, column: str, value: str, meta: dict | None = None) -> Path:
        i = columns.index(column)
        rows = [r.rstrip("\n").split(",") for r in text[2:]]
        rows[0][i] = value
        path = work / name
        path.write_text(f"# {json.dumps(meta or header)}\n" + text[1] + "".join(",".join(r) + "\n" for r in rows))
        return path

    for name, column, value in (
        ("inf.csv", "reward", "inf"),
        ("theta.csv", "theta:via_1_z", "0.9"),
        ("feasible.csv", "feasible", "0.7"),
    ):
        what = {
            "inf.csv": "a reward of inf",
            "theta.csv": "θ outside the task's bounds",
            "feasible.csv": "a feasible column that is not boolean",
        }[name]
        case(
            "datasets",
            f"fit on a CSV holding {what}",
            ["fit", str(edited(name, column, value)), "--out", str(work / "m.model")],
        )
    other = edited("other.csv", "reward", text[2].split(",")[columns.index("reward")], {**header, "task": "push"})
    case(
        "datasets", "fit on a CSV whose header names another task", ["fit", str(other), "--out", str(work / "m.model")]
    )
    case(
        "datasets",
        "fit ... --task push on an obstacle journal",
        ["fit", str(journal), "--task", "push", "--out", str(work / "m.model")],
    )
    _second_round_cases(work, journal, case)
    _third_round_cases(work, dataset, model, case)
    return out


def _third_round_cases(work: Path, dataset: Path, model: Path, case) -> None:
    """Repeated options, rows and columns, and a model's method, optimizer or versions checked
    from its header (the third round)."""
    case("options", "--seed given twice", [*LEARN, "--storage", str(work / "s.journal"), "--seed", "1", "--seed", "2"])
    header, names, *rows = dataset.read_text().splitlines(keepends=True)
    twice = work / "twice.csv"
    meta = json.loads(header[2:])
    meta["rows"] = len(rows) + 1  # the row count agrees: the repeated trial is what is wrong
    twice.write_text(f"# {json.dumps(meta)}\n" + names + "".join(rows) + rows[0])
    case("datasets", "fit on a CSV holding a trial twice", ["fit", str(twice), "--out", str(work / "m.model")])
    doubled = work / "doubled.csv"
    doubled.write_text(header + names.rstrip("\n") + ",reward\n" + "".join(r.rstrip("\n") + ",0\n" for r in rows))
    case("datasets", "fit on a CSV with a column twice", ["fit", str(doubled), "--out", str(work / "m.model")])
    case(
        "model", "query --method perf+3 on a model without it", ["query", str(model), "--method", "perf+3", *VARIATION]
    )
    magic, meta, payload = model.read_bytes().split(b"\n", 2)
    other = json.loads(meta)
    other["versions"]["scikit-learn"] = "0.24.2"
    foreign = work / "foreign.model"
    foreign.write_bytes(magic + b"\n" + json.dumps(other).encode() + b"\n" + payload)
    case(
        "model",
        "query on a model written with another scikit-learn",
        ["query", str(foreign), "--method", "nn", *VARIATION],
    )


def _second_round_cases(work: Path, journal: Path, case) -> None:
    """Secrets, bounds, journals, repeated options and faults (the second reliability round)."""
    url = "postgresql://btmg:S3cretPW@127.0.0.1:1/obstacle"
    for name, args in (
        ("dataset", ["dataset", url]),
        ("learn --json", [*LEARN, "--iterations", "1", "--storage", url, "--json"]),
    ):
        case(
            "secrets",
            f"{name} on a storage URL with a password",
            args,
            check=lambda r: "S3cretPW" not in r.stderr + r.stdout,
        )
    whole = journal.read_bytes()
    no_newline = work / "nl.journal"
    no_newline.write_bytes(whole[:-1])
    case(
        "torn journal",
        "dataset on a journal whose last record lacks its newline",
        ["dataset", str(no_newline)],
        expect=0,
        check=lambda r: no_newline.read_bytes() == whole,
    )
    nested = work / "nested.journal"
    nested.write_text("[" * 100_000 + "\n")
    case("bounds", "dataset on a journal whose first record is 100,000 [ deep", ["dataset", str(nested)])
    sparse = work / "sparse.journal"
    with sparse.open("wb") as f:
        f.truncate(8 * 2**30)
    case("bounds", "dataset on an 8 GiB sparse journal", ["dataset", str(sparse)])
    case("bounds", "episode --rollouts 10^20", ["episode", "obstacle", "--rollouts", "100000000000000000000"])
    case(
        "options",
        "--variation a=... --variation b=... (both kept)",
        ["tree", "export", "obstacle", "--variation", "obstacle_height=0.2", "--variation", "obstacle_width=0.2"],
        expect=0,
        check=lambda r: "obstacle_height=0.2, obstacle_width=0.2," in r.stdout,
    )
    case(
        "options",
        "--json on a bad θ (the error on stdout too)",
        ["episode", "obstacle", "--theta", "via_1_x=9", "--json"],
        check=lambda r: '"exit_status": 2' in r.stdout,
    )
    afile = work / "afile"
    afile.write_text("x")
    case("paths", "demo --out a file", ["demo", "--out", str(afile)])
    folder = work / "binstudy"
    (folder / "obstacle" / "rep0").mkdir(parents=True)
    (folder / "study.json").write_text("{}")
    (folder / "obstacle" / "rep0" / "episodes.jsonl").write_bytes(bytes(range(256)) * 10)
    case(
        "datasets",
        "study --report-only on a binary episodes.jsonl",
        ["study", "all", "--report-only", "--out", str(folder)],
    )
    full = work / "full.journal"
    case(
        "faults",
        "learn under a file-size limit (RLIMIT_FSIZE) mid-campaign",
        [*LEARN, "--iterations", "6", "--storage", str(full)],
        limit_bytes=20_000,
        check=lambda r: "rerun the same command" in r.stderr,
    )
    case(
        "faults",
        "the same learn rerun without the limit",
        [*LEARN, "--iterations", "6", "--storage", str(full)],
        expect=0,
    )
    locked = work / "read-only"
    locked.mkdir()
    sqlite = f"sqlite:///{locked / 'c.db'}"
    assert _run([*LEARN, "--iterations", "2", "--storage", sqlite], work).returncode == 0
    (locked / "c.db").chmod(0o444)
    locked.chmod(0o555)
    try:
        bound = _permissions_bind()
        case("faults", "dataset on a read-only SQLite file in a read-only folder", ["dataset", sqlite], 0, prefix=bound)
        case(
            "faults",
            "learn on a read-only SQLite file in a read-only folder",
            [*LEARN, "--iterations", "4", "--storage", sqlite],
            check=lambda r: "read-only" in r.stderr and "rerun the same command" in r.stderr,
            prefix=bound,
        )
    finally:
        locked.chmod(0o755)
        (locked / "c.db").chmod(0o644)


def _interrupt_cases(work: Path) -> list[Outcome]:
    """Ctrl-C, and a second campaign on a busy journal (both need a running campaign)."""
    journal = work / "i.journal"
    args = [*CLI, *LEARN, "--iterations", "20", "--storage", str(journal)]
    first = subprocess.Popen(args, cwd=work, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline and not (journal.is_file() and b'"op_code":6' in journal.read_bytes()):
        time.sleep(0.2)
    second = _run([*LEARN, "--iterations", "20", "--storage", str(journal)], work)
    busy = Outcome(
        "storage",
        "a second learn on the journal of a running one",
        second.returncode,
        _line(second),
        second.returncode == 2 and "a campaign is running on it" in second.stderr,
    )
    first.send_signal(signal.SIGINT)
    _, err = first.communicate(timeout=120)
    line = err.strip().splitlines()[-1] if err.strip() else ""
    ctrl_c = Outcome(
        "storage", "Ctrl-C during learn", first.returncode, line, first.returncode == 130 and "Traceback" not in err
    )
    again = _run([*LEARN, "--iterations", "20", "--storage", str(journal)], work)
    resumed = Outcome(
        "storage", "the same learn command after Ctrl-C", again.returncode, _line(again), again.returncode == 0
    )
    return [busy, ctrl_c, resumed]


def _user_task_cases(work: Path) -> list[Outcome]:
    """The user's task folders and tree files: an unknown folder, a module without a Task, a
    Task missing a method, a tree model whose port type is not the node's."""
    out: list[Outcome] = []
    root = work / "my_tasks"
    for name, source in (
        ("no_task", "import numpy as np\n"),
        ("half", "from btmg_oc.tasks import Task\n\nclass Half(Task):\n    def tree(self, theta, v):\n        pass\n"),
    ):
        (root / name).mkdir(parents=True, exist_ok=True)
        (root / name / "task.py").write_text(source)
        (root / name / "config.toml").write_text("")
    tree = work / "model.xml"
    tree.write_text(
        '<root BTCPP_format="4"><BehaviorTree ID="T"><TcpNear point="0;0;0" distance="0.1"/></BehaviorTree>\n'
        '<TreeNodesModel><Condition ID="TcpNear"><input_port name="distance" type="bool"/></Condition>'
        "</TreeNodesModel></root>"
    )
    (root / "tree_task").mkdir(exist_ok=True)
    (root / "tree_task" / "task.py").write_text(
        "from btmg_oc.bt import load_tree\nfrom btmg_oc.tasks import Task\nfrom btmg_oc.sim.scene import Scene\n\n"
        "class TreeTask(Task):\n    def scene(self, v, shift=None):\n        return Scene()\n\n"
        f"    def tree(self, theta, v):\n        return load_tree({str(tree)!r})\n\n"
        "    def score(self, episode, v, shift):\n        return 0.0, True, {}\n"
    )
    (root / "tree_task" / "config.toml").write_text(
        "[episode]\nduration = 1.0\n[variation.x]\nlower = 0.0\nupper = 1.0\n[theta.y]\nlower = 0.0\n"
        "upper = 1.0\n[nominal]\nvariation = [0.5]\ntheta = [0.5]\n"
    )
    (root / "bad_score").mkdir(exist_ok=True)
    (root / "bad_score" / "task.py").write_text(
        (root / "tree_task" / "task.py").read_text().replace("return 0.0, True, {}", "return float('nan'), True, {}")
    )
    (root / "bad_score" / "config.toml").write_text((root / "tree_task" / "config.toml").read_text())
    unknown = work / "unknown_type.xml"
    unknown.write_text(tree.read_text().replace('type="bool"', 'type="geometry_msgs::Point"'))
    (root / "unknown_type").mkdir(exist_ok=True)
    (root / "unknown_type" / "task.py").write_text(
        (root / "tree_task" / "task.py").read_text().replace(str(tree), str(unknown))
    )
    (root / "unknown_type" / "config.toml").write_text((root / "tree_task" / "config.toml").read_text())
    good = work / "good.xml"
    good.write_text(tree.read_text().replace('<input_port name="distance" type="bool"/>', ""))
    (root / "bad_score" / "task.py").write_text(
        (root / "bad_score" / "task.py").read_text().replace(str(tree), str(good))
    )
    learn = ["learn", "bad_score", "--variations", "1", "--iterations", "1", "--startup", "1", "--quiet"]
    for name, args in (
        ("--problems-dir of a missing folder", ["--problems-dir", str(work / "nowhere"), "task", "x"]),
        ("a task folder path that does not exist", ["episode", str(work / "nowhere" / "x")]),
        ("a task.py without a Task subclass", ["--problems-dir", str(root), "task", "no_task"]),
        ("a Task subclass without scene and score", ["--problems-dir", str(root), "task", "half"]),
        ("a tree model port typed bool for a float port", ["--problems-dir", str(root), "episode", "tree_task"]),
        ("a tree model port of an unknown type", ["--problems-dir", str(root), "episode", "unknown_type"]),
        (
            "learn on a task whose score() returns a NaN reward",
            ["--problems-dir", str(root), *learn, "--storage", str(work / "bad.journal")],
        ),
    ):
        t0 = time.perf_counter()
        res = _run(args, work)
        held = res.returncode == 2 and "Traceback" not in res.stderr
        out.append(Outcome("tasks", name, res.returncode, _line(res), held))
        print(f"{'ok ' if held else 'BAD'} {res.returncode:>3} {time.perf_counter() - t0:5.1f} s  {name}", flush=True)
    return out


def table(outcomes: list[Outcome]) -> str:
    lines = ["| kind | case | exit | message (stderr) | held |", "|---|---|---|---|---|"]
    for o in outcomes:
        message = o.message.replace("|", "\\|")
        lines.append(f"| {o.kind} | {o.case} | {o.code} | `{message}` | {'yes' if o.held else '**no**'} |")
    return "\n".join(lines) + "\n"


def all_cases(work: Path) -> list[Outcome]:
    """Every case, run in the scratch folder `work`."""
    return cases(work) + _user_task_cases(work) + _interrupt_cases(work)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bad_input")
    parser.add_argument("--out", type=Path, help="also write the table to this Markdown file")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        outcomes = all_cases(work)
    text = table(outcomes)
    held = sum(o.held for o in outcomes)
    summary = f"{held} of {len(outcomes)} cases held.\n"
    print(text + "\n" + summary)
    if args.out:
        args.out.write_text(
            "# Bad input and faults: what the CLI does\n\n"
            "Made by `python -m benchmarks.bad_input --out docs/reliability_cases.md`: each case is run against "
            "the real CLI in a scratch folder (a small obstacle journal and its CSV export are made first). "
            "*Held* means the expected exit code (2 for bad input, 130 for Ctrl-C, 0 where the command must "
            "succeed), no traceback, no code run from a file, and the old file intact where a write failed.\n\n"
            + text
            + "\n"
            + summary
        )


if __name__ == "__main__":
    main()
