"""Monte Carlo statistics: per-method summaries and paired comparisons between methods.

Plain numbers in, plain JSON-ready dicts out (floats, ints, ``None``; never
NaN or inf). ``None`` in the input marks an undefined value of one trial
(e.g. F_RMSE of a run that never converged): it is counted in ``n_missing``
and left out of every statistic.

- :func:`describe`: n, n_missing, mean, std (ddof = 1), sem, 95 % confidence
  interval of the mean (Student t), median, min, max.
- :func:`paired_comparison`: the trials of two methods that share a trial
  seed (the paired design of ``dpafsa compare``), restricted to the trials
  where both values are defined: mean, std and 95 % CI of the differences
  ``a - b``, paired t test (:func:`scipy.stats.ttest_rel`), Wilcoxon
  signed-rank test (:func:`scipy.stats.wilcoxon`), Cohen's d_z and the
  relative difference of the means in per cent.

:mod:`scipy.stats` (about a second to import) is imported on the first
statistic, not with this module: the worker processes of ``dpafsa compare``
import this package to run trials and never compute a statistic.
"""

from __future__ import annotations

import math
import sys
import threading
import warnings
from collections.abc import Sequence

import numpy as np

#: Confidence level of every interval in this module.
CONFIDENCE = 0.95

DESCRIBE_KEYS = (
    "n",
    "n_missing",
    "mean",
    "std",
    "sem",
    "ci95_low",
    "ci95_high",
    "median",
    "min",
    "max",
)
PAIRED_KEYS = (
    "n",
    "mean_a",
    "mean_b",
    "mean_diff",
    "std_diff",
    "ci95_low",
    "ci95_high",
    "t_statistic",
    "t_pvalue",
    "wilcoxon_statistic",
    "wilcoxon_pvalue",
    "cohen_dz",
    "rel_diff_pct",
)


def _as_values(values: Sequence[float | int | None], name: str) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(x (n,) float64, defined (n,) bool)``; NaN is treated like ``None``."""
    x = np.array([np.nan if v is None else v for v in values], dtype=float)
    if x.ndim != 1:
        raise ValueError(f"{name} must be a flat sequence of numbers or None, got shape {x.shape}")
    if np.any(np.isinf(x)):
        raise ValueError(f"{name} must not contain inf")
    return x, ~np.isnan(x)


def _f(x: float | np.floating | None) -> float | None:
    """A finite Python float or None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _sps():
    """:mod:`scipy.stats`, imported on first use."""
    from scipy import stats

    return stats


def import_scipy_stats_in_background() -> None:
    """Start importing :mod:`scipy.stats` in a daemon thread, unless it is imported already.

    For a process that is about to wait for its worker processes: the
    statistics at the end then find it imported (a statistic asked for
    earlier waits for the import to finish, as any import does).
    """
    if "scipy.stats" in sys.modules:
        return
    threading.Thread(target=_sps, name="dpafsa-import-scipy-stats", daemon=True).start()


def _t_halfwidth(sd: float, n: int) -> float:
    """Half width of the Student-t confidence interval of a mean of ``n`` values."""
    return float(_sps().t.ppf(0.5 + CONFIDENCE / 2.0, n - 1)) * sd / math.sqrt(n)


def describe(values: Sequence[float | int | None]) -> dict[str, float | int | None]:
    """Summary statistics of one metric of one method over the trials.

    Parameters
    ----------
    values : per-trial values; ``None`` (or NaN) marks an undefined value.

    Returns
    -------
    dict with the keys :data:`DESCRIBE_KEYS`. ``std``, ``sem`` and the
    interval need n >= 2 defined values and are ``None`` otherwise; the
    interval is ``mean -/+ t_{0.975, n-1} * std / sqrt(n)``.
    """
    x, ok = _as_values(values, "values")
    d = x[ok]
    n = int(d.size)
    out: dict[str, float | int | None] = dict.fromkeys(DESCRIBE_KEYS)
    out["n"] = n
    out["n_missing"] = int(x.size - n)
    if n == 0:
        return out
    mean = float(np.mean(d))
    out.update(mean=mean, median=float(np.median(d)), min=float(d.min()), max=float(d.max()))
    if n >= 2:
        sd = float(np.std(d, ddof=1))
        half = _t_halfwidth(sd, n)
        out.update(
            std=sd,
            sem=sd / math.sqrt(n),
            ci95_low=mean - half,
            ci95_high=mean + half,
        )
    return out


