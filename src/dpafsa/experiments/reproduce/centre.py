"""``dpafsa reproduce``: the paper's claims under both readings of the allocation reference.

docs/MODEL.md, "Which reference each method allocates against".

* Reading **A**: every method allocates against the swarm centroid (Eq. 4's
  dynamic virtual centre), ``allocation.centre: centroid``.
* Reading **B**: each method against its preset's reference
  (:attr:`dpafsa.methods.MethodSpec.centre`: dpaf-sa the centroid,
  hungarian-dp the virtual leader's slots), ``allocation.centre: method``.

The report's other sections use what the paper scenario files say (``centre:
method``, so reading B).  This section runs again only the (scenario, method)
pairs whose reference differs under the other reading, for the two methods the
claims compare (:data:`~dpafsa.experiments.reproduce.plan.MC_METHODS`): the
Monte Carlo trials on paper-obstacles (same trial seeds, so they pair with the
main trials of the other method) and the obstacle-free single run on paper-open.
Everything else is reused from the main runs.  The claims are evaluated again
per reading by the same rule (:func:`~dpafsa.experiments.reproduce.claims.evaluate_claims`)
from the trial records; nothing here is a typed-in number.  Folder ``centre/``:
``centre/<reading>/montecarlo/`` and ``centre/<reading>/runs/``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dpafsa.experiments.reproduce.claims import ClaimResult, evaluate_claims
from dpafsa.experiments.reproduce.formatting import fmt_num, fmt_p, fmt_pct
from dpafsa.experiments.reproduce.plan import (
    MC_METHODS,
    OBSTACLE_SCENARIO,
    OPEN_SCENARIO,
    PAPER_NAMES,
    TABLE5_METRICS,
    Log,
)

READINGS = ("A", "B")
#: the ``allocation.centre`` value that selects each reading
CENTRE_VALUE = {"A": "centroid", "B": "method"}
READING_TITLE = {"A": "every method on the centroid", "B": "each method its preset's reference"}
FOLDER = "centre"
#: metrics compared per reading: Table 5's, plus the slot switches (what the reference moves)
METRICS = (*TABLE5_METRICS, "switches")


def _centres(name: str, overrides: Sequence[str], value: str | None) -> dict[str, str]:
    """method -> the reference it allocates against on ``name`` (``value``: centre override)."""
    from dpafsa.methods import resolve_method
    from dpafsa.scenario import allocation_centre, load_scenario

    extra = [] if value is None else [f"allocation.centre={value}"]
    cfg = load_scenario(name, overrides=[*overrides, *extra])
    return {m: allocation_centre(cfg, resolve_method(m)) for m in MC_METHODS}


@dataclass
class CentrePlan:
    """What the section runs beyond the main runs; built by :func:`prepare_centre_study`."""

    out: Path
    #: scenario -> method -> centre of the main runs (what the scenario file says)
    main: dict[str, dict[str, str]]
    #: reading -> scenario -> method -> centre
    centres: dict[str, dict[str, dict[str, str]]]
    #: reading -> scenario -> overrides of its extra runs
    overrides: dict[str, dict[str, tuple[str, ...]]]
    #: reading -> the extra Monte Carlo compare (methods whose centre differs), if any
    experiments: dict[str, Any] = field(default_factory=dict)
    #: reading -> extra single runs (scenario, method) on the obstacle-free scenario
    singles: dict[str, list[tuple[str, str]]] = field(default_factory=dict)

    def extra(self, reading: str, scenario: str, method: str) -> bool:
        """True when ``method`` on ``scenario`` needs its own run under ``reading``."""
        return self.centres[reading][scenario][method] != self.main[scenario][method]


def prepare_centre_study(
    out: Path, *, trials: int, seed: int, overrides: Mapping[str, Sequence[str]]
) -> CentrePlan:
    """Open (create or check) the extra compares under ``out``; run nothing.

    Raises ExperimentError for a folder of another experiment (as every compare).
    """
    from dpafsa.experiments.montecarlo import prepare_compare

    scenarios = (OBSTACLE_SCENARIO, OPEN_SCENARIO)
    ov = {s: tuple(overrides.get(s, ())) for s in scenarios}
    plan = CentrePlan(
        out=out,
        main={s: _centres(s, ov[s], None) for s in scenarios},
        centres={r: {s: _centres(s, ov[s], CENTRE_VALUE[r]) for s in scenarios} for r in READINGS},
        overrides={
            r: {s: (*ov[s], f"allocation.centre={CENTRE_VALUE[r]}") for s in scenarios}
            for r in READINGS
        },
    )
    for r in READINGS:
        mc = [m for m in MC_METHODS if plan.extra(r, OBSTACLE_SCENARIO, m)]
        if mc:
            plan.experiments[r] = prepare_compare(
                OBSTACLE_SCENARIO,
                out=out / r / "montecarlo",
                methods=mc,
                trials=trials,
                seed=seed,
                overrides=list(plan.overrides[r][OBSTACLE_SCENARIO]),
            )
        plan.singles[r] = [
            (OPEN_SCENARIO, m) for m in MC_METHODS if plan.extra(r, OPEN_SCENARIO, m)
        ]
    return plan


def run_centre_singles(plan: CentrePlan, *, seed: int, executor: Any, log: Log) -> dict:
    """Run (or reuse) the extra single runs; ``{reading: {(scenario, method): SingleRun}}``."""
    from dpafsa.experiments.reproduce.runs import run_singles

    return {
        r: run_singles(
            specs,
            out=plan.out / r,
            seed=seed,
            overrides=plan.overrides[r],
            executor=executor,
            log=log,
        )
        for r, specs in plan.singles.items()
        if specs
    }


@dataclass(frozen=True)
class CentreStudy:
    """Both readings' numbers: means, paired comparisons, claims and what differs."""

    trials: int
    main: dict[str, dict[str, str]]
    centres: dict[str, dict[str, dict[str, str]]]
    #: reading -> method -> metric -> mean over the Monte Carlo trials (None: undefined)
    means: dict[str, dict[str, dict[str, float | None]]]
    #: reading -> metric -> paired comparison dpaf-sa vs hungarian-dp (stats.paired_comparison)
    paired: dict[str, dict[str, dict]]
    #: reading -> method -> T_Conv of the obstacle-free single run [s] (None: never)
    open_t_conv: dict[str, dict[str, float | None]]
    claims: dict[str, list[ClaimResult]]
    #: method -> trials of paper-obstacles whose METRICS differ between the readings
    trials_differing: dict[str, int]

    @property
    def main_reading(self) -> str | None:
        """The reading the report's other sections use (None: neither, e.g. all on the leader)."""
        return next((r for r in READINGS if self.centres[r] == self.main), None)

    @property
    def verdicts_differ(self) -> list[str]:
        """Claim ids whose verdict differs between the readings."""
        a, b = ({c.id: c.verdict for c in self.claims[r]} for r in READINGS)
        return [k for k in a if a[k] != b.get(k)]

    @property
    def identical(self) -> bool:
        """True when every number of the section is the same under both readings."""
        return (
            not any(self.trials_differing.values())
            and self.open_t_conv["A"] == self.open_t_conv["B"]
        )

    def to_dict(self) -> dict:
        return {
            "trials": self.trials,
            "main_reading": self.main_reading,
            "centres": self.centres,
            "means": self.means,
            "paired": {
                r: {k: {c: v for c, v in p.items() if c != "notes"} for k, p in per.items()}
                for r, per in self.paired.items()
            },
            "open_t_conv_s": self.open_t_conv,
            "claims": {r: [c.to_dict() for c in cs] for r, cs in self.claims.items()},
            "trials_differing": self.trials_differing,
            "verdicts_differ": self.verdicts_differ,
            "identical": self.identical,
        }


