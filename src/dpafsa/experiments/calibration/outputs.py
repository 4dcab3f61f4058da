"""What a calibration leaves: the sensitivity of every quantity to every parameter, the
result files (evaluations.csv, sensitivity.csv/json, best.json, best scenarios) and the
landscape figure.  Formats: the package docstring (:mod:`dpafsa.experiments.calibration`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from dpafsa.experiments.calibration.fit import (
    UNDEFINED_PENALTY,
    Evaluation,
    TargetFit,
    distributions,
    search_overrides,
)
from dpafsa.experiments.montecarlo import resolve_scenario
from dpafsa.experiments.results_folder import atomic_figure, atomic_write_text, write_csv
from dpafsa.experiments.run_folder import write_json
from dpafsa.scenario.calibration import Target

__all__ = ["sensitivity", "write_outputs"]


def _quantities(evaluations: list[Evaluation], tlist: Sequence[Target]) -> dict[str, list]:
    q: dict[str, list] = {"distance": [e.distance for e in evaluations]}
    for i, t in enumerate(tlist):
        q[t.label] = [e.fits[i].measured for e in evaluations]
    return q


def _spearman(x: list, y: list) -> tuple[float | None, float | None, int]:
    from scipy import stats as sps

    pairs = [(a, b) for a, b in zip(x, y, strict=True) if b is not None]
    n = len(pairs)
    if n < 3:
        return None, None, n
    xa, ya = np.array(pairs, dtype=float).T
    if np.ptp(xa) == 0 or np.ptp(ya) == 0:
        return None, None, n
    r = sps.spearmanr(xa, ya)
    rho, p = float(r.statistic), float(r.pvalue)
    return (rho if math.isfinite(rho) else None), (p if math.isfinite(p) else None), n


def _ped_anova(evaluations, space, tlist) -> dict[str, dict[str, float] | None]:
    """PED-ANOVA importances of each parameter for low distance and for each target's low |z|."""
    import optuna
    from optuna.importance import PedAnovaImportanceEvaluator, get_param_importances

    dists = distributions(space)
    study = optuna.create_study(direction="minimize")
    for e in evaluations:
        study.add_trial(
            optuna.trial.create_trial(
                params=e.params,
                distributions=dists,
                value=e.distance,
                user_attrs={"absz": [math.sqrt(f.z2) for f in e.fits]},
            )
        )
    out: dict[str, dict[str, float] | None] = {}
    targets: dict[str, Callable | None] = {"distance": None}
    for i, t in enumerate(tlist):
        targets[t.label] = lambda tr, i=i: tr.user_attrs["absz"][i]
    for name, fn in targets.items():
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                imp = get_param_importances(
                    study, evaluator=PedAnovaImportanceEvaluator(), target=fn, normalize=True
                )
            out[name] = {k: float(v) for k, v in imp.items()}
        except (ValueError, RuntimeError, ZeroDivisionError):
            out[name] = None
    return out


def sensitivity(evaluations, space, tlist) -> list[dict]:
    quantities = _quantities(evaluations, tlist)
    ped = _ped_anova(evaluations, space, tlist) if len(evaluations) >= 2 else {}
    rows = []
    for name, values in quantities.items():
        for p in space.parameters:
            x = [e.params[p.path] for e in evaluations]
            rho, pval, n = _spearman(x, values)
            imp = (ped.get(name) or {}).get(p.path)
            rows.append(
                {
                    "quantity": name,
                    "parameter": p.path,
                    "spearman_rho": rho,
                    "spearman_p": pval,
                    "n": n,
                    "ped_anova_importance": imp,
                }
            )
    return rows


def _target_doc(f: TargetFit) -> dict:
    t = f.target
    return {
        "label": t.label,
        "metric": t.metric,
        "method": t.method,
        "statistic": t.statistic,
        "value": t.value,
        "tolerance": t.tolerance,
        "weight": t.weight,
        "measured": f.measured,
        "z": f.z,
        "n_missing": f.n_missing,
        "censored_at_s": f.censored_at_s,
        "within_tolerance": f.within,
    }


def write_outputs(
    out, manifest, groups, space, tlist, evaluations, best, sensitivity, figures
) -> None:
    paths = [p.path for p in space.parameters]
    header = ["eval", "status", "distance", *paths]
    for t in tlist:
        header += [t.label, f"{t.label}:z", f"{t.label}:n_missing"]
    rows = []
    for e in evaluations:
        row = [e.number, e.status, e.distance, *(e.params[p] for p in paths)]
        for f in e.fits:
            row += [f.measured, f.z, f.n_missing]
        rows.append(row)
    write_csv(out / "evaluations.csv", header, rows)
    cols = ["quantity", "parameter", "spearman_rho", "spearman_p", "n", "ped_anova_importance"]
    write_csv(out / "sensitivity.csv", cols, ([r[c] for c in cols] for r in sensitivity))
    write_json(
        out / "sensitivity.json",
        {
            "method": {
                "spearman": "scipy.stats.spearmanr of the parameter against the quantity over "
                "the evaluations where the quantity is defined (None if n < 3 or constant)",
                "ped_anova_importance": "optuna PedAnovaImportanceEvaluator (normalized): "
                "importance for reaching the lowest 10 % of the distance or of the target's "
                "|z| (penalised for undefined trials)",
            },
            "n_evals": len(evaluations),
            "rows": sensitivity,
        },
    )
    best_overrides = search_overrides(space, best.params)
    for g in groups:
        _, best_yaml = resolve_scenario(
            out / g.base_file, overrides=best_overrides, seed=manifest["seed"]
        )
        atomic_write_text(out / f"best_{g.base_file}", best_yaml)
    write_json(
        out / "best.json",
        {
            "schema": "dpafsa.calibration/1",
            "status": best.status,
            "eval": best.number,
            "distance": best.distance,
            "params": best.params,
            "overrides": best_overrides,
            "targets": [_target_doc(f) for f in best.fits],
            "folder": best.folder.relative_to(out).as_posix(),
            "n_evals": len(evaluations),
            "trials": manifest["trials"],
            "seed": manifest["seed"],
            "methods": manifest["methods"],
            "undefined_penalty": UNDEFINED_PENALTY,
        },
    )
    if figures:
        _landscape(out, space, evaluations, best)


def _landscape(out: Path, space, evaluations, best) -> None:
    try:
        from dpafsa.viz.calibration import plot_fit_landscape
    except ImportError:  # viz is optional on headless installs; the data files are complete
        return
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    params = [(p.path, p.scale) for p in space.parameters]
    values = {p: [e.params[p] for e in evaluations] for p, _ in params}
    dist = [e.distance for e in evaluations]
    atomic_figure(
        fig_dir / "landscape.png",
        lambda path: plot_fit_landscape(
            params,
            values,
            dist,
            path,
            best_index=evaluations.index(best),
            title=f"calibration: {len(evaluations)} evaluations",
        ),
    )
