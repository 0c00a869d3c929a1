"""The datasets of the paper, from the evaluations kept by a campaign.

K (v, θ, r): every evaluation with its reward; E (v, θ, f): every evaluation with its
feasibility; T (v, θ*): per variation the best feasible θ (the best θ, flagged, where no
evaluation was feasible). One table holds them all, a row per evaluation, with the task's
metrics; it round-trips through Parquet and CSV exactly.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from btmg_oc.errors import BtmgError
from btmg_oc.files import atomic_open
from btmg_oc.learn.storage import STUDY_ATTRS, open_storage, storage_file

if TYPE_CHECKING:  # Optuna loads where a storage is read: a dataset file needs none
    import optuna
from btmg_oc.tasks.identity import TaskId

FORMAT = "btmg-oc dataset v1"
_META_KEY = b"btmg_oc.dataset"
_BASE_COLUMNS = ("variation_index", "study", "trial_index", "reward", "feasible", "wall_time_s", "failure_reason")


@dataclass(frozen=True)
class Dataset:
    """All evaluations of a campaign (one row each) and the views K, E, T of the paper."""

    task: str
    variation_names: tuple[str, ...]
    theta_names: tuple[str, ...]
    table: pd.DataFrame
    variation_bounds: np.ndarray  # (d_v, 2) lower, upper of the task's variation space
    theta_bounds: np.ndarray  # (d_θ, 2) lower, upper of the task's parameter space
    # Where the task came from (`TaskId`; its spec is `task`); None for a dataset whose file
    # or storage predates it (then its task is looked up by name).
    task_id: TaskId | None = None

    def __post_init__(self) -> None:
        if self.task_id is not None and self.task_id.spec != self.task:
            raise BtmgError(f"dataset: its task {self.task!r} is not its task identity's {self.task_id.spec!r}")

    @property
    def identity(self) -> TaskId:
        """The task's identity (source None where the dataset did not record it)."""
        return self.task_id if self.task_id is not None else TaskId.from_record(self.task, "dataset")

    def resolve_task(self, problems_dirs=None):
        """The `Task` of this dataset, looked up among the enabled sources
        (`btmg_oc.tasks.registry.resolve_task`: never imported from a recorded path)."""
        from btmg_oc.tasks.registry import resolve_task

        return resolve_task(self.identity, problems_dirs, where=f"dataset of task {self.task!r}")

    # -- views -------------------------------------------------------------------------
    @property
    def V(self) -> np.ndarray:
        """(n, d_v) variation of each evaluation."""
        return self.table[[f"v:{n}" for n in self.variation_names]].to_numpy(dtype=float)

    @property
    def Theta(self) -> np.ndarray:
        """(n, d_θ) parameters of each evaluation."""
        return self.table[[f"theta:{n}" for n in self.theta_names]].to_numpy(dtype=float)

    @property
    def reward(self) -> np.ndarray:
        return self.table["reward"].to_numpy(dtype=float)

    @property
    def feasible(self) -> np.ndarray:
        return self.table["feasible"].to_numpy(dtype=bool)

    @property
    def K(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.V, self.Theta, self.reward

    @property
    def E(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.V, self.Theta, self.feasible

    @property
    def T(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(variations (m, d_v), θ* (m, d_θ), θ* feasible (m,)), one row per variation."""
        rows = []
        for _, group in self.table.groupby("variation_index", sort=True):
            feasible = group[group["feasible"]]
            pool = feasible if len(feasible) else group
            best = pool.sort_values(["reward", "trial_index"], ascending=[False, True]).iloc[0]
            rows.append((best, bool(len(feasible))))
        V = np.array([[r[f"v:{n}"] for n in self.variation_names] for r, _ in rows], dtype=float)
        th = np.array([[r[f"theta:{n}"] for n in self.theta_names] for r, _ in rows], dtype=float)
        return V, th, np.array([f for _, f in rows], dtype=bool)

    def summary(self) -> pd.DataFrame:
        """Per variation: trials, feasible fraction, best reward, best feasible reward."""
        g = self.table.groupby("variation_index", sort=True)
        out = pd.DataFrame(
            {
                "study": g["study"].first(),
                "trials": g.size(),
                "feasible_fraction": g["feasible"].mean(),
                "best_reward": g["reward"].max(),
                "best_feasible_reward": self.table[self.table["feasible"]].groupby("variation_index")["reward"].max(),
            }
        )
        for n in self.variation_names:
            out[n] = g[f"v:{n}"].first()
        return out

    # -- building ----------------------------------------------------------------------
    @classmethod
    def from_table(
        cls, task: str, variation_names, theta_names, table: pd.DataFrame, variation_bounds, theta_bounds
    ) -> Dataset:
        """A Dataset from a table of evaluations (the columns of `table`: variation_index,
        study, trial_index, v:<name>, theta:<name>, reward, feasible, metric:* (optional),
        wall_time_s, failure_reason), its columns put in order and its rows sorted; bounds
        (d, 2) lower, upper. A missing column is an error naming it."""
        v_names, th_names = tuple(variation_names), tuple(theta_names)
        needed = [*_BASE_COLUMNS, *(f"v:{n}" for n in v_names), *(f"theta:{n}" for n in th_names)]
        missing = [c for c in needed if c not in table.columns]
        if missing:
            raise BtmgError(f"table: missing column(s) {', '.join(missing)}")
        try:
            _check_unique_columns(list(table.columns))
            _check_unique_trials(table)
        except ValueError as exc:
            raise BtmgError(f"table: {exc}") from None
        vb, tb = np.asarray(variation_bounds, dtype=float), np.asarray(theta_bounds, dtype=float)
        if vb.shape != (len(v_names), 2) or tb.shape != (len(th_names), 2):
            raise BtmgError(
                f"bounds: expected ({len(v_names)}, 2) and ({len(th_names)}, 2) arrays of lower, upper, "
                f"got {vb.shape} and {tb.shape}"
            )
        return cls(task, v_names, th_names, _ordered(table, v_names, th_names), vb, tb)

    def subset(self, rows) -> Dataset:
        """The evaluations selected by `rows` (a boolean mask over `table`'s rows, or a
        function of `table` that returns one), as a Dataset of the same task and spaces:
        e.g. ``data.subset(lambda t: t["trial_index"] < 30)``."""
        mask = rows(self.table) if callable(rows) else rows
        mask = np.asarray(mask)
        if mask.dtype != bool or mask.shape != (len(self.table),):
            raise BtmgError(
                f"rows: expected a boolean mask of {len(self.table)} rows (or a function giving one), "
                f"got {mask.dtype} of shape {mask.shape}"
            )
        return Dataset(
            self.task,
            self.variation_names,
            self.theta_names,
            self.table[mask].reset_index(drop=True),
            self.variation_bounds.copy(),
            self.theta_bounds.copy(),
            self.task_id,
        )

    @classmethod
    def from_storage(cls, storage: str | Path | optuna.storages.BaseStorage, task: str | None = None) -> Dataset:
        """Every finished trial of every btmg-oc study in `storage` (of `task` if given)."""
        import optuna
        from optuna.trial import TrialState

        where = "storage" if isinstance(storage, optuna.storages.BaseStorage) else f"storage {str(storage)!r}"
        if not isinstance(storage, optuna.storages.BaseStorage):
            storage = open_storage(storage, create=False, read_only=True)
        summaries = [
            s for s in optuna.get_all_study_summaries(storage, include_best_trial=False) if "task" in s.user_attrs
        ]
        if task is not None:
            summaries = [s for s in summaries if s.user_attrs["task"] == task]
        summaries = [s for s in summaries if _complete_study(s, storage)]
        if not summaries:
            raise BtmgError(f"{where}: holds no btmg-oc study" + (f" of task {task!r}" if task else ""))
        tasks = {s.user_attrs["task"] for s in summaries}
        if len(tasks) > 1:
            raise BtmgError(f"{where}: holds studies of several tasks {sorted(tasks)}; name one with task=")
        summaries = _indexed(summaries, storage)
        first = summaries[0].user_attrs
        v_names, th_names = tuple(first["variation_names"]), tuple(first["theta_names"])
        summaries.sort(key=lambda s: (s.user_attrs.get("index", 10**9), s.study_name))
        records = []
        for order, summary in enumerate(summaries):
            study = optuna.load_study(study_name=summary.study_name, storage=storage)
            index = int(summary.user_attrs.get("index", order))
            v = summary.user_attrs["variation"]
            for t in sorted(
                study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)),
                key=lambda t: t.user_attrs.get("index", t.number),
            ):
                row = {
                    "variation_index": index,
                    "study": summary.study_name,
                    "trial_index": int(t.user_attrs.get("index", t.number)),
                }
                row.update({f"v:{n}": float(x) for n, x in zip(v_names, v)})
                row.update({f"theta:{n}": float(t.params[n]) for n in th_names})
                row["reward"] = float(t.value)
                row["feasible"] = bool(t.user_attrs.get("feasible", False))
                row.update({f"metric:{k}": float(x) for k, x in t.user_attrs.get("metrics", {}).items()})
                row["wall_time_s"] = float(t.user_attrs.get("wall_time_s", np.nan))
                row["failure_reason"] = t.user_attrs.get("failure_reason") or ""
                records.append(row)
        table = pd.DataFrame.from_records(records)
        if table.empty:
            raise BtmgError("storage: its studies hold no finished trial yet")
        return cls(
            first["task"],
            v_names,
            th_names,
            _ordered(table, v_names, th_names),
            np.asarray(first["variation_bounds"], dtype=float),
            np.asarray(first["theta_bounds"], dtype=float),
            _recorded_id(first),
        )

    # -- files -------------------------------------------------------------------------
    @classmethod
    def open(cls, source: str | Path, task: str | None = None, field: str = "STORAGE") -> Dataset:
        """The evaluations in `source`: a dataset file (.parquet or .csv, by its suffix) or a
        campaign's storage (a journal path or an RDB URL). `task`: the task expected (it picks
        a storage's studies; a source holding another task is refused). `field` names the
        source in errors."""
        path = Path(str(source))
        if path.suffix in (".parquet", ".csv"):
            data = cls.load(path)
        else:
            data = cls.from_storage(source, task=task)
        if task is not None and task != data.task:
            raise BtmgError(f"--task: {task!r}, but {field} {str(source)!r} holds evaluations of task {data.task!r}")
        return data

    def save(self, path: str | Path) -> Path:
        """Write to `path` (.parquet or .csv)."""
        path = Path(path)
        meta = json.dumps(
            {
                "format": FORMAT,
                "task": self.task,
                "task_id": None if self.task_id is None else self.task_id.to_record(),
                "variation_names": list(self.variation_names),
                "theta_names": list(self.theta_names),
                "variation_bounds": self.variation_bounds.tolist(),
                "theta_bounds": self.theta_bounds.tolist(),
                # A file cut at a row boundary still parses: the count tells it is short.
                "rows": len(self.table),
            }
        )
        if path.suffix == ".parquet":
            arrow = pa.Table.from_pandas(self.table, preserve_index=False)
            arrow = arrow.replace_schema_metadata({**(arrow.schema.metadata or {}), _META_KEY: meta.encode()})
            with atomic_open(path, "wb") as f:
                pq.write_table(arrow, f)
        elif path.suffix == ".csv":
            with atomic_open(path, "w") as f:
                f.write(f"# {meta}\n")
                self.table.to_csv(f, index=False, float_format="%.17g")
        else:
            raise BtmgError(f"path: expected a .parquet or .csv file name, got {str(path)!r}")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Dataset:
        """Read a file written by `save`; a foreign or corrupted file raises `BtmgError`."""
        path = Path(path)
        if not path.is_file():
            raise BtmgError(f"dataset: no such file {str(path)!r}")
        try:
            if path.suffix == ".parquet":
                schema = pq.read_schema(path)  # before the data: pyarrow refuses repeated names in pages of text
                raw = (schema.metadata or {}).get(_META_KEY)
                if raw is None:
                    raise ValueError("no btmg-oc metadata in the Parquet schema")
                meta = json.loads(raw)
                _check_unique_columns(schema.names)
                table = pq.read_table(path).to_pandas()
            elif path.suffix == ".csv":
                with path.open() as f:
                    first = f.readline()
                    if not first.startswith("# "):
                        raise ValueError("the first line is not the btmg-oc header")
                    meta = json.loads(first[2:])
                    start = f.tell()
                    # pandas renames a repeated column ("x" -> "x.1"): read the names as written
                    columns = next(csv.reader([f.readline()]), [])
                    f.seek(start)
                    table = pd.read_csv(f, keep_default_na=False, na_values={"wall_time_s": ["nan", "NaN"]})
                _check_unique_columns(columns)
            else:
                raise BtmgError(f"dataset: expected a .parquet or .csv file, got {str(path)!r}")
            if meta.get("format") != FORMAT:
                raise ValueError(f"format {meta.get('format')!r}, expected {FORMAT!r}")
            v_names, th_names = tuple(meta["variation_names"]), tuple(meta["theta_names"])
            needed = [*_BASE_COLUMNS, *(f"v:{n}" for n in v_names), *(f"theta:{n}" for n in th_names)]
            missing = [c for c in needed if c not in table.columns]
            if missing:
                raise ValueError(f"missing columns {missing}")
            rows = meta.get("rows")
            if rows is not None and rows != len(table):
                raise ValueError(f"its header says {rows} rows, it holds {len(table)}: the file was cut short")
            table["feasible"] = _boolean_column(table["feasible"])
            table = table.astype({"variation_index": int, "trial_index": int})
            numeric = [c for c in table.columns if c not in ("study", "failure_reason", "feasible")]
            table[numeric] = table[numeric].apply(pd.to_numeric, errors="raise")
            table["failure_reason"] = table["failure_reason"].fillna("").astype(str)
            table["study"] = table["study"].astype(str)
            vb = np.asarray(meta["variation_bounds"], dtype=float)
            tb = np.asarray(meta["theta_bounds"], dtype=float)
            if vb.shape != (len(v_names), 2) or tb.shape != (len(th_names), 2):
                raise ValueError("bounds do not match the names")
            _check_finite(table, ["reward", *(f"v:{n}" for n in v_names), *(f"theta:{n}" for n in th_names)])
            _check_unique_trials(table)
            task_id = None if meta.get("task_id") is None else TaskId.from_record(meta["task_id"], "task_id")
            if task_id is not None and task_id.spec != meta["task"]:
                raise ValueError(f"its task {meta['task']!r} is not its task_id's {task_id.spec!r}")
        except BtmgError:
            raise
        except Exception as exc:  # pyarrow, pandas and json raise many types for bad files
            text = " ".join(str(exc).split())  # one line: pyarrow's messages can run to pages
            text = text if len(text) <= 300 else text[:297] + "..."
            raise BtmgError(
                f"dataset {str(path)!r}: not a btmg-oc dataset or corrupted ({type(exc).__name__}: {text})"
            ) from None
        return cls(meta["task"], v_names, th_names, _ordered(table, v_names, th_names), vb, tb, task_id)

    def check_against(self, task) -> None:
        """Refuse (`BtmgError`) a dataset that does not belong to `task` (a `Task`): another
        task's name, other variation or parameter names or bounds, or an evaluation whose v or
        θ lies outside the task's bounds."""
        if task.spec != self.task:
            raise BtmgError(f"dataset: holds evaluations of task {self.task!r}, not {task.spec!r}")
        for label, names, bounds, space in (
            ("variation", self.variation_names, self.variation_bounds, task.variation_space),
            ("theta", self.theta_names, self.theta_bounds, task.parameter_space),
        ):
            if tuple(names) != tuple(space.names):
                raise BtmgError(
                    f"dataset: its {label} names ({', '.join(names)}) are not its task's "
                    f"(task {task.spec!r}: {', '.join(space.names)})"
                )
            if not np.allclose(bounds, space.bounds, rtol=0.0, atol=1e-12):
                raise BtmgError(
                    f"dataset: its {label} bounds {bounds.tolist()} are not those of task {task.spec!r}: "
                    f"{space.bounds.tolist()}"
                )
            values = self.table[[f"{'v' if label == 'variation' else 'theta'}:{n}" for n in names]].to_numpy(float)
            outside = (values < space.lower - 1e-12) | (values > space.upper + 1e-12)
            if outside.any():
                row, col = (int(i[0]) for i in np.nonzero(outside))
                raise BtmgError(
                    f"dataset: row {row} has {label} {names[col]} = {values[row, col]:g}, outside the bounds of task "
                    f"{task.spec!r}: [{space.lower[col]:g}, {space.upper[col]:g}]"
                )

    def equals(self, other: Dataset) -> bool:
        """Same task, names and rows (floats compared exactly)."""
        return (
            self.task == other.task
            and self.variation_names == other.variation_names
            and self.theta_names == other.theta_names
            and np.array_equal(self.variation_bounds, other.variation_bounds)
            and np.array_equal(self.theta_bounds, other.theta_bounds)
            and self.table.reset_index(drop=True).equals(other.table.reset_index(drop=True))
        )


def _has_finished_trial(summary: optuna.study.StudySummary, storage: optuna.storages.BaseStorage) -> bool:
    import optuna
    from optuna.trial import TrialState

    study = optuna.load_study(study_name=summary.study_name, storage=storage)
    return bool(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))


def _complete_study(summary: optuna.study.StudySummary, storage: optuna.storages.BaseStorage) -> bool:
    """Whether a btmg-oc study has all its attributes. One a killed process left without
    some of them is skipped while it holds no finished trial (its campaign writes them when
    rerun), and refused otherwise, since its rows could not be placed."""
    missing = [k for k in STUDY_ATTRS if k not in summary.user_attrs]
    if not missing:
        return True
    if not _has_finished_trial(summary, storage):
        return False
    raise BtmgError(
        f"study {summary.study_name!r}: lacks the attribute(s) {', '.join(missing)} that its campaign writes "
        "before any trial; rerun the campaign to repair it"
    )


def _indexed(summaries, storage: optuna.storages.BaseStorage) -> list:
    """A campaign's studies each carry their variation's index: all of them or none (studies
    run on their own, numbered in name order), and no index twice. A study without one among
    indexed ones is skipped while it has no finished trial, refused otherwise."""
    indexed = [s for s in summaries if "index" in s.user_attrs]
    if indexed and len(indexed) < len(summaries):
        for s in summaries:
            if "index" not in s.user_attrs and _has_finished_trial(s, storage):
                raise BtmgError(
                    f"study {s.study_name!r}: has no variation index, unlike the other studies of its campaign "
                    f"(such as {indexed[0].study_name!r}); rerun the campaign to repair it"
                )
        summaries = indexed
    seen: dict[int, str] = {}
    for s in indexed:
        i = s.user_attrs["index"]
        if not (isinstance(i, int) and i >= 0):
            raise BtmgError(f"study {s.study_name!r}: variation index expected a non-negative integer, got {i!r}")
        if i in seen:
            raise BtmgError(f"study {s.study_name!r}: variation index {i} is also that of study {seen[i]!r}")
        seen[i] = s.study_name
    return summaries


def _boolean_column(column: pd.Series) -> pd.Series:
    """`feasible` as booleans: True/False only (a number or another string is an error, not
    silently truthy)."""
    if column.dtype == bool:
        return column
    text = column.astype(str).str.strip()
    if not text.isin(["True", "False"]).all():
        bad = column[~text.isin(["True", "False"])].iloc[0]
        raise ValueError(f"column feasible: expected True or False in every row, got {bad!r}")
    return text == "True"


def _check_unique_columns(columns: list[str]) -> None:
    """ValueError naming a column that appears twice (which of the two holds the data?)."""
    repeated = sorted({c for c in columns if list(columns).count(c) > 1})
    if repeated:
        raise ValueError(f"the column {repeated[0]!r} appears more than once")


def _check_unique_trials(table: pd.DataFrame) -> None:
    """ValueError naming an evaluation that appears twice (same variation_index and trial_index):
    a dataset holds each trial once, or the fit would count it twice."""
    repeated = table.duplicated(["variation_index", "trial_index"], keep="first")
    if repeated.any():
        row = table[repeated].iloc[0]
        raise ValueError(
            f"trial {int(row['trial_index'])} of variation {int(row['variation_index'])} appears more than once"
        )


def _check_finite(table: pd.DataFrame, columns: list[str]) -> None:
    for c in columns:
        values = table[c].to_numpy(dtype=float)
        if not np.all(np.isfinite(values)):
            row = int(np.flatnonzero(~np.isfinite(values))[0])
            raise ValueError(f"column {c}: expected finite numbers, got {values[row]} in row {row}")


def _ordered(table: pd.DataFrame, v_names, th_names) -> pd.DataFrame:
    metric_cols = sorted(c for c in table.columns if c.startswith("metric:"))
    cols = [
        "variation_index",
        "study",
        "trial_index",
        *(f"v:{n}" for n in v_names),
        *(f"theta:{n}" for n in th_names),
        "reward",
        "feasible",
        *metric_cols,
        "wall_time_s",
        "failure_reason",
    ]
    table = table[cols].sort_values(["variation_index", "trial_index"], kind="stable").reset_index(drop=True)
    table["feasible"] = table["feasible"].astype(bool)
    table["failure_reason"] = table["failure_reason"].astype(str)
    return table


def _recorded_id(attrs: dict) -> TaskId | None:
    """The task identity a study recorded (`task_id`; None for a study written before it)."""
    record = attrs.get("task_id")
    if record is None:
        return None
    task_id = TaskId.from_record(record, "study attribute task_id")
    return task_id if task_id.spec == attrs["task"] else None


def check_not_the_source(out: str | Path, source: str | Path, field: str = "--out") -> None:
    """Refuse to write `out` where it is the file of `source` (a journal, a dataset file or a
    sqlite:/// database): writing it would replace every evaluation."""
    target, stored = Path(out), storage_file(source)
    if target.exists() and stored.exists() and os.path.samefile(target, stored):
        raise BtmgError(
            f"{field}: expected a file other than the campaign STORAGE; {field} {str(out)!r} is the same file as "
            f"STORAGE {str(source)!r}, which the model would replace"
        )
