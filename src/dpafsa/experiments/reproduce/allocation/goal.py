"""The allocation study's verdicts: the study's Goal (:func:`goal_check`) and which of the
paper's claims hold in which cells (:func:`claim_statements`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from dpafsa.experiments.reproduce.allocation.cells import (
    BASELINE,
    STUDY_METHODS,
    Cell,
    condition_label,
)
from dpafsa.experiments.reproduce.claims import ALPHA
from dpafsa.experiments.reproduce.formatting import fmt_pct

# ----------------------------------------------------------------------------- goal
#: The study's Goal: on paper-obstacles-noisy at 0.5 m (the file's 100 ms latency),
#: consistent-dp / hungarian-dp ratios of the means.  metric -> (bound, "<=" or ">=").
GOAL_BOUNDS = {
    "f_rmse_m": (0.54, "<="),
    "d_min_m": (1.40, ">="),
    "t_conv_s": (1.00, "<="),
    "switches": (0.10, "<="),
}
GOAL_SCENE = "paper-obstacles-noisy"
GOAL_SIGMA_M = 0.5
GOAL_TRIALS = 30
#: Where the Goal's bounds are evaluated: key (of :func:`goal_checks` and the JSON) ->
#: (latency [s], compensation).  ``goal``: the Goal as stated (the file's 100 ms
#: latency, received states used as they are); ``goal_compensated``: the same cell with
#: ``extrapolate`` (beyond the Goal: the model's latency lag removed, MODEL.md sec. 15);
#: ``goal_latency_0``: no latency (context, not the Goal).
GOAL_CONDITIONS = {
    "goal": (0.1, "none"),
    "goal_compensated": (0.1, "extrapolate"),
    "goal_latency_0": (0.0, "none"),
}


@dataclass(frozen=True)
class GoalItem:
    """One bound of the Goal: the ratio of the means (new / hungarian-dp), and if it is met."""

    metric: str
    bound: float
    op: str
    mean_new: float | None  # over the paired trials where both are defined
    mean_base: float | None
    ratio: float | None
    met: bool | None  # None: undefined (no paired trial, or the baseline mean is 0)
    p_value: float | None
    n_new: int
    n_base: int


@dataclass(frozen=True)
class GoalCheck:
    """The Goal at one cell; ``met`` only when every item is met and trials >= 30."""

    latency_s: float
    sigma_m: float
    trials: int
    items: tuple[GoalItem, ...]
    compensation: str = "none"

    @property
    def met(self) -> bool:
        return self.trials >= GOAL_TRIALS and all(i.met for i in self.items)

    @property
    def condition(self) -> str:
        """The latency condition (:func:`~.cells.condition_label`)."""
        return condition_label(self.latency_s, self.compensation)

    def to_dict(self) -> dict:
        return {
            "latency_s": self.latency_s,
            "compensation": self.compensation,
            "sigma_m": self.sigma_m,
            "trials": self.trials,
            "met": self.met,
            "items": [i.__dict__ for i in self.items],
        }


def _ratio_met(mean_new, mean_base, bound: float, op: str) -> tuple[float | None, bool | None]:
    if mean_new is None or mean_base is None:
        return None, None
    if mean_base == 0:
        if op == "<=" and mean_new == 0:
            return None, True  # 0 of 0 switches: no more than any fraction of the baseline
        return None, None
    r = mean_new / mean_base
    return r, (r <= bound if op == "<=" else r >= bound)


def goal_check(cell: Cell, new: str = "consistent-dp") -> GoalCheck:
    """The Goal at ``cell``: ratios of the means ``new / hungarian-dp``.

    The means are over the paired trials, where the metric is defined for both
    methods (the ``mean_a``, ``mean_b`` of the paired row): a per-method mean of
    F_RMSE or T_Conv can cover other trials than the baseline's.  No paired trial
    with the metric defined: undefined.
    """
    items = []
    for key, (bound, op) in GOAL_BOUNDS.items():
        p = cell.paired.get(new, {}).get(key) or {}
        n = int(p.get("n") or 0)
        a, b = (p.get("mean_a"), p.get("mean_b")) if n else (None, None)
        ratio, met = _ratio_met(a, b, bound, op)
        items.append(GoalItem(key, bound, op, a, b, ratio, met, p.get("t_pvalue"), n, n))
    return GoalCheck(cell.latency_s, cell.sigma_m, cell.trials, tuple(items), cell.compensation)


def goal_checks(cells: Sequence[Cell]) -> dict[str, GoalCheck | None]:
    """:func:`goal_check` at every one of :data:`GOAL_CONDITIONS` (None: no such cell)."""
    out: dict[str, GoalCheck | None] = dict.fromkeys(GOAL_CONDITIONS)
    for c in cells:
        if c.scene != GOAL_SCENE or c.sigma_m != GOAL_SIGMA_M:
            continue
        for key, (lat, comp) in GOAL_CONDITIONS.items():
            if c.latency_s == lat and c.compensation == comp:
                out[key] = goal_check(c)
    return out


# ----------------------------------------------------------------------------- claims
#: The paper's Monte Carlo claims of DPAF-SA against Hungarian-DP: metric -> claimed %.
PAPER_CLAIMS_PCT = {"f_rmse_m": -46.1, "d_min_m": 39.6}


def cell_verdict(cell: Cell, method: str, metric: str, claimed_pct: float) -> str:
    """``holds`` / ``opposite`` / ``no difference`` / ``undefined`` for one claim in one cell.

    The reproduce rule (:data:`dpafsa.experiments.reproduce.claims.CLAIM_RULE`): the
    paired relative difference has the claim's sign and the paired t-test p < ALPHA;
    ``opposite`` when it is significant with the other sign.
    """
    p = cell.paired.get(method, {}).get(metric)
    if not p or not p.get("n") or p.get("rel_diff_pct") is None:
        return "undefined"
    rel, pv = p["rel_diff_pct"], p.get("t_pvalue")
    if pv is None or pv >= ALPHA or rel == 0:
        return "no difference"
    return "holds" if (rel < 0) == (claimed_pct < 0) else "opposite"


def claim_statements(cells: Sequence[Cell]) -> list[str]:
    """Plain sentences: where each paper claim holds, for DPAF-SA and for consistent-dp."""
    out = []
    labels = {"f_rmse_m": "F_RMSE lower", "d_min_m": "D_Min higher"}
    for method in ("dpaf-sa", "consistent-dp"):
        for metric, claimed in PAPER_CLAIMS_PCT.items():
            groups: dict[str, list[str]] = {}
            reached = []
            for c in cells:
                v = cell_verdict(c, method, metric, claimed)
                where = c.where
                groups.setdefault(v, []).append(where)
                rel = c.paired.get(method, {}).get(metric, {}).get("rel_diff_pct")
                if v == "holds" and rel is not None and abs(rel) >= abs(claimed):
                    reached.append(f"{where} ({fmt_pct(rel)})")
            n = len(cells)
            parts = [f"{k} in {len(v)} of {n} cells" for k, v in sorted(groups.items())]
            text = (
                f"**{method} vs hungarian-dp, {labels[metric]} "
                f"(paper: DPAF-SA {claimed:+.1f} %)**: " + "; ".join(parts) + "."
            )
            if groups.get("holds"):
                text += " Holds at: " + ", ".join(groups["holds"]) + "."
            if groups.get("opposite"):
                text += " Significantly the other way at: " + ", ".join(groups["opposite"]) + "."
            text += (
                " The paper's size is reached at: " + ", ".join(reached) + "."
                if reached
                else " The paper's size is reached nowhere."
            )
            out.append(text)
    sw = []
    for c in cells:
        hd = c.stats[BASELINE]["switches"]["mean"]
        sa = c.stats["dpaf-sa"]["switches"]["mean"]
        cd = c.stats["consistent-dp"]["switches"]["mean"]
        sw.append((c, hd, sa, cd))
    fewer = [c for c, hd, sa, cd in sw if hd and cd is not None and cd < hd]
    same_sa = [c for c, hd, sa, cd in sw if sa == hd]
    out.append(
        f"**Switches**: consistent-dp switches less than hungarian-dp in {len(fewer)} of "
        f"{len(cells)} cells; dpaf-sa has the same mean switch count as hungarian-dp in "
        f"{len(same_sa)} of {len(cells)} cells."
    )
    zero = [
        c
        for c in cells
        if all(
            (c.paired.get(m, {}).get(k) or {}).get("mean_diff") == 0.0
            and (c.paired.get(m, {}).get(k) or {}).get("std_diff") in (0.0, None)
            for m in ("dpaf-sa", "consistent-dp")
            for k in ("f_rmse_m", "d_min_m")
            if (c.paired.get(m, {}).get(k) or {}).get("n")
        )
    ]
    if zero:
        out.append(
            "**Nothing differs** (dpaf-sa and consistent-dp give F_RMSE and D_Min identical to "
            "hungarian-dp in every paired trial) at: " + ", ".join(c.where for c in zero) + "."
        )
    hits = [
        f"{c.where} ("
        + ", ".join(
            f"{m} {c.status_counts[m].get('collision', 0)}"
            for m in STUDY_METHODS
            if c.status_counts[m].get("collision", 0)
        )
        + ")"
        for c in cells
        if any(c.status_counts[m].get("collision", 0) for m in STUDY_METHODS)
    ]
    out.append(
        "**Collisions** (trials with a contact, per method): "
        + ("; ".join(hits) if hits else "none in any cell")
        + "."
    )
    undefined = [c for c in cells if all(c.stats[m]["t_conv_s"]["n"] == 0 for m in STUDY_METHODS)]
    if undefined:
        out.append(
            "**T_Conv and F_RMSE undefined** (E(t) never reaches eps in any trial of any "
            "method, so there is nothing to compare) at: "
            + ", ".join(c.where for c in undefined)
            + "."
        )
    return out


def compensation_statement(cells: Sequence[Cell]) -> str | None:
    """Converged trials (T_Conv defined) per scene and latency condition, hungarian-dp and
    consistent-dp, over all noise levels; None without compensated cells."""
    if not any(c.compensation != "none" for c in cells):
        return None
    parts = []
    for scene in dict.fromkeys(c.scene for c in cells):
        conds: dict[str, list[Cell]] = {}
        for c in cells:
            if c.scene == scene:
                conds.setdefault(c.condition, []).append(c)
        per = []
        for cond, cs in conds.items():
            total = sum(c.trials for c in cs)
            ns = " / ".join(
                str(sum(c.stats[m]["t_conv_s"]["n"] for c in cs))
                for m in (BASELINE, "consistent-dp")
            )
            per.append(f"{ns} of {total} at {cond}")
        parts.append(f"{scene}: " + ", ".join(per))
    return (
        "**Latency compensation** (`sensing.neighbour_compensation=extrapolate`): trials "
        "that reach eps (T_Conv defined), hungarian-dp / consistent-dp, summed over the "
        "noise levels: " + "; ".join(parts) + "."
    )
