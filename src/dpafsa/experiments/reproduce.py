"""``dpafsa reproduce``: the paper's Sec. 4.1 experiments, compared with its numbers, as a report.

Steps (all under ``out_dir``)::

    runs/paper-open-<method>/       single runs, obstacle-free (paper Fig. 6):
                                    milp, hungarian-dp, dpaf-sa and static (SPA)
    runs/paper-obstacles-<method>/  single runs, obstacle-rich (Fig. 7): hungarian-dp, dpaf-sa
    montecarlo/                     paired Monte Carlo compare on paper-obstacles, dpaf-sa vs
                                    hungarian-dp (Fig. 8, Table 5), by
                                    :mod:`dpafsa.experiments.montecarlo`
    traps/apf-trap/, traps/apf-cup/ paired Monte Carlo compares of dpaf-sa, hungarian-dp and
                                    static in the potential-field traps (not in the paper: where
                                    DPAF-SA's escape makes the difference)
    figures/                        overlays of E(t) of the single runs
    reproduce.json                  claims, tables and timings as data
    report.md, report.html          written last (:mod:`dpafsa.viz.report`)

Resumable: a run folder whose ``scenario.yaml`` and dpafsa version match is
reused, and the Monte Carlo engine resumes its own folder.  The report files
of an earlier invocation are deleted before anything runs and the new ones
are written atomically at the very end, so an interrupted reproduce never
leaves a report that looks complete.

The paper's numbers come from ``dpafsa/data/paper_results.json`` (typed in
from the paper, MODEL.md sec. 11); they are only compared against, never
used to produce ours.  Every claim verdict is computed from our numbers by
the rule :data:`CLAIM_RULE`.
"""

from __future__ import annotations

import json
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from dpafsa import __version__

#: Scenario and methods of each single-run experiment (paper Fig. 6 and Fig. 7).
OPEN_SCENARIO = "paper-open"
OBSTACLE_SCENARIO = "paper-obstacles"
OPEN_METHODS = ("milp", "hungarian-dp", "dpaf-sa", "static")
OBSTACLE_METHODS = ("hungarian-dp", "dpaf-sa")
#: Methods of the Monte Carlo compare; the first is ``a`` in the paired differences ``a - b``.
MC_METHODS = ("dpaf-sa", "hungarian-dp")
#: not in the paper: the potential-field traps where DPAF-SA's escape is what differs
TRAP_SCENARIOS = ("apf-trap", "apf-cup")
TRAP_METHODS = ("dpaf-sa", "hungarian-dp", "static")
#: Names the paper uses for our method presets.
PAPER_NAMES = {
    "dpaf-sa": "DPAF-SA (APS)",
    "hungarian-dp": "Hungarian-DP (HD)",
    "milp": "MILP (ref. [18])",
    "static": "SPA (static allocation)",
}
#: The metrics of Table 5: summary key -> label.
TABLE5_METRICS = {"f_rmse_m": "F_RMSE (m)", "d_min_m": "D_Min (m)", "t_conv_s": "T_Conv (s)"}
DEFAULT_TRIALS = 30
#: ``--quick``: short runs and few trials (for tests; the numbers mean little).
QUICK_TRIALS = 3
QUICK_OVERRIDES = {
    OPEN_SCENARIO: ("sim.t_end_s=4",),
    OBSTACLE_SCENARIO: ("sim.t_end_s=4",),
    **{name: ("sim.t_end_s=4",) for name in TRAP_SCENARIOS},
}
#: Animation frames per interactive replay (normal, quick).
REPLAY_FRAMES = (150, 40)
ALPHA = 0.05
CLAIM_RULE = (
    "A claim **reproduces** when our relative difference has the same sign as the paper's and, "
    "for a Monte Carlo metric, the paired t-test over the trials (DPAF-SA vs Hungarian-DP, same "
    f"trial seeds) gives p < {ALPHA}. A single-run claim (obstacle-free convergence) has no "
    "test: it reproduces when the sign agrees. **Inconclusive** when our number is undefined "
    "(e.g. a method never converged). The size of the difference is reported, not judged."
)

Log = Callable[[str], None]


