"""Re-run what a study folder records, from its `study.json` and the code alone, and compare.

A study's records say what happened; this module checks that the code of today makes the same:

- `replay_trials`: the first n BO trials of one training variation (or of Learned on one test
  variation), run again in memory with the study's settings and seeds, against the trials of
  `train.parquet` (Learned: `learned.parquet`; either journal where the file is missing);
- `replay_episode`: one recorded episode: the method refitted on `train.parquet` and queried
  with the study's seed (the answer θ compared), then θ simulated in the episode's setting.

Run from the command line:

    python -m btmg_oc.study.replay OUT --task obstacle --rep 0 --variation 3 --trials 10
    python -m btmg_oc.study.replay OUT --task push --rep 2 --episode perf:nominal:7

Each prints the largest difference and exits 1 when it is over the tolerance (1e-9).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.learn.bo import learn_variation
from btmg_oc.learn.campaign import variation_seed
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf.methods import method_spec
from btmg_oc.study.config import StudyConfig, config_from_dict
from btmg_oc.study.records import read_episodes

TOLERANCE = 1e-9


@dataclass(frozen=True)
class Replay:
    """What was compared: `what` (a label), the recorded and the replayed values (rows of θ
    and reward), and their largest absolute difference."""

    what: str
    recorded: np.ndarray
    replayed: np.ndarray

    @property
    def max_difference(self) -> float:
        if self.recorded.shape != self.replayed.shape:
            return float("inf")
        return float(np.max(np.abs(self.recorded - self.replayed), initial=0.0))

    @property
    def equal(self) -> bool:
        return self.max_difference <= TOLERANCE


def study_config(out: str | Path) -> StudyConfig:
    """The `StudyConfig` that a study folder's `study.json` records."""
    path = Path(out) / "study.json"
    try:
        record = json.loads(path.read_text())
        data = dict(record["config"])
    except FileNotFoundError:
        raise BtmgError(f"--out {out}: holds no study (no study.json)") from None
    except (ValueError, KeyError, TypeError):
        raise BtmgError(f"{path}: not a study record") from None
    return config_from_dict(data, source=str(path))


def _repetition(out: Path, task: str, k: int):
    from btmg_oc.study.protocol import plan_repetition

    config = study_config(out)
    if task not in config.tasks:
        raise BtmgError(f"task: expected one of the study's tasks {', '.join(config.tasks)}, got {task!r}")
    return config, plan_repetition(config, task, k, out)


def replay_trials(out: str | Path, task: str, k: int, variation: int, n_trials: int, learned: bool = False) -> Replay:
    """The first `n_trials` trials (θ, reward) of training variation `variation` of repetition
    `k` (with `learned`: of Learned's BO on test variation `variation`), run again."""
    from btmg_oc.study.protocol import learned_seed
    from btmg_oc.tasks import get_task

    out = Path(out)
    config, rep = _repetition(out, task, k)
    variations = rep.test if learned else rep.train
    if not 0 <= variation < len(variations):
        raise BtmgError(f"variation: expected 0 to {len(variations) - 1}, got {variation!r}")
    if learned:
        from btmg_oc.study.protocol import LEARNED_DATASET

        path = rep.folder / LEARNED_DATASET
        if not (path.is_file() or rep.learned_storage.is_file()):
            raise BtmgError(f"{path}: no such file; Learned's trials are needed to compare them")
        recorded_table = (Dataset.load(path) if path.is_file() else Dataset.from_storage(rep.learned_storage)).table
        seed = learned_seed(rep.seed)
        n_max = config.bo_iterations_learned
    else:
        path = rep.folder / "train.parquet"
        recorded_table = (Dataset.load(path) if path.is_file() else Dataset.from_storage(rep.train_storage)).table
        seed = rep.seed
        n_max = config.n_iterations
    if not 1 <= n_trials <= n_max:
        raise BtmgError(f"trials: expected 1 to {n_max}, got {n_trials!r}")
    task_obj = get_task(rep.source)
    rows = recorded_table[recorded_table["variation_index"] == variation].sort_values("trial_index")
    names = [f"theta:{n}" for n in task_obj.parameter_space.names]
    recorded = rows[[*names, "reward"]].to_numpy(dtype=float)[:n_trials]
    replayed = _replayed_trials(task_obj, variations[variation], config, seed, variation, n_trials)
    return Replay(f"{task} rep {k} {'learned' if learned else 'train'} variation {variation}", recorded, replayed)


