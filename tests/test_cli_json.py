"""`--json` on episode, learn, dataset, fit and query: one JSON object on stdout holding what
the text output shows (checked against the text of the same run); progress bars stay on
stderr and are off when stderr is not a terminal."""

from __future__ import annotations

import io
import json
import re
import sys

import pytest

from btmg_oc.cli import _progress, build_parser, main


def run(capsys, *args: str) -> tuple[str, str]:
    capsys.readouterr()
    assert main(list(args)) == 0
    captured = capsys.readouterr()
    return captured.out, captured.err


def one_json(out: str) -> dict:
    lines = out.splitlines()
    assert len(lines) == 1, out  # one object, nothing else on stdout
    return json.loads(lines[0])


def metric_lines(text: str) -> dict[str, str]:
    return dict(re.findall(r"^  (\w+)\s+(\S+)$", text, flags=re.M))


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A tiny obstacle campaign, learned once through the CLI (text and JSON from one run each)."""
    folder = tmp_path_factory.mktemp("json")
    storage = str(folder / "c.journal")
    common = ["learn", "obstacle", "--variations", "2", "--iterations", "3", "--startup", "3", "--workers", "1"]
    capture = io.StringIO()
    old = sys.stdout
    sys.stdout = capture
    try:
        assert main([*common, "--sampler", "random", "--storage", storage, "--json"]) == 0
    finally:
        sys.stdout = old
    return folder, storage, capture.getvalue()


def test_episode_json_matches_the_text(capsys):
    args = ["episode", "obstacle", "--theta", "via_1_z=0.32", "--seed", "3"]
    text, _ = run(capsys, *args)
    data = one_json(run(capsys, *args, "--json")[0])
    assert data["task"] == "obstacle" and data["seed"] == 3 and data["shift"] is None
    assert data["theta"]["via_1_z"] == 0.32
    assert "theta:     " + ", ".join(f"{n}={x:g}" for n, x in data["theta"].items()) in text
    assert "variation: " + ", ".join(f"{n}={x:g}" for n, x in data["variation"].items()) in text
    assert metric_lines(text) == {k: f"{v:.6g}" for k, v in data["metrics"].items()}
    feasible = "yes" if data["feasible"] else "no"
    assert f"reward {data['reward']:.2f}, feasible {feasible}" in text
    assert data["episode"]["detail"] in text and data["episode"]["success"] == ("success" in text)


def test_episode_json_with_rollouts(capsys):
    data = one_json(run(capsys, "episode", "obstacle", "--rollouts", "2", "--json")[0])
    assert len(data["rollouts"]) == 2
    assert data["reward"] == pytest.approx(sum(r["reward"] for r in data["rollouts"]) / 2)


def test_learn_json_matches_the_text(campaign, capsys):
    folder, storage, json_out = campaign
    data = one_json(json_out)
    assert data["task"] == "obstacle" and data["n_variations"] == 2 and data["storage"] == storage
    # the same command in text form resumes the finished campaign: same studies, same bests
    text, _ = run(
        capsys, "learn", "obstacle", "--variations", "2", "--iterations", "3", "--startup", "3",
        "--workers", "1", "--sampler", "random", "--storage", storage,
    )  # fmt: skip
    rows = [line for line in text.splitlines() if line.startswith("obstacle-")]
    assert len(rows) == 2
    header = next(line for line in text.splitlines() if line.startswith("study"))
    assert header.split()[4:] == [w for n in data["studies"][0]["best_theta"] for w in (n, "(m)")]
    for row, study in zip(rows, data["studies"]):
        name, counts, best, *theta = row.split()
        assert name == study["study"] and counts == f"{study['n_feasible']}/{study['n_trials']}"
        assert best == f"{study['best_reward']:.1f}"
        assert theta[: len(study["best_theta"])] == [f"{x:.4f}" for x in study["best_theta"].values()]


def test_dataset_json_matches_the_text(campaign, capsys):
    folder, storage, _ = campaign
    text, _ = run(capsys, "dataset", storage)
    data = one_json(run(capsys, "dataset", storage, "--json", "--export", str(folder / "d.csv"))[0])
    assert f"task {data['task']}: {data['n_evaluations']} evaluations over {data['n_variations']} variations" in text
    assert data["n_evaluations"] == 6 and data["export"] == str(folder / "d.csv")
    assert [r["study"] for r in data["summary"]] == re.findall(r"(obstacle-v\d+)", text)
    assert all(r["trials"] == 3 for r in data["summary"])


def test_fit_and_query_json_match_the_text(campaign, capsys):
    folder, storage, _ = campaign
    model = str(folder / "m.model")
    text, _ = run(capsys, "fit", storage, "--out", model, "--method", "nn")
    data = one_json(run(capsys, "fit", storage, "--out", model, "--method", "nn", "--json")[0])
    assert f"task {data['task']}: {data['n_evaluations']} evaluations of {data['n_variations']} variations" in text
    assert list(data["fit_time_s"]) == ["nn"] and data["out"] == model and f"saved to {model}" in text
    query = ["query", model, "--method", "nn", "--variation"]
    query += ["obstacle_height=0.2", "obstacle_width=0.2", "obstacle_position=0.3", "--simulate"]
    text, _ = run(capsys, *query)
    data = one_json(run(capsys, *query, "--json")[0])
    assert data["method"] == "nn" and data["variation"]["obstacle_height"] == 0.2
    for name, value in data["theta"].items():
        assert re.search(rf"^  {name}\s+{value: .5f} {data['units'][name]}$", text, flags=re.M)
    sim = data["simulated"]
    feasible = "yes" if sim["feasible"] else "no"
    assert f"simulated: {sim['episode']['detail']}; reward {sim['reward']:.2f}, feasible {feasible}" in text
    assert metric_lines(text) == {k: f"{v:.6g}" for k, v in sim["metrics"].items()}


def test_json_is_offered_where_promised(capsys):
    for command in ("episode", "query", "fit", "dataset", "learn"):
        with pytest.raises(SystemExit) as info:
            main([command, "--help"])
        assert info.value.code == 0 and "--json" in capsys.readouterr().out, command


def test_progress_unless_quiet():
    args = build_parser().parse_args(["learn", "obstacle", "--variations", "1", "--storage", "x.journal"])
    assert _progress(args) is True  # bars on a terminal, lines on a log (tests/test_progress.py)
    args.quiet = True
    assert _progress(args) is False


def test_an_error_under_json_is_a_json_object_too(capsys):
    """Exit 2 with the message on stderr as always, and under --json the same message as one
    JSON object on stdout, so that a script reading stdout is told what went wrong."""
    capsys.readouterr()
    assert main(["episode", "obstacle", "--theta", "via_1_x=99", "--json"]) == 2
    captured = capsys.readouterr()
    error = one_json(captured.out)
    assert error["exit_status"] == 2 and "via_1_x" in error["error"]
    assert captured.err.strip() == f"btmg-oc: error: {error['error']}"
    assert main(["episode", "obstacle", "--theta", "via_1_x=99"]) == 2
    assert capsys.readouterr().out == ""  # without --json stdout stays empty
