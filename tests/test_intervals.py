"""The two-level bootstrap of Table I's intervals (btmg_oc.study.intervals): known cases, an
exact enumeration, an analytic case, determinism, and the paired differences of the report."""

from __future__ import annotations

import itertools
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from btmg_oc.errors import BtmgError
from btmg_oc.study.intervals import bootstrap_means, two_level_interval
from btmg_oc.study.report import difference_table, differences_markdown, load_episodes, paired_successes

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"


def test_all_successes_and_all_failures_give_degenerate_intervals():
    ones = [np.ones(20)] * 5
    ci = two_level_interval(ones).scaled(100.0)
    assert (ci.estimate, ci.low, ci.high) == (100.0, 100.0, 100.0)
    ci = two_level_interval([np.zeros(20)] * 5).scaled(100.0)
    assert (ci.estimate, ci.low, ci.high) == (0.0, 0.0, 0.0)


def test_interval_covers_the_estimate_and_is_deterministic():
    rng = np.random.default_rng(5)
    groups = [rng.random(20) < p for p in (0.6, 0.8, 0.9, 0.7, 0.75)]
    a = two_level_interval(groups, seed=3)
    assert a.low < a.estimate < a.high
    assert a.estimate == pytest.approx(np.mean(np.concatenate(groups)))
    assert two_level_interval(groups, seed=3) == a
    np.testing.assert_array_equal(bootstrap_means(groups, 500, seed=3), bootstrap_means(groups, 500, seed=3))
    assert not np.array_equal(bootstrap_means(groups, 500, seed=3), bootstrap_means(groups, 500, seed=4))
    # Resampling the repetitions too: wider than resampling the test variations only when the
    # repetitions differ (here: the between-repetition spread of the rates is real).
    one_level = two_level_interval([np.concatenate(groups)], seed=3)
    assert a.high - a.low > one_level.high - one_level.low


def test_exact_distribution_by_enumeration():
    """Two repetitions of 2 and 3 values: every two-level resample enumerated (2^2 equally
    likely choices of repetitions, then each drawn repetition's T_k values, T_k^T_k equally
    likely draws); the Monte Carlo distribution of the pooled mean matches it."""
    groups = [np.array([1.0, 0.0]), np.array([1.0, 1.0, 0.0])]
    exact: Counter = Counter()
    for reps in itertools.product(range(2), repeat=2):
        slots = [list(itertools.product(groups[r], repeat=len(groups[r]))) for r in reps]
        weight = 1.0 / 4 / np.prod([len(s) for s in slots])
        for draw in itertools.product(*slots):
            exact[round(np.concatenate([np.array(d) for d in draw]).mean(), 12)] += weight
    assert sum(exact.values()) == pytest.approx(1.0)
    b = 200_000
    means = bootstrap_means(groups, b, seed=11)
    got = Counter(np.round(means, 12))
    assert set(got) <= set(exact)
    for value, p in exact.items():
        # within 5 standard errors of the binomial count
        assert abs(got[value] / b - p) < 5 * np.sqrt(p * (1 - p) / b) + 1e-12, value
    mean = sum(v * p for v, p in exact.items())
    sd = np.sqrt(sum((v - mean) ** 2 * p for v, p in exact.items()))
    assert means.mean() == pytest.approx(mean, abs=5 * sd / np.sqrt(b))


def test_one_repetition_is_the_binomial_bootstrap():
    """R = 1: the pooled mean of T resampled 0/1 values with rate p is Binomial(T, p) / T, so
    the interval is the binomial's 2.5 and 97.5 % points (p = 0.5, T = 20: 6 and 14 of 20)."""
    values = np.array([1.0] * 10 + [0.0] * 10)
    ci = two_level_interval([values], n_resamples=100_000, seed=2)
    low, high = stats.binom.ppf([0.025, 0.975], 20, 0.5) / 20
    assert (low, high) == (0.3, 0.7)
    assert (ci.low, ci.high) == (low, high)


def test_bad_input_is_refused():
    for groups, message in [
        ([], "groups: expected one or more repetitions"),
        ([np.array([])], "groups: expected one or more repetitions"),
        ([np.array([1.0, np.nan])], "groups: expected finite values"),
    ]:
        with pytest.raises(BtmgError, match=message):
            two_level_interval(groups)
    with pytest.raises(BtmgError, match="n_resamples: expected a positive integer"):
        bootstrap_means([np.ones(3)], 0)
    with pytest.raises(BtmgError, match=r"level: expected a number in \(0, 1\)"):
        two_level_interval([np.ones(3)], level=1.5)


def _episodes(success: dict[str, list[list[bool]]]) -> pd.DataFrame:
    rows = []
    for method, reps in success.items():
        for k, values in enumerate(reps):
            for i, f in enumerate(values):
                rows.append(
                    {
                        "task": "t",
                        "repetition": k,
                        "method": method,
                        "setting": "nominal",
                        "test_index": i,
                        "feasible": f,
                    }
                )
    return pd.DataFrame(rows)


def test_paired_differences():
    rng = np.random.default_rng(0)
    perf = [list(rng.random(20) < 0.8) for _ in range(5)]
    direct = [list(rng.random(20) < 0.6) for _ in range(5)]
    episodes = _episodes({"perf": perf, "learned": perf, "direct": direct})
    table = difference_table(episodes, "t").set_index("method")
    # a method against itself: [0, 0]
    assert tuple(table.loc["learned", ["difference_pct", "low", "high"]]) == (0.0, 0.0, 0.0)
    d = table.loc["direct"]
    assert d["n"] == 100
    assert d["difference_pct"] == pytest.approx(100 * (np.mean(perf) - np.mean(direct)))
    assert d["low"] < d["difference_pct"] < d["high"]
    # paired by (repetition, test variation): the same as the bootstrap of the differences
    groups = [np.array(p, float) - np.array(q, float) for p, q in zip(perf, direct)]
    ci = two_level_interval(groups).scaled(100.0)
    assert (d["low"], d["high"]) == (ci.low, ci.high)
    # a test variation only one method has is left out of the pairs
    fewer = episodes[~((episodes["method"] == "direct") & (episodes["test_index"] == 0))]
    assert sum(len(g) for g in paired_successes(fewer, "t", "nominal", "perf", "direct")) == 95
    assert "| Learned | 0 [0, 0] (n=100) |" in differences_markdown(episodes)


@pytest.mark.skipif(not (RESULTS / "study.json").is_file(), reason="no committed study")
def test_committed_differences_match_the_rates():
    """On the committed records: each paired difference's estimate is the difference of the
    two success rates (every method has every (repetition, test variation))."""
    episodes = load_episodes(RESULTS)
    for task in ("obstacle", "push"):
        table = difference_table(episodes, task)
        for r in table.itertuples():
            sub = episodes[(episodes["task"] == task) & (episodes["setting"] == r.setting)]
            rate = {m: 100 * sub.loc[sub["method"] == m, "feasible"].astype(bool).mean() for m in ("perf", r.method)}
            assert r.n == 100 and r.difference_pct == pytest.approx(rate["perf"] - rate[r.method])
            assert r.low <= r.difference_pct <= r.high
