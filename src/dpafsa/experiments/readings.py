"""Which reading of the paper reproduces it: a calibration per reading, then the claims.

The paper leaves open choices that change what its numbers mean (docs/MODEL.md
sec. 18): what the virtual centre moves, the topology and gain structure, the
saturation, the allocation reference of the baselines, the course of the Monte
Carlo trials.  A :class:`Reading` is one such choice, written as scenario
overrides (and, where the choice has a continuous degree, extra searched
parameters).  For each reading :func:`run_reading`

1. **searches both fits at once**: one ``dpafsa calibrate`` study of the continuous
   parameters the paper leaves open (:data:`SPACE`) with two objectives (Optuna's
   multi-objective TPE), the distance of DPAF-SA's means to the paper's DPAF-SA numbers
   (the obstacle-free T_Conv of the Fig. 6 text, 17 s, and Table 5's F_RMSE, D_Min and
   T_Conv) and that of Hungarian-DP's to the paper's Hungarian-DP numbers (22.5 s;
   1.492 m, 2.268 m, 37.75 s), each number with a tolerance of :data:`TOLERANCE` of
   it.  Both methods fly every evaluation on the same trials, so every configuration
   is a paired comparison on both scenarios, and the paper's claims are checked at
   every configuration, not only at the best;
2. **takes each fit** as the evaluation closest to that method's numbers
   (:func:`~dpafsa.experiments.calibration.fit.ranked_by_method`): the DPAF-SA fit and,
   the other way round, the Hungarian-DP fit, from the same evaluations;
3. **at each best configuration** runs the methods the paper compares (DPAF-SA,
   Hungarian-DP, static) on both scenarios, and at the DPAF-SA fit MILP on the
   obstacle-free run (the only one the paper reports it on; :data:`MILP_TRIALS`
   trials, a MILP run takes 10-40 s here), and checks the three headline claims with
   the rule of :data:`dpafsa.experiments.reproduce.claims.CLAIM_RULE`.

The obstacle-free convergence claim is checked on the Monte Carlo means of
paper-open (paired t-test over the trials), not on the nominal single run as in
the main report: the fit is over randomised starts, so the claim is too.

Every number a reading reports at a fitted configuration is a **fit** to the
paper's numbers, not a prediction: the scenario files' defaults are not changed
by it.  The paper's values are read from ``dpafsa/data/paper_results.json``.

Nothing here prints; results are :class:`ReadingOutcome` objects.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dpafsa.experiments.calibration.fit import (
    CalibrationResult,
    Evaluation,
    ranked_by_method,
    search_overrides,
)
from dpafsa.experiments.calibration.search import run_calibration
from dpafsa.experiments.executors import Executor
from dpafsa.experiments.montecarlo import Progress, run_compare
from dpafsa.experiments.reproduce.claims import ClaimResult, load_paper_results, mc_claim
from dpafsa.scenario.calibration import CalibrationSpace, CalibrationTargets, Parameter, Target

__all__ = [
    "MILP_TRIALS",
    "OPEN",
    "READINGS",
    "SPACE",
    "TOLERANCE",
    "Reading",
    "ReadingOutcome",
    "check_readings",
    "claims_at",
    "fit_targets",
    "run_reading",
    "study_space",
]

#: The obstacle-free scenario of every reading (Fig. 6).
OPEN = "paper-open"
#: Each target's tolerance, as a share of the paper's value (the goal: within 10 %).
TOLERANCE = 0.10
#: Trials of the MILP baseline at a fitted configuration (a MILP run takes seconds).
MILP_TRIALS = 5
#: The paper's methods in a reading's fits: the fitted one and its paired rival.
FIT_METHODS = ("dpaf-sa", "hungarian-dp")


def _p(path: str, low: float, high: float, scale: str = "log") -> Parameter:
    return Parameter(path=path, low=low, high=high, scale=scale)


#: The continuous values the paper leaves open (MODEL.md sec. 10), searched for every
#: reading; ranges: about a decade around our defaults, inside what the schema accepts.
SPACE: tuple[Parameter, ...] = (
    _p("control.k_u1", 0.05, 5.0),
    _p("control.k_u2", 0.1, 10.0),
    _p("control.k_u3", 0.1, 30.0),
    _p("field.cotangent.k", 0.5, 50.0),
    _p("field.influence_uav_m", 2.0, 20.0, "linear"),
    _p("field.influence_obs_m", 5.0, 30.0, "linear"),
    _p("vehicles.v_max_mps", 4.0, 15.0, "linear"),
    _p("vehicles.a_max_mps2", 1.0, 10.0, "linear"),
    _p("allocation.period_s", 0.1, 2.0),
    _p("metrics.eps_m", 0.5, 2.0, "linear"),
)


@dataclass(frozen=True)
class Reading:
    """One reading of the paper: scenario overrides, its course and extra searched values.

    ``overrides`` apply to both scenarios of the study; ``obstacles`` is the built-in
    scenario of the Monte Carlo course (Table 5); ``extra`` are searched beside
    :data:`SPACE`, as ``(path, low, high, scale)`` (checked when the reading runs);
    ``model`` names the docs/MODEL.md section that quotes the paper.
    """

    name: str
    title: str
    overrides: tuple[str, ...] = ()
    obstacles: str = "paper-obstacles"
    extra: tuple[tuple[str, float, float, str], ...] = ()
    model: str = "docs/MODEL.md sec. 18"
    #: the trial metric the paper's "T_Conv" is read as: ``t_conv_s`` (first time E(t) <=
    #: eps, ours) or ``t_settle_s`` (from when E stays <= eps to the end)
    time_metric: str = "t_conv_s"


#: The readings of the study, in report order (docs/MODEL.md sec. 18 quotes the paper for
#: and against each one).  ``as-built`` is what the scenario files say.
READINGS: dict[str, Reading] = {
    r.name: r
    for r in (
        Reading("as-built", "the scenario files: Eq. 9 chain, saturated pull, law on the "
                "leader, per-method allocation reference, Fig. 7's course"),
        Reading("all-pinned", "every slot pinned to the virtual leader (not Eq. 9's chain)",
                ("topology.kind=all-pinned",)),
        Reading("literal-eq8", "Eq. 8 literally: no saturation of the consensus pull, only "
                "|u| <= a_max", ("control.saturate_consensus=false",)),
        Reading("centroid-for-all", "every method allocates around the swarm centroid "
                "(reading A of sec. 17)", ("allocation.centre=centroid",)),
        Reading("leader-gain", "the leader term of Eq. 8 with its own gain k_u0",
                extra=(("control.k_u0", 0.05, 5.0, "log"),)),
        Reading("virtual-centre", "DPAF-SA's law tracks a centre between the leader and the "
                "swarm centroid; metrics against the leader",
                extra=(("control.virtual_centre_weight", 0.0, 0.95, "linear"),)),
        Reading("virtual-centre-measured", "as virtual-centre, with the metrics measured "
                "against the tracked centre", ("metrics.reference=tracked",),
                extra=(("control.virtual_centre_weight", 0.0, 0.95, "linear"),)),
        Reading("short-course", "Table 5's trials on a shorter course (one obstacle cluster, "
                "60 s) that converges within Table 5's times", obstacles="paper-obstacles-short"),
        Reading("settling-time", "the paper's T_Conv read as the settling time (E(t) stays "
                "within eps from then on), on both runs and in the convergence claim",
                time_metric="t_settle_s"),
        Reading("pinned-short-settling", "the three that move T_Conv most, together: every "
                "slot pinned, the shorter course, T_Conv read as the settling time",
                ("topology.kind=all-pinned",), obstacles="paper-obstacles-short",
                time_metric="t_settle_s"),
    )
}  # fmt: skip


def check_readings(names: str | Sequence[str] | None) -> tuple[str, ...]:
    """Reading names (comma-separated or a list; None: all), checked; ValueError naming them."""
    if names is None:
        return tuple(READINGS)
    items = [s.strip() for s in names.split(",")] if isinstance(names, str) else list(names)
    items = [s for s in items if s]
    bad = [s for s in items if s not in READINGS]
    if bad or not items:
        raise ValueError(
            f"--readings: unknown reading {', '.join(map(repr, bad)) or '(none given)'}; "
            f"allowed: {', '.join(READINGS)}"
        )
    return tuple(dict.fromkeys(items))


def study_space(reading: Reading) -> CalibrationSpace:
    """:data:`SPACE` plus the reading's own searched values."""
    return CalibrationSpace(parameters=[*SPACE, *(_p(*e) for e in reading.extra)])


