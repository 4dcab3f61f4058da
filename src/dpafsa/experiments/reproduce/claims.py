"""The paper's claims checked against our numbers (:data:`CLAIM_RULE`), and its published data."""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources

ALPHA = 0.05
CLAIM_RULE = (
    "A claim **reproduces** when our relative difference has the same sign as the paper's and, "
    "for a Monte Carlo metric, the paired t-test over the trials (DPAF-SA vs Hungarian-DP, same "
    f"trial seeds) gives p < {ALPHA}. A single-run claim (obstacle-free convergence) has no "
    "test: it reproduces when the sign agrees. **Inconclusive** when our number is undefined "
    "(e.g. a method never converged). The size of the difference is reported, not judged."
)


# ----------------------------------------------------------------------------- paper data
def load_paper_results() -> dict:
    """The paper's published numbers (``dpafsa/data/paper_results.json``)."""
    text = resources.files("dpafsa").joinpath("data", "paper_results.json").read_text("utf-8")
    return json.loads(text)


# ----------------------------------------------------------------------------- claims
@dataclass(frozen=True)
class ClaimResult:
    """One of the paper's claims checked against our numbers.

    ``ours_pct`` is our relative difference in the claim's own convention
    (``quantity``); ``ci_pct`` its 95 % interval (Monte Carlo claims only),
    ``p_value`` the paired t-test and ``wilcoxon_p`` the Wilcoxon signed-rank
    p value; ``verdict`` is ``"reproduces"``, ``"does not reproduce"`` or
    ``"inconclusive"`` with the ``reason``.
    """

    id: str
    label: str
    experiment: str
    quantity: str
    paper_pct: float
    ours_pct: float | None
    ci_pct: tuple[float, float] | None
    p_value: float | None
    wilcoxon_p: float | None
    n: int
    verdict: str
    reason: str
    headline: bool = True

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _same_sign(a: float, b: float) -> bool:
    return (a > 0 and b > 0) or (a < 0 and b < 0)


def mc_claim(claim: dict, paired: dict | None) -> ClaimResult:
    """A Monte Carlo claim checked on a paired comparison (``stats.paired_comparison``)."""
    base = {
        "id": claim["id"],
        "label": claim["label"],
        "experiment": claim["experiment"],
        "quantity": claim["quantity"],
        "paper_pct": float(claim["paper_pct"]),
        "headline": bool(claim.get("headline", True)),
    }
    if not paired or paired.get("rel_diff_pct") is None:
        return ClaimResult(
            **base,
            ours_pct=None,
            ci_pct=None,
            p_value=None,
            wilcoxon_p=None,
            n=int((paired or {}).get("n") or 0),
            verdict="inconclusive",
            reason="no paired trials with the metric defined for both methods",
        )
    ours = float(paired["rel_diff_pct"])
    mean_b = paired.get("mean_b")
    ci = None
    if paired.get("ci95_low") is not None and mean_b:
        # Interval of the mean difference scaled by |mean_b| (mean_b taken as fixed).
        ci = (100.0 * paired["ci95_low"] / abs(mean_b), 100.0 * paired["ci95_high"] / abs(mean_b))
    p = paired.get("t_pvalue")
    n = int(paired.get("n") or 0)
    if ours == 0.0:
        verdict, reason = "does not reproduce", "no difference between the methods' means"
    elif not _same_sign(ours, base["paper_pct"]):
        verdict, reason = "does not reproduce", "our difference has the opposite sign"
    elif p is None:
        verdict, reason = "inconclusive", "same sign, but no paired test was possible"
    elif p < ALPHA:
        verdict, reason = "reproduces", f"same sign, paired t-test p = {p:.2g} < {ALPHA}"
    else:
        verdict, reason = "does not reproduce", f"same sign but not significant (p = {p:.2g})"
    return ClaimResult(
        **base,
        ours_pct=ours,
        ci_pct=ci,
        p_value=p,
        wilcoxon_p=paired.get("wilcoxon_pvalue"),
        n=n,
        verdict=verdict,
        reason=reason,
    )


def _convergence_claim(claim: dict, t_conv: dict[str, float | None], t_end_s: float) -> ClaimResult:
    base = {
        "id": claim["id"],
        "label": claim["label"],
        "experiment": claim["experiment"],
        "quantity": claim["quantity"],
        "paper_pct": float(claim["paper_pct"]),
        "headline": bool(claim.get("headline", True)),
        "ci_pct": None,
        "p_value": None,
        "wilcoxon_p": None,
        "n": 1,
    }
    ours_t, hd_t = t_conv.get("dpaf-sa"), t_conv.get("hungarian-dp")
    if ours_t is None and hd_t is None:
        return ClaimResult(
            **base,
            ours_pct=None,
            verdict="inconclusive",
            reason=f"neither method converged within {t_end_s:g} s",
        )
    if ours_t is None:
        return ClaimResult(
            **base,
            ours_pct=None,
            verdict="does not reproduce",
            reason=f"DPAF-SA never converged within {t_end_s:g} s, "
            f"Hungarian-DP did at {hd_t:.2f} s",
        )
    if hd_t is None:
        # Hungarian-DP did not converge by t_end: the reduction is at least (t_end - ours)/t_end.
        ours = 100.0 * (t_end_s - ours_t) / t_end_s
        return ClaimResult(
            **base,
            ours_pct=ours,
            verdict="reproduces" if ours > 0 else "does not reproduce",
            reason=f"Hungarian-DP never converged within {t_end_s:g} s; "
            "our value is a lower bound (single run, no test)",
        )
    ours = 100.0 * (hd_t - ours_t) / hd_t
    ok = _same_sign(ours, base["paper_pct"])
    return ClaimResult(
        **base,
        ours_pct=ours,
        verdict="reproduces" if ok else "does not reproduce",
        reason=("same sign" if ok else "no difference" if ours == 0.0 else "opposite sign")
        + f": T_Conv {ours_t:.2f} s vs {hd_t:.2f} s (single run, no test)",
    )


def evaluate_claims(
    paper: dict,
    *,
    mc_paired: dict[str, dict | None],
    open_t_conv: dict[str, float | None],
    open_t_end_s: float,
) -> list[ClaimResult]:
    """Check each claim of ``paper["claims"]`` against our numbers.

    Parameters
    ----------
    paper : :func:`load_paper_results`.
    mc_paired : metric key -> the Monte Carlo engine's paired comparison of
        ``dpaf-sa`` (a) vs ``hungarian-dp`` (b) (``rel_diff_pct``, ``ci95_low/high``
        of the mean difference, ``mean_b``, ``t_pvalue``, ``wilcoxon_pvalue``, ``n``).
    open_t_conv : method -> T_Conv [s] of the obstacle-free single run (None: never).
    open_t_end_s : length of the obstacle-free run [s].
    """
    out = []
    for claim in paper["claims"]:
        if claim["experiment"] == "monte_carlo":
            out.append(mc_claim(claim, mc_paired.get(claim["metric"])))
        elif claim["experiment"] == "obstacle_free":
            out.append(_convergence_claim(claim, open_t_conv, open_t_end_s))
        else:  # pragma: no cover - the data file is ours
            raise ValueError(f"paper_results.json: claim {claim['id']}: unknown experiment")
    return out
