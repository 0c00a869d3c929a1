"""What every adaptation method shares: the answer it gives (`QueryResult`) and the base class
`AdaptationMethod` that holds the task's spaces from `fit(dataset)`, scales to and from the
unit box and checks that the method was fitted.

An adaptation method maps a new variation v to parameters θ̂. It follows scikit-learn's
conventions (settings in `__init__`, `get_params` / `set_params`, `sklearn.base.clone` works on
it, learned state in attributes ending in `_`, `NotFittedError` when used unfitted) but is not
a scikit-learn estimator, and does not import scikit-learn (a fitted PerF answers a query
without it): `fit` takes a campaign `Dataset`, because the methods need which evaluations belong
to which training variation (the views K, E and T) and their feasibility, which an `(X, y)`
pair does not carry. The surrogate models inside PerF (`btmg_oc.perf.models`) are scikit-learn
estimators in full and pass `sklearn.utils.estimator_checks`.
"""

from __future__ import annotations

import inspect
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.validation import check_variation_vector

if TYPE_CHECKING:  # imported where used: a query loads neither pandas, Optuna nor the tasks
    from btmg_oc.learn.dataset import Dataset
    from btmg_oc.tasks.identity import TaskId


@dataclass(frozen=True)
class QueryResult:
    """θ̂ for a variation, with what the model predicts for it (None where a method has no model)."""

    theta: np.ndarray
    predicted_reward: float | None  # the GP's mean at θ̂ (not capped)
    predicted_feasible: bool | None
    margin: float | None  # SVM decision value, > 0 predicted feasible
    surrogate: float | None  # the surrogate at θ̂ (capped, penalised)
    wall_time: float  # s
    method: str