class ReproduceError(ValueError):
    """The output folder cannot be used (message is one line)."""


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


def _mc_claim(claim: dict, paired: dict | None) -> ClaimResult:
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
            out.append(_mc_claim(claim, mc_paired.get(claim["metric"])))
        elif claim["experiment"] == "obstacle_free":
            out.append(_convergence_claim(claim, open_t_conv, open_t_end_s))
        else:  # pragma: no cover - the data file is ours
            raise ValueError(f"paper_results.json: claim {claim['id']}: unknown experiment")
    return out


# ----------------------------------------------------------------------------- open defaults
_KEY_LINE = re.compile(r"^(?P<indent> *)(?P<key>[A-Za-z_][A-Za-z0-9_]*):(?P<rest>.*)$")
_COMMENT_LINE = re.compile(r"^(?P<indent> *)#\s?(?P<text>.*)$")
_SECTION_NOTE = re.compile(r"^(?P<key>[a-z_]+)(?: \([^)]*\))?:\s")
_OPEN_MARKERS = ("not in the paper", "our default", "our layout", "our choice")


def _inline_comment(rest: str) -> tuple[str, str]:
    m = re.search(r"\s#\s?(.*)$", rest)
    if m is None:
        return rest.strip(), ""
    return rest[: m.start()].strip(), m.group(1).strip()


def scan_yaml_comments(text: str) -> tuple[dict[str, str], dict[str, str]]:
    """The comments of a scenario file, by dotted key (line scan; no YAML parsing).

    Returns
    -------
    notes : dotted key -> its inline comment, or else the comment block right above it.
    section_notes : top-level section -> a free-standing comment block that
        starts ``# <section>: ...`` (used for sections the file leaves out, e.g.
        ``control``).
    """
    notes: dict[str, str] = {}
    section_notes: dict[str, str] = {}
    stack: list[tuple[int, str]] = []
    pending: list[str] = []

    def flush_pending() -> None:
        if pending:
            m = _SECTION_NOTE.match(pending[0])
            if m:
                section_notes.setdefault(m.group("key"), " ".join(pending))
        pending.clear()

    for line in text.splitlines():
        if not line.strip():
            flush_pending()
            continue
        c = _COMMENT_LINE.match(line)
        if c:
            pending.append(c.group("text").strip())
            continue
        k = _KEY_LINE.match(line)
        if not k:
            pending.clear()
            continue
        indent = len(k.group("indent"))
        while stack and stack[-1][0] >= indent:
            stack.pop()
        stack.append((indent, k.group("key")))
        path = ".".join(s[1] for s in stack)
        _, comment = _inline_comment(k.group("rest"))
        note = comment or " ".join(pending)
        if note:
            notes[path] = note
        pending.clear()
    flush_pending()
    return notes, section_notes


def _leaves(value: Any, prefix: str = "") -> list[tuple[str, Any]]:
    if isinstance(value, dict):
        out = []
        for k, v in value.items():
            out += _leaves(v, f"{prefix}.{k}" if prefix else str(k))
        return out
    return [(prefix, value)]


def _is_open(note: str) -> bool:
    low = note.lower()
    return any(m in low for m in _OPEN_MARKERS)


def _schema_descriptions(model: Any, prefix: str = "") -> dict[str, str]:
    """Dotted key -> pydantic field description, for every nested field."""
    out: dict[str, str] = {}
    for name, f in type(model).model_fields.items():
        path = f"{prefix}.{name}" if prefix else name
        if f.description:
            out[path] = f.description
        sub = getattr(model, name, None)
        if hasattr(type(sub), "model_fields"):
            out.update(_schema_descriptions(sub, path))
    return out


@dataclass(frozen=True)
class OpenDefault:
    """A value the paper does not give: dotted key, our value, and the comment explaining it."""

    key: str
    value: Any
    note: str
    source: str
    file_value: Any = None
    overridden: bool = False


