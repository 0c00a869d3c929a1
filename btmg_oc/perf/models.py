"""The two learned parts of PerF as scikit-learn estimators, on inputs already scaled to the
unit box: a GP regressor of the reward and a class-weighted SVM of the feasibility."""

from __future__ import annotations

import warnings

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, RegressorMixin
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, Product, Sum, WhiteKernel
from sklearn.svm import SVC
from sklearn.utils.multiclass import unique_labels
from sklearn.utils.validation import check_is_fitted, validate_data
from threadpoolctl import threadpool_limits

from btmg_oc.errors import BtmgError
from btmg_oc.logs import verbose
from btmg_oc.perf.surrogate import KERNELS, GPExpansion, SVMExpansion


def white_noise(kernel) -> float:
    """The WhiteKernel's noise level in a Sum kernel (0 without one)."""
    if isinstance(kernel, Sum):
        return sum(k.noise_level for k in (kernel.k1, kernel.k2) if isinstance(k, WhiteKernel))
    return 0.0


def split_kernel(kernel) -> tuple[float, object]:
    """(signal variance, stationary base kernel) of ConstantKernel * base [+ WhiteKernel]."""
    if isinstance(kernel, Sum):
        parts = [k for k in (kernel.k1, kernel.k2) if not isinstance(k, WhiteKernel)]
        if len(parts) != 1:
            raise BtmgError("GP expansion: expected the kernel ConstantKernel * (Matern | RBF) + WhiteKernel")
        kernel = parts[0]
    if isinstance(kernel, Product) and isinstance(kernel.k1, ConstantKernel):
        return float(kernel.k1.constant_value), kernel.k2
    raise BtmgError("GP expansion: expected the kernel ConstantKernel * (Matern | RBF) + WhiteKernel")


def _base_kind(kernel) -> tuple[float, object, str]:
    """(amplitude, base kernel, its `KERNELS` name) of a fitted GP's kernel."""
    amplitude, base = split_kernel(kernel)
    # Matern subclasses RBF in scikit-learn: test it first.
    if isinstance(base, Matern):
        if base.nu != 2.5:
            raise BtmgError(f"GP expansion: unsupported kernel {base!r} (RBF or Matern 2.5)")
        kind = "matern52"
    elif isinstance(base, RBF):
        kind = "rbf"
    else:
        raise BtmgError(f"GP expansion: unsupported kernel {base!r} (RBF or Matern 2.5)")
    return amplitude, base, kind


def _length_scale(base, d: int) -> np.ndarray:
    return np.array(np.broadcast_to(np.asarray(base.length_scale, dtype=float), (d,)))


def gp_expansion(gp: GaussianProcessRegressor, y_mean: float, y_std: float) -> GPExpansion:
    """The fitted GP `gp` (kernel ConstantKernel * (Matérn 5/2 | RBF) [+ WhiteKernel]) as a
    `GPExpansion`, its targets normalised by `y_mean` and `y_std`."""
    amplitude, base, kind = _base_kind(gp.kernel_)
    X = np.array(gp.X_train_, dtype=float)
    length_scale = _length_scale(base, X.shape[1])
    return GPExpansion(
        kind,
        X,
        length_scale,
        amplitude,
        float(white_noise(gp.kernel_)),
        np.asarray(gp.alpha_, dtype=float).reshape(-1),
        gp.L_,
        float(y_mean),
        float(y_std),
    )


