"""HIL results on disk: flight files, run folders and the SIL-versus-HIL table."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from dpafsa.types import Status, Trajectory

#: metrics compared between SIL (``dpafsa run``) and HIL, in table order
COMPARE_KEYS = (
    "f_rmse_m",
    "d_min_m",
    "t_conv_s",
    "t_settle_s",
    "final_error_m",
    "d_min_uav_m",
    "d_min_obs_m",
    "collisions",
    "switches",
    "path_length_mean_m",
    "effort_m2ps3",
)


def save_flight(result: Any, out_dir: str | Path, *, extra: dict | None = None) -> Path:
    """Write ``flight.json`` (summary) and ``flight.npz`` (trajectory, timings) into ``out_dir``."""
    from dpafsa.experiments.run_folder import write_json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {
        "alloc_times_s": np.asarray(result.alloc_times_s, dtype=np.float64),
        "cycle_time_s": np.asarray(result.cycle_time_s, dtype=np.float64),
    }
    tr = result.trajectory
    if tr is not None:
        for k in Trajectory.__dataclass_fields__:
            arrays[f"traj_{k}"] = getattr(tr, k)
    np.savez_compressed(out / "flight.npz", **arrays)
    doc = result.summary()
    doc.update(extra or {})
    write_json(out / "flight.json", doc)
    return out


def load_flight(out_dir: str | Path) -> tuple[dict, Trajectory | None, np.ndarray, np.ndarray]:
    """Read save_flight's files: (summary, trajectory or None, alloc_times_s, cycle_time_s)."""
    out = Path(out_dir)
    doc = json.loads((out / "flight.json").read_text())
    with np.load(out / "flight.npz") as z:
        alloc = z["alloc_times_s"]
        cycle = z["cycle_time_s"]
        traj = None
        if "traj_t" in z:
            traj = Trajectory(**{k: z[f"traj_{k}"] for k in Trajectory.__dataclass_fields__})
    return doc, traj, alloc, cycle


def _num(v: Any) -> float | None:
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def sil_vs_hil(sil: dict, hil: dict, keys: tuple[str, ...] = COMPARE_KEYS) -> list[dict[str, Any]]:
    """Rows ``{metric, sil, hil, diff, rel_diff}`` comparing two ``Metrics.to_dict()``."""
    rows = []
    for k in keys:
        a, b = _num(sil.get(k)), _num(hil.get(k))
        diff = None if a is None or b is None else b - a
        rel = None if diff is None or a == 0 else diff / abs(a)
        rows.append({"metric": k, "sil": a, "hil": b, "diff": diff, "rel_diff": rel})
    return rows


def table_markdown(rows: list[dict[str, Any]], title: str) -> str:
    def f(x: float | None, pct: bool = False) -> str:
        if x is None:
            return "-"
        return f"{100 * x:+.1f} %" if pct else f"{x:.3f}"

    lines = [
        f"# {title}",
        "",
        "| metric | SIL | HIL | HIL - SIL | relative |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['metric']} | {f(r['sil'])} | {f(r['hil'])} | {f(r['diff'])} "
            f"| {f(r['rel_diff'], True)} |"
        )
    return "\n".join(lines) + "\n"


def hil_metrics_document(
    cfg: Any,
    problem: Any,
    flight: dict,
    metrics: Any,
    *,
    alloc_times_s: np.ndarray,
    cycle_time_s: np.ndarray,
) -> dict:
    """The ``metrics.json`` document of a HIL flight (same layout as ``dpafsa run``'s)."""
    from dpafsa import __version__

    alloc = np.asarray(alloc_times_s)
    ct = np.asarray(cycle_time_s)
    flight_status = flight.get("status", "failed")
    return {
        "scenario": cfg.name,
        "method": problem.meta.get("method", cfg.run.method),
        "field": problem.meta.get("field"),
        "seed": cfg.run.seed,
        "trial": cfg.run.trial,
        "version": __version__,
        "mode": "hil",
        "status": str(metrics.status) if flight_status == str(Status.OK) else str(Status.FAILED),
        "sim_status": flight_status,
        "sim_message": flight.get("message", ""),
        "metrics": metrics.to_dict(),
        "timing": {
            "wall_time_s": flight.get("wall_time_s"),
            "n_allocations": int(len(alloc)),
            "alloc_ms_median": float(np.median(alloc) * 1e3) if len(alloc) else None,
            "alloc_ms_p99": float(np.percentile(alloc, 99) * 1e3) if len(alloc) else None,
            "cycle_ms_median": float(np.median(ct) * 1e3) if len(ct) else None,
            "cycle_ms_p99": float(np.percentile(ct, 99) * 1e3) if len(ct) else None,
            "n_cycles": int(len(ct)),
        },
    }


def write_hil_run_folder(
    out_dir: str | Path,
    *,
    cfg: Any,
    problem: Any,
    flight: dict,
    trajectory: Trajectory,
    alloc_times_s: np.ndarray,
    cycle_time_s: np.ndarray,
    sim_stats: dict | None = None,
    sil_doc: dict | None = None,
    figures: bool = True,
    overwrite: bool = True,
    extra_files: dict | None = None,
) -> tuple[Path, dict]:
    """Metrics of a HIL flight + run folder (``metrics.json``, ``trajectory.npz``, figures).

    Also writes ``hil.json`` (link statistics, simulator statistics, events) and,
    with ``sil_doc`` (``RunOutcome.metrics_document()`` of ``dpafsa run``),
    ``sil_vs_hil.md`` plus a ``sil_vs_hil`` table inside ``metrics.json``.
    """
    from dpafsa.experiments.run_folder import json_default, write_run_folder
    from dpafsa.metrics import compute_metrics
    from dpafsa.scenario import dump_scenario

    m = compute_metrics(
        trajectory,
        obstacles=problem.obstacles,
        r_o_m=problem.r_o_m,
        d_min_m=problem.d_min_m,
        eps_m=problem.eps_m,
        alloc_times_s=alloc_times_s,
    )
    doc = hil_metrics_document(
        cfg, problem, flight, m, alloc_times_s=alloc_times_s, cycle_time_s=cycle_time_s
    )
    hil_info = {
        "flight": {k: v for k, v in flight.items() if k not in ("links", "events")},
        "links": flight.get("links", []),
        "events": flight.get("events", []),
        "simulator": sim_stats,
    }
    rows = None
    if sil_doc is not None:
        rows = sil_vs_hil(sil_doc["metrics"], doc["metrics"])
        doc["sil"] = {
            "status": sil_doc.get("status"),
            "metrics": sil_doc["metrics"],
            "timing": sil_doc.get("timing"),
        }
        doc["sil_vs_hil"] = rows
    doc["hil"] = {
        "autopilot": flight.get("autopilot"),
        "lost": flight.get("lost", {}),
        "counters": flight.get("counters", {}),
        "loss_fraction_telemetry": [ln.get("loss_fraction") for ln in flight.get("links", [])],
    }
    out = write_run_folder(
        out_dir,
        scenario_yaml=dump_scenario(cfg),
        trajectory=trajectory,
        metrics=doc,
        obstacles=problem.obstacles,
        figures=figures,
        overwrite=overwrite,
        title=f"{cfg.name} - {doc['method']} (HIL)",
        eps_m=problem.eps_m,
        extra_files={
            "hil.json": json.dumps(hil_info, indent=2, default=json_default, allow_nan=False)
            + "\n",
            **(
                {"sil_vs_hil.md": table_markdown(rows, f"{cfg.name}: SIL (dpafsa run) vs HIL")}
                if rows is not None
                else {}
            ),
            **(extra_files or {}),
        },
    )
    return out, doc
