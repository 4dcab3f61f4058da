"""The content of the reproduce report: tables and sections as :mod:`dpafsa.viz.report` data."""

from __future__ import annotations

import time
from collections.abc import Sequence

from dpafsa import __version__
from dpafsa.experiments.reproduce.claims import CLAIM_RULE
from dpafsa.experiments.reproduce.context import ReportContext
from dpafsa.experiments.reproduce.defaults import OpenDefault, open_defaults
from dpafsa.experiments.reproduce.formatting import fmt_num, fmt_p, fmt_pct
from dpafsa.experiments.reproduce.plan import (
    MC_METHODS,
    OBSTACLE_METHODS,
    OBSTACLE_SCENARIO,
    OPEN_METHODS,
    OPEN_SCENARIO,
    PAPER_NAMES,
    TABLE5_METRICS,
)
from dpafsa.experiments.reproduce.runs import SingleRun, resolved_scenario
from dpafsa.experiments.reproduce.tables import (
    claims_table,
    paired_table,
    single_table,
    table5,
)

__all__ = ["build_report_data", "identical_outcomes"]


def _fig_grid(run: SingleRun, title: str):
    from dpafsa.viz.report import FigureGrid, FigureRef

    f = run.folder / "figures"
    return FigureGrid(
        title=title,
        columns=3,
        figures=(
            FigureRef(f / "trajectories_3d.png", "3-D trajectories (a)"),
            FigureRef(f / "axis_errors.png", "x and y slot error per UAV (b, c)"),
            FigureRef(f / "formation_error.png", "formation error E(t)"),
        ),
    )


def _defaults_section(ctx: ReportContext):
    from dpafsa.scenario import scenario_text
    from dpafsa.viz.report import Details, Section, Table, dumps_compact

    names = (OPEN_SCENARIO, OBSTACLE_SCENARIO)
    texts = {n: scenario_text(n) for n in names}
    per: dict[str, dict[str, OpenDefault]] = {}
    yamls = {}
    for n in names:
        method = "dpaf-sa"
        cfg, text = resolved_scenario(n, method, ctx.seed, ctx.overrides.get(n, ()))
        file_cfg, _ = resolved_scenario(n, method, ctx.seed, ())
        yamls[n] = text
        per[n] = {
            d.key: d
            for d in open_defaults(
                cfg, texts[n], other_texts=[texts[o] for o in names if o != n], file_cfg=file_cfg
            )
        }
    keys = list(dict.fromkeys(k for n in names for k in per[n]))
    rows = []
    for k in keys:
        ds = [per[n].get(k) for n in names]
        present = [(n, d) for n, d in zip(names, ds, strict=True) if d is not None]
        same = len(present) == len(names) and all(
            d.value == present[0][1].value and d.overridden == present[0][1].overridden
            for _, d in present
        )
        # One row when every scenario uses the same value; keep the fullest comment
        # (the other files often just say "(as paper-open)").
        fullest = max((d for _, d in present), key=lambda d: len(d.note))
        groups = [(", ".join(names), fullest)] if same else present
        for scen, d in groups:
            val = dumps_compact(d.value)
            if d.overridden:
                val += f" (override for this run; file: {dumps_compact(d.file_value)})"
            rows.append((f"`{k}`", val, d.note, scen))
    table = Table(
        columns=("key", "our value", "comment (why)", "scenario"),
        rows=tuple(rows),
        title="Values the paper leaves open (MODEL.md sec. 10) and our choices",
        note="Read from the built-in scenario files' comments marked 'not in the paper' / "
        "'our default' (and the schema's field descriptions for keys the files leave "
        "out), with the values of the resolved scenarios this reproduce ran.",
    )
    own = Table(
        title="Choices made by reproduce itself",
        columns=("choice", "value"),
        rows=(
            ("root seed (every run and trial)", str(ctx.seed)),
            ("Monte Carlo trials per method", f"{ctx.trials} (paper: 30)"),
            (
                "Monte Carlo randomisation",
                "the scenario's `randomisation` section (start noise; "
                "obstacle jitter); trial k of both methods uses the same seed (paired design)",
            ),
            (
                "convergence time",
                "T_Conv = first time E(t) <= eps (metrics.eps_m); the paper "
                "does not define it and reads times off the x/y error curves",
            ),
            ("claim rule", CLAIM_RULE.replace("**", "")),
            (
                "quick mode",
                "yes: " + "; ".join(f"{n}: {', '.join(o)}" for n, o in ctx.overrides.items())
                if ctx.quick
                else "no",
            ),
        ),
    )
    details = tuple(
        Details(f"resolved scenario {n} (dumped YAML)", yamls[n]) for n in names
    ) + tuple(Details(f"built-in file {n}.yaml with its comments", texts[n]) for n in names)
    return Section(
        title="Defaults the paper leaves open",
        anchor="defaults",
        paragraphs=(
            "The paper gives N, the leader velocity, d_min, r_o and the SA schedule (Table 2), "
            "the starts (Tables 3, 4), the slots and the topology (Eq. 9). Everything else is "
            "ours; each such value is listed here with the reason written next to it in the "
            "scenario file. The full resolved scenarios are below (collapsed).",
        ),
        tables=(table, own),
        details=details,
    )