def _replayed_trials(task_obj, v, config, seed, index, n_trials) -> np.ndarray:
    """The study of variation `index` (campaign seed `seed`) run again in memory for
    `n_trials` trials: its trials' (θ, reward) rows."""
    import optuna

    storage = optuna.storages.InMemoryStorage()
    learn_variation(
        task_obj,
        v,
        config.bo_settings(n_trials),
        seed=variation_seed(seed, index),
        storage=storage,
        study_name="replay",
        index=index,
    )
    table = Dataset.from_storage(storage).table.sort_values("trial_index")
    names = [f"theta:{n}" for n in task_obj.parameter_space.names]
    return table[[*names, "reward"]].to_numpy(dtype=float)


def replay_episode(out: str | Path, task: str, k: int, method: str, setting: str, test_index: int) -> Replay:
    """The recorded episode of `method` in `setting` on test variation `test_index` of
    repetition `k`: the answer (refitted and queried again; Learned's θ as recorded) and its
    simulated reward, as one row (θ, reward)."""
    from btmg_oc.study.protocol import replay_answer, simulate_answer
    from btmg_oc.tasks import get_task

    out = Path(out)
    config, rep = _repetition(out, task, k)
    method_spec(method)
    rows = [
        r
        for r in read_episodes(rep.episodes_file)
        if (r["method"], r["setting"], r["test_index"]) == (method, setting, test_index)
    ]
    if not rows:
        raise BtmgError(f"{rep.episodes_file}: no episode of {method} in {setting} on test variation {test_index}")
    row = rows[-1]
    names = get_task(rep.source).parameter_space.names
    theta_recorded = np.array([row[f"theta:{n}"] for n in names], dtype=float)
    theta = theta_recorded if method == "learned" else replay_answer(config, rep, method, test_index)
    reward = float(simulate_answer(config, rep, get_task(rep.source), theta, setting, test_index).reward)
    recorded = np.append(theta_recorded, float(row["reward"]))
    return Replay(f"{task} rep {k} {method} {setting} test {test_index}", recorded, np.append(theta, reward))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m btmg_oc.study.replay", description=__doc__.split("\n\n")[0])
    parser.add_argument("out", help="a study folder (holding study.json)")
    parser.add_argument("--task", required=True)
    parser.add_argument("--rep", type=int, required=True)
    parser.add_argument("--variation", type=int, help="a training variation (with --learned: a test variation)")
    parser.add_argument("--trials", type=int, default=10, help="how many of its first trials to re-run")
    parser.add_argument("--learned", action="store_true", help="Learned's BO on test variation --variation")
    parser.add_argument("--episode", metavar="METHOD:SETTING:TEST", help="one recorded episode, e.g. perf:nominal:7")
    args = parser.parse_args(argv)
    try:
        if args.episode:
            method, setting, index = args.episode.split(":")
            replay = replay_episode(args.out, args.task, args.rep, method, setting, int(index))
        elif args.variation is not None:
            replay = replay_trials(args.out, args.task, args.rep, args.variation, args.trials, args.learned)
        else:
            raise BtmgError("expected --variation N (BO trials) or --episode METHOD:SETTING:TEST")
    except (BtmgError, ValueError) as exc:
        print(f"btmg_oc.study.replay: error: {exc}", file=sys.stderr)
        return 2
    print(f"{replay.what}: largest difference {replay.max_difference:.3g} ({'equal' if replay.equal else 'DIFFERENT'})")
    return 0 if replay.equal else 1


if __name__ == "__main__":
    sys.exit(main())
