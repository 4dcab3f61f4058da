"""HIL results: flight files, run folders, the SIL-versus-HIL table and ``hil demo``'s summary."""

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


#: smallest |SIL value| with a relative difference in the table (it shows 3 decimals)
REL_MIN_REFERENCE = 5e-4


def sil_vs_hil(sil: dict, hil: dict, keys: tuple[str, ...] = COMPARE_KEYS) -> list[dict[str, Any]]:
    """Rows ``{metric, sil, hil, diff, rel_diff}`` comparing two ``Metrics.to_dict()``.

    ``rel_diff`` is None when the SIL value rounds to 0 at the table's three
    decimals (a relative change against a near-zero reference, e.g. a final error
    of 5e-5 m, says nothing).
    """
    rows = []
    for k in keys:
        a, b = _num(sil.get(k)), _num(hil.get(k))
        diff = None if a is None or b is None else b - a
        rel = None if diff is None or abs(a) < REL_MIN_REFERENCE else diff / abs(a)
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


def failure_lines(failures: dict | None, *, mission_start: bool = True) -> list[str]:
    """Human-readable lines about the failures of a ``hil demo`` (its ``failures`` record).

    Empty when nothing failed, was requested to fail or was lost.  ``mission_start``:
    also say at which vehicle time mission t = 0 was (the clock conversion).
    """
    if not failures:
        return []
    sources = failures.get("sources", [])
    hil_lost = failures.get("hil_lost_vehicles", [])
    sil_lost = failures.get("sil_lost_vehicles")
    if not sources and not hil_lost and not sil_lost and not failures.get("injected"):
        return []
    out = []
    used = failures.get("sil_vehicle_failures", [])
    if "sil_lost_vehicles" in failures:
        out.append(
            "SIL reference failures (mission time): "
            + (", ".join(f"vehicle {f['vehicle']} at t = {f['t_s']:.3f} s" for f in used) or "none")
        )
    start = failures.get("mission_start_boot_s")
    for r in sources:
        when = f"vehicle time {r['requested_boot_s']:.3f} s"
        if r.get("t_s") is not None:
            when += f" = mission t {r['t_s']:.3f} s"
        out.append(f"{r['source']}: {r['kind']} of vehicle {r['vehicle']} at {when} ({r['note']})")
    for r in failures.get("injected", []):
        if not r.get("sent"):
            out.append(f"scenario failure of vehicle {r['vehicle']}: {r['note'] or 'not sent'}")
    if mission_start and start is not None and sources:
        out.append(f"mission t = 0 at vehicle time {start:.3f} s")
    lost = failures.get("hil_lost", {})
    why = "; ".join(
        f"vehicle {k} at t = {v.get('t_s')} s ({v.get('reason')})" for k, v in sorted(lost.items())
    )
    out.append(f"HIL lost vehicles: {hil_lost or 'none'}" + (f" (companion: {why})" if why else ""))
    if sil_lost is not None:
        out.append(f"SIL lost vehicles: {sil_lost or 'none'}")
        if sil_lost != hil_lost:
            out.append(
                f"warning: HIL lost {hil_lost or 'none'} but the SIL reference {sil_lost or 'none'}"
                " (a loss the simulator did not cause, e.g. telemetry loss, or a failure the "
                "companion had not noticed by the end): the table compares unlike runs"
            )
    return out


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
    sil_lost: list[int] | None = None,
    failures: dict | None = None,
    figures: bool = True,
    overwrite: bool = True,
    extra_files: dict | None = None,
) -> tuple[Path, dict]:
    """Metrics of a HIL flight + run folder (``metrics.json``, ``trajectory.npz``, figures).

    Also writes ``hil.json`` (link statistics, simulator statistics, events) and,
    with ``sil_doc`` (``RunOutcome.metrics_document()`` of ``dpafsa run``),
    ``sil_vs_hil.md`` plus a ``sil_vs_hil`` table inside ``metrics.json``.
    ``sil_lost`` (vehicles dead at the end of the SIL run) adds an ``n_lost`` row;
    ``failures`` (``hil demo``'s record of injected failures and the ones the SIL
    reference used, see :func:`dpafsa.hil.failure_mirror.mirror_failures`) goes into
    ``hil.json``, ``metrics.json`` and ``sil_vs_hil.md``.
    """
    from dpafsa.experiments.run_folder import json_default, write_run_folder
    from dpafsa.metrics import compute_metrics
    from dpafsa.metrics.consistency import slot_sets_of
    from dpafsa.scenario import dump_scenario

    m = compute_metrics(
        trajectory,
        obstacles=problem.obstacles,
        r_o_m=problem.r_o_m,
        d_min_m=problem.d_min_m,
        eps_m=problem.eps_m,
        alloc_times_s=alloc_times_s,
        centre=problem.centre,
        planar_centre=problem.planar_centre,
        slot_sets=slot_sets_of(problem.epochs),
    )
    doc = hil_metrics_document(
        cfg, problem, flight, m, alloc_times_s=alloc_times_s, cycle_time_s=cycle_time_s
    )
    hil_lost = [int(i) for i in np.flatnonzero(~np.asarray(trajectory.alive)[-1])]
    hil_info = {
        "flight": {k: v for k, v in flight.items() if k not in ("links", "events")},
        "links": flight.get("links", []),
        "events": flight.get("events", []),
        "simulator": sim_stats,
    }
    if failures is not None:
        hil_info["failures"] = failures
    rows = None
    if sil_doc is not None:
        sil_m, hil_m, keys = sil_doc["metrics"], doc["metrics"], COMPARE_KEYS
        if sil_lost is not None:
            sil_m = {**sil_m, "n_lost": len(sil_lost)}
            hil_m = {**hil_m, "n_lost": len(hil_lost)}
            keys = (*COMPARE_KEYS, "n_lost")
        rows = sil_vs_hil(sil_m, hil_m, keys)
        doc["sil"] = {
            "status": sil_doc.get("status"),
            "metrics": sil_doc["metrics"],
            "timing": sil_doc.get("timing"),
        }
        if failures is not None:
            doc["sil"]["vehicle_failures"] = failures.get("sil_vehicle_failures", [])
            doc["sil"]["vehicle_failures_clock"] = "mission time [s]"
        if sil_lost is not None:
            doc["sil"]["lost_vehicles"] = list(sil_lost)
        doc["sil_vs_hil"] = rows
    doc["hil"] = {
        "autopilot": flight.get("autopilot"),
        "lost": flight.get("lost", {}),
        "lost_vehicles": hil_lost,
        "counters": flight.get("counters", {}),
        "loss_fraction_telemetry": [ln.get("loss_fraction") for ln in flight.get("links", [])],
    }
    md = None
    if rows is not None:
        md = table_markdown(rows, f"{cfg.name}: SIL (dpafsa run) vs HIL")
        if failures is not None:
            notes = failure_lines(failures) or ["no vehicle failed, was set to fail or was lost"]
            md += "\n## Vehicle failures\n\n" + "".join(f"- {ln}\n" for ln in notes)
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
            **({"sil_vs_hil.md": md} if md is not None else {}),
            **(extra_files or {}),
        },
    )
    return out, doc


