"""What a run will hold in memory, estimated from the scenario before anything is built.

:func:`estimate_run` is pure arithmetic on a validated-so-far scenario: the
number of control steps and the large arrays the simulator and the allocation
allocate for it.  :func:`check_run_size` compares it with a limit and raises a
:class:`~dpafsa.scenario.errors.FieldError` naming the field that drives the
size; :func:`memory_limit` reads the limit (the only I/O here: an environment
variable and ``/proc/meminfo``).  The scenario validator
(``ScenarioConfig``) and ``build_problem`` (every entry point's path to a
``Problem``: run, compare, sweep, the API, the experiment executors, HIL) both
call the check, so a run that cannot fit fails with one line before any work.

The parts mirror these allocations (keep them in sync when those change):

- step reference -- ``sim/simulate.py:_fly_compiled``: ``np.arange(steps + 1)``,
  its float times and ``leader_states`` (lp, lv: (steps + 1, 3) float64 each),
  plus the recording index ``rec``; 64 B per step + 8 B per record.
- recording -- ``sim/simulate.py:_Recording``: p, v, u (n_rec, N, 3) float64,
  lp, lv (n_rec, 3), slot (n_rec, N) int64, alive (n_rec, N) bool, and the
  trajectory's ``t``.  ``--summary-only`` only skips writing it: it is held.
- metrics -- ``metrics/formation.py:formation_error_vectors`` and the path
  length's ``np.diff(p)`` in ``metrics/run.py``: two (n_rec, N, 3) float64.
- sensing draws -- ``sensing/draws.py:draw_sensing``: bias (M, N, 3), white
  (M, N, 6), innov (M, N, 3) and errors (M, N, 6) float64 at its peak, M
  measurements (every step without a rate).
- sensing exchange -- ``sensing.new_state``: last_rx (N, N, 6) float64, the
  ring (latency + 1, N, 6), rx_step (N, N) int64 with compensation.
- cost matrix -- ``control/allocation_step.py:AllocationMemory._allocate``:
  the dense Eq. 4 matrix (N, S) float64 (``allocation.cost.swarm_cost``) and
  one working copy in the allocator; skipped when the allocator has
  ``allocate_points`` and N x S > ``AllocationMemory.POINTS_MIN_ENTRIES``.
- complete topology -- ``formation/topology.py:make_topology("complete")``:
  the (S, S) meshgrid (2 int64), its mask and the S (S - 1) edge lists.
- per vehicle -- starts, state, kernel buffers, KD-trees: a flat
  ``BYTES_PER_VEHICLE`` (a rough figure, not a mirror of one array).

Not counted: MILP plans (bounded by ``allocation.milp``'s horizon and
time limit), figures, smaller metrics temporaries ((n_rec, N) arrays).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from dpafsa.scenario.errors import FieldError

__all__ = [
    "BYTES_PER_VEHICLE",
    "LIMIT_ENV",
    "MAX_STEPS",
    "ResourceEstimate",
    "check_run_size",
    "check_step_count",
    "estimate_run",
    "memory_limit",
    "n_records",
]

#: the most control steps a run may have, whatever the memory: 2**31 - 1 keeps
#: step indices in int32 range, and at >= 64 B per step it is > 128 GiB anyway
MAX_STEPS = 2**31 - 1
#: environment variable overriding the memory limit [GiB]
LIMIT_ENV = "DPAFSA_MEMORY_LIMIT_GB"
#: rough memory per vehicle outside the parts below (starts, state, kernel buffers)
BYTES_PER_VEHICLE = 1024
_GIB = 2**30


@dataclass(frozen=True)
class Part:
    """One large allocation: ``what`` it is, its ``bytes`` and the ``field`` that sizes it."""

    what: str
    bytes: int
    field: str


@dataclass(frozen=True)
class ResourceEstimate:
    """n_steps, n_records (trajectory samples), n_vehicles, n_slots and the parts held."""

    n_steps: int
    n_records: int
    n_vehicles: int
    n_slots: int
    parts: tuple[Part, ...]

    @property
    def total_bytes(self) -> int:
        return sum(p.bytes for p in self.parts)

    @property
    def largest(self) -> Part:
        return max(self.parts, key=lambda p: p.bytes)


def n_records(n_steps: int, record_every: int) -> int:
    """Samples of the trajectory: steps 0, k, 2k, ... and always the last one."""
    every = max(1, int(record_every))
    return n_steps // every + 1 + (n_steps % every != 0)


def _step_field(sim) -> str:
    """``sim.dt_s`` or ``sim.t_end_s``: the one further from its schema default (log ratio)."""
    fields = type(sim).model_fields
    dt0, t0 = fields["dt_s"].default, fields["t_end_s"].default
    return "sim.dt_s" if dt0 / sim.dt_s > sim.t_end_s / t0 else "sim.t_end_s"


def _vehicle_field(cfg) -> str:
    if cfg.vehicles.initial_grid is not None:
        return "vehicles.initial_grid.n"
    return "vehicles.initial_positions_m"


def check_step_count(sim) -> int:
    """The run's control steps round(t_end / dt); FieldError above :data:`MAX_STEPS`."""
    ratio = sim.t_end_s / sim.dt_s
    if not math.isfinite(ratio) or ratio > MAX_STEPS:
        raise FieldError(
            _step_field(sim).removeprefix("sim."),
            f"sim.t_end_s / sim.dt_s = {ratio:.3g} control steps (>= {_size(64 * ratio)} for "
            f"the step reference alone); allowed: at most {MAX_STEPS}",
        )
    return int(round(ratio))


