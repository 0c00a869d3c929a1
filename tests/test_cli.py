"""The `btmg-oc` command: help, version, exit status 2 on bad input."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from btmg_oc import __version__
from btmg_oc.cli import build_parser, main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "btmg_oc.cli", *args], capture_output=True, text=True, timeout=120)


def test_version_and_help():
    out = run_cli("--version")
    assert out.returncode == 0 and out.stdout.strip() == f"btmg-oc {__version__}"
    out = run_cli("--help")
    assert out.returncode == 0 and "demo" in out.stdout and "ik" in out.stdout


def test_ik_prints_solution(capsys):
    assert main(["ik", "0.5", "0.1", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "tcp: position [ 0.5000  0.1000  0.2000] m" in out


@pytest.mark.parametrize(
    "args, message",
    [
        (["ik", "3", "0", "0"], "unreachable for iiwa14+peg45"),
        (["robot", "--robot", "ur5"], "robot: expected one of ['iiwa14', 'panda']"),
        (["ik", "0.5", "0", "0.2", "--q0", "0", "0"], "q0: expected 7 finite values (rad)"),
        (["ik", "0.5", "nan", "0.2"], "position: expected 3 finite values (m), got NaN or inf"),
        (
            ["fit", "no-such-campaign.journal", "--out", "no-such-folder/m.model"],
            "--out: expected a model file path in an existing folder",
        ),
    ],
)
def test_bad_input_exits_2_without_traceback(args, message):
    out = run_cli(*args)
    assert out.returncode == 2
    assert message in out.stderr
    assert "Traceback" not in out.stderr


@pytest.mark.parametrize(
    "name, text", [("empty.json", "[]"), ("header_only.csv", "obstacle_height,obstacle_width,obstacle_position\n")]
)
def test_learn_refuses_a_variations_file_without_rows(tmp_path, name, text):
    file = tmp_path / name
    file.write_text(text)
    out = run_cli(
        "learn",
        "obstacle",
        "--variations-file",
        str(file),
        "--iterations",
        "3",
        "--storage",
        str(tmp_path / "c.journal"),
    )
    assert out.returncode == 2
    assert "--variations-file" in out.stderr and "one or more rows of 3 values" in out.stderr
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "c.journal").exists()


def test_demo_from_scratch_runs_the_pipeline(capsys, tmp_path):
    out_dir = tmp_path / "demo"
    args = [
        "demo",
        "--from-scratch",
        "--train",
        "2",
        "--iterations",
        "4",
        "--test",
        "1",
        "--workers",
        "1",
        "--out",
        str(out_dir),
        "--quiet",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "learned here: 2 training variations x 4 BO trials" in out and "| PerF |" in out and "| Direct |" in out
    for name in (
        "episodes.csv",
        "episodes.parquet",
        "table.md",
        "obstacle_boxplots.png",
        "obstacle_boxplots.svg",
        "perf_first_test_variation.html",
        "dataset.parquet",
        "campaign.journal",
    ):
        assert (out_dir / name).stat().st_size > 0, name


def test_demo_on_the_shipped_dataset(capsys, tmp_path):
    """The README's main job, on 2 of its 20 test variations: fits on the shipped 20 x 120
    campaign, queries, simulates, prints the table and writes the plots and recording."""
    import pandas as pd

    out_dir = tmp_path / "demo"
    assert main(["demo", "--test", "2", "--out", str(out_dir), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "shipped dataset campaign_20x120_seed0.parquet; 2400 evaluations of 20 training variations" in out
    episodes = pd.read_csv(out_dir / "episodes.csv")
    assert len(episodes) == 2 * 5 and set(episodes["method"]) == {"perf", "perf-smooth", "direct", "nn", "single"}
    for method, label in (("perf", "PerF"), ("nn", "Nearest Neighbor")):
        pct = 100.0 * episodes.loc[episodes["method"] == method, "feasible"].mean()
        assert re.search(rf"\| {re.escape(label)} \| {pct:.0f} \[\d+, \d+\] \(n=2\) \|", out), out
    assert (out_dir / "perf_first_test_variation.html").stat().st_size > 100_000
    assert main(["demo", "--train", "3"]) == 2
    assert "only with --from-scratch" in capsys.readouterr().err
    assert main(["demo", "--task", "push"]) == 2
    assert "a full-scale dataset ships for obstacle only" in capsys.readouterr().err


def test_task_and_episode_commands(capsys):
    assert main(["task", "obstacle"]) == 0
    assert "variation v (3-D)" in capsys.readouterr().out
    assert main(["episode", "obstacle", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "feasible yes" in out and "finish_time_s" in out
    out = run_cli("episode", "obstacle", "--theta", "nonsense=1")
    assert out.returncode == 2 and "--theta nonsense: unknown name" in out.stderr
    out = run_cli("episode", "push", "--variation", "start_x=abc")
    assert out.returncode == 2 and "expected a number" in out.stderr


def test_task_push_prints_spaces_with_bounds_and_units(capsys):
    import re

    from btmg_oc.tasks import get_task

    assert main(["task", "push"]) == 0
    out = capsys.readouterr().out
    assert "variation v (4-D)" in out and "parameters theta (4-D)" in out and "episode limit 12 s" in out
    assert "start_offset_y     [-0.11, -0.08] m" in out and "start_x            [0.47, 0.63] m" in out
    task = get_task("push")
    for p in (*task.variation_space.extrinsic, *task.parameter_space.extrinsic):
        assert re.search(rf"^  {p.name}\s+\[{p.lower:g}, {p.upper:g}\] {p.unit} ", out, re.M), p.name


def test_push_episode_with_options_and_recording(capsys, tmp_path, monkeypatch):
    """`episode push` with a variation, a θ entry, seed, shift and a recording (relative path,
    its folder made): the printed values are the ones given, and consistent with each other."""
    import re

    monkeypatch.chdir(tmp_path)
    args = [
        "episode",
        "push",
        "--variation",
        "start_x=0.5",
        "--theta",
        "start_offset_x=-0.03",
        "--seed",
        "1",
        "--shift",
        "reality",
        "--record",
        "tmp/x.html",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "task push, seed 1, shift reality" in out
    assert "variation: start_x=0.5, start_y=-0.14, goal_x=0.55, goal_y=0.186667" in out
    assert "theta:     start_offset_x=-0.03, start_offset_y=-0.1, goal_offset_x=-0.031, goal_offset_y=-0.075" in out
    metrics = {m[0]: float(m[1]) for m in re.findall(r"^  (\w+)\s+(\S+)$", out, re.M)}
    assert set(metrics) == {"position_error_m", "orientation_error_deg", "total_reward"}
    reward, feasible = re.search(r"^reward (\S+), feasible (yes|no)(?:: .+)?$", out, re.M).groups()
    assert float(reward) == pytest.approx(metrics["total_reward"], abs=0.006)
    success = "episode:   success" in out
    # reality: the push task allows 4 mm more than the nominal 11 mm
    expected = success and metrics["position_error_m"] < 0.015 and metrics["orientation_error_deg"] < 30.0
    assert (feasible == "yes") == expected
    assert "recording written to tmp/x.html" in out
    html = (tmp_path / "tmp" / "x.html").read_text()
    assert len(html) > 100_000 and html.lstrip().startswith("<!DOCTYPE html>") and html.rstrip().endswith("</html>")
    assert not re.search(r"<script[^>]*\ssrc=", html), "a self-contained recording loads no external script"


def test_bad_record_path_fails_before_the_episode(tmp_path, capsys, monkeypatch):
    from btmg_oc.errors import BtmgError
    from btmg_oc.tasks import get_task

    blocker = tmp_path / "afile"
    blocker.write_text("")
    out = run_cli("episode", "obstacle", "--record", str(blocker / "sub" / "x.html"))
    assert out.returncode == 2 and "Traceback" not in out.stderr and out.stdout == ""
    assert out.stderr.count("\n") == 1
    assert "--record: expected a writable file path for the HTML recording (FILE.html, in a folder)" in out.stderr
    assert f"{str(blocker)!r} is a file, not a folder" in out.stderr
    assert main(["episode", "push", "--record", str(tmp_path)]) == 2
    assert "--record: expected" in capsys.readouterr().err
    task = get_task("push")
    monkeypatch.setattr(task.evaluator, "runner", lambda *a, **k: pytest.fail("simulated despite a bad record path"))
    with pytest.raises(BtmgError, match=r"^record: expected .*is a file, not a folder"):
        task.evaluate(task.reference_theta, task.nominal_variation, record=blocker / "x.html")


def test_the_cli_starts_without_the_heavy_libraries():
    # --help and --version build the whole parser: it must not import the model or simulator
    # stacks (each costs seconds to load).
    code = (
        "import sys; from btmg_oc.cli import build_parser; build_parser();"
        "heavy = ('sklearn', 'casadi', 'pydrake', 'torch', 'pinocchio', 'optuna');"
        "print(' '.join(m for m in heavy if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "", f"imported by the CLI's parser: {out.stdout.strip()}"


def test_a_recording_prints_no_meshcat_server_line(tmp_path):
    """--record only writes a file: Drake's "Meshcat listening for connections" line is not shown."""
    out = run_cli("episode", "obstacle", "--record", str(tmp_path / "ep.html"))
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "ep.html").stat().st_size > 100_000
    assert "listening for connections" not in out.stdout + out.stderr