def open_defaults(
    cfg: Any, text: str, *, other_texts: Sequence[str] = (), file_cfg: Any = None
) -> list[OpenDefault]:
    """Every value of the resolved scenario ``cfg`` that the paper leaves open.

    A leaf key is listed when its comment in the built-in file ``text``, a
    comment of an enclosing key, the file's free-standing ``# <section>:``
    note, the schema's field description, or (for keys the file leaves out)
    the comment of the same key in one of ``other_texts`` marks it as ours
    ("not in the paper", "our default", ...).  ``file_cfg``: the scenario
    without command-line overrides, to flag overridden values.
    """
    notes, section_notes = scan_yaml_comments(text)
    others = [scan_yaml_comments(t) for t in other_texts]
    schema = _schema_descriptions(cfg)
    data = cfg.model_dump(mode="json")
    file_data = dict(_leaves(file_cfg.model_dump(mode="json"))) if file_cfg is not None else {}
    out = []
    random_off = not data.get("obstacles", {}).get("random", {}).get("count")
    for key, value in _leaves(data):
        if random_off and key.startswith("obstacles.random."):
            continue  # no random obstacle field in this scenario: nothing of it is in force
        parts = key.split(".")
        chain = [
            (".".join(parts[:i]), notes.get(".".join(parts[:i]), ""))
            for i in range(len(parts), 0, -1)
        ]
        own = next((n for _, n in chain if n), "")
        inherited = " ".join(n for _, n in chain if n)
        source = "scenario file"
        if not own and parts[0] in section_notes:
            own = inherited = section_notes[parts[0]]
            source = f"scenario file, '# {parts[0]}:' note"
        if not own:
            for o_notes, o_sections in others:
                cand = o_notes.get(key) or o_sections.get(parts[0], "")
                if cand and parts[0] not in {p.split(".")[0] for p in notes}:
                    own = inherited = cand
                    source = "other built-in scenario (same section)"
                    break
        desc = schema.get(key, "")
        if not _is_open(inherited) and _is_open(desc):
            own = own or desc
            inherited, source = desc, "schema field description"
        if not _is_open(inherited):
            continue
        fv = file_data.get(key, value)
        out.append(
            OpenDefault(
                key,
                value,
                own,
                source,
                file_value=fv,
                overridden=file_cfg is not None and fv != value,
            )
        )
    return out


# ----------------------------------------------------------------------------- single runs
@dataclass(frozen=True)
class SingleRunTask:
    """One single run (picklable): the resolved scenario text (method, seed set; trial null)."""

    scenario_yaml: str
    method: str


def run_single(task: SingleRunTask) -> dict:
    """Run one nominal (non-randomised) run; return its metrics, trajectory and obstacles."""
    from dpafsa.experiments.runner import run_config
    from dpafsa.scenario import validate_scenario
    from dpafsa.scenario.io import parse_yaml

    cfg = validate_scenario(
        parse_yaml(task.scenario_yaml, source="scenario.yaml"), source="scenario.yaml"
    )
    outcome = run_config(cfg)
    return {
        "metrics": outcome.metrics_document(),
        "trajectory": outcome.result.trajectory,
        "obstacles": outcome.problem.obstacles,
        "eps_m": outcome.problem.eps_m,
    }


@dataclass(frozen=True)
class SingleRun:
    """A finished single run as the report uses it."""

    scenario: str
    method: str
    folder: Path
    doc: dict
    trajectory: Any
    obstacles: Any
    eps_m: float
    reused: bool
    axis_settle_s: tuple[float | None, float | None] = (None, None)

    @property
    def metrics(self) -> dict:
        return self.doc["metrics"]


def axis_settle_times(traj: Any, eps_m: float) -> tuple[float | None, float | None]:
    """Per-axis settle times: from when on every UAV's |x| (|y|) slot error stays <= eps [s].

    The paper reads the convergence of Fig. 6b,c / 7b,c off the x and y error
    curves; this is our closest definition (max over UAVs, T_Settle rule).
    """
    from dpafsa.metrics import convergence_times, formation_error_vectors

    err = np.abs(formation_error_vectors(traj))
    t = np.asarray(traj.t, dtype=float)
    out = []
    for k in (0, 1):
        with np.errstate(invalid="ignore"):
            worst = np.nanmax(np.where(np.isnan(err[:, :, k]), -np.inf, err[:, :, k]), axis=1)
        worst = np.where(np.isfinite(worst), worst, np.nan)
        out.append(convergence_times(t, worst, eps_m=eps_m)[1])
    return out[0], out[1]