def fit_targets(
    paper: dict, fitted: str, rival: str | None, time_metric: str = "t_conv_s"
) -> CalibrationTargets:
    """The paper's numbers of ``fitted`` (weight 1) and, if given, of ``rival`` (weight 0).

    Obstacle-free T_Conv on :data:`OPEN`; Table 5 F_RMSE, D_Min, T_Conv on the reading's
    Monte Carlo course (the calibration's main scenario); tolerance :data:`TOLERANCE`
    of each value.  The paper's T_Conv values are matched against ``time_metric``.
    """
    table5 = paper["monte_carlo"]["table5"]
    open_t = paper["obstacle_free"]["t_conv_s"]
    targets = []
    for method, weight in ((fitted, 1.0), *(((rival, 0.0),) if rival else ())):
        value = float(open_t[method])
        targets.append(
            Target(metric=time_metric, method=method, value=value, tolerance=TOLERANCE * value,
                   weight=weight, scenario=OPEN)
        )  # fmt: skip
        for metric in ("f_rmse_m", "d_min_m", "t_conv_s"):
            value = float(table5[method][metric]["mean"])
            ours = time_metric if metric == "t_conv_s" else metric
            targets.append(
                Target(metric=ours, method=method, value=value, tolerance=TOLERANCE * value,
                       weight=weight)
            )  # fmt: skip
    return CalibrationTargets(targets=targets)