def finish_centre_study(
    plan: CentrePlan,
    *,
    main_exp: Any,
    main_singles: Mapping[tuple[str, str], Any],
    extra_singles: Mapping[str, Mapping[tuple[str, str], Any]],
    paper: dict,
) -> CentreStudy:
    """Evaluate both readings from the finished trials and single runs (after they ran)."""
    from dpafsa.experiments.stats import describe, paired_comparison

    def values(r: str, m: str) -> dict[str, list]:
        exp = plan.experiments[r] if plan.extra(r, OBSTACLE_SCENARIO, m) else main_exp
        recs = list(exp.records(m))
        return {k: [rec["metrics"].get(k) for rec in recs] for k in METRICS}

    vals = {r: {m: values(r, m) for m in MC_METHODS} for r in READINGS}
    a, b = MC_METHODS
    paired = {
        r: {k: paired_comparison(vals[r][a][k], vals[r][b][k]) for k in METRICS} for r in READINGS
    }
    means = {
        r: {m: {k: describe(vals[r][m][k])["mean"] for k in METRICS} for m in MC_METHODS}
        for r in READINGS
    }

    def single(r: str, m: str):
        key = (OPEN_SCENARIO, m)
        return extra_singles[r][key] if plan.extra(r, OPEN_SCENARIO, m) else main_singles[key]

    open_t = {r: {m: single(r, m).metrics.get("t_conv_s") for m in MC_METHODS} for r in READINGS}
    t_end = float(single("A", a).trajectory.t[-1])
    claims = {
        r: evaluate_claims(paper, mc_paired=paired[r], open_t_conv=open_t[r], open_t_end_s=t_end)
        for r in READINGS
    }
    differing = {
        m: sum(
            1
            for k in range(main_exp.trials)
            if any(vals["A"][m][key][k] != vals["B"][m][key][k] for key in METRICS)
        )
        for m in MC_METHODS
    }
    return CentreStudy(
        trials=main_exp.trials,
        main=plan.main,
        centres=plan.centres,
        means=means,
        paired=paired,
        open_t_conv=open_t,
        claims=claims,
        trials_differing=differing,
    )


