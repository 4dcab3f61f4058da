"""Vehicle failures of ``hil demo`` compared like with like: HIL flight versus SIL reference.

- the scenario's own ``faults.vehicle_failures`` are in mission time, which
  the simulator cannot know; ``hil demo`` injects them at mission start + ``t_s``
  (vehicle time), and :func:`plan_injection` says which ones to send and when;
- the failures and link drops of the ``hil sim`` options are in vehicle time
  (:func:`option_failures`);
- after the flight every failure the vehicles actually experienced (the
  simulator's FAILED events, ``--fail-vehicle``, permanent ``--drop-link`` /
  ``--link-fault drop_at=``, and timed drops after which the companion never
  took the vehicle back) is converted to mission time (:func:`mirror_failures`)
  and the SIL reference runs with exactly those in ``faults.vehicle_failures``.

Pure bookkeeping on the options, the simulator's statistics and the flight
summary; the processes are run by :mod:`dpafsa.hil.demo`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dpafsa.hil.autopilot.faults import FaultSpec, parse_at, parse_link_fault

#: a failure the simulator reports within this much of the requested time is "on time" [s]
ON_TIME_TOL_S = 0.05


@dataclass(frozen=True)
class FailureSource:
    """One failure the HIL vehicles were set up to experience.

    kind : ``failure`` (motors stop) or ``link drop`` (the link goes down at
        ``t_boot_s``, back up at ``restore_boot_s`` or never).
    t_boot_s : requested time, vehicle time since boot (the simulator's clock;
        for the scenario's failures: mission start + ``t_s``).
    """

    source: str
    kind: str
    vehicle: int
    t_boot_s: float
    restore_boot_s: float | None = None


def option_failures(
    n: int, fail_vehicle: tuple[str, ...], drop_link: tuple[str, ...], link_fault: tuple[str, ...]
) -> list[FailureSource]:
    """The failures and link drops of the ``hil sim`` options (vehicle time), validated."""
    out = []
    for text in fail_vehicle:
        i, t0, t1 = parse_at(text, n, "--fail-vehicle")
        if t1 is not None:
            raise ValueError(f"--fail-vehicle {text!r}: a failure has no end time; use I@T")
        out.append(FailureSource(f"--fail-vehicle {text}", "failure", i, t0))
    # same precedence as the simulator (faults.fault_specs): a later --link-fault of a vehicle
    # replaces its spec, --drop-link then sets the drop window
    drops: dict[int, FailureSource] = {}
    for text in link_fault:
        i, spec = parse_link_fault(text, FaultSpec(), n)
        drops.pop(i, None)
        if spec.drop_at_s is not None:
            drops[i] = FailureSource(
                f"--link-fault {text}", "link drop", i, spec.drop_at_s, spec.restore_at_s
            )
    for text in drop_link:
        i, t0, t1 = parse_at(text, n, "--drop-link")
        drops[i] = FailureSource(f"--drop-link {text}", "link drop", i, t0, t1)
    return out + [drops[i] for i in sorted(drops)]


def _first_failed_events(sim_stats: dict | None) -> dict[int, float]:
    out: dict[int, float] = {}
    for e in (sim_stats or {}).get("events", []):
        if e.get("event") == "FAILED" and e.get("vehicle") is not None:
            out.setdefault(int(e["vehicle"]), float(e["t_s"]))
    return out


def mirror_failures(
    sources: list[FailureSource],
    *,
    mission_start_boot_s: float,
    t_end_s: float,
    sim_stats: dict | None,
    hil_lost: dict,
) -> tuple[list[dict[str, Any]], list[tuple[int, float]]]:
    """What the HIL vehicles experienced, in mission time, for the SIL reference.

    Returns ``(records, sil)``: one record per source (what happened, when, in
    both clocks, whether the SIL reference uses it and why) and the SIL
    reference's ``faults.vehicle_failures`` as sorted ``(vehicle, t_s)``
    pairs, one per vehicle (its earliest failure), mission time.

    Rules:

    - a ``failure`` happened when the simulator reports it (its FAILED event,
      ``sim_stats``); on time (within :data:`ON_TIME_TOL_S`) it is used at the
      requested time, late (an injection that arrived after its due time) at
      the reported time; not reported: it never happened (the simulator stopped
      first), not used.  Without simulator statistics the requested time is used.
    - a permanent link drop is a failure at the drop time: the companion marks
      the vehicle lost after ``--telemetry-timeout`` and never takes a lost
      vehicle back, and the vehicle itself falls back to Hold.
    - a timed drop (``I@T:T_END``) is the same failure if the companion marked the
      vehicle lost (``hil_lost``): it never takes it back, even after the link is
      restored.  If the companion rode the outage out (shorter than its telemetry
      timeout) the vehicle stayed in the swarm: not used.
    - mission time is ``t_boot - mission_start_boot_s``.  A failure before the
      mission start is used at t = 0 (the vehicle never flew in the mission; with
      ``t_s = 0`` ``dpafsa run`` has it dead from the first step); one after the
      mission end (``t_end_s``) had no effect on the flight and is not used.
    """
    failed_at = _first_failed_events(sim_stats)
    sim_failed = {
        int(v["vehicle"]): bool(v.get("failed"))
        for v in (sim_stats or {}).get("vehicles", [])
        if "vehicle" in v
    }
    sim_end = None if sim_stats is None else sim_stats.get("sim_time_s")
    records: list[dict[str, Any]] = []
    sil: dict[int, float] = {}
    for src in sources:
        rec: dict[str, Any] = {
            "source": src.source,
            "kind": src.kind,
            "vehicle": src.vehicle,
            "requested_boot_s": src.t_boot_s,
            "restore_boot_s": src.restore_boot_s,
            "applied_boot_s": None,
            "t_s": None,
            "used_by_sil": False,
            "note": "",
        }
        records.append(rec)
        applied = None
        if src.kind == "failure":
            ev = failed_at.get(src.vehicle)
            if sim_stats is None:
                applied, rec["note"] = src.t_boot_s, "no simulator statistics: assumed on time"
            elif ev is None:
                if sim_failed.get(src.vehicle):  # event log overflowed; the vehicle did fail
                    applied, rec["note"] = (
                        src.t_boot_s,
                        "failed (event not logged): assumed on time",
                    )
                else:
                    rec["note"] = (
                        f"did not happen: the simulator stopped at vehicle time {sim_end:.3f} s"
                        if sim_end is not None
                        else "did not happen"
                    )
            elif ev < src.t_boot_s - ON_TIME_TOL_S:
                rec["note"] = (
                    f"superseded: the vehicle had already failed at vehicle time {ev:.3f} s"
                )
            elif ev <= src.t_boot_s + ON_TIME_TOL_S:
                applied, rec["note"] = src.t_boot_s, "on time"
            else:
                applied = ev
                rec["note"] = (
                    f"late by {ev - src.t_boot_s:.3f} s (injection arrived after its time)"
                )
        else:
            lost = str(src.vehicle) in hil_lost or src.vehicle in hil_lost
            if sim_end is not None and src.t_boot_s > sim_end:
                rec["note"] = (
                    f"did not happen: the simulator stopped at vehicle time {sim_end:.3f} s"
                )
            elif src.restore_boot_s is None:
                applied, rec["note"] = src.t_boot_s, "permanent link drop: a failure at the drop"
            elif lost:
                applied = src.t_boot_s
                rec["note"] = (
                    "timed link drop, but the companion marked the vehicle lost and never "
                    "takes a lost vehicle back: a failure at the drop"
                )
            else:
                rec["note"] = "timed link drop ridden out (the companion kept the vehicle)"
        if applied is None:
            continue
        rec["applied_boot_s"] = applied
        t = applied - mission_start_boot_s
        if t < 0:
            rec["note"] += (
                f"; before the mission start (vehicle time {mission_start_boot_s:.3f} s): "
                "used at t = 0"
            )
            t = 0.0
        elif t > t_end_s:
            rec["t_s"] = round(t, 6)
            rec["note"] += f"; after the mission end (t = {t_end_s:g} s): no effect, not used"
            continue
        t = round(t, 6)
        rec["t_s"] = t
        rec["used_by_sil"] = True
        if src.vehicle not in sil or t < sil[src.vehicle]:
            sil[src.vehicle] = t
    for rec in records:  # one failure per vehicle: the earliest
        if rec["used_by_sil"] and rec["t_s"] > sil[rec["vehicle"]]:
            rec["used_by_sil"] = False
            rec["note"] += f"; the vehicle failed earlier (t = {sil[rec['vehicle']]:g} s)"
    return records, sorted(sil.items())


def plan_injection(
    scen_failures: list[tuple[int, float]], opt_sources: list[FailureSource], start_boot_s: float
) -> list[dict[str, Any]]:
    """Which scenario failures to send to the simulator, at which vehicle time.

    ``schedule_failure`` replaces a vehicle's pending failure, so a scenario failure
    of a vehicle that ``--fail-vehicle`` already fails earlier is not sent.
    """
    out = []
    for i, t in scen_failures:
        t_boot = start_boot_s + t
        earlier = [
            s
            for s in opt_sources
            if s.kind == "failure" and s.vehicle == i and s.t_boot_s <= t_boot
        ]
        out.append(
            {
                "vehicle": i,
                "t_s": t,
                "t_boot_s": round(t_boot, 6),
                "sent": not earlier,
                "note": f"not sent: {earlier[0].source} fails it earlier" if earlier else "",
            }
        )
    return out