# ----------------------------------------------------------------------------- claims
def _paired(summary: dict, metric: str, a: str, b: str) -> dict | None:
    for row in summary.get("paired", []):
        if row["metric"] == metric and row["method_a"] == a and row["method_b"] == b:
            return row
    return None


def _reduction(paired: dict | None) -> dict | None:
    """A paired (a - b) comparison as the relative reduction (b - a) / b (the T_Conv claim)."""
    if paired is None:
        return None
    out = dict(paired)
    for key in ("mean_diff", "rel_diff_pct", "t_statistic", "cohen_dz"):
        if out.get(key) is not None:
            out[key] = -out[key]
    lo, hi = paired.get("ci95_low"), paired.get("ci95_high")
    out["ci95_low"] = None if hi is None else -hi
    out["ci95_high"] = None if lo is None else -lo
    return out


def claims_at(
    paper: dict, obstacles_summary: dict, open_summary: dict, time_metric: str = "t_conv_s"
) -> list[ClaimResult]:
    """The three headline claims from the summaries of one configuration's two compares.

    F_RMSE and D_Min: the paired DPAF-SA vs Hungarian-DP comparison on the Monte Carlo
    course; convergence: the same on paper-open's ``time_metric``, as a reduction.
    """
    a, b = FIT_METHODS
    out = []
    for claim in paper["claims"]:
        if not claim.get("headline", True):
            continue
        if claim["experiment"] == "monte_carlo":
            out.append(mc_claim(claim, _paired(obstacles_summary, claim["metric"], a, b)))
        else:
            metric = time_metric if claim["metric"] == "t_conv_s" else claim["metric"]
            out.append(mc_claim(claim, _reduction(_paired(open_summary, metric, a, b))))
    return out


def size_reproduces(claim: ClaimResult) -> bool:
    """The claim reproduces (sign and test) *and* the paper's percentage lies in our 95 %
    interval of the relative difference: the size agrees, not only the direction."""
    if claim.verdict != "reproduces" or claim.ci_pct is None:
        return False
    lo, hi = claim.ci_pct
    return lo <= claim.paper_pct <= hi