def to_unit(x: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """x (physical units, (..., d)) in the unit box of `bounds` ((d, 2) lower, upper)."""
    return (np.asarray(x, dtype=float) - bounds[:, 0]) / (bounds[:, 1] - bounds[:, 0])


def from_unit(u: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """The inverse of `to_unit`: unit-box coordinates back to physical units."""
    return bounds[:, 0] + np.asarray(u, dtype=float) * (bounds[:, 1] - bounds[:, 0])


class AdaptationMethod:
    """Base of PerF, the baselines and Learned: `fit(dataset)` -> self, `query(v)` -> `QueryResult`.

    The settings are the arguments of the subclass's `__init__`, kept under the same names
    (`get_params`, `set_params`; `name__key` reaches into a setting that has settings of its
    own, as in scikit-learn). `_fit_spaces(dataset)` keeps the task and its spaces (`task_` the
    spec, `task_id_` its identity's record, `theta_names_`, `variation_names_`,
    `theta_bounds_`, `variation_bounds_`); `_check_fitted()` raises scikit-learn's
    `NotFittedError` before that.
    """

    @classmethod
    def _param_names(cls) -> list[str]:
        signature = inspect.signature(cls.__init__)
        return sorted(
            p.name for p in signature.parameters.values() if p.name != "self" and p.kind == p.POSITIONAL_OR_KEYWORD
        )

    def get_params(self, deep: bool = True) -> dict:
        """The settings by name; with `deep`, a setting's own settings too, as `name__key`."""
        out = {}
        for name in self._param_names():
            value = getattr(self, name)
            if deep and hasattr(value, "get_params") and not isinstance(value, type):
                out.update({f"{name}__{key}": item for key, item in value.get_params().items()})
            out[name] = value
        return out

    def set_params(self, **params) -> AdaptationMethod:
        """Change settings by name (`name__key`: a setting's own setting). Returns self."""
        names = self._param_names()
        nested: dict[str, dict] = {}
        for key, value in params.items():
            name, nest, sub = key.partition("__")
            if name not in names:
                raise ValueError(f"Invalid parameter {name!r} for {type(self).__name__}; its settings are {names}")
            if nest:
                nested.setdefault(name, {})[sub] = value
            else:
                setattr(self, name, value)
        for name, sub in nested.items():
            getattr(self, name).set_params(**sub)
        return self

    def __repr__(self) -> str:
        defaults = {
            p.name: p.default for p in inspect.signature(type(self).__init__).parameters.values() if p.name != "self"
        }
        changed = []
        for name, value in self.get_params(deep=False).items():
            default = defaults.get(name, inspect.Parameter.empty)
            same = default is value or (
                not isinstance(value, np.ndarray) and type(default) is type(value) and default == value
            )
            if not same:
                changed.append(f"{name}={value!r}")
        return f"{type(self).__name__}({', '.join(changed)})"

    def set_perf_params(self, **params) -> AdaptationMethod:
        """Set PerF settings (PerF's names, e.g. margin_threshold) on the PerF this method is
        or holds (a study's [perf] table and its choice of query settings). Returns self; a
        method without a PerF refuses them."""
        raise BtmgError(f"params: {type(self).__name__} holds no PerF to take {', '.join(params)}")

    def perf_mode(self) -> str | None:
        """The mode ("paper" or "smooth") of the PerF this method is or holds, whose query
        settings a study chooses per mode; None (the default): it holds no PerF."""
        return None

    def fitted_perf(self) -> AdaptationMethod | None:
        """The fitted PerF this method answers with (itself, or the one a PerF+K refines), whose
        models another PerF can share (`PerF.fit_like`); None (the default): it holds none."""
        return None

    def fit_key(self) -> object | None:
        """What decides this method's fitted models where another method's can serve: two
        methods with equal keys fit the same models on the same data, and `fit_like` takes
        them from the one fitted first. None (the default): fitted on its own."""
        return None

    def _fit_spaces(self, dataset: Dataset) -> None:
        from btmg_oc.learn.dataset import Dataset

        if not isinstance(dataset, Dataset):
            raise BtmgError(f"dataset: expected a btmg_oc.learn.Dataset, got {type(dataset).__name__}")
        self.task_ = dataset.task
        # where the task came from ({spec, source, location}): a model file records it
        self.task_id_ = dataset.identity.to_record()
        self.theta_names_, self.variation_names_ = dataset.theta_names, dataset.variation_names
        self.theta_bounds_, self.variation_bounds_ = dataset.theta_bounds.copy(), dataset.variation_bounds.copy()

    def _copy_spaces(self, other: AdaptationMethod) -> None:
        """The task and its spaces of another fitted method (`_fit_spaces`'s attributes)."""
        for name in ("task_", "task_id_", "theta_names_", "variation_names_", "theta_bounds_", "variation_bounds_"):
            if hasattr(other, name):
                setattr(self, name, getattr(other, name))

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "task_")

    def task_identity(self) -> TaskId:
        """The fitted task's identity (`TaskId`; source None for a model fitted before it)."""
        from btmg_oc.tasks.identity import TaskId

        self._check_fitted()
        return TaskId.from_record(getattr(self, "task_id_", None) or self.task_, "model task")

    def resolve_task(self, problems_dirs=None):
        """The fitted task, looked up among the enabled sources (`btmg_oc.tasks.registry.
        resolve_task`: never imported from a recorded path)."""
        from btmg_oc.tasks.registry import resolve_task

        return resolve_task(self.task_identity(), problems_dirs, where=f"model of task {self.task_!r}")

    def _check_fitted(self) -> None:
        if not self.__sklearn_is_fitted__():
            from sklearn.exceptions import NotFittedError  # only on this error's path

            raise NotFittedError(f"This {type(self).__name__} is not fitted yet; call fit(dataset) first")

    def _check_variation(self, v: object) -> np.ndarray:
        """v as a vector within the fitted variation box (physical units), else `BtmgError`."""
        self._check_fitted()
        return check_variation_vector(v, self.variation_bounds_, self.variation_names_)

    def _theta_unit(self, theta: np.ndarray) -> np.ndarray:
        return to_unit(theta, self.theta_bounds_)

    def _variation_unit(self, v: np.ndarray) -> np.ndarray:
        return to_unit(v, self.variation_bounds_)

    def _theta_from_unit(self, u: np.ndarray) -> np.ndarray:
        """θ in physical units from unit-box coordinates, clipped to the bounds (lo + 1.0 * (hi
        - lo) can round to just above hi)."""
        lo, hi = self.theta_bounds_[:, 0], self.theta_bounds_[:, 1]
        return np.clip(from_unit(np.clip(u, 0.0, 1.0), self.theta_bounds_), lo, hi)

    def _answer(
        self,
        theta: np.ndarray,
        t0: float,
        method: str,
        predicted_reward: float | None = None,
        predicted_feasible: bool | None = None,
        margin: float | None = None,
        surrogate: float | None = None,
    ) -> QueryResult:
        """A `QueryResult` for θ (clipped to the bounds), timed from `t0` (`time.perf_counter`)."""
        theta = np.clip(np.asarray(theta, dtype=float), self.theta_bounds_[:, 0], self.theta_bounds_[:, 1])
        return QueryResult(
            theta, predicted_reward, predicted_feasible, margin, surrogate, time.perf_counter() - t0, method
        )