def identical_outcomes(ctx: ReportContext) -> list[str]:
    """Plain statements where DPAF-SA and Hungarian-DP gave exactly the same numbers."""
    out = []
    same = [
        p
        for p in ctx.mc_summary["paired"]
        if p["metric"] in TABLE5_METRICS
        and p["method_a"] == MC_METHODS[0]
        and p["method_b"] == MC_METHODS[1]
        and p.get("n")
        and p.get("mean_diff") == 0.0
        and p.get("std_diff") in (0.0, None)
    ]
    if same:
        sw = {
            m: ctx.mc_summary["per_method"][m]["stats"].get("switches", {}).get("mean")
            for m in MC_METHODS
        }
        out.append(
            "In the Monte Carlo runs DPAF-SA and Hungarian-DP gave identical "
            + ", ".join(TABLE5_METRICS[p["metric"]] for p in same)
            + " in every paired trial (mean assignment switches per run: "
            + ", ".join(f"{m} {fmt_num(v, digits=1)}" for m, v in sw.items())
            + "): in this scenario the choice of allocator made no measurable difference."
        )
    keys = ("t_conv_s", "f_rmse_m", "d_min_m")
    for scen in (OPEN_SCENARIO, OBSTACLE_SCENARIO):
        a, b = ctx.singles.get((scen, MC_METHODS[0])), ctx.singles.get((scen, MC_METHODS[1]))
        if a and b and all(a.metrics.get(k) == b.metrics.get(k) for k in keys):
            out.append(
                f"In the single {scen} run DPAF-SA and Hungarian-DP gave identical T_Conv, "
                f"F_RMSE and D_Min (switches: {a.metrics.get('switches')} and "
                f"{b.metrics.get('switches')})."
            )
    return out


def _summary_lines(ctx: ReportContext) -> tuple[str, ...]:
    out = []
    for c in ctx.claims:
        if not c.headline:
            continue
        ci = "" if c.ci_pct is None else f", 95% CI [{c.ci_pct[0]:+.1f}, {c.ci_pct[1]:+.1f}] %"
        p = "" if c.p_value is None else f", p = {fmt_p(c.p_value)}"
        out.append(
            f"**{c.verdict.upper()}**: {c.label}: paper {fmt_pct(c.paper_pct)}, ours "
            f"{fmt_pct(c.ours_pct)}{ci}{p} ({c.reason})."
        )
    ok = [c for c in ctx.claims if c.headline and c.verdict == "reproduces"]
    n_head = sum(1 for c in ctx.claims if c.headline)
    out.append(f"{len(ok)} of {n_head} headline claims reproduce by the rule stated below.")
    out += identical_outcomes(ctx)
    if ctx.quick:
        out.append(
            "**QUICK MODE**: shortened runs and few trials; these numbers test the pipeline, "
            "they say nothing about the paper."
        )
    return tuple(out)