def demo_summary_lines(
    name: str, flight: dict, doc: dict, sim_stats: dict | None, failures: dict, out: Path
) -> list[str]:
    """What ``hil demo`` prints at the end: status, timing, loss, failures, the table.

    ``flight`` is the flight summary (``flight.json`` plus ``demo``), ``doc`` the
    run folder's ``metrics.json`` document, ``failures`` the demo's failure record
    (as in ``hil.json``; see :mod:`dpafsa.hil.failure_mirror`), ``out`` the run folder.
    """
    lines = [f"hil demo: {flight.get('status')}: {flight.get('message')}"]
    if flight.get("mission_start_boot_s") is not None:
        lines.append(
            f"  mission t = 0 at vehicle time {flight['mission_start_boot_s']:.2f} s since boot "
            "(the clock of --drop-link / --fail-vehicle)"
        )
    tm = doc["timing"]
    if tm.get("cycle_ms_median") is not None:
        lines.append(
            f"  companion cycle time: median {tm['cycle_ms_median']:.2f} ms, "
            f"p99 {tm['cycle_ms_p99']:.2f} ms "
            f"({tm['n_cycles']} cycles)"
        )
    if sim_stats:
        lines.append(
            f"  simulator: {sim_stats['sim_time_s']:.1f} s vehicle time at "
            f"{sim_stats['speed_achieved']:.2f}x (requested {sim_stats['speed_requested']:g}x)"
        )
    loss = [
        ln.get("loss_fraction")
        for ln in flight.get("links", [])
        if ln.get("loss_fraction") is not None
    ]
    if loss:
        lines.append(
            f"  telemetry loss seen by the companion: mean {100 * float(np.mean(loss)):.1f} %"
        )
    lines += [f"  {ln}" for ln in failure_lines(failures, mission_start=False)]
    if doc.get("sil_vs_hil"):
        lines.append(table_markdown(doc["sil_vs_hil"], f"{name}: SIL vs HIL").rstrip())
    lines.append(f"run folder: {out}")
    return lines