class RewardGP(RegressorMixin, BaseEstimator):
    """GP regression of the reward: ARD Matérn 5/2 (or RBF) times a constant, plus white noise,
    normalised targets.

    Fitting the kernel hyperparameters costs O(n^3) per optimiser step; with `max_fit_points`
    set, they are fitted on a random subsample of that size and the GP is then conditioned on
    all points with them fixed (one Cholesky factorisation). With `inducing_points` m and more
    than m training points, it is conditioned instead by the subset-of-regressors
    approximation on m inducing points (a seeded random subset of the training inputs): O(n
    m^2) to fit and O(m) per prediction in place of O(n^3) and O(n); the variance is the DTC
    one (the approximation's own, with the white noise in the prior as the exact GP's).

    Parameters: kernel ("matern52" | "rbf"), n_restarts (optimiser restarts),
    max_fit_points (None: all), inducing_points (None: the exact GP), noise_level (initial
    white-noise variance, in normalised units), clip_quantile (None: off; q in [0, 0.5):
    targets below the q-quantile of the training targets are raised to it before fitting,
    i.e. the lower tail is winsorised, so that a few catastrophic rewards do not set the scale
    of the whole fit), random_state.

    The defaults (Matérn 5/2, hyperparameters on 300 points without restarts, the lowest 10 %
    of the rewards raised to the 10th percentile) were chosen on the shipped obstacle campaign
    (2400 points, half of them infeasible: time-outs and collisions down to -26,000, feasible
    rewards 4,900 to 6,600) by what the query needs, measured on held-out variations
    (docs/perf_query.md; `python -m benchmarks.model_choice` and `python -m
    benchmarks.query_choice`). Raising more of the lower tail fits the feasible points better
    (R² on them 0.51 at q = 0.45 against -8.1 at q = 0.1) but hides the cliff at the
    feasibility boundary from the GP, whose mean then rises right up to the boundary: the
    answers hug it, and true success on held-out variations fell from 75 % to 60 % (paper
    mode) and from 85 % to 80 % (smooth). Hyperparameters on 600 points cost 2.5 times the
    training time for little gain.
    """

    def __init__(
        self,
        kernel: str = "matern52",
        n_restarts: int = 0,
        max_fit_points: int | None = 300,
        noise_level: float = 1e-2,
        clip_quantile: float | None = 0.1,
        random_state: int | None = 0,
        inducing_points: int | None = None,
    ) -> None:
        self.inducing_points = inducing_points
        self.kernel = kernel
        self.n_restarts = n_restarts
        self.max_fit_points = max_fit_points
        self.noise_level = noise_level
        self.clip_quantile = clip_quantile
        self.random_state = random_state

    def _kernel(self, d: int):
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel: expected one of {KERNELS}, got {self.kernel!r}")
        base = (
            Matern(length_scale=np.full(d, 0.3), length_scale_bounds=(1e-2, 1e2), nu=2.5)
            if self.kernel == "matern52"
            else RBF(length_scale=np.full(d, 0.3), length_scale_bounds=(1e-2, 1e2))
        )
        return ConstantKernel(1.0, (1e-3, 1e3)) * base + WhiteKernel(self.noise_level, (1e-8, 1.0))

    def fit(self, X, y):
        X, y = validate_data(self, X, y, y_numeric=True)
        if self.clip_quantile is not None:
            if not 0.0 <= self.clip_quantile < 0.5:
                raise ValueError(f"clip_quantile: expected None or a number in [0, 0.5), got {self.clip_quantile!r}")
            self.clip_value_ = float(np.quantile(y, self.clip_quantile))
            y = np.maximum(y, self.clip_value_)
        rng = np.random.default_rng(self.random_state)
        n = X.shape[0]
        subset = np.arange(n)
        if self.max_fit_points is not None and n > self.max_fit_points:
            subset = np.sort(rng.choice(n, self.max_fit_points, replace=False))
        seed = None if self.random_state is None else int(self.random_state)
        gp = GaussianProcessRegressor(
            self._kernel(X.shape[1]), normalize_y=True, n_restarts_optimizer=self.n_restarts, random_state=seed
        )
        # One BLAS thread: the fit is many small Cholesky factorisations, which threads barely
        # speed up and which crawl (15x measured) when other processes hold the cores.
        with warnings.catch_warnings(), threadpool_limits(1, user_api="blas"):
            # A length scale at its bound means "this input hardly matters": expected, not news
            # (shown with `btmg-oc -v`).
            if not verbose():
                warnings.simplefilter("ignore", ConvergenceWarning)
            gp.fit(X[subset], y[subset])
        # The targets' normalisation (normalize_y) as the GP applies it, for the kernel
        # expansions: the mean, and the standard deviation (1 where it is 0, as scikit-learn).
        self.y_mean_ = float(np.mean(y, axis=0))
        std = float(np.std(y, axis=0))
        self.y_std_ = std if std != 0.0 else 1.0
        m = self.inducing_points
        if m is not None and not (isinstance(m, (int, np.integer)) and not isinstance(m, bool) and m >= 1):
            raise ValueError(f"inducing_points: expected None or a positive integer, got {m!r}")
        self.sparse_ = None
        if m is not None and n > m:
            with threadpool_limits(1, user_api="blas"):
                self.sparse_ = _inducing_expansion(gp.kernel_, X, y, np.sort(rng.choice(n, m, replace=False)), self)
        elif subset.size < n:
            gp = GaussianProcessRegressor(gp.kernel_, normalize_y=True, optimizer=None).fit(X, y)
        self.gp_ = gp
        return self

    def predict(self, X, return_std: bool = False):
        check_is_fitted(self, "gp_")
        X = validate_data(self, X, reset=False)
        if self.sparse_ is not None:
            return self.sparse_.predict(X, return_std=return_std)
        return self.gp_.predict(X, return_std=return_std)

    def expansion(self) -> GPExpansion:
        """The fitted GP as data (`btmg_oc.perf.surrogate.GPExpansion`): what PerF keeps and
        predicts with."""
        check_is_fitted(self, "gp_")
        if self.sparse_ is not None:
            return self.sparse_
        return gp_expansion(self.gp_, self.y_mean_, self.y_std_)