def _milp_verdict(ctx: ReportContext, scenario: str) -> str:
    """One sentence: does the MILP (flying its plan) converge slower than Hungarian-DP, as the
    paper found (Fig. 6: MILP not converged by 35 s)?"""
    milp, hd = ctx.singles.get((scenario, "milp")), ctx.singles.get((scenario, "hungarian-dp"))
    if milp is None or hd is None:
        return ""
    track = (milp.doc.get("milp") or {}).get("track", "slot")
    te = (milp.doc.get("milp") or {}).get("tracking_error") or {}
    t_m, t_h = milp.metrics.get("t_conv_s"), hd.metrics.get("t_conv_s")
    how = (
        "flies its planned trajectory (allocation.milp.track: plan, renewed every planning step"
        + (f"; tracking error to the plan max {te['max_m']:.2f} m" if te else "")
        + ")"
        if track == "plan"
        else "keeps only its assignment and flies Eq. 8 at the slots (track: slot)"
    )
    if t_m is None:
        verdict = "it does not converge in this run, slower than Hungarian-DP, as the paper found"
    elif t_h is None or t_m > t_h:
        verdict = f"T_Conv {t_m:.2f} s against Hungarian-DP's {fmt_num(t_h, digits=2)} s: slower, "
        verdict += "as the paper found"
    elif t_m == t_h:
        verdict = f"T_Conv {t_m:.2f} s, equal to Hungarian-DP's: not slower, unlike the paper"
    else:
        verdict = f"T_Conv {t_m:.2f} s against Hungarian-DP's {t_h:.2f} s: faster, not slower as "
        verdict += "the paper found (the paper does not give its renewal period; docs/MODEL.md "
        verdict += "sec. 16 measures it)"
    return f"The MILP baseline {how}: {verdict}."


def _single_run_section(
    ctx: ReportContext,
    *,
    title: str,
    anchor: str,
    paragraph: str,
    scenario: str,
    methods: Sequence[str],
    paper_times: dict,
    overlay_caption: str,
):
    """A single-run experiment: its table, the E(t) overlay, per-method figures, 3-D replays."""
    from dpafsa.viz.report import FigureGrid, FigureRef, Replay, Section

    runs = [ctx.singles[(scenario, m)] for m in methods]
    return Section(
        title=title,
        anchor=anchor,
        paragraphs=(paragraph,),
        tables=(single_table(ctx, scenario, methods, paper_times),),
        figures=(
            FigureGrid(
                columns=1,
                figures=(FigureRef(ctx.extra_figures[scenario], overlay_caption),),
            ),
            *(_fig_grid(r, PAPER_NAMES[m]) for r, m in zip(runs, methods, strict=True)),
        ),
        replays=tuple(
            Replay(
                f"{scenario}: {PAPER_NAMES[m]}",
                r.trajectory,
                r.obstacles,
                max_frames=ctx.replay_frames,
            )
            for r, m in zip(runs, methods, strict=True)
        ),
    )