_LABELS = {**TABLE5_METRICS, "switches": "slot switches per run"}


def _statement(study: CentreStudy) -> str:
    a, b = MC_METHODS
    moved = [m for m in MC_METHODS if study.centres["A"][OBSTACLE_SCENARIO][m]
             != study.centres["B"][OBSTACLE_SCENARIO][m]]  # fmt: skip
    who = (
        ", ".join(
            f"{m} (A: {study.centres['A'][OBSTACLE_SCENARIO][m]}, "
            f"B: {study.centres['B'][OBSTACLE_SCENARIO][m]})"
            for m in moved
        )
        or "no method"
    )
    head = f"The readings differ for {who}. "
    if study.identical:
        return head + (
            f"**Nothing differs**: every one of the {study.trials} paired trials on "
            f"{OBSTACLE_SCENARIO} and the {OPEN_SCENARIO} single run give the same F_RMSE, "
            "D_Min, T_Conv and switches under both readings."
        )
    trials = "; ".join(f"{m}: {study.trials_differing[m]} of {study.trials} trials" for m in moved)
    open_same = study.open_t_conv["A"] == study.open_t_conv["B"]
    verdicts = study.verdicts_differ
    return head + (
        f"On {OBSTACLE_SCENARIO} the trials whose F_RMSE, D_Min, T_Conv or switches differ "
        f"between the readings: {trials}. The {OPEN_SCENARIO} single run's T_Conv is "
        + ("the same" if open_same else "different")
        + " under both. "
        + (
            "The claim verdicts differ for: " + ", ".join(verdicts) + "."
            if verdicts
            else "No claim verdict changes; the numbers are in the tables."
        )
        + f" ({a} vs {b}; relative differences as in the Claims section.)"
    )


def centre_section(study: CentreStudy):
    """The report section "Allocation reference: both readings"."""
    from dpafsa.viz.report import Section, Table

    a, b = MC_METHODS
    main = study.main_reading
    claim_rows = []
    by_id = {r: {c.id: c for c in study.claims[r]} for r in READINGS}
    for c in study.claims["A"]:
        cb = by_id["B"][c.id]
        claim_rows.append(
            (c.label, fmt_pct(c.paper_pct), fmt_pct(c.ours_pct), fmt_p(c.p_value), c.verdict,
             fmt_pct(cb.ours_pct), fmt_p(cb.p_value), cb.verdict)
        )  # fmt: skip
    claims = Table(
        title="The paper's claims under both readings",
        columns=("claim", "paper", "ours A", "p A", "verdict A", "ours B", "p B", "verdict B"),
        rows=tuple(claim_rows),
        note="Same rule as the Claims section; p: paired t-test over the Monte Carlo trials "
        "(none for the single-run convergence claim).",
    )
    mean_rows = [
        (
            _LABELS[k],
            *(fmt_num(study.means[r][m][k]) for r in READINGS for m in (a, b)),
            *(fmt_pct(study.paired[r][k].get("rel_diff_pct")) for r in READINGS),
        )
        for k in METRICS
    ]
    mean_rows.append(
        (
            f"T_Conv (s), {OPEN_SCENARIO} single run",
            *(fmt_num(study.open_t_conv[r][m]) for r in READINGS for m in (a, b)),
            "-",
            "-",
        )
    )
    means = Table(
        title=f"Means over {study.trials} paired trials on {OBSTACLE_SCENARIO}",
        columns=(
            "metric",
            f"{a} A",
            f"{b} A",
            f"{a} B",
            f"{b} B",
            "rel. diff A",
            "rel. diff B",
        ),  # fmt: skip
        rows=tuple(mean_rows),
        note=f"rel. diff: 100 (mean {a} - mean {b}) / |mean {b}| over the paired trials.",
    )
    centres = "; ".join(
        f"{r} ({READING_TITLE[r]}, `allocation.centre: {CENTRE_VALUE[r]}`): "
        + ", ".join(
            f"{PAPER_NAMES.get(m, m)} {study.centres[r][OBSTACLE_SCENARIO][m]}" for m in MC_METHODS
        )
        for r in READINGS
    )
    return Section(
        title="Allocation reference: both readings",
        anchor="centre",
        paragraphs=(
            "The paper builds Eq. 4's cost around the swarm centroid (the dynamic virtual "
            "centre, presented as part of DPAF-SA) and describes Hungarian-DP as pairing "
            "drones with slots by the shortest Euclidean distance; it does not say which "
            'reference the baselines use (docs/MODEL.md, "Which reference each method '
            'allocates against"). Readings: ' + centres + ".",
            (
                f"The other sections use reading {main} (what the scenario files say)."
                if main
                else "The other sections use neither reading (the scenario files set "
                "another reference)."
            )
            + " Only the runs whose reference differs under the other reading were run "
            f"again (folder `{FOLDER}/`); the rest is shared.",
            _statement(study),
        ),
        tables=(claims, means),
    )