def _resolved(name: str, method: str, seed: int, overrides: Sequence[str]):
    from dpafsa.scenario import dump_scenario, load_scenario

    cfg = load_scenario(
        name,
        overrides=[*overrides, f"run.method={method}", f"run.seed={int(seed)}", "run.trial=null"],
    )
    return cfg, dump_scenario(cfg)


def code_fingerprint() -> dict[str, str]:
    """The Monte Carlo engine's fingerprint of the numerical code (reuse only on a match)."""
    from dpafsa.experiments.montecarlo import code_fingerprint as fingerprint

    return fingerprint()


def _reusable(folder: Path, yaml_text: str) -> dict | None:
    try:
        if (folder / "scenario.yaml").read_text(encoding="utf-8") != yaml_text:
            return None
        doc = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if doc.get("version") != __version__ or not (folder / "trajectory.npz").is_file():
        return None
    if (doc.get("code") or {}).get("sha256") != code_fingerprint()["sha256"]:
        return None  # other numerical code or library versions: run again
    if not (folder / "figures" / "trajectories_3d.png").is_file():
        return None
    return doc


def run_singles(
    specs: Sequence[tuple[str, str]],
    *,
    out: Path,
    seed: int,
    overrides: dict[str, Sequence[str]],
    executor: Any,
    log: Log,
) -> dict[tuple[str, str], SingleRun]:
    """Run (or reuse) the single runs ``(scenario, method)`` into ``runs/<scenario>-<method>/``."""
    from dpafsa.experiments.run_folder import load_trajectory, write_run_folder
    from dpafsa.scenario import build_problem

    results: dict[tuple[str, str], SingleRun] = {}
    todo: list[tuple[tuple[str, str], SingleRunTask]] = []
    cfgs = {}
    for name, method in specs:
        cfg, text = _resolved(name, method, seed, overrides.get(name, ()))
        cfgs[(name, method)] = (cfg, text)
        folder = out / "runs" / f"{name}-{method}"
        doc = _reusable(folder, text)
        if doc is not None:
            problem = build_problem(cfg)
            traj = load_trajectory(folder / "trajectory.npz")
            results[(name, method)] = SingleRun(
                name,
                method,
                folder,
                doc,
                traj,
                problem.obstacles,
                problem.eps_m,
                True,
                axis_settle_times(traj, problem.eps_m),
            )
            log(f"reused {folder}")
        else:
            todo.append(((name, method), SingleRunTask(text, method)))
    for (name, method), res in executor.map_unordered(run_single, todo):
        cfg, text = cfgs[(name, method)]
        folder = out / "runs" / f"{name}-{method}"
        write_run_folder(
            folder,
            scenario_yaml=text,
            trajectory=res["trajectory"],
            metrics=res["metrics"],
            obstacles=res["obstacles"],
            extra={"code": code_fingerprint()},
            figures=True,
            overwrite=True,
            title=f"{name} - {PAPER_NAMES.get(method, method)}",
            eps_m=res["eps_m"],
        )
        m = res["metrics"]["metrics"]
        log(
            f"ran {name} / {method}: T_Conv {_num(m.get('t_conv_s'), 's')}, "
            f"F_RMSE {_num(m.get('f_rmse_m'), 'm')}, D_Min {_num(m.get('d_min_m'), 'm')}, "
            f"{res['metrics']['timing']['wall_time_s']:.1f} s"
        )
        results[(name, method)] = SingleRun(
            name,
            method,
            folder,
            res["metrics"],
            res["trajectory"],
            res["obstacles"],
            res["eps_m"],
            False,
            axis_settle_times(res["trajectory"], res["eps_m"]),
        )
    return {k: results[k] for k in specs}


# ----------------------------------------------------------------------------- formatting
def _num(v: float | None, unit: str = "", digits: int = 3) -> str:
    if v is None:
        return "-"
    return f"{v:.{digits}f}" + (f" {unit}" if unit else "")


def _pct(v: float | None) -> str:
    if v is None:
        return "-"
    if 0 < abs(v) < 0.05:  # do not print a real, tiny difference as "+0.0 %"
        return f"{v:+.1g} %"
    return f"{v:+.1f} %"


