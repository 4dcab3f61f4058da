"""Monte Carlo statistics against scipy.stats and hand formulas on fixed data."""

import json
import math

import numpy as np
import pytest
from scipy import stats as sps

from dpafsa.experiments.stats import DESCRIBE_KEYS, PAIRED_KEYS, describe, paired_comparison

# Fixed data: 12 trials of two methods; trial 4 of A and trial 9 of B undefined.
A = [0.81, 0.95, 0.62, 1.10, None, 0.77, 0.58, 0.91, 0.84, 0.70, 1.02, 0.66]
B = [1.49, 1.20, 1.71, 1.35, 1.62, 1.18, 1.95, 1.44, 1.27, None, 1.58, 1.31]


def _defined(x):
    return np.array([v for v in x if v is not None], dtype=float)


def test_describe_matches_hand_formula_and_scipy():
    d = _defined(A)
    s = describe(A)
    assert set(s) == set(DESCRIBE_KEYS)
    assert s["n"] == 11 and s["n_missing"] == 1
    n = d.size
    mean = d.sum() / n
    sd = math.sqrt(((d - mean) ** 2).sum() / (n - 1))
    assert s["mean"] == pytest.approx(mean, rel=1e-14)
    assert s["std"] == pytest.approx(sd, rel=1e-13)
    assert s["sem"] == pytest.approx(sps.sem(d), rel=1e-13)
    lo, hi = sps.t.interval(0.95, n - 1, loc=d.mean(), scale=sps.sem(d))
    assert s["ci95_low"] == pytest.approx(lo, rel=1e-12)
    assert s["ci95_high"] == pytest.approx(hi, rel=1e-12)
    # hand: t_{0.975, 10} = 2.228138851986...
    assert s["ci95_high"] - mean == pytest.approx(2.2281388519649 * sd / math.sqrt(n), rel=1e-9)
    assert s["median"] == np.median(d) and s["min"] == d.min() and s["max"] == d.max()


def test_describe_degenerate_inputs():
    empty = describe([None, None])
    assert empty["n"] == 0 and empty["n_missing"] == 2
    assert all(empty[k] is None for k in DESCRIBE_KEYS if k not in ("n", "n_missing"))
    one = describe([3.0])
    assert (
        one["mean"] == 3.0
        and one["median"] == 3.0
        and one["std"] is None
        and one["ci95_low"] is None
    )
    const = describe([2.0, 2.0, 2.0])
    assert const["std"] == 0.0 and const["ci95_low"] == const["ci95_high"] == 2.0
    assert describe([1, 2, float("nan")])["n_missing"] == 1
    with pytest.raises(ValueError, match="inf"):
        describe([1.0, float("inf")])


def test_paired_comparison_matches_scipy():
    both = [k for k in range(len(A)) if A[k] is not None and B[k] is not None]
    a = np.array([A[k] for k in both])
    b = np.array([B[k] for k in both])
    diff = a - b
    p = paired_comparison(A, B)
    assert set(PAIRED_KEYS) <= set(p)
    assert p["n"] == 10 == diff.size
    assert p["mean_diff"] == pytest.approx(diff.mean(), rel=1e-14)
    assert p["std_diff"] == pytest.approx(diff.std(ddof=1), rel=1e-13)
    lo, hi = sps.t.interval(0.95, diff.size - 1, loc=diff.mean(), scale=sps.sem(diff))
    assert (p["ci95_low"], p["ci95_high"]) == pytest.approx((lo, hi), rel=1e-12)
    t = sps.ttest_rel(a, b)
    assert p["t_statistic"] == pytest.approx(t.statistic, rel=1e-12)
    assert p["t_pvalue"] == pytest.approx(t.pvalue, rel=1e-10)
    w = sps.wilcoxon(a, b)
    assert p["wilcoxon_statistic"] == w.statistic
    assert p["wilcoxon_pvalue"] == pytest.approx(w.pvalue, rel=1e-12)
    assert p["cohen_dz"] == pytest.approx(diff.mean() / diff.std(ddof=1), rel=1e-13)
    assert p["rel_diff_pct"] == pytest.approx(100 * (a.mean() - b.mean()) / b.mean(), rel=1e-13)
    # the paired t statistic is d_z * sqrt(n)
    assert p["t_statistic"] == pytest.approx(p["cohen_dz"] * math.sqrt(p["n"]), rel=1e-12)
    assert p["notes"] == []
    json.dumps(p, allow_nan=False)


def test_paired_comparison_with_ties_and_zero_differences_matches_scipy():
    a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    b = [1.0, 1.5, 3.5, 3.0, 5.0, 5.5, 6.0, 9.0]  # two zero differences, tied |d|
    p = paired_comparison(a, b)
    w = sps.wilcoxon(np.subtract(a, b))
    assert p["wilcoxon_statistic"] == w.statistic
    assert p["wilcoxon_pvalue"] == pytest.approx(w.pvalue, rel=1e-12)
    t = sps.ttest_rel(a, b)
    assert p["t_pvalue"] == pytest.approx(t.pvalue, rel=1e-10)


def test_all_zero_differences_give_p_one_with_note():
    x = [0.5, 0.7, 0.9, 1.1]
    p = paired_comparison(x, list(x))
    assert p["mean_diff"] == 0.0 and p["std_diff"] == 0.0
    assert p["t_pvalue"] == 1.0 and p["wilcoxon_pvalue"] == 1.0
    assert p["t_statistic"] is None and p["wilcoxon_statistic"] is None and p["cohen_dz"] is None
    assert any("zero" in note for note in p["notes"])
    json.dumps(p, allow_nan=False)


def test_constant_nonzero_difference_and_small_samples():
    p = paired_comparison([1.0, 2.0, 3.0], [0.0, 1.0, 2.0])
    assert p["mean_diff"] == 1.0 and p["std_diff"] == 0.0
    assert p["t_statistic"] is None and p["t_pvalue"] == 0.0 and p["cohen_dz"] is None
    assert p["notes"]
    one = paired_comparison([1.0, None], [2.0, 3.0])
    assert one["n"] == 1 and one["mean_diff"] == -1.0 and one["t_pvalue"] is None
    none = paired_comparison([None], [1.0])
    assert none["n"] == 0 and none["mean_diff"] is None
    zero_b = paired_comparison([1.0, 2.0], [0.0, 0.0])
    assert zero_b["rel_diff_pct"] is None
    with pytest.raises(ValueError, match="same length"):
        paired_comparison([1.0], [1.0, 2.0])
