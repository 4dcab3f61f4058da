"""Beyond the paper: paired compares in the potential-field traps (folder ``traps/``).

``apf-trap`` and ``apf-cup`` (:data:`~dpafsa.experiments.reproduce.plan.TRAP_SCENARIOS`),
each a paired Monte Carlo compare of :data:`~dpafsa.experiments.reproduce.plan.TRAP_METHODS`:
where DPAF-SA's local-minimum escape makes the difference.
"""

from __future__ import annotations

from pathlib import Path

from dpafsa.experiments.reproduce.formatting import fmt_ci, fmt_num
from dpafsa.experiments.reproduce.plan import TRAP_METHODS

__all__ = ["trap_section", "trap_summary"]


def trap_summary(summary: dict) -> dict:
    """The part of one trap compare's summary in reproduce.json: a few means per method."""
    return {
        m: {
            k: summary["per_method"][m]["stats"][k]
            for k in ("t_conv_s", "f_rmse_m", "d_min_m", "collisions")
        }
        for m in TRAP_METHODS
    }


def trap_section(traps: dict[str, tuple[Path, dict]], *, trials: int, seed: int, out: Path):
    """Beyond the paper: the trap scenarios, where only DPAF-SA's escape gets the UAVs out."""
    from dpafsa.viz.report import FigureGrid, FigureRef, Section, Table

    rows = []
    for name, (_, summary) in traps.items():
        for m in TRAP_METHODS:
            st = summary["per_method"][m]["stats"]
            tc, fr = st["t_conv_s"], st["f_rmse_m"]
            rows.append(
                (
                    name,
                    m,
                    f"{tc['n']} of {trials}",
                    fmt_num(tc["mean"]),
                    fmt_ci(tc["ci95_low"], tc["ci95_high"]),
                    fmt_num(fr["mean"]),
                    fmt_num(st["d_min_m"]["mean"]),
                    fmt_num(st["collisions"]["mean"]),
                )
            )
    figures = tuple(
        FigureGrid(
            columns=1,
            figures=(FigureRef(folder / "figures" / "boxplots.png", f"{name}: per-trial metrics"),),
        )
        for name, (folder, _) in traps.items()
    )
    return Section(
        title="Where the escape matters (not in the paper)",
        anchor="traps",
        paragraphs=(
            "In both paper scenarios DPAF-SA and Hungarian-DP fly the same trajectories (see "
            "the claims). The difference DPAF-SA's local-minimum escape makes shows in "
            "potential-field traps: `apf-trap`, a 40 m x 40 m wall across the line to the "
            "slots, and `apf-cup`, the same wall with two side walls (a concave cup). Both are "
            "our scenarios, not the paper's; "
            f"{trials} paired trials per method, root seed {seed}, folders "
            + ", ".join(f"`{f.relative_to(out).as_posix()}/`" for f, _ in traps.values())
            + ".",
        ),
        tables=(
            Table(
                title="Trap scenarios",
                columns=(
                    "scenario",
                    "method",
                    "converged",
                    "T_Conv mean (s)",
                    "T_Conv 95% CI",
                    "F_RMSE mean (m)",
                    "D_Min mean (m)",
                    "collisions (mean)",
                ),
                rows=tuple(rows),
                note="T_Conv and F_RMSE over the trials that converge within t_end.",
            ),
        ),
        figures=figures,
    )
