"""The shifted setting taken apart: a study's stored answers θ̂ re-simulated under partial shifts.

    python -m benchmarks.shift_decomposition TASK [--study docs/results] [--repetition 0]
        [--settings reality-no-geometry] [--check 10] [--out out/shift-decomposition]

Reads `STUDY/TASK/rep<k>/episodes.jsonl` (every method's θ̂ on each test variation: an answer
is the same in every setting) and simulates each distinct (θ̂, test variation) under each of
`--settings` (default: the task's shifts named "reality-..."), with the episode seed the study
gives a shifted episode (`btmg_oc.study.protocol.episode_salt`: reality's), so a partial
shift differs from "reality" by the part it leaves out only. First it re-simulates `--check`
recorded "reality" episodes and stops unless each reproduces its record (reward to 1e-9, the
same feasibility): the pairing then holds. No method is refitted or queried.

Writes `OUT/TASK/rep<k>/episodes.jsonl` (the study's records of that repetition and the new
settings' episodes, appended as each finishes: a rerun continues) and the report of `OUT`
(`write_report`: table1.md with every setting's rows, differences.md, ...) and
`OUT/decomposition.md`: per method, success in each setting and each partial shift's paired
change from reality, with two-level bootstrap intervals.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from btmg_oc.errors import BtmgError
from btmg_oc.seeds import derived_seed
from btmg_oc.study.intervals import two_level_interval
from btmg_oc.study.protocol import episode_salt
from btmg_oc.study.records import episode_row, read_episodes
from btmg_oc.study.report import (
    METHOD_LABELS,
    SETTING_LABELS,
    interval_note,
    setting_label,
    success_interval,
    write_report,
)
from btmg_oc.tasks import get_task


def _theta(task, row: dict) -> np.ndarray:
    return np.array([row[f"theta:{n}"] for n in task.parameter_space.names])


def _variation(task, row: dict) -> np.ndarray:
    return np.array([row[f"v:{n}"] for n in task.variation_space.names])


def check_reproduces(task, rows: list[dict], count: int, rollouts: int) -> int:
    """Re-simulate the first `count` distinct recorded "reality" episodes of `rows`; raise
    unless each equals its record. Returns how many were checked."""
    seen = set()
    checked = 0
    for row in rows:
        if checked >= count or row["setting"] != "reality":
            continue
        key = (row["test_index"], tuple(_theta(task, row)))
        if key in seen:
            continue
        seen.add(key)
        result = task.evaluate(
            _theta(task, row),
            _variation(task, row),
            seed=derived_seed(row["seed"], row["test_index"], episode_salt("reality")),
            shift="reality",
            rollouts=rollouts,
        )
        if abs(result.reward - row["reward"]) > 1e-9 or bool(result.feasible) != bool(row["feasible"]):
            raise BtmgError(
                f"{row['method']} on test variation {row['test_index']}: re-simulated reality episode gives reward "
                f"{result.reward!r}, feasible {result.feasible}; the record {row['reward']!r}, {row['feasible']}"
            )
        checked += 1
    return checked


def decompose(
    task_name: str, study: Path, repetition: int, settings: list[str], out: Path, check: int, progress: bool = True
) -> Path:
    """Simulate the stored answers of `study`'s (task, repetition) under `settings` into `out`
    (see the module doc); returns the new episodes file."""
    task = get_task(task_name)
    config = json.loads((study / "study.json").read_text())["config"]
    rollouts = int(config.get("rollouts", 1))
    unknown = [s for s in settings if s not in task.shifts]
    if unknown:
        raise BtmgError(f"--settings: {', '.join(unknown)} not a shift of {task.name}; expected {sorted(task.shifts)}")
    source = study / task.name / f"rep{repetition}" / "episodes.jsonl"
    rows = read_episodes(source)
    if not rows:
        raise BtmgError(f"--study {study}: no episodes in {source}")
    n = check_reproduces(task, rows, check, rollouts)
    print(f"{task.name} rep {repetition}: {n} recorded reality episodes re-simulated, each equal to its record")
    target = out / task.name / f"rep{repetition}" / "episodes.jsonl"
    target.parent.mkdir(parents=True, exist_ok=True)
    if not target.is_file():
        target.write_text("".join(json.dumps(r) + "\n" for r in rows))
    done = {(r["method"], r["setting"], r["test_index"]) for r in read_episodes(target)}
    outcome = {
        (r["setting"], r["test_index"], tuple(_theta(task, r))): r
        for r in read_episodes(target)
        if r["setting"] in settings
    }
    answers = [r for r in rows if r["setting"] == "reality"]  # one per (method, test variation)
    todo = [(r, s) for r in answers for s in settings if (r["method"], s, r["test_index"]) not in done]
    extra = {"rollouts": rollouts} if rollouts != 1 else {}
    with open(target, "a") as log:
        for k, (r, setting) in enumerate(todo):
            i = r["test_index"]
            theta, v = _theta(task, r), _variation(task, r)
            key = (setting, i, tuple(theta))
            if key in outcome:  # the same θ̂ on the same variation (another method's answer): the same episode
                row = {**outcome[key], "method": r["method"]}
            else:
                result = task.evaluate(
                    theta, v, seed=derived_seed(r["seed"], i, episode_salt(setting)), shift=setting, **extra
                )
                row = episode_row(
                    task,
                    r["repetition"],
                    r["seed"],
                    r["method"],
                    setting,
                    i,
                    v,
                    theta,
                    result,
                    r["query_time_s"],
                    (r["predicted_reward"], r["predicted_feasible"]),
                )
                outcome[key] = row
            row = {**row, "query_time_s": r["query_time_s"]}
            log.write(json.dumps(row) + "\n")
            log.flush()
            if progress and (k + 1) % 20 == 0:
                print(f"  {k + 1}/{len(todo)} episodes", file=sys.stderr, flush=True)
    return target


def _signed(x: float) -> str:
    text = f"{x:+.0f}"
    return "0" if text in ("+0", "-0") else text


def decomposition_markdown(episodes: pd.DataFrame) -> str:
    """Per task and method: success % in each setting, and each partial shift's paired change
    from "reality" (same repetition, test variation and θ̂), in points, with two-level
    bootstrap intervals."""
    lines = [
        "# The shifted setting taken apart",
        "",
        "Success % per setting, and each partial shift minus reality on the same (repetition, test "
        "variation, answer); " + interval_note() + ".",
        "",
    ]
    for task in sorted(episodes["task"].unique()):
        sub = episodes[episodes["task"] == task]
        settings = [s for s in SETTING_LABELS if s in set(sub["setting"])]
        parts = [s for s in settings if s.startswith("reality-")]
        reps = sorted(sub["repetition"].unique())
        header = ["Method"] + [setting_label(s) for s in settings] + [f"{setting_label(s)} - reality" for s in parts]
        lines += [f"## {task} (repetitions {', '.join(map(str, reps))})", "", "| " + " | ".join(header) + " |"]
        lines.append("|" + "---|" * len(header))
        for method in [m for m in METHOD_LABELS if m in set(sub["method"])]:
            cells = [METHOD_LABELS[method]]
            for s in settings:
                ci = success_interval(sub[(sub["method"] == method) & (sub["setting"] == s)])
                cells.append(f"{ci.estimate:.0f} [{ci.low:.0f}, {ci.high:.0f}]")
            mine = sub[sub["method"] == method].set_index(["repetition", "test_index"])
            for s in parts:
                a = mine.loc[mine["setting"] == s, "feasible"].astype(bool).astype(float)
                b = mine.loc[mine["setting"] == "reality", "feasible"].astype(bool).astype(float)
                diff = (a - b).dropna()  # the pairs both settings have
                groups = [diff.xs(r, level="repetition").to_numpy() for r in sorted(diff.index.unique("repetition"))]
                ci = two_level_interval(groups).scaled(100.0)
                cells.append(f"{_signed(ci.estimate)} [{_signed(ci.low)}, {_signed(ci.high)}]")
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.shift_decomposition")
    parser.add_argument("task")
    parser.add_argument("--study", default="docs/results", help="the study's run folder")
    parser.add_argument("--repetition", type=int, default=0)
    parser.add_argument("--settings", help="comma-separated shifts (default: the task's reality-... shifts)")
    parser.add_argument("--check", type=int, default=10, help="recorded reality episodes to re-simulate first")
    parser.add_argument("--out", default="out/shift-decomposition")
    args = parser.parse_args(argv)
    task = get_task(args.task)
    settings = (
        [s.strip() for s in args.settings.split(",") if s.strip()]
        if args.settings
        else sorted(s for s in task.shifts if s.startswith("reality-"))
    )
    out = Path(args.out)
    decompose(args.task, Path(args.study), args.repetition, settings, out, args.check)
    episodes = write_report(out)
    text = decomposition_markdown(episodes)
    (out / "decomposition.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