def _summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text(encoding="utf-8"))


def evaluation_claims(paper: dict, ev: Evaluation, time_metric: str = "t_conv_s") -> list:
    """The claims at one evaluation of a DPAF-SA fit (both methods ran in it)."""
    obstacles = next(p for p in ev.folder.iterdir() if p.is_dir() and p.name != OPEN)
    return claims_at(paper, _summary(obstacles), _summary(ev.folder / OPEN), time_metric)


# ----------------------------------------------------------------------------- one reading
@dataclass
class ReadingOutcome:
    """A reading's fits, its numbers at the fitted configurations and the claims there.

    ``at_fit`` / ``at_reverse``: scenario name -> compare summary (summary.json) of all
    the paper's methods at the best DPAF-SA fit / the best Hungarian-DP fit;
    ``claims``: the headline claims at the DPAF-SA fit; ``claims_reverse`` at the
    Hungarian-DP fit; ``eval_claims``: eval number -> verdicts at every DPAF-SA-fit
    evaluation, ``eval_sizes``: whether each also reproduces in size
    (:func:`size_reproduces`); ``best_all_reproduce`` / ``best_all_in_size``: the closest
    evaluation where all three claims reproduce / reproduce in size (None: none does).
    """

    reading: Reading
    fit: CalibrationResult
    reverse: CalibrationResult
    at_fit: dict[str, dict]
    at_reverse: dict[str, dict]
    claims: list[ClaimResult]
    claims_reverse: list[ClaimResult]
    eval_claims: dict[int, list[str]] = field(default_factory=dict)
    best_all_reproduce: Evaluation | None = None
    eval_sizes: dict[int, list[bool]] = field(default_factory=dict)
    best_all_in_size: Evaluation | None = None

    def to_dict(self) -> dict[str, Any]:
        def fit_doc(res: CalibrationResult) -> dict:
            return {
                "status": res.status,
                "eval": res.best.number,
                "distance": res.best.distance,
                "params": res.best.params,
                "n_evals": len(res.evaluations),
                "targets": {
                    f.target.label: {"measured": f.measured, "value": f.target.value, "z": f.z}
                    for f in res.best.fits
                },
            }

        best = self.best_all_reproduce
        best_size = self.best_all_in_size
        return {
            "name": self.reading.name,
            "title": self.reading.title,
            "overrides": list(self.reading.overrides),
            "obstacles": self.reading.obstacles,
            "fit_dpaf_sa": fit_doc(self.fit),
            "fit_hungarian_dp": fit_doc(self.reverse),
            "claims_at_fit": [c.to_dict() for c in self.claims],
            "claims_at_reverse_fit": [c.to_dict() for c in self.claims_reverse],
            "evals_where_all_claims_reproduce": sorted(
                n for n, v in self.eval_claims.items() if v and all(x == "reproduces" for x in v)
            ),
            "closest_with_all_claims": None
            if best is None
            else {"eval": best.number, "distance": best.distance, "params": best.params},
            "claims_in_size_at_fit": [size_reproduces(c) for c in self.claims],
            "evals_where_all_claims_reproduce_in_size": sorted(
                n for n, v in self.eval_sizes.items() if v and all(v)
            ),
            "closest_with_all_claims_in_size": None
            if best_size is None
            else {
                "eval": best_size.number,
                "distance": best_size.distance,
                "params": best_size.params,
            },
        }


