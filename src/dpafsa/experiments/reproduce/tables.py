"""The reproduce report's tables: claims, Table 5, the paired tests, the single runs.

Split from :mod:`dpafsa.experiments.reproduce.sections` (the sections that use them).
"""

from __future__ import annotations

from collections.abc import Sequence

from dpafsa.experiments.reproduce.claims import CLAIM_RULE, ClaimResult
from dpafsa.experiments.reproduce.context import ReportContext
from dpafsa.experiments.reproduce.formatting import fmt_ci, fmt_num, fmt_p, fmt_pct, rel_diff
from dpafsa.experiments.reproduce.plan import (
    MC_METHODS,
    PAPER_NAMES,
    TABLE5_METRICS,
)


def claims_table(claims: Sequence[ClaimResult]):
    """The claim / paper value / our value / 95 % CI / p / verdict table."""
    from dpafsa.viz.report import Table

    rows, classes = [], []
    for c in claims:
        rows.append(
            (
                c.label + ("" if c.headline else " (not a headline claim)"),
                c.quantity,
                fmt_pct(c.paper_pct),
                fmt_pct(c.ours_pct),
                "-" if c.ci_pct is None else f"[{c.ci_pct[0]:+.1f}, {c.ci_pct[1]:+.1f}] %",
                fmt_p(c.p_value),
                fmt_p(c.wilcoxon_p),
                str(c.n),
                c.verdict,
                c.reason,
            )
        )
        classes.append({"reproduces": "ok", "does not reproduce": "bad"}.get(c.verdict, "warn"))
    return Table(
        columns=(
            "claim",
            "quantity",
            "paper",
            "ours",
            "95% CI (ours)",
            "t-test p",
            "Wilcoxon p",
            "n",
            "verdict",
            "why",
        ),
        rows=tuple(rows),
        row_classes=tuple(classes),
        note="Rule: " + CLAIM_RULE.replace("**", "") + " The CI of a Monte Carlo relative "
        "difference is the paired t interval of the mean difference divided by |mean of "
        "Hungarian-DP|.",
    )


def table5(ctx: ReportContext):
    """Table 5 of the paper beside ours: mean and std of each metric per method."""
    from dpafsa.viz.report import Table

    t5 = ctx.paper["monte_carlo"]["table5"]
    text = ctx.paper["monte_carlo"]["text_means"]
    rows = []
    for key, label in TABLE5_METRICS.items():
        for m in MC_METHODS:
            p = t5[m][key]
            ours = ctx.mc_summary["per_method"][m]["stats"][key]
            rows.append(
                (
                    label,
                    PAPER_NAMES[m],
                    f"{p['mean']:.3f}",
                    f"{p['std']:.3f}",
                    fmt_ci(*p["ci95"]),
                    f"{text[m][key]:.3f}",
                    fmt_num(ours["mean"]),
                    fmt_num(ours["std"]),
                    fmt_ci(ours["ci95_low"], ours["ci95_high"]),
                    f"{ours['n']}"
                    + (f" ({ours['n_missing']} undefined)" if ours["n_missing"] else ""),
                    fmt_pct(rel_diff(ours["mean"], p["mean"])),
                )
            )
    return Table(
        title="Table 5 beside ours (obstacle-rich Monte Carlo)",
        columns=(
            "metric",
            "method",
            "paper mean",
            "paper std",
            "paper 95% CI",
            "paper text mean",
            "our mean",
            "our std",
            "our 95% CI",
            "our n",
            "ours vs paper (mean)",
        ),
        rows=tuple(rows),
        note="Paper: Table 5 (and the means quoted in the Sec. 4.1 text, from which the headline "
        "percentages are computed). Ours: Student-t 95 % intervals over the trials where the "
        "metric is defined (T_Conv and F_RMSE are undefined in a trial that never converges). "
        "The paper prints Hungarian-DP's F_RMSE std as 1.492 (equal to its mean); its CI "
        "implies about 0.48.",
    )


#: rows of the paired table besides Table 5's metrics: summary key -> label
PAIRED_EXTRA = {
    "switches": "switches",
    "collisions": "collisions",
    "switch_rate_per_uav_min": "switches per UAV per minute",
    "chatter": "chatter (switches undone within 2 s)",
    "time_reassigned_s": "time re-assigned (s, mean per UAV)",
    "alloc_regret_mean_m": "allocation cost regret (m, vs Eq. 4 optimum on true positions)",
}


def paired_table(ctx: ReportContext):
    """The paired comparison of the Monte Carlo (differences, CIs, p-values per metric)."""
    from dpafsa.viz.report import Table

    rows = []
    for p in ctx.mc_summary["paired"]:
        if p["metric"] not in TABLE5_METRICS and p["metric"] not in PAIRED_EXTRA:
            continue
        rows.append(
            (
                TABLE5_METRICS.get(p["metric"], PAIRED_EXTRA.get(p["metric"])),
                f"{p['method_a']} - {p['method_b']}",
                str(p["n"]),
                fmt_num(p.get("mean_diff")),
                fmt_ci(p.get("ci95_low"), p.get("ci95_high")),
                fmt_pct(p.get("rel_diff_pct")),
                fmt_p(p.get("t_pvalue")),
                fmt_p(p.get("wilcoxon_pvalue")),
                fmt_num(p.get("cohen_dz"), digits=2),
            )
        )
    return Table(
        title="Paired differences (same trial seeds for both methods)",
        columns=(
            "metric",
            "difference",
            "n",
            "mean diff",
            "95% CI",
            "relative",
            "t-test p",
            "Wilcoxon p",
            "Cohen d_z",
        ),
        rows=tuple(rows),
    )


def single_table(ctx: ReportContext, scenario: str, methods: Sequence[str], paper_times: dict):
    """One single-run experiment's metrics per method, with the paper's settle times."""
    from dpafsa.viz.report import Table

    rows = []
    for m in methods:
        r = ctx.singles[(scenario, m)]
        mm = r.metrics
        rows.append(
            (
                PAPER_NAMES.get(m, m),
                r.doc["status"],
                fmt_num(mm.get("t_conv_s"), digits=2),
                fmt_num(mm.get("t_settle_s"), digits=2),
                fmt_num(r.axis_settle_s[0], digits=2),
                fmt_num(r.axis_settle_s[1], digits=2),
                paper_times.get(m, "-"),
                fmt_num(mm.get("f_rmse_m")),
                fmt_num(mm.get("d_min_m")),
                str(mm.get("switches")),
                str(mm.get("collisions")),
                fmt_num(r.doc["timing"]["wall_time_s"], digits=1),
            )
        )
    return Table(
        columns=(
            "method",
            "status",
            "T_Conv (s)",
            "T_Settle (s)",
            "x settle (s)",
            "y settle (s)",
            "paper (s)",
            "F_RMSE (m)",
            "D_Min (m)",
            "switches",
            "collisions",
            "wall (s)",
        ),
        rows=tuple(rows),
        note="T_Conv: first time E(t) <= eps; T_Settle: from when on E(t) stays <= eps; "
        "x/y settle: from when on every UAV's |x| (|y|) slot error stays <= eps (the paper "
        "reads its times off the x/y error curves). '-': never within the run.",
    )
