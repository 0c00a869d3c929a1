"""Checks shared by the public entry points; each raises `BtmgError` naming the field."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.limits import MAX_ROLLOUTS


def as_vector(value: object, size: int, field: str, unit: str = "") -> np.ndarray:
    """Return `value` as a finite float vector of length `size`, or raise `BtmgError`.

    `field` and `unit` only shape the message, e.g. ``q: expected 7 finite values (rad)``.
    """
    expected = f"{size} finite values" + (f" ({unit})" if unit else "")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise BtmgError(f"{field}: expected {expected}, got {value!r}") from None
    if arr.ndim != 1 or arr.shape[0] != size:
        raise BtmgError(f"{field}: expected {expected}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = [i for i in range(size) if not np.isfinite(arr[i])]
        raise BtmgError(f"{field}: expected {expected}, got NaN or inf at index {bad}")
    return arr


def as_rotation(value: object, field: str, tol: float = 1e-6) -> np.ndarray:
    """Return `value` as a 3x3 rotation matrix (orthonormal, det +1), or raise `BtmgError`."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise BtmgError(f"{field}: expected a 3x3 rotation matrix, got {value!r}") from None
    if arr.shape != (3, 3):
        raise BtmgError(f"{field}: expected a 3x3 rotation matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise BtmgError(f"{field}: expected a 3x3 rotation matrix, got NaN or inf")
    if np.abs(arr.T @ arr - np.eye(3)).max() > tol or np.linalg.det(arr) < 0:
        raise BtmgError(f"{field}: expected a 3x3 rotation matrix (orthonormal, determinant +1) to within {tol:g}")
    return arr


def check_choice(value: object, choices: Sequence[str], field: str) -> str:
    """Return `value` if it is one of `choices`, else raise `BtmgError` listing them."""
    if not isinstance(value, str) or value not in choices:
        raise BtmgError(f"{field}: expected one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def check_variation_vector(v: object, bounds: np.ndarray, names: Sequence[str], field: str = "variation") -> np.ndarray:
    """v as a finite vector within `bounds` ((d, 2) lower, upper), else `BtmgError` naming the entry."""
    x = as_vector(v, bounds.shape[0], field)
    for i, (lo, hi) in enumerate(bounds):
        if not lo <= x[i] <= hi:
            raise BtmgError(f"{field}[{i}] ({names[i]}): expected a value in [{lo:g}, {hi:g}], got {x[i]:g}")
    return x


def writable_folder(folder: Path) -> bool:
    """Whether a file can be made in `folder`, tried for real (permission bits say nothing to
    root, nor about /proc or a read-only mount)."""
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def check_output_file(path: object, field: str, form: str, suffixes: Sequence[str] = ()) -> Path:
    """`path` as a `Path` that an output file can be written to, checked before the work that
    makes it: not a folder, one of `suffixes` (if given), an existing file writable, and its
    nearest existing parent a folder where a file can be made (missing folders below it are
    made when the file is written). Raises `BtmgError` naming `field` and `form` otherwise."""
    if not isinstance(path, str | os.PathLike) or not str(path).strip():
        raise BtmgError(f"{field}: expected {form}, got {path!r}")
    p = Path(path)
    if p.is_dir():
        raise BtmgError(f"{field}: expected {form}, got {str(path)!r}: it is a folder")
    if suffixes and p.suffix not in suffixes:
        raise BtmgError(f"{field}: expected {form}, got {str(path)!r}")
    if p.exists() and not os.access(p, os.W_OK):
        raise BtmgError(f"{field}: expected {form}, got {str(path)!r}: the file is not writable")
    for parent in p.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise BtmgError(f"{field}: expected {form}, got {str(path)!r}: {str(parent)!r} is a file, not a folder")
            if not writable_folder(parent):
                raise BtmgError(f"{field}: expected {form}, got {str(path)!r}: folder {str(parent)!r} is not writable")
            break
    return p


def check_output_folder(path: object, field: str) -> Path:
    """`path` as a folder that outputs can be written into (made if missing), checked before
    the work; raises `BtmgError` naming `field` otherwise."""
    form = "a folder path where files can be written"
    if not isinstance(path, str | os.PathLike) or not str(path).strip():
        raise BtmgError(f"{field}: expected {form}, got {path!r}")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise BtmgError(f"{field}: expected {form}, got {str(path)!r}: it is a file")
    for candidate in (p, *p.absolute().parents):
        if candidate.exists():
            if not candidate.is_dir():
                raise BtmgError(f"{field}: expected {form}, got {str(path)!r}: {str(candidate)!r} is a file")
            if not writable_folder(candidate):
                raise BtmgError(
                    f"{field}: expected {form}, got {str(path)!r}: folder {str(candidate)!r} is not writable"
                )
            break
    return p


def parse_assignments(pairs: Sequence[str] | None, field: str) -> dict[str, float]:
    """`name=value` pairs (the CLI's --variation and --theta) as {name: finite number}; a name
    given twice, a pair without "=" or a value that is no finite number is refused, naming
    `--field`."""
    out: dict[str, float] = {}
    for pair in pairs or ():
        name, sep, value = pair.partition("=")
        name = name.strip()
        if not sep or not name:
            raise BtmgError(f"--{field}: expected name=value, got {pair!r}")
        if name in out:
            raise BtmgError(f"--{field} {name}: given twice; expected each name once")
        try:
            number = float(value)
        except ValueError:
            raise BtmgError(f"--{field} {name}: expected a number, got {value!r}") from None
        if not np.isfinite(number):
            raise BtmgError(f"--{field} {name}: expected a finite number, got {value!r}")
        out[name] = number
    return out


def complete_assignments(space, given: dict[str, float], defaults: np.ndarray, field: str) -> np.ndarray:
    """The vector of `space` (its `names` order) from the named values `given`, `defaults`
    where a name is not given; an unknown name is refused, naming `--field`."""
    unknown = [n for n in given if n not in space.names]
    if unknown:
        raise BtmgError(f"--{field} {unknown[0]}: unknown name; expected some of {', '.join(space.names)}")
    return np.array([given.get(n, float(d)) for n, d in zip(space.names, defaults)])


def read_variation_rows(path: str | Path, names: Sequence[str], field: str) -> np.ndarray:
    """Rows of variations (n, len(names)) from a CSV (header: the variation names) or a JSON
    list of lists or of {name: value} objects; `field` names the option in errors."""
    import json

    file = Path(path)
    if not file.is_file():
        raise BtmgError(f"{field}: no such file {str(path)!r}")
    form = f"a CSV with columns {', '.join(names)} or a JSON list of rows"
    try:
        if file.suffix == ".json":
            rows = json.loads(file.read_text())
            V = np.array([[row[n] for n in names] if isinstance(row, dict) else row for row in rows], dtype=float)
        else:
            import pandas as pd

            V = pd.read_csv(file)[list(names)].to_numpy(dtype=float)
    except (ValueError, KeyError, TypeError) as exc:
        raise BtmgError(f"{field} {path}: expected {form} ({exc})") from None
    if V.ndim != 2 or V.shape[0] == 0 or V.shape[1] != len(names):
        raise BtmgError(
            f"{field} {path}: expected {form}, one or more rows of {len(names)} values, got shape {V.shape}"
        )
    return V


RECORD_FORM = "a writable file path for the HTML recording (FILE.html, in a folder)"


def check_record_path(record: object, field: str = "record") -> Path | None:
    """`record` as a `Path` a recording can be written to, checked before an episode runs (so
    a bad path fails at once, not after the simulation): see `check_output_file`. None stays
    None. Raises `BtmgError` naming `field` otherwise."""
    if record is None:
        return None
    return check_output_file(record, field, RECORD_FORM)


def check_rollouts(rollouts: object, field: str = "rollouts") -> int:
    """K as an int in [1, MAX_ROLLOUTS]; raises `BtmgError` naming `field` otherwise."""
    if isinstance(rollouts, bool) or not isinstance(rollouts, int | np.integer) or not 1 <= rollouts <= MAX_ROLLOUTS:
        raise BtmgError(
            f"{field}: expected an integer in [1, {MAX_ROLLOUTS}] (rollouts per evaluation; MAX_ROLLOUTS), "
            f"got {rollouts!r}"
        )
    return int(rollouts)
