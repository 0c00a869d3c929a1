"""The boundary between btmg-oc and a task's own code: what `scene()`, `tree()`, `score()` and
`constraint()` return is checked here, and an exception raised in them becomes one
`BtmgError` that names the task's file, the function, the variation and θ, so that a campaign
stops with a line a user acts on (the CLI exits 2) instead of a traceback from Optuna or
scikit-learn several calls later.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from numbers import Real
from typing import TypeVar

import numpy as np

from btmg_oc.errors import BtmgError

T = TypeVar("T")


def where(task: object, function: str, variation: np.ndarray, theta: np.ndarray | None) -> str:
    """'task NAME (FILE): FUNCTION(), variation [...], θ [...]' for messages."""
    try:
        source = inspect.getsourcefile(type(task)) or type(task).__module__
    except TypeError:  # a class without a source file (built in an interpreter session)
        source = type(task).__module__
    name = getattr(task, "spec", None) or getattr(task, "name", type(task).__name__)
    at = f"variation {np.asarray(variation, float).tolist()}"
    if theta is not None:
        at += f", θ {np.asarray(theta, float).tolist()}"
    return f"task {name!r} ({source}): {function}(), {at}"


def call(task: object, function: str, variation: np.ndarray, theta: np.ndarray | None, fn: Callable[[], T]) -> T:
    """`fn()` (the task's `function`); an exception in it becomes a `BtmgError` naming it.
    A `BtmgError` passes as it is: it already says what is wrong."""
    try:
        return fn()
    except BtmgError:
        raise
    except Exception as exc:
        text = " ".join(str(exc).split())
        raise BtmgError(
            f"{where(task, function, variation, theta)}: raised {type(exc).__name__}"
            + (f": {text[:300]}" if text else "")
        ) from exc


def _finite_real(value: object) -> bool:
    return isinstance(value, Real) and not isinstance(value, (bool, np.bool_)) and math.isfinite(float(value))


def checked_score(out: object, task: object, variation: np.ndarray, theta: np.ndarray) -> tuple[float, bool, dict]:
    """(reward, feasible, metrics) of a `score()` return value, checked: a finite real reward,
    a bool feasible and a dict of finite real metrics by name."""
    at = where(task, "score", variation, theta)
    if not isinstance(out, (tuple, list)) or len(out) != 3:
        kind = f"{len(out)} values" if isinstance(out, (tuple, list)) else f"a {type(out).__name__}"
        raise BtmgError(f"{at}: returned {kind}, expected (reward, feasible, metrics)")
    reward, feasible, metrics = out
    if not _finite_real(reward):
        raise BtmgError(f"{at}: returned the reward {reward!r}, expected a finite real number")
    if not isinstance(feasible, (bool, np.bool_)):
        raise BtmgError(f"{at}: returned feasible {feasible!r}, expected True or False")
    if not isinstance(metrics, dict):
        raise BtmgError(f"{at}: returned metrics of type {type(metrics).__name__}, expected a dict name -> number")
    for key, value in metrics.items():
        if not isinstance(key, str) or not _finite_real(value):
            raise BtmgError(f"{at}: returned the metric {key!r} = {value!r}, expected a finite real number by name")
    return float(reward), bool(feasible), {k: float(x) for k, x in metrics.items()}


def checked_constraint(value: object, feasible: bool, task: object, variation: np.ndarray, theta: np.ndarray) -> float:
    """A `constraint()` value, checked: finite, and <= 0 exactly when the result is feasible."""
    at = where(task, "constraint", variation, theta)
    if not _finite_real(value):
        raise BtmgError(f"{at}: returned {value!r}, expected a finite real number (<= 0: feasible)")
    if (float(value) <= 0) != bool(feasible):
        raise BtmgError(
            f"{at}: returned {float(value)!r} for a result that is {'feasible' if feasible else 'infeasible'}; "
            "a constraint value is <= 0 exactly when the result is feasible"
        )
    return float(value)


def checked_kind(value: T, kind: type, task: object, function: str, variation: np.ndarray, theta=None) -> T:
    """`value` when it is a `kind` (what `scene()` or `tree()` must return), else `BtmgError`."""
    if not isinstance(value, kind):
        raise BtmgError(
            f"{where(task, function, variation, theta)}: returned a {type(value).__name__}, expected a {kind.__name__}"
        )
    return value


def scene_of(task, variation: np.ndarray, shift, theta: np.ndarray | None = None):
    """`task.scene(variation, shift)`, checked to be a `Scene`."""
    from btmg_oc.sim.scene import Scene

    scene = call(task, "scene", variation, theta, lambda: task.scene(variation, shift))
    return checked_kind(scene, Scene, task, "scene", variation, theta)


def tree_of(task, theta: np.ndarray, variation: np.ndarray):
    """`task.tree(theta, variation)`, checked to be a `BehaviorTree`."""
    from btmg_oc.bt.tree import BehaviorTree

    tree = call(task, "tree", variation, theta, lambda: task.tree(theta, variation))
    return checked_kind(tree, BehaviorTree, task, "tree", variation, theta)


def score_of(task, episode, variation: np.ndarray, shift, theta: np.ndarray) -> tuple[float, bool, dict]:
    """`task.score(episode, variation, shift)`, checked (`checked_score`)."""
    out = call(task, "score", variation, theta, lambda: task.score(episode, variation, shift))
    return checked_score(out, task, variation, theta)


def constraint_of(task, result) -> float:
    """`task.constraint(result)`, checked (`checked_constraint`)."""
    value = call(task, "constraint", result.variation, result.theta, lambda: task.constraint(result))
    return checked_constraint(value, result.feasible, task, result.variation, result.theta)
