"""Which reward GP and feasibility SVM settings fit a campaign best?
`python -m benchmarks.model_choice DATASET.parquet [--folds 5]`.

Leave-variations-out cross-validation (variation i in fold i mod folds), pooled over the
folds: for the reward GP (`RewardGP`) the held-out R² on all points and on the feasible ones
(the query ranks feasible θ, so the second is the one that matters) and the training time; for
the class-weighted SVM (`FeasibilitySVM`) the balanced accuracy and the precision of its
"feasible" (the share of held-out points it calls feasible that are).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from sklearn.metrics import balanced_accuracy_score

from benchmarks.perf import cross_validate
from btmg_oc.learn import Dataset
from btmg_oc.perf.models import FeasibilitySVM, RewardGP

GP_GRID = [(q, n) for q in (0.1, 0.3, 0.45) for n in (300, 600)]  # (clip_quantile, max_fit_points)
SVM_GRID = [(C, g) for C in (1.0, 10.0, 100.0) for g in ("scale", 2.0, 5.0)]


def svm_scores(data: Dataset, C: float, gamma, folds: int) -> tuple[float, float]:
    V, Th, _ = data.K
    f = data.feasible.astype(int)
    tb, vb = data.theta_bounds, data.variation_bounds
    X = np.hstack([(Th - tb[:, 0]) / (tb[:, 1] - tb[:, 0]), (V - vb[:, 0]) / (vb[:, 1] - vb[:, 0])])
    fold = data.table["variation_index"].to_numpy() % folds
    pred = np.zeros_like(f)
    for k in range(folds):
        model = FeasibilitySVM(C=C, gamma=gamma).fit(X[fold != k], f[fold != k])
        pred[fold == k] = model.predict(X[fold == k])
    return balanced_accuracy_score(f, pred), float(f[pred == 1].mean()) if pred.any() else float("nan")


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.model_choice")
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--folds", type=int, default=5)
    args = parser.parse_args(argv)
    data = Dataset.load(args.dataset)
    default = RewardGP()
    lines = [
        f"Model settings on {args.dataset.name} ({len(data.table)} points), leave-variations-out x{args.folds}.",
        "",
        "| reward GP (Matérn 5/2, 0 restarts) | held-out R² | R² on feasible points | wall per fold (s) |",
        "|---|---|---|---|",
    ]
    for q, n in GP_GRID:
        t0 = time.perf_counter()
        r2, r2f, _ = cross_validate(data, RewardGP(clip_quantile=q, max_fit_points=n), args.folds)
        mark = " (default)" if (q, n) == (default.clip_quantile, default.max_fit_points) else ""
        lines.append(
            f"| winsorised at q={q:g}, {n} fit points{mark} | {r2:.3f} | {r2f:.3f} | "
            f"{(time.perf_counter() - t0) / args.folds:.1f} |"
        )
        print(lines[-1], flush=True)
    lines += [
        "",
        "| feasibility SVM (RBF, class-weighted) | balanced accuracy | precision of 'feasible' |",
        "|---|---|---|",
    ]
    svm = FeasibilitySVM()
    for C, g in SVM_GRID:
        ba, prec = svm_scores(data, C, g, args.folds)
        mark = " (default)" if (C, g) == (svm.C, svm.gamma) else ""
        lines.append(f"| C={C:g}, gamma={g}{mark} | {ba:.3f} | {prec:.3f} |")
        print(lines[-1], flush=True)
    text = "\n".join(lines) + f"\n\nCommand: `python -m benchmarks.model_choice {args.dataset} --folds {args.folds}`.\n"
    print(text)
    return text


if __name__ == "__main__":
    main()