def test_an_infeasible_result_says_which_limit_and_by_how_much(capsys):
    """episode (text and --json) names the limit an infeasible episode missed, by how much."""
    assert main(["episode", "push", "--variation", "start_x=0.5", "--theta", "start_offset_y=-0.09"]) == 0
    out = capsys.readouterr().out
    line = out.strip().splitlines()[-1]
    assert re.fullmatch(r"reward \S+, feasible no: position error \S+ mm, over its 11 mm limit by \S+ mm", line), out
    theta = "threshold_1=-0.0029 threshold_2=-0.4842 via_1_x=-0.0891 via_1_z=0.2993 via_2_x=-0.3935 via_2_z=0.2099"
    assert main(["episode", "obstacle", "--theta", *theta.split(), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["episode"]["success"] and not data["feasible"]
    assert re.fullmatch(
        r"clearance \S+ mm from the obstacle, under its 40 mm limit by \S+ mm", data["infeasible_because"]
    )
    assert main(["episode", "obstacle", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["infeasible_because"] is None  # the reference θ is feasible


def test_fit_says_what_a_fit_warning_means_in_one_line(tmp_path):
    """No scikit-learn warning reaches the user: Direct's length scales at their bound become
    one note saying what that means for its answers."""
    shipped = (
        Path(__file__).resolve().parents[1] / "problems" / "obstacle" / "datasets" / "campaign_20x120_seed0.parquet"
    )
    out = run_cli("fit", str(shipped), "--method", "direct", "--out", str(tmp_path / "d.model"))
    assert out.returncode == 0, out.stderr
    assert "Warning" not in out.stderr, out.stderr
    notes = [line for line in out.stdout.splitlines() if line.strip().startswith("note:")]
    assert len(notes) == 1 and "direct: θ* changes between neighbouring training variations" in notes[0]


def test_an_option_given_twice_is_refused_and_collecting_ones_merge(capsys):
    for argv in (
        ["learn", "obstacle", "--variations", "2", "--storage", "a.journal", "--seed", "1", "--seed", "2"],
        ["episode", "obstacle", "--shift", "reality", "--shift", "reality"],
        ["query", "m.model", "--variation", "a=1", "--method", "nn", "--method", "perf"],
    ):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        err = capsys.readouterr().err
        assert err.splitlines()[-1].endswith("given more than once; give it once") and argv[-2] in err, err
    # --variation collects: given twice, its entries merge (and a name given twice is refused)
    parsed = build_parser().parse_args(["query", "m.model", "--variation", "a=1", "--variation", "b=2"])
    assert parsed.variation == ["a=1", "b=2"]


def test_verbose_lets_the_libraries_details_through(tmp_path):
    """`-v`: Optuna's own log lines (here its line for each study created, in the campaign's
    worker process) reach stderr; without it, none does."""
    args = ["learn", "obstacle", "--variations", "1", "--iterations", "2", "--startup", "2", "--sampler", "random"]
    lines = {}
    for flag in ([], ["-v"]):
        storage = tmp_path / f"c{len(flag)}.journal"
        out = subprocess.run(
            [sys.executable, "-m", "btmg_oc.cli", *flag, *args, "--quiet", "--storage", str(storage)],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr
        lines[bool(flag)] = [line for line in out.stderr.splitlines() if "A new study created" in line]
    assert lines == {False: [], True: lines[True]} and len(lines[True]) == 1, lines
