"""PerF's query settings chosen on a repetition's training campaign alone, never on its test
variations.

Grouped cross-validation over the training variations: the i-th variation (in the order of
`variation_index`) is held out in fold i mod `folds`. PerF is fitted on the other variations
once per fold (and per distinct fit setting among the candidates); each held-out variation
is queried with every candidate and every answer θ̂ is simulated on it (nominal, one episode,
its seed derived from the repetition's). A candidate's score is the number of held-out
variations its answer passes (the task's feasibility); the best score wins, ties going to
the earlier candidate (the [perf] table's values come first). One choice per PerF mode
("paper", "smooth"), since each study method has one mode.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from btmg_oc.errors import BtmgError
from btmg_oc.learn.dataset import Dataset
from btmg_oc.seeds import SALT_SELECTION, derived_seed


def candidate_grid(base: Mapping[str, object], grid: Mapping[str, Sequence[object]]) -> list[dict]:
    """`base` first, then every other combination of `grid`'s values (PerF setting ->
    candidate values) over it, in the grid's order; an empty grid gives [base]."""
    out = [dict(base)]
    for values in itertools.product(*grid.values()):
        candidate = {**base, **dict(zip(grid, values))}
        if candidate not in out:
            out.append(candidate)
    return out


def variation_folds(dataset: Dataset, folds: int) -> dict[int, int]:
    """variation_index -> fold (the i-th variation in index order in fold i mod folds)."""
    ids = np.sort(dataset.table["variation_index"].unique())
    if isinstance(folds, bool) or not isinstance(folds, int) or not 2 <= folds <= len(ids):
        raise BtmgError(f"folds: expected an integer in [2, {len(ids)}] (the training variations), got {folds!r}")
    return {int(v): i % folds for i, v in enumerate(ids)}


@dataclass(frozen=True)
class Selection:
    """What `select_query_settings` found: the `candidates` (PerF settings), per mode the
    held-out successes of each candidate (`successes[mode][c]` of `n_held_out`), and the
    `chosen` settings per mode."""

    candidates: tuple[dict, ...]
    successes: dict[str, tuple[int, ...]]
    n_held_out: int
    folds: int
    chosen: dict[str, dict]

    def to_dict(self) -> dict:
        return {
            "folds": self.folds,
            "n_held_out": self.n_held_out,
            "candidates": [dict(c) for c in self.candidates],
            "successes": {m: list(s) for m, s in self.successes.items()},
            "chosen": self.chosen,
        }


def select_query_settings(
    train: Dataset,
    task,
    candidates: Sequence[Mapping[str, object]],
    modes: Sequence[str],
    folds: int,
    seed: int,
    n_starts: int,
    progress: bool = False,
) -> Selection:
    """Choose, per PerF mode of `modes`, the candidate of `candidates` (PerF settings) whose
    answers pass the most held-out training variations of `train` (see the module doc).
    `task`: the campaign's task object (its episodes judge the answers); `seed`: the
    repetition's, for the queries' starts and the episodes; `n_starts`: the query's starts."""
    from btmg_oc.perf.perf import PerF

    if not candidates:
        raise BtmgError("candidates: expected at least one set of PerF settings, got none")
    fold = variation_folds(train, folds)
    table = train.table
    index = table["variation_index"].to_numpy()
    point_fold = np.array([fold[int(i)] for i in index])
    V = train.V
    models = [{"mode": mode, **dict(c)} for mode in modes for c in candidates]
    wins = np.zeros(len(models), dtype=int)
    outcome: dict[tuple[bytes, int], bool] = {}  # (θ̂, held-out variation) -> feasible
    bar = tqdm(total=len(fold) * len(models), desc=f"{task.spec} selection", unit="query", disable=not progress)
    for k in range(folds):
        rest = train.subset(point_fold != k)
        fitted: list[PerF] = []
        for params in models:  # one fit per distinct fit setting, shared by the query settings
            model = PerF(**params)
            twin = next((f for f in fitted if f.fit_settings() == model.fit_settings()), None)
            fitted.append(model.fit(rest) if twin is None else model.fit_like(twin))
        for j in sorted(i for i, f in fold.items() if f == k):
            v = V[np.flatnonzero(index == j)[0]]
            for m, model in enumerate(fitted):
                theta = model.query(v, n_starts=n_starts, seed=derived_seed(seed, j, SALT_SELECTION)).theta
                key = (np.asarray(theta, dtype=float).tobytes(), j)
                if key not in outcome:
                    result = task.evaluate(theta, v, seed=derived_seed(seed, j, SALT_SELECTION + 1))
                    outcome[key] = bool(result.feasible)
                wins[m] += outcome[key]
                bar.update(1)
    bar.close()
    n = len(candidates)
    successes = {mode: tuple(int(x) for x in wins[i * n : (i + 1) * n]) for i, mode in enumerate(modes)}
    chosen = {mode: dict(candidates[int(np.argmax(s))]) for mode, s in successes.items()}  # argmax: first best
    return Selection(tuple(dict(c) for c in candidates), successes, len(fold), folds, chosen)


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m btmg_oc.study.selection DATASET --config STUDY.toml [--seed S]`: the choice
    a study with that config makes on that training campaign (its [perf] and [select] tables,
    query starts; `seed` as the repetition's), with every candidate's held-out passes."""
    import argparse
    import sys

    from btmg_oc.study.config import load_config

    parser = argparse.ArgumentParser(prog="python -m btmg_oc.study.selection", description=main.__doc__)
    parser.add_argument("dataset", help="a training campaign (.parquet or .csv, as `btmg-oc dataset --export`)")
    parser.add_argument("--config", required=True, help="a study config with a [select] table")
    parser.add_argument("--seed", type=int, default=0, help="the repetition's seed (default 0)")
    args = parser.parse_args(argv)
    try:
        from btmg_oc.perf.methods import make_method

        config = load_config(args.config)
        if not config.select_grid:
            raise BtmgError(f"--config {args.config}: has no [select] table of candidates")
        train = Dataset.load(args.dataset)
        task = train.resolve_task()
        modes = sorted({make_method(m).mode for m in config.methods if m in ("perf", "perf-smooth")} or {"paper"})
        candidates = candidate_grid(config.perf, config.select_grid)
        selection = select_query_settings(
            train, task, candidates, modes, int(config.select["folds"]), args.seed, config.query_starts, progress=True
        )
    except BtmgError as exc:
        print(f"btmg_oc.study.selection: error: {exc}", file=sys.stderr)
        return 2
    keys = list(config.select_grid)
    print("| " + " | ".join(keys) + " | " + " | ".join(f"{m}: passes of {selection.n_held_out}" for m in modes) + " |")
    print("|" + "---|" * (len(keys) + len(modes)))
    for c, candidate in enumerate(selection.candidates):
        cells = [str(candidate[k]) for k in keys] + [str(selection.successes[m][c]) for m in modes]
        print("| " + " | ".join(cells) + " |")
    for mode, chosen in selection.chosen.items():
        print(f"chosen for {mode}: " + ", ".join(f"{k}={chosen[k]}" for k in keys))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