def paired_comparison(
    a: Sequence[float | int | None],
    b: Sequence[float | int | None],
) -> dict[str, float | int | list[str] | None]:
    """Paired comparison of two methods on one metric (differences ``a - b``).

    Parameters
    ----------
    a, b : per-trial values of the two methods, aligned by trial (entry k of
        both ran with trial seed k); ``None`` marks an undefined value. Only
        trials where both are defined are used.

    Returns
    -------
    dict with the keys :data:`PAIRED_KEYS` and ``notes`` (list of str):

    - ``mean_diff, std_diff`` (ddof = 1), ``ci95_low/high``: Student-t
      interval of the mean difference.
    - ``t_statistic, t_pvalue``: :func:`scipy.stats.ttest_rel` (two-sided).
      With identical pairs (all differences zero) the p value is 1.0; with a
      constant non-zero difference the statistic is undefined (None) and p
      is 0.0; a note says so.
    - ``wilcoxon_statistic, wilcoxon_pvalue``: :func:`scipy.stats.wilcoxon`
      with its defaults (zero differences dropped); all-zero differences
      give p = 1.0 and a note.
    - ``cohen_dz = mean_diff / std_diff`` (None when std_diff is 0).
    - ``rel_diff_pct = 100 * (mean_a - mean_b) / |mean_b|`` over the paired
      trials (None when mean_b is 0).
    """
    xa, oka = _as_values(a, "a")
    xb, okb = _as_values(b, "b")
    if xa.shape != xb.shape:
        raise ValueError(
            f"a and b must have the same length (paired trials), got {xa.size} and {xb.size}"
        )
    both = oka & okb
    va, vb = xa[both], xb[both]
    diff = va - vb
    n = int(diff.size)
    out: dict = dict.fromkeys(PAIRED_KEYS)
    out["n"] = n
    notes: list[str] = []
    out["notes"] = notes
    if n == 0:
        notes.append("no trial where both values are defined")
        return out
    mean_a, mean_b, mean_diff = float(np.mean(va)), float(np.mean(vb)), float(np.mean(diff))
    out.update(mean_a=mean_a, mean_b=mean_b, mean_diff=mean_diff)
    out["rel_diff_pct"] = 100.0 * (mean_a - mean_b) / abs(mean_b) if mean_b != 0 else None
    if n < 2:
        notes.append("fewer than 2 paired trials: no spread, interval or tests")
        return out
    sd = float(np.std(diff, ddof=1))
    half = _t_halfwidth(sd, n)
    out.update(std_diff=sd, ci95_low=mean_diff - half, ci95_high=mean_diff + half)
    all_zero = bool(np.all(diff == 0))
    if sd > 0:
        out["cohen_dz"] = mean_diff / sd
        res = _quiet(lambda: _sps().ttest_rel(va, vb), "paired t", notes)
        if res is not None:
            out["t_statistic"], out["t_pvalue"] = _f(res.statistic), _f(res.pvalue)
    elif all_zero:
        out["t_pvalue"] = 1.0
        notes.append("all paired differences are zero: t statistic undefined, p = 1.0")
    else:
        out["t_pvalue"] = 0.0
        notes.append("constant non-zero paired difference: t statistic undefined, p = 0.0")
    if all_zero:
        out["wilcoxon_pvalue"] = 1.0
        notes.append("all paired differences are zero: Wilcoxon statistic undefined, p = 1.0")
    else:
        res = _quiet(lambda: _sps().wilcoxon(diff), "Wilcoxon", notes)
        if res is not None:
            out["wilcoxon_statistic"] = _f(res.statistic)
            out["wilcoxon_pvalue"] = _f(res.pvalue)
    return out


def _quiet(call, label: str, notes: list[str]):
    """Run a scipy test; turn its warnings and ValueErrors into notes (results stay data)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            res = call()
        except ValueError as exc:
            notes.append(f"{label}: {exc}")
            res = None
    for w in caught:
        notes.append(f"{label}: {w.message}")
    return res