def estimate_run(cfg, *, allocator: str, n_slots: int | None = None) -> ResourceEstimate:
    """The large arrays a run of ``cfg`` with the registered ``allocator`` holds (pure).

    ``cfg`` needs valid ``sim``, ``vehicles``, ``formation``, ``topology`` and
    ``sensing`` sections; ``n_slots`` defaults to the largest slot set of the
    formation and its schedule.  See the module docstring for what each part mirrors.
    """
    from dpafsa.allocation import has_points_path
    from dpafsa.control.allocation_step import AllocationMemory

    sim = cfg.sim
    steps = int(round(sim.t_end_s / sim.dt_s))
    n_rec = n_records(steps, sim.record_every)
    n = cfg.n_vehicles
    sets = [cfg.formation, *cfg.formation.schedule]
    s = n_slots if n_slots is not None else max(f.slot_count(n) for f in sets)
    step_f, veh_f = _step_field(sim), _vehicle_field(cfg)
    parts = [
        Part(f"{steps:.3g} steps of leader reference", 64 * (steps + 1) + 8 * n_rec, step_f),
        Part(
            f"{n_rec:.3g} recorded samples x {n} vehicles",
            n_rec * (81 * n + 56),
            step_f if n_rec > n else veh_f,
        ),
        Part(f"metrics over {n_rec:.3g} samples", 48 * n * n_rec, step_f if n_rec > n else veh_f),
        Part(f"{n} vehicles' state", BYTES_PER_VEHICLE * n, veh_f),
    ]
    try:
        sens = cfg.sensing.params()
    except ValueError:  # reported by the sensing section's own check
        sens = None
    if sens is not None and not sens.exact:
        from dpafsa.sensing.params import n_measurements

        m = n_measurements(sens, dt_s=sim.dt_s, n_steps=steps)
        field = "sensing.measurement_rate_hz" if sens.measurement_rate_hz else step_f
        parts.append(Part(f"{m:.3g} x {n} sensing draws", 144 * m * n + 16 * m, field))
    if sens is not None and sens.exchanges:
        ring = (sens.latency_steps(sim.dt_s) + 1) * n * 48
        parts.append(
            Part(
                f"({n}, {n}, 6) neighbour exchange buffer",
                48 * n * n + ring + (8 * n * n if sens.compensates else 0),
                veh_f,
            )
        )
    dense = not has_points_path(allocator) or n * s <= AllocationMemory.POINTS_MIN_ENTRIES
    if dense:
        parts.append(Part(f"dense ({n}, {s}) cost matrix (and a copy)", 2 * 8 * n * s, veh_f))
    if cfg.topology.kind == "complete":
        parts.append(Part(f"complete topology on {s} slots", 33 * s * s, "topology.kind"))
    return ResourceEstimate(steps, n_rec, n, s, tuple(parts))


def _size(b: float) -> str:
    for unit, scale in (("PiB", 2**50), ("TiB", 2**40), ("GiB", _GIB), ("MiB", 2**20)):
        if b >= scale:
            return f"{b / scale:.3g} {unit}"
    return f"{b / 2**10:.3g} KiB"


def _hint(part: Part, sparse_methods: list[str]) -> str:
    if part.field in ("sim.dt_s", "sim.t_end_s"):
        return "lower sim.t_end_s, raise sim.dt_s or raise sim.record_every"
    if part.field == "topology.kind":
        return "use a sparser topology.kind (chain, ring, all-pinned)"
    if part.field == "sensing.measurement_rate_hz":
        return "lower sensing.measurement_rate_hz or sim.t_end_s"
    if "cost matrix" in part.what and sparse_methods:
        return f"fly fewer vehicles or a method with a sparse path ({', '.join(sparse_methods)})"
    return "fly fewer vehicles"


def check_run_size(est: ResourceEstimate, limit_bytes: float, limit_what: str) -> None:
    """FieldError (path: the field sizing the largest part) if ``est`` exceeds the limit."""
    total = est.total_bytes
    if total <= limit_bytes:
        return
    from dpafsa.allocation import has_points_path
    from dpafsa.methods import METHODS

    big = est.largest
    sparse = [m for m, spec in METHODS.items() if has_points_path(spec.allocator)]
    raise FieldError(
        big.field,
        f"this run would hold ~{_size(total)} ({big.what}: {_size(big.bytes)}); the limit is "
        f"{_size(limit_bytes)} of {limit_what} ({LIMIT_ENV} overrides); {_hint(big, sparse)}",
    )


def memory_limit(environ=None, meminfo: str = "/proc/meminfo") -> tuple[float, str]:
    """``(bytes, what)``: ``$DPAFSA_MEMORY_LIMIT_GB`` [GiB] if set, else available memory.

    Available memory is ``MemAvailable`` of ``/proc/meminfo`` (Linux), else
    ``os.sysconf`` available physical pages; ``(inf, ...)`` when neither exists.
    A set but invalid variable raises FieldError.
    """
    env = os.environ if environ is None else environ
    raw = env.get(LIMIT_ENV)
    if raw is not None and raw.strip():
        try:
            gib = float(raw)
        except ValueError:
            gib = math.nan
        if not (gib > 0 and math.isfinite(gib)):
            raise FieldError(
                "sim", f"environment variable {LIMIT_ENV}={raw!r}; allowed: a positive number"
            )
        return gib * _GIB, LIMIT_ENV
    try:
        with open(meminfo) as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024, "available memory"
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")), (
            "available memory"
        )
    except (ValueError, OSError, AttributeError):
        return math.inf, "available memory"
