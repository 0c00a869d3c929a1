"""Checks shared by the public entry points; each raises `BtmgError` naming the field."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from btmg_oc.errors import BtmgError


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