def _at(
    out: Path,
    scenarios: Sequence[str],
    overrides: Sequence[str],
    *,
    trials: int,
    milp_trials: int,
    seed: int,
    executor: Executor,
    progress: Progress | None,
) -> dict[str, dict]:
    """The paper's methods on each scenario at fixed overrides; MILP on :data:`OPEN` only.

    The paper reports MILP only for the obstacle-free run ("did not fully converge by
    t = 35 s"); it runs ``milp_trials`` trials (0: not run), a MILP run takes seconds.
    """
    res = {}
    for sc in scenarios:
        main = run_compare(
            sc, out=out / sc, methods=("dpaf-sa", "hungarian-dp", "static"), trials=trials,
            seed=seed, overrides=overrides, executor=executor, progress=progress, figures=False,
        )  # fmt: skip
        summary = dict(main.summary)
        if sc == OPEN and milp_trials > 0:
            milp = run_compare(
                sc, out=out / f"{sc}-milp", methods=("milp",), trials=milp_trials, seed=seed,
                overrides=overrides, executor=executor, progress=progress, figures=False,
            )  # fmt: skip
            summary["per_method"] = {**main.summary["per_method"], **milp.summary["per_method"]}
        res[sc] = summary
    return res


def run_reading(
    reading: Reading,
    out: str | Path,
    *,
    evals: int,
    trials: int,
    seed: int = 0,
    startup: int = 10,
    milp_trials: int = MILP_TRIALS,
    executor: Executor | None = None,
    overrides: Sequence[str] = (),
    progress: Progress | None = None,
    log: Callable[[str], None] | None = None,
) -> ReadingOutcome:
    """Fit one reading both ways and check the claims (module docstring); resumable.

    ``out`` holds ``search/`` (the calibration folder of both fits), ``at-fit/`` and
    ``at-reverse-fit/`` (compares of every paper method at each fit).
    ``overrides`` are added to the reading's own (e.g. short runs for tests).
    """
    from dpafsa.experiments.executors import SerialExecutor

    out = Path(out)
    ex = executor or SerialExecutor()
    paper = load_paper_results()
    space = study_space(reading)
    fixed = [*reading.overrides, *overrides]
    say = log or (lambda _line: None)

    tm = reading.time_metric
    search = run_calibration(
        reading.obstacles, space=space, targets=fit_targets(paper, *FIT_METHODS, tm),
        out=out / "search", evals=evals, trials=trials, seed=seed, startup=startup,
        overrides=fixed, executor=ex, progress=progress, figures=True, objectives=FIT_METHODS,
    )  # fmt: skip
    fit = search
    say(f"{reading.name}: DPAF-SA fit distance {fit.best.distance:.3g} (eval {fit.best.number})")
    reverse = ranked_by_method(search, FIT_METHODS[1])
    say(f"{reading.name}: Hungarian-DP fit distance {reverse.best.distance:.3g} "
        f"(eval {reverse.best.number})")  # fmt: skip
    scenarios = (reading.obstacles, OPEN)
    at_fit = _at(out / "at-fit", scenarios, [*fixed, *search_overrides(space, fit.best.params)],
                 trials=trials, milp_trials=milp_trials, seed=seed, executor=ex,
                 progress=progress)  # fmt: skip
    at_rev = _at(out / "at-reverse-fit", scenarios,
                 [*fixed, *search_overrides(space, reverse.best.params)],
                 trials=trials, milp_trials=0, seed=seed, executor=ex,
                 progress=progress)  # fmt: skip
    eval_claims, eval_sizes = {}, {}
    best_all = best_size = None
    for ev in fit.evaluations:
        claims = evaluation_claims(paper, ev, reading.time_metric)
        verdicts = [c.verdict for c in claims]
        eval_claims[ev.number] = verdicts
        eval_sizes[ev.number] = [size_reproduces(c) for c in claims]
        if all(v == "reproduces" for v in verdicts) and (
            best_all is None or ev.distance < best_all.distance
        ):
            best_all = ev
        if all(eval_sizes[ev.number]) and (best_size is None or ev.distance < best_size.distance):
            best_size = ev
    return ReadingOutcome(
        reading,
        fit,
        reverse,
        at_fit,
        at_rev,
        claims_at(paper, at_fit[reading.obstacles], at_fit[OPEN], reading.time_metric),
        claims_at(paper, at_rev[reading.obstacles], at_rev[OPEN], reading.time_metric),
        eval_claims,
        best_all,
        eval_sizes,
        best_size,
    )
