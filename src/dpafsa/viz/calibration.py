"""The fit landscape of a calibration (``dpafsa calibrate``): distance against each parameter.

matplotlib (Agg) comes from :mod:`dpafsa.viz.figures`, which sets the backend.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from dpafsa.viz.figures import _saving, plt


def plot_fit_landscape(
    params: Sequence[tuple[str, str]],
    values: Mapping[str, Sequence[float]],
    distances: Sequence[float],
    path: str | Path,
    *,
    best_index: int,
    title: str = "",
) -> Path:
    """One panel per parameter: the distance of every evaluation against its value.

    Parameters
    ----------
    params : ``(path, scale)`` per parameter; scale ``"log"`` gives a log x axis.
    values : the parameter's value in every evaluation (same order as ``distances``).
    distances : distance to the targets of every evaluation (>= 0; log y axis when all > 0).
    best_index : position of the best evaluation (drawn as a red star).
    """
    path = Path(path)
    d = np.asarray(distances, dtype=float)
    order = np.arange(d.size)
    n = len(params)
    ncol = min(n, 3)
    nrow = -(-n // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.4 * nrow), squeeze=False)
    with _saving(fig, path):
        for k, (ax, (name, scale)) in enumerate(zip(axes.flat, params, strict=False)):
            x = np.asarray(values[name], dtype=float)
            sc = ax.scatter(x, d, c=order, cmap="viridis", s=22, edgecolors="none")
            ax.scatter([x[best_index]], [d[best_index]], marker="*", s=160, color="red", zorder=3)
            ax.axhline(1.0, color="grey", lw=0.8, ls="--")
            if scale == "log":
                ax.set_xscale("log")
            if d.size and np.all(d > 0):
                ax.set_yscale("log")
            ax.tick_params(which="minor", labelbottom=False, labelleft=False)  # no crowding
            ax.set_xlabel(name)
            if k % ncol == 0:
                ax.set_ylabel("distance to targets")
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        fig.colorbar(sc, ax=axes.ravel().tolist(), label="evaluation")
        legend = "dashed: distance 1 (within tolerance), star: best"
        fig.suptitle(f"{title}\n{legend}" if title else legend)
    return path


def plot_readings_landscape(
    readings: Sequence[tuple[str, Sequence[float], Sequence[bool]]],
    path: str | Path,
    *,
    title: str = "",
) -> Path:
    """One panel per reading: the distance of every evaluation of its fit, in search order.

    Parameters
    ----------
    readings : ``(name, distances, all_claims_reproduce)`` per reading, one entry per
        evaluation (in the order they were evaluated).
    Filled markers: all three claims reproduce at that configuration; the line is the
    best distance so far; dashed: distance 1 (every target within its tolerance).
    """
    path = Path(path)
    n = max(1, len(readings))
    ncol = min(n, 4)
    nrow = -(-n // ncol)
    fig, axes = plt.subplots(
        nrow, ncol, figsize=(3.8 * ncol, 3.1 * nrow), squeeze=False, sharey=True
    )
    with _saving(fig, path):
        for k, (ax, (name, dist, ok)) in enumerate(zip(axes.flat, readings, strict=False)):
            d = np.asarray(dist, dtype=float)
            good = np.asarray(ok, dtype=bool)
            x = np.arange(d.size)
            ax.scatter(x[~good], d[~good], s=14, facecolors="none", edgecolors="tab:blue")
            ax.scatter(x[good], d[good], s=18, color="tab:red", label="all claims reproduce")
            if d.size:
                ax.plot(x, np.minimum.accumulate(d), color="black", lw=1.0)
            ax.axhline(1.0, color="grey", lw=0.8, ls="--")
            if d.size and np.all(d > 0):
                ax.set_yscale("log")
            ax.set_title(name, fontsize=9)
            if k >= n - ncol:  # the bottom panel of each column
                ax.set_xlabel("evaluation")
            if k % ncol == 0:
                ax.set_ylabel("distance to the paper's numbers")
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        legend = "line: best so far; red: all three claims reproduce; dashed: within tolerance"
        fig.suptitle(f"{title}\n{legend}" if title else legend, fontsize=9)
        fig.subplots_adjust(hspace=0.35)
    return path
