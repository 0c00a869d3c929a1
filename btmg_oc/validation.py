"""Checks shared by the public entry points; each raises `BtmgError` naming the field."""

from __future__ import annotations

from collections.abc import Sequence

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
