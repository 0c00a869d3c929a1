"""The study's per-episode records: one flat row per evaluated answer, appended as a JSON line
to `episodes.jsonl` (protocol, demo) and read back for the report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from btmg_oc.errors import BtmgError


def episode_row(
    task,
    repetition: int,
    seed: int,
    method: str,
    setting: str,
    test_index: int,
    v: np.ndarray,
    theta: np.ndarray,
    result,
    query_time: float,
    predicted: tuple[float | None, bool | None],
) -> dict:
    """One evaluated answer as a flat record (the columns of `episodes.parquet`): `v`, `theta`
    in the task's units, `result` a `TaskResult`, `query_time` in s, `predicted` the method's
    (reward, feasible) for θ (None where it has no model)."""
    row = {
        "task": task.spec,
        "repetition": repetition,
        "seed": seed,
        "method": method,
        "setting": setting,
        "test_index": test_index,
    }
    row.update({f"v:{n}": float(x) for n, x in zip(task.variation_space.names, v)})
    row.update({f"theta:{n}": float(x) for n, x in zip(task.parameter_space.names, theta)})
    row.update({"reward": float(result.reward), "feasible": bool(result.feasible)})
    row.update({f"metric:{k}": float(x) for k, x in result.metrics.items()})
    row.update(
        {
            "query_time_s": float(query_time),
            "episode_wall_time_s": float(result.wall_time),
            "predicted_reward": None if predicted[0] is None else float(predicted[0]),
            "predicted_feasible": None if predicted[1] is None else bool(predicted[1]),
            "failure_reason": result.failure_reason or "",
        }
    )
    return row


def read_episodes(path: Path) -> list[dict]:
    """The episodes recorded so far; a last line cut short by an interruption is dropped."""
    if not path.is_file():
        return []
    rows = []
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                try:
                    rows.append(json.loads(line))
                except (ValueError, RecursionError):
                    continue
    except UnicodeDecodeError:
        raise BtmgError(f"{path}: expected a study's episode records (JSON lines, UTF-8), got binary data") from None
    return rows