def build_report_data(ctx: ReportContext):
    """Assemble the :class:`dpafsa.viz.report.ReportData` of a finished reproduce."""
    from dpafsa.viz.report import FigureGrid, FigureRef, ReportData, Section

    paper = ctx.paper
    conv = next(c for c in paper["claims"] if c["id"] == "convergence")
    mc_tconv = next((p for p in ctx.mc_summary["paired"] if p["metric"] == "t_conv_s"), None)
    mc_tconv_txt = (
        f"our Monte Carlo T_Conv difference is {fmt_pct(mc_tconv.get('rel_diff_pct'))} "
        f"(p = {fmt_p(mc_tconv.get('t_pvalue'))})"
        if mc_tconv and mc_tconv.get("rel_diff_pct") is not None
        else "our Monte Carlo T_Conv difference is undefined"
    )
    claims_sec = Section(
        title="Claims",
        anchor="claims",
        paragraphs=(
            "The paper's headline claims (abstract, Sec. 4.1, Sec. 5): F_RMSE -46.1 %, "
            "D_Min +39.6 %, convergence +24.5 %, each of DPAF-SA against Hungarian-DP.",
            CLAIM_RULE,
            "**Ambiguity of the +24.5 % convergence claim.** "
            + conv["ambiguity"]
            + " We therefore test it on the obstacle-free single run, as the relative "
            "reduction of T_Conv. Under the other reading (Monte Carlo T_Conv) the paper "
            "contradicts itself; for the record, " + mc_tconv_txt + ".",
            "The -46.1 % and +39.6 % follow from the means quoted in the text "
            "(0.803 vs 1.490, 3.143 vs 2.251); Table 5's means give -45.6 % and +38.4 %.",
        ),
        tables=(claims_table(ctx.claims),),
    )
    mc_sec = Section(
        title="Monte Carlo comparison (paper Fig. 8, Table 5)",
        anchor="montecarlo",
        paragraphs=(
            f"Obstacle-rich scenario, {ctx.trials} paired trials per method, root seed "
            f"{ctx.seed}; results folder `{ctx.mc_folder.relative_to(ctx.out).as_posix()}/` "
            "(trial files, trials.csv, summary.csv, paired.csv, summary.json).",
            "Status counts: "
            + "; ".join(
                f"{m}: "
                + ", ".join(
                    f"{k} {v}" for k, v in ctx.mc_summary["per_method"][m]["status_counts"].items()
                )
                for m in MC_METHODS
            )
            + ".",
            *identical_outcomes(ctx)[:1],
        ),
        tables=(table5(ctx), paired_table(ctx)),
        figures=(
            FigureGrid(
                columns=1,
                figures=(
                    FigureRef(
                        ctx.mc_folder / "figures" / "boxplots.png",
                        "per-trial F_RMSE, D_Min, T_Conv (cf. Fig. 8)",
                    ),
                    FigureRef(
                        ctx.mc_folder / "figures" / "error_overlay.png",
                        "mean formation error E(t) over the trials",
                    ),
                ),
            ),
        ),
    )
    ofree = paper["obstacle_free"]["t_conv_s"]
    open_paper = {
        "dpaf-sa": f"~{ofree['dpaf-sa']:g}",
        "hungarian-dp": f"~{ofree['hungarian-dp']:g}",
        "milp": "not converged by 35",
        "static": "not given",
    }
    open_sec = _single_run_section(
        ctx,
        title="Obstacle-free experiment (paper Fig. 6)",
        anchor="open",
        paragraph="Table 3 starts, leader at (3, 3, 0) m/s, no obstacles. The paper's Fig. 6 rows "
        "are MILP, Hungarian-DP and DPAF-SA; its caption also names SPA (static allocation), "
        "so all four are shown. Run folders: `runs/paper-open-<method>/`. "
        + _milp_verdict(ctx, OPEN_SCENARIO),
        scenario=OPEN_SCENARIO,
        methods=OPEN_METHODS,
        paper_times=open_paper,
        overlay_caption="E(t) of the four methods",
    )
    rich = paper["obstacle_rich_single"]
    rich_paper = {
        m: f"x {rich['settle_x_s'][m]:g}, y {rich['settle_y_s'][m]:g}" for m in OBSTACLE_METHODS
    }
    obs_sec = _single_run_section(
        ctx,
        title="Obstacle-rich experiment (paper Fig. 7)",
        anchor="obstacles",
        paragraph="Table 4 starts; the obstacle field is ours (the paper gives none; see the "
        "defaults section). The paper's x/y settle times are in the 'paper' column. Run "
        "folders: `runs/paper-obstacles-<method>/`.",
        scenario=OBSTACLE_SCENARIO,
        methods=OBSTACLE_METHODS,
        paper_times=rich_paper,
        overlay_caption="E(t) of both methods",
    )
    timing_rows = tuple((k, f"{v:.1f} s") for k, v in ctx.timings.items())
    from dpafsa.viz.report import Table

    run_sec = Section(
        title="How this report was made",
        anchor="provenance",
        paragraphs=(
            f"`dpafsa reproduce --trials {ctx.trials} --seed {ctx.seed}"
            + (" --quick" if ctx.quick else "")
            + ctx.study_options
            + "` (dpafsa "
            + __version__
            + "). "
            "Every single run is re-runnable with `dpafsa run <folder>/scenario.yaml`, every "
            "trial with `dpafsa run montecarlo/scenario.yaml --method M --trial K`. The paper's "
            "numbers are read from `dpafsa/data/paper_results.json` (typed in from the paper) "
            "and only compared against.",
        ),
        tables=(Table(title="Wall time", columns=("step", "time"), rows=timing_rows),),
    )
    return ReportData(
        title="DPAF-SA reproduction report" + (" (QUICK MODE)" if ctx.quick else ""),
        meta=(
            ("paper", paper["source"]["paper"]),
            ("dpafsa", __version__),
            ("trials", str(ctx.trials)),
            ("seed", str(ctx.seed)),
            ("executor", ctx.executor_desc),
            ("generated", time.strftime("%Y-%m-%d %H:%M:%S %Z")),
        ),
        summary=_summary_lines(ctx),
        sections=(
            claims_sec,
            mc_sec,
            open_sec,
            obs_sec,
            *ctx.study_sections,
            _defaults_section(ctx),
            run_sec,
        ),
    )