def _inducing_expansion(kernel, X: np.ndarray, y: np.ndarray, inducing: np.ndarray, model: RewardGP) -> GPExpansion:
    """The subset-of-regressors GP on the training points (X, y) with the inducing points
    X[inducing], the kernel's hyperparameters fixed, as a `GPExpansion` (P in place of L).
    In the normalised units, with K_ZZ = L_Z L_Z^T, V = L_Z^-1 K_ZX and B = noise I + V V^T:
    mean(x) = k_xZ w, w = L_Z^-T B^-1 V y; variance = prior - k_xZ P k_Zx, P = L_Z^-T (I -
    noise B^-1) L_Z^-1 (the DTC variance; B is at least noise I, so it factors stably)."""
    from scipy.linalg import cho_factor, cho_solve, solve_triangular

    amplitude, base, kind = _base_kind(kernel)
    noise = float(white_noise(kernel))
    Z = np.array(X[inducing], dtype=float)
    m = len(Z)
    L_z = np.linalg.cholesky(amplitude * base(Z) + 1e-8 * amplitude * np.eye(m))
    V = solve_triangular(L_z, amplitude * base(Z, X), lower=True, check_finite=False)
    B = cho_factor(noise * np.eye(m) + V @ V.T, lower=True)
    y_n = (y - model.y_mean_) / model.y_std_
    w = solve_triangular(L_z.T, cho_solve(B, V @ y_n), lower=False, check_finite=False)
    L_inv = solve_triangular(L_z, np.eye(m), lower=True, check_finite=False)
    P = L_inv.T @ (L_inv - noise * cho_solve(B, L_inv))
    P = 0.5 * (P + P.T)
    return GPExpansion(
        kind, Z, _length_scale(base, X.shape[1]), amplitude, noise, w, None, model.y_mean_, model.y_std_, P
    )


class FeasibilitySVM(ClassifierMixin, BaseEstimator):
    """The paper's weighted SVM: RBF kernel, `class_weight="balanced"`, labels 1 (feasible)
    and 0 (not). With a single class in the data it predicts that class everywhere (its
    decision function is then +1 or -1).

    Parameters: C, gamma ("scale" or a positive number, on unit-box inputs).
    """

    def __init__(self, C: float = 10.0, gamma: float | str = "scale") -> None:
        self.C = C
        self.gamma = gamma

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.classifier_tags.multi_class = False
        return tags

    def fit(self, X, y):
        X, y = validate_data(self, X, y)
        self.classes_ = unique_labels(y)
        if self.classes_.size > 2:
            raise ValueError(
                "Only binary classification is supported. FeasibilitySVM: expected two classes (feasible or not), "
                f"got {self.classes_.size}"
            )
        if self.classes_.size == 1:
            self.svc_ = None
            self.constant_ = 1.0 if bool(self.classes_[0]) else -1.0
            return self
        # gamma resolved as SVC resolves "scale" (1 / (d Var X), 1 where Var X is 0), and passed
        # as a number: the kernel expansions read it here.
        if isinstance(self.gamma, str):
            if self.gamma != "scale":
                raise ValueError(f"gamma: expected 'scale' or a positive number, got {self.gamma!r}")
            variance = np.ascontiguousarray(X, dtype=float).var()  # SVC's own C-ordered copy: its rounding
            self.gamma_ = 1.0 / (X.shape[1] * variance) if variance != 0 else 1.0
        else:
            self.gamma_ = float(self.gamma)
        self.svc_ = SVC(C=self.C, kernel="rbf", gamma=self.gamma_, class_weight="balanced").fit(X, y)
        return self

    def decision_function(self, X):
        """Signed margin (> 0: the second class, feasible)."""
        check_is_fitted(self, "classes_")
        X = validate_data(self, X, reset=False)
        if self.svc_ is None:
            return np.full(X.shape[0], self.constant_)
        return self.svc_.decision_function(X)

    def expansion(self) -> SVMExpansion:
        """The fitted SVM's decision function as data (`btmg_oc.perf.surrogate.SVMExpansion`)."""
        check_is_fitted(self, "classes_")
        if self.svc_ is None:
            d = self.n_features_in_
            return SVMExpansion(np.zeros((0, d)), np.zeros(0), 0.0, 1.0, self.constant_)
        svc = self.svc_
        return SVMExpansion(
            np.array(svc.support_vectors_, dtype=float),
            np.asarray(svc.dual_coef_, dtype=float).reshape(-1).copy(),
            float(svc.intercept_[0]),
            float(self.gamma_),
        )

    def predict(self, X):
        margin = self.decision_function(X)
        if self.svc_ is None:
            return np.full(margin.shape[0], self.classes_[0])
        return self.classes_[(margin > 0).astype(int)]