def _p(v: float | None) -> str:
    if v is None:
        return "-"
    return f"{v:.2g}" if v >= 1e-4 else f"{v:.1e}"


def _ci(lo: float | None, hi: float | None, digits: int = 3, unit: str = "") -> str:
    if lo is None or hi is None:
        return "-"
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]" + (f" {unit}" if unit else "")


def _rel(ours: float | None, paper: float | None) -> float | None:
    if ours is None or paper is None or paper == 0:
        return None
    return 100.0 * (ours - paper) / abs(paper)


# ----------------------------------------------------------------------------- report content
@dataclass
class _Context:
    out: Path
    paper: dict
    trials: int
    seed: int
    quick: bool
    singles: dict[tuple[str, str], SingleRun]
    mc_summary: dict
    mc_folder: Path
    claims: list[ClaimResult]
    overrides: dict[str, Sequence[str]]
    timings: dict[str, float]
    executor_desc: str
    extra_figures: dict[str, Path] = field(default_factory=dict)
    traps: dict[str, tuple[Path, dict]] = field(default_factory=dict)  # name -> folder, summary

    @property
    def replay_frames(self) -> int:
        return REPLAY_FRAMES[1] if self.quick else REPLAY_FRAMES[0]


def claims_table(claims: Sequence[ClaimResult]):
    """The claim / paper value / our value / 95 % CI / p / verdict table."""
    from dpafsa.viz.report import Table

    rows, classes = [], []
    for c in claims:
        rows.append(
            (
                c.label + ("" if c.headline else " (not a headline claim)"),
                c.quantity,
                _pct(c.paper_pct),
                _pct(c.ours_pct),
                "-" if c.ci_pct is None else f"[{c.ci_pct[0]:+.1f}, {c.ci_pct[1]:+.1f}] %",
                _p(c.p_value),
                _p(c.wilcoxon_p),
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


def _table5(ctx: _Context):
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
                    _ci(*p["ci95"]),
                    f"{text[m][key]:.3f}",
                    _num(ours["mean"]),
                    _num(ours["std"]),
                    _ci(ours["ci95_low"], ours["ci95_high"]),
                    f"{ours['n']}"
                    + (f" ({ours['n_missing']} undefined)" if ours["n_missing"] else ""),
                    _pct(_rel(ours["mean"], p["mean"])),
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


def _paired_table(ctx: _Context):
    from dpafsa.viz.report import Table

    rows = []
    for p in ctx.mc_summary["paired"]:
        if p["metric"] not in TABLE5_METRICS and p["metric"] not in ("switches", "collisions"):
            continue
        rows.append(
            (
                TABLE5_METRICS.get(p["metric"], p["metric"]),
                f"{p['method_a']} - {p['method_b']}",
                str(p["n"]),
                _num(p.get("mean_diff")),
                _ci(p.get("ci95_low"), p.get("ci95_high")),
                _pct(p.get("rel_diff_pct")),
                _p(p.get("t_pvalue")),
                _p(p.get("wilcoxon_pvalue")),
                _num(p.get("cohen_dz"), digits=2),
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


def _single_table(ctx: _Context, scenario: str, methods: Sequence[str], paper_times: dict):
    from dpafsa.viz.report import Table

    rows = []
    for m in methods:
        r = ctx.singles[(scenario, m)]
        mm = r.metrics
        rows.append(
            (
                PAPER_NAMES.get(m, m),
                r.doc["status"],
                _num(mm.get("t_conv_s"), digits=2),
                _num(mm.get("t_settle_s"), digits=2),
                _num(r.axis_settle_s[0], digits=2),
                _num(r.axis_settle_s[1], digits=2),
                paper_times.get(m, "-"),
                _num(mm.get("f_rmse_m")),
                _num(mm.get("d_min_m")),
                str(mm.get("switches")),
                str(mm.get("collisions")),
                _num(r.doc["timing"]["wall_time_s"], digits=1),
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


def _defaults_section(ctx: _Context):
    from dpafsa.scenario import scenario_text
    from dpafsa.viz.report import Details, Section, Table, dumps_compact

    names = (OPEN_SCENARIO, OBSTACLE_SCENARIO)
    texts = {n: scenario_text(n) for n in names}
    per: dict[str, dict[str, OpenDefault]] = {}
    yamls = {}
    for n in names:
        method = "dpaf-sa"
        cfg, text = _resolved(n, method, ctx.seed, ctx.overrides.get(n, ()))
        file_cfg, _ = _resolved(n, method, ctx.seed, ())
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


def identical_outcomes(ctx: _Context) -> list[str]:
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
            + ", ".join(f"{m} {_num(v, digits=1)}" for m, v in sw.items())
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


def _summary_lines(ctx: _Context) -> tuple[str, ...]:
    out = []
    for c in ctx.claims:
        if not c.headline:
            continue
        ci = "" if c.ci_pct is None else f", 95% CI [{c.ci_pct[0]:+.1f}, {c.ci_pct[1]:+.1f}] %"
        p = "" if c.p_value is None else f", p = {_p(c.p_value)}"
        out.append(
            f"**{c.verdict.upper()}**: {c.label}: paper {_pct(c.paper_pct)}, ours "
            f"{_pct(c.ours_pct)}{ci}{p} ({c.reason})."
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


def _single_run_section(
    ctx: _Context,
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
        tables=(_single_table(ctx, scenario, methods, paper_times),),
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


def _trap_section(ctx: _Context):
    """Beyond the paper: the trap scenarios, where only DPAF-SA's escape gets the UAVs out."""
    from dpafsa.viz.report import FigureGrid, FigureRef, Section, Table

    rows = []
    for name, (_, summary) in ctx.traps.items():
        for m in TRAP_METHODS:
            st = summary["per_method"][m]["stats"]
            tc, fr = st["t_conv_s"], st["f_rmse_m"]
            rows.append(
                (
                    name,
                    m,
                    f"{tc['n']} of {ctx.trials}",
                    _num(tc["mean"]),
                    _ci(tc["ci95_low"], tc["ci95_high"]),
                    _num(fr["mean"]),
                    _num(st["d_min_m"]["mean"]),
                    _num(st["collisions"]["mean"]),
                )
            )
    figures = tuple(
        FigureGrid(
            columns=1,
            figures=(FigureRef(folder / "figures" / "boxplots.png", f"{name}: per-trial metrics"),),
        )
        for name, (folder, _) in ctx.traps.items()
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
            f"{ctx.trials} paired trials per method, root seed {ctx.seed}, folders "
            + ", ".join(f"`{f.relative_to(ctx.out).as_posix()}/`" for f, _ in ctx.traps.values())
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


def build_report_data(ctx: _Context):
    """Assemble the :class:`dpafsa.viz.report.ReportData` of a finished reproduce."""
    from dpafsa.viz.report import FigureGrid, FigureRef, ReportData, Section

    paper = ctx.paper
    conv = next(c for c in paper["claims"] if c["id"] == "convergence")
    mc_tconv = next((p for p in ctx.mc_summary["paired"] if p["metric"] == "t_conv_s"), None)
    mc_tconv_txt = (
        f"our Monte Carlo T_Conv difference is {_pct(mc_tconv.get('rel_diff_pct'))} "
        f"(p = {_p(mc_tconv.get('t_pvalue'))})"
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
        tables=(_table5(ctx), _paired_table(ctx)),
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
        "so all four are shown. Run folders: `runs/paper-open-<method>/`.",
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
            *((_trap_section(ctx),) if ctx.traps else ()),
            _defaults_section(ctx),
            run_sec,
        ),
    )


# ----------------------------------------------------------------------------- driver
@dataclass(frozen=True)
class ReproduceResult:
    """A finished reproduce: its folder, report paths, claim verdicts and step wall times [s]."""

    out: Path
    html_path: Path
    md_path: Path
    claims: tuple[ClaimResult, ...]
    timings_s: dict[str, float]
    singles_reused: int
    trials_ran: int
    trials_reused: int


def _logger(progress: bool | Log) -> Log:
    if callable(progress):
        return progress
    if progress:
        return lambda msg: print(f"[reproduce] {msg}", file=sys.stderr, flush=True)
    return lambda msg: None


def _mc_progress(log: Log) -> Callable[[int, int], None]:
    last = {"pct": -1}

    def cb(done: int, total: int) -> None:
        pct = int(100 * done / total) if total else 100
        if pct // 10 != last["pct"] // 10 or done == total:
            last["pct"] = pct
            log(f"monte carlo: {done}/{total} trials")

    return cb


def reproduce(
    out_dir: str | Path,
    *,
    trials: int | None = None,
    seed: int = 0,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool | Log = True,
    quick: bool = False,
) -> ReproduceResult:
    """Run the paper's experiments and write ``report.html`` / ``report.md`` into ``out_dir``.

    Parameters
    ----------
    out_dir : output folder (created; an earlier reproduce folder is resumed).
    trials : Monte Carlo trials per method (default 30, the paper's; 3 with ``quick``), >= 1.
    seed : root seed of every run and trial, >= 0.
    workers, scheduler : where runs go (:func:`dpafsa.experiments.executors.make_executor`:
        all CPUs by default, 1 = in this process, or a Dask scheduler address).
    progress : print progress lines to stderr (or a callable taking one line).
    quick : short runs (``QUICK_OVERRIDES``) and few trials, for tests.

    Raises
    ------
    ReproduceError, ExperimentError, ScenarioError, ExecutorError : bad options or folder.
    """
    from dpafsa.experiments.executors import make_executor
    from dpafsa.experiments.montecarlo import (
        CompareResult,
        ExperimentError,
        prepare_compare,
        run_experiments,
    )
    from dpafsa.metrics import formation_error
    from dpafsa.viz.figures import plot_error_overlay
    from dpafsa.viz.report import write_report

    if trials is None:
        trials = QUICK_TRIALS if quick else DEFAULT_TRIALS
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ReproduceError(f"--trials must be an integer >= 1, got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ReproduceError(f"--seed must be an integer >= 0, got {seed!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ReproduceError(f"--out: {out} is a file, not a folder")
    if (
        out.is_dir()
        and any(out.iterdir())
        and not (
            (out / "reproduce.json").exists()
            or (out / "runs").is_dir()
            or (out / "montecarlo").is_dir()
        )
    ):
        raise ReproduceError(
            f"--out: {out} is not empty and not a dpafsa reproduce folder; use another folder"
        )
    log = _logger(progress)
    overrides = {k: tuple(v) for k, v in QUICK_OVERRIDES.items()} if quick else {}
    paper = load_paper_results()
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)

    # Open (or check, for a resume) the Monte Carlo folder first: a folder of another
    # experiment fails here, before any run.
    def open_compare(name: str, folder: Path, methods: Sequence[str], what: str):
        try:
            return prepare_compare(
                name,
                out=folder,
                methods=list(methods),
                trials=trials,
                seed=seed,
                overrides=list(overrides.get(name, ())),
            )
        except ExperimentError as exc:
            raise ExperimentError(
                f"{exc}; or delete {folder} to redo {what} with the current scenario and code"
            ) from None

    exp = open_compare(OBSTACLE_SCENARIO, out / "montecarlo", MC_METHODS, "the Monte Carlo")
    trap_exps = [
        open_compare(name, out / "traps" / name, TRAP_METHODS, f"the {name} compare")
        for name in TRAP_SCENARIOS
    ]
    executor = make_executor(workers, scheduler)
    # The options are valid: from here on a report of an earlier invocation must
    # not look like this one's, so it goes before anything runs.
    for name in ("report.html", "report.md", "reproduce.json"):
        (out / name).unlink(missing_ok=True)
    try:
        t0 = time.perf_counter()
        specs = [(OPEN_SCENARIO, m) for m in OPEN_METHODS] + [
            (OBSTACLE_SCENARIO, m) for m in OBSTACLE_METHODS
        ]
        log(f"single runs: {len(specs)} on {executor.description}")
        singles = run_singles(
            specs, out=out, seed=seed, overrides=overrides, executor=executor, log=log
        )
        timings["single runs (Fig. 6, Fig. 7)"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        log(
            f"monte carlo: {OBSTACLE_SCENARIO}, {', '.join(MC_METHODS)}, {trials} trials; "
            f"{', '.join(TRAP_SCENARIOS)}, {', '.join(TRAP_METHODS)}, {trials} trials"
        )
        reused = exp.n_done + sum(e.n_done for e in trap_exps)
        ran = run_experiments([exp, *trap_exps], executor, progress=_mc_progress(log))
        mc = CompareResult(exp.out, exp.finalize(figures=True), ran, reused)
        traps = {
            name: (e.out, e.finalize(figures=True))
            for name, e in zip(TRAP_SCENARIOS, trap_exps, strict=True)
        }
        timings["Monte Carlo (Fig. 8, Table 5; trap scenarios)"] = time.perf_counter() - t0
        executor_desc = executor.description
    finally:
        executor.close()

    t0 = time.perf_counter()
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    extra = {}
    for scen, methods in ((OPEN_SCENARIO, OPEN_METHODS), (OBSTACLE_SCENARIO, OBSTACLE_METHODS)):
        curves = {}
        eps = 1.0
        for m in methods:
            r = singles[(scen, m)]
            curves[PAPER_NAMES[m]] = (np.asarray(r.trajectory.t), formation_error(r.trajectory)[1])
            eps = r.eps_m
        extra[scen] = plot_error_overlay(
            curves,
            fig_dir / f"{scen}-error_overlay.png",
            eps_m=eps,
            title=f"{scen}: formation error E(t)",
        )

    paired = {
        p["metric"]: p
        for p in mc.summary["paired"]
        if p["method_a"] == MC_METHODS[0] and p["method_b"] == MC_METHODS[1]
    }
    t_end_open = float(singles[(OPEN_SCENARIO, "dpaf-sa")].trajectory.t[-1])
    claims = evaluate_claims(
        paper,
        mc_paired=paired,
        open_t_conv={m: singles[(OPEN_SCENARIO, m)].metrics.get("t_conv_s") for m in OPEN_METHODS},
        open_t_end_s=t_end_open,
    )
    for c in claims:
        log(f"claim {c.id}: paper {_pct(c.paper_pct)}, ours {_pct(c.ours_pct)} -> {c.verdict}")
    timings["total before report"] = time.perf_counter() - t_all
    ctx = _Context(
        out=out,
        paper=paper,
        trials=trials,
        seed=seed,
        quick=quick,
        singles=singles,
        mc_summary=mc.summary,
        mc_folder=mc.out,
        claims=claims,
        overrides=overrides,
        timings=timings,
        executor_desc=executor_desc,
        extra_figures=extra,
        traps=traps,
    )
    data = build_report_data(ctx)
    from dpafsa.experiments.run_folder import write_json

    write_json(
        out / "reproduce.json",
        {
            "schema": "dpafsa.reproduce/1",
            "version": __version__,
            "trials": trials,
            "seed": seed,
            "quick": quick,
            "claims": [c.to_dict() for c in claims],
            "single_runs": {
                f"{s}-{m}": {
                    "folder": str(r.folder.relative_to(out)),
                    "metrics": {
                        k: r.metrics.get(k)
                        for k in (
                            "t_conv_s",
                            "t_settle_s",
                            "f_rmse_m",
                            "d_min_m",
                            "switches",
                            "collisions",
                        )
                    },
                    "axis_settle_s": list(r.axis_settle_s),
                    "status": r.doc["status"],
                }
                for (s, m), r in singles.items()
            },
            "traps": {
                name: {
                    m: {
                        k: summary["per_method"][m]["stats"][k]
                        for k in ("t_conv_s", "f_rmse_m", "d_min_m", "collisions")
                    }
                    for m in TRAP_METHODS
                }
                for name, (_, summary) in traps.items()
            },
            "timings_s": timings,
        },
    )
    html_path, md_path = write_report(out, data)
    timings["report"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_all
    log(f"report: {html_path} ({timings['total']:.1f} s in all)")
    return ReproduceResult(
        out=out,
        html_path=html_path,
        md_path=md_path,
        claims=tuple(claims),
        timings_s=dict(timings),
        singles_reused=sum(1 for r in singles.values() if r.reused),
        trials_ran=mc.ran,
        trials_reused=mc.reused,
    )
