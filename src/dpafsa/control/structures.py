"""The typed structures of the control pipeline, and their builders from a ``Problem``.

Every compiled stage (:mod:`dpafsa.control.pipeline`) takes a few of these
named tuples instead of positional arrays: numba types each field from its
declaration (booleans are booleans, counts are int64, the rest float64 or
arrays), so a layout is declared once, its size follows from its definition,
and two arrays can no longer be swapped by position.  Arrays inside a
structure are the run's memory and are written in place by the stages;
scalars are fixed for the structure's life (a new value = a new structure,
built in Python: at a formation change, a new MILP plan).

Structures (fields in the class docstrings):

- :class:`ControlParams` -- gains, limits and escape settings of Eq. 8 (Eq. 1 limits);
- :class:`FieldParams` -- the repulsive field's compiled parameters and the obstacles;
- :class:`Formation` -- slots, slot topology (Eq. 3, 9) and the current assignment;
- :class:`VehicleState` -- positions, velocities, alive mask;
- :class:`Leader` -- the virtual leader's state at one instant;
- :class:`Forces` -- the force stage's output (Eq. 6, 7);
- :class:`StepScratch` -- the work arrays of the law, escape and safety stages;
- :class:`EscapeMemory` -- the local-minimum escape's memory;
- :class:`NeighbourView` -- what each vehicle last received of the others;
- :class:`Sensing` -- the sensing model's draws and buffers;
- :class:`PlanReference` -- a MILP plan the vehicles track;
- :class:`FilterParams` -- the safety filter (``dpafsa.safety``) and its statistics;
- :class:`AllocationState` -- a built-in allocator run inside the compiled loop (Eq. 4
  cost and the allocation event of ``allocation.event_kernels``), its memory and the
  run's PCG64 state;
- :class:`Mission` / :class:`Recording` / :class:`Clock` -- what the compiled loop flies,
  where it records, and where it stands.

:class:`KernelCall` calls a compiled stage from Python with the structures' numba
types computed once (typing a named tuple at every call costs microseconds per field).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, NamedTuple

import numpy as np
from numba import typeof

from dpafsa.allocation.event_kernels import AllocParams, Eq4Geometry, alloc_params
from dpafsa.control.escape import EscapeParams, EscapeState
from dpafsa.fields.forces import DENSE_FORCE_LIMIT
from dpafsa.safety.barrier import N_STATS, BarrierParams

if TYPE_CHECKING:
    from dpafsa.sim.problem import Problem


class ControlParams(NamedTuple):
    """Eq. 8 gains, Eq. 1 limits and the escape's settings (``control/escape.py``).

    dt_s [s]; k1, k2, k3 : k_u1, k_u2, k_u3; k0 : the gain of the leader (pinning)
    term (``ConsensusGains.k_pin``: k_u0, or k_u1); virtual_centre_weight : w of the
    reference Eq. 8 tracks (:func:`~dpafsa.control.pipeline.tracked_reference`; 0: the
    leader); a_max_mps2, v_max_mps; saturate : saturate
    the consensus pull at a_max; dense_limit : up to this many alive vehicles all UAV
    pairs are tested, above it a cell list (``fields.forces.DENSE_FORCE_LIMIT``);
    escape_on : the local-minimum escape runs; the rest are ``EscapeParams`` fields
    (``backward_bias`` is used where the proposals are drawn, in Python).
    """

    dt_s: float
    k1: float
    k2: float
    k3: float
    k0: float
    virtual_centre_weight: float
    a_max_mps2: float
    v_max_mps: float
    saturate: bool
    dense_limit: int
    escape_on: bool
    stall_error_m: float
    stall_speed_mps: float
    stall_time_s: float
    lookahead_m: float
    hold_time_s: float
    clearance_m: float
    retry_s: float
    t_initial: float
    cooling: float


class FieldParams(NamedTuple):
    """The repulsive field (Eq. 6, 7) and the obstacle geometry.

    compiled : the field has compiled parameters (``_kernel_params``); False for a
    plug-in :class:`~dpafsa.fields.RepulsiveField`, whose forces come from Python
    (:func:`dpafsa.control.pipeline.forces` is then not called); par : (2, 6) float64
    rows uav, obstacle (``fields.kernels``; zeros for a plug-in); geom : (M, 6)
    float64 packed obstacles; n_spheres, n_cylinders : their counts by kind.
    """

    compiled: bool
    par: np.ndarray
    geom: np.ndarray
    n_spheres: int
    n_cylinders: int


class Formation(NamedTuple):
    """slots : (S, 3) offsets [m]; receivers, senders : (E,) int64 slot edges (Eq. 3, 9);
    pinned : (S,) bool slots that also track the leader; slot_of : (N,) int64 the
    current assignment (-1: none), written by the allocation; slot_base : first index
    of this slot set in ``Problem.all_slots``."""

    slots: np.ndarray
    receivers: np.ndarray
    senders: np.ndarray
    pinned: np.ndarray
    slot_of: np.ndarray
    slot_base: int


class VehicleState(NamedTuple):
    """p, v : (N, 3) float64 ENU [m], [m/s]; alive : (N,) bool."""

    p: np.ndarray
    v: np.ndarray
    alive: np.ndarray


class Leader(NamedTuple):
    """p, v : (3,) float64, the virtual leader's position [m] and velocity [m/s]."""

    p: np.ndarray
    v: np.ndarray


class StepScratch(NamedTuple):
    """Work arrays of the law, escape and safety stages, allocated once (per
    :func:`~dpafsa.control.pipeline.advance` call, per controller) instead of at every
    step; every stage writes what it reads within the step, so no value crosses steps.

    offsets, v_ref, p_ref : (N, 3) each vehicle's slot offset, damping reference and
    plan position; pull : (N, 3) the position terms; x, acc : (N, 3), has_sender (N,) bool
    and inv (S,) int64 (S >= the slots of the formation flown): ``position_terms``'
    work; goal, delta : (N, 3), speed, err, pull_n : (N,), gdir : (N, 3), opposed (N,)
    bool, g, d, q : (3,) the escape's; u_out (N, 3), flags (N,) int64 : the safety
    filter's output, everyone (N,) bool (all True) its cell list's mask, no_pairs (0, 2)
    int64 its pairs with ``all_pairs``.  Built by
    :func:`~dpafsa.control.pipeline.step_scratch`.
    """

    offsets: np.ndarray
    v_ref: np.ndarray
    p_ref: np.ndarray
    pull: np.ndarray
    x: np.ndarray
    acc: np.ndarray
    has_sender: np.ndarray
    inv: np.ndarray
    goal: np.ndarray
    delta: np.ndarray
    speed: np.ndarray
    err: np.ndarray
    pull_n: np.ndarray
    gdir: np.ndarray
    opposed: np.ndarray
    g: np.ndarray
    d: np.ndarray
    q: np.ndarray
    u_out: np.ndarray
    flags: np.ndarray
    everyone: np.ndarray
    no_pairs: np.ndarray


class Forces(NamedTuple):
    """force : (N, 3) F_i = -grad U_i; potential : (N,) U_i; obstacle_force : (N, 3) the
    obstacles' share of ``force`` (the escape's stall test)."""

    force: np.ndarray
    potential: np.ndarray
    obstacle_force: np.ndarray


class EscapeMemory(NamedTuple):
    """The escape's memory (``escape.EscapeState`` arrays, updated in place) and its
    re-entry buffers.

    draws : (N, 5) proposal random numbers from the run's Generator, ``n_ready[0]`` rows
    valid (0: none; the law consumes them and resets it); for a plug-in field the law
    asks Python for the repulsive potential of each proposal (``n_ready[1]`` rows of
    ``query`` (N, 2, 3): the proposed point and the vehicle's position, of vehicle
    ``query_vehicle`` (N,) int64) and reads the answers ``rep_u`` (N, 2) when
    ``n_ready[2]`` is 1.
    """

    timer_s: np.ndarray
    direction: np.ndarray
    active: np.ndarray
    active_since_s: np.ndarray
    pending: np.ndarray
    retry_left_s: np.ndarray
    n_proposals: np.ndarray
    counts: np.ndarray
    draws: np.ndarray
    n_ready: np.ndarray
    query: np.ndarray
    query_vehicle: np.ndarray
    rep_u: np.ndarray


class NeighbourView(NamedTuple):
    """on : use ``states``, else every vehicle sees the others' current ``p``; states :
    (N, N, 6) ``[i, j]`` sender j's (p, v) as i last received it; rx_step : (N, N) int64
    measurement steps of ``states`` ((0, 0): not tracked); compensate : predict the
    received positions over their age (``neighbour_compensation = "extrapolate"``)."""

    on: bool
    states: np.ndarray
    rx_step: np.ndarray
    compensate: bool


class Sensing(NamedTuple):
    """The sensing model (``dpafsa.sensing``): draws and buffers of one run.

    on : sensing is modelled (else the controller sees the true state); exchange :
    neighbour states travel with latency and loss; meas_steps (M,), errors (M, N, 6):
    the draws; cursor, held, ring, ring_m, marks : buffers (``sensing.new_state``);
    latency_steps, loss_p, loss_seeds : the exchange; neighbours : its output.
    """

    on: bool
    exchange: bool
    meas_steps: np.ndarray
    errors: np.ndarray
    cursor: np.ndarray
    held: np.ndarray
    ring: np.ndarray
    ring_m: np.ndarray
    marks: np.ndarray
    latency_steps: int
    loss_p: float
    loss_seeds: np.ndarray
    neighbours: NeighbourView


class PlanReference(NamedTuple):
    """A MILP plan (``allocation.milp``) the planned vehicles track: knots ``p``, ``v``
    (H + 1, N, 3), ``u`` (H, N, 3) from ``t0_s`` every ``dt_s``; leader_v (3,) the
    leader velocity of the plan; planned (N,) bool; stats (3,) the tracking error
    accumulated over the run (sum of squares [m^2], samples, max [m]); on : a plan is
    tracked."""

    on: bool
    t0_s: float
    dt_s: float
    p: np.ndarray
    v: np.ndarray
    u: np.ndarray
    leader_v: np.ndarray
    planned: np.ndarray
    stats: np.ndarray


class FilterParams(NamedTuple):
    """The decentralized safety filter: on; barrier : its parameters; geom, n_spheres,
    n_cylinders : the obstacles it sees; stats : (N_STATS,) accumulated statistics
    (``safety.STAT_*``)."""

    on: bool
    barrier: BarrierParams
    geom: np.ndarray
    n_spheres: int
    n_cylinders: int
    stats: np.ndarray


class Recording(NamedTuple):
    """Samples of a trajectory: steps (R,) int64 the control step of each sample; p, v, u
    (R, N, 3); leader_p, leader_v (R, 3); slot_of (R, N) int64 (global numbering);
    alive (R, N) bool; tracked : leader_p, leader_v hold the reference Eq. 8 tracked
    (:func:`~dpafsa.control.pipeline.tracked_reference`, ``metrics.reference: tracked``)
    instead of the virtual leader's state."""

    steps: np.ndarray
    p: np.ndarray
    v: np.ndarray
    u: np.ndarray
    leader_p: np.ndarray
    leader_v: np.ndarray
    slot_of: np.ndarray
    alive: np.ndarray
    tracked: bool


class Mission(NamedTuple):
    """What the compiled loop flies and where it records: n_steps; fail_t_s (N,) failure
    time of each vehicle [s] (inf: none); leader_p, leader_v (n_steps + 1, 3) the leader
    at every step; recording : the samples (:class:`Recording`)."""

    n_steps: int
    fail_t_s: np.ndarray
    leader_p: np.ndarray
    leader_v: np.ndarray
    recording: Recording


class AllocationState(NamedTuple):
    """The allocation the compiled loop runs itself (built-in allocators).

    on : allocation events run in the kernel (else the loop returns to Python for them);
    params : the allocator's ``kernel_spec(n_slots)``; geometry : Eq. 4's slots and
    centre; period_s : time to the next allocation after one [s]; next_alloc_s (1,)
    float64 : when the next one is due (read in every mode, written in the kernel);
    has_allocated (1,) bool : a warm start exists; n_events (1,) int64 : events run in
    the kernel since Python last looked; rng_state (6,) uint64 : the run's PCG64 state
    (``allocation.pcg64``; exported before and imported after each kernel call).
    """

    on: bool
    params: AllocParams
    geometry: Eq4Geometry
    period_s: float
    next_alloc_s: np.ndarray
    has_allocated: np.ndarray
    n_events: np.ndarray
    rng_state: np.ndarray


class Clock(NamedTuple):
    """Where the compiled loop stands: step k, next sample j, skip_alloc : the allocation
    due at k has run, next_change_s : time of the next formation change [s] (Python
    applies it), stop_k : return (``EV_PAUSE``) on reaching this step (progress)."""

    k: int
    j: int
    skip_alloc: bool
    next_change_s: float
    stop_k: int


# ---------------------------------------------------------------------------- builders


def _c(a, dtype=np.float64) -> np.ndarray:
    """A private writeable C-contiguous copy: one numba specialisation for every run."""
    return np.array(a, dtype=dtype, order="C")


def control_params(problem: Problem) -> ControlParams:
    """:class:`ControlParams` of ``problem`` (escape settings default when it has none)."""
    g, dyn, esc = problem.gains, problem.dynamics, problem.escape
    e = esc if esc is not None else EscapeParams()
    return ControlParams(
        dt_s=float(problem.dt_s),
        k1=float(g.k_u1),
        k2=float(g.k_u2),
        k3=float(g.k_u3),
        k0=float(g.k_pin),
        virtual_centre_weight=float(problem.virtual_centre_weight),
        a_max_mps2=float(dyn.a_max_mps2),
        v_max_mps=float(dyn.v_max_mps),
        saturate=bool(g.saturate_consensus),
        dense_limit=int(DENSE_FORCE_LIMIT),
        escape_on=esc is not None,
        stall_error_m=float(e.stall_error_m),
        stall_speed_mps=float(e.stall_speed_mps),
        stall_time_s=float(e.stall_time_s),
        lookahead_m=float(e.lookahead_m),
        hold_time_s=float(e.hold_time_s),
        clearance_m=float(e.clearance_m),
        retry_s=float(e.retry_s),
        t_initial=float(e.t_initial),
        cooling=float(e.cooling),
    )


NO_FIELD_PARAMS = np.zeros((2, 6))
"""``FieldParams.par`` of a plug-in field (never read)."""


def field_params(problem: Problem) -> FieldParams:
    """:class:`FieldParams` of ``problem``'s field and obstacles."""
    kernel_params = getattr(problem.field, "_kernel_params", None)
    par = kernel_params() if callable(kernel_params) else None
    obs = problem.obstacles
    if obs is None or len(obs) == 0:
        geom, ms, mc = np.zeros((0, 6)), 0, 0
    else:
        geom, ms, mc = obs._geometry, obs._n_spheres, obs._n_cylinders
    return FieldParams(
        compiled=par is not None,
        par=_c(NO_FIELD_PARAMS if par is None else par),
        geom=_c(geom),
        n_spheres=int(ms),
        n_cylinders=int(mc),
    )


def formation(slots, topology, slot_of: np.ndarray, slot_base: int) -> Formation:
    """:class:`Formation` of one slot set (``Problem.epochs``) flown by ``slot_of``."""
    return Formation(
        slots=_c(slots),
        receivers=_c(topology.receivers, np.int64),
        senders=_c(topology.senders, np.int64),
        pinned=_c(topology.pinned, np.bool_),
        slot_of=slot_of,
        slot_base=int(slot_base),
    )


def escape_memory(state: EscapeState) -> EscapeMemory:
    """:class:`EscapeMemory` over the arrays of ``state`` (shared, not copied)."""
    n = state.timer_s.shape[0]
    return EscapeMemory(
        timer_s=state.timer_s,
        direction=state.direction,
        active=state.active,
        active_since_s=state.active_since_s,
        pending=state.pending,
        retry_left_s=state.retry_left_s,
        n_proposals=state.n_proposals,
        counts=state.counts,
        draws=np.zeros((n, 5)),
        n_ready=np.zeros(3, dtype=np.int64),
        query=np.zeros((n, 2, 3)),
        query_vehicle=np.zeros(n, dtype=np.int64),
        rep_u=np.zeros((n, 2)),
    )


NO_VIEW = NeighbourView(False, np.zeros((0, 0, 6)), np.zeros((0, 0), np.int64), False)
"""Every vehicle sees the others' current positions."""


def neighbour_view(states: np.ndarray | None) -> NeighbourView:
    """The view of ``FormationController.step``'s ``neighbours`` (used as given)."""
    if states is None:
        return NO_VIEW
    return NeighbourView(True, states, NO_VIEW.rx_step, False)


def sensing(problem: Problem, rng: np.random.Generator) -> Sensing:
    """:class:`Sensing` of ``problem`` (draws taken from ``rng`` now; off: placeholders)."""
    n = problem.n_vehicles
    sens = getattr(problem, "sensing", None)
    if sens is None:
        return Sensing(
            on=False, exchange=False, meas_steps=np.zeros(0, np.int64),
            errors=np.zeros((0, n, 6)), cursor=np.zeros(1, np.int64), held=np.zeros((n, 6)),
            ring=np.zeros((1, 0, 6)), ring_m=np.full(1, -1, np.int64),
            marks=np.array([0, -1], np.int64), latency_steps=0, loss_p=0.0,
            loss_seeds=np.zeros(n, np.uint64), neighbours=NO_VIEW,
        )  # fmt: skip
    from dpafsa.sensing import draw_sensing, new_state

    d = draw_sensing(sens, rng, n_vehicles=n, dt_s=problem.dt_s, n_steps=problem.n_steps)
    st = new_state(d)
    view = NeighbourView(
        bool(d.exchange), st.last_rx, st.rx_step, bool(d.exchange and d.compensate)
    )
    return Sensing(
        on=True, exchange=bool(d.exchange), meas_steps=_c(d.meas_steps, np.int64),
        errors=_c(d.errors), cursor=st.cursor, held=st.held, ring=st.ring, ring_m=st.ring_m,
        marks=st.marks, latency_steps=int(d.latency_steps), loss_p=float(d.loss_p),
        loss_seeds=_c(d.loss_seeds, np.uint64), neighbours=view,
    )  # fmt: skip


def no_plan(n: int, stats: np.ndarray) -> PlanReference:
    """No plan tracked (``stats`` the run's accumulator)."""
    z = np.zeros((2, n, 3))
    return PlanReference(
        False, 0.0, 1.0, z, z.copy(), z[:1].copy(), np.zeros(3), np.zeros(n, np.bool_), stats
    )


def plan_reference(arrays, stats: np.ndarray) -> PlanReference:
    """:class:`PlanReference` of ``allocation.milp.plan_arrays``' result."""
    a = arrays
    return PlanReference(
        on=bool(a.planned.any()), t0_s=float(a.t0_s), dt_s=float(a.dt_s), p=_c(a.p),
        v=_c(a.v), u=_c(a.u), leader_v=_c(a.leader_v), planned=_c(a.planned, np.bool_),
        stats=stats,
    )  # fmt: skip


NO_BARRIER = BarrierParams(*([0.0] * 8), True, 0.0, 0.0, 0.0)
"""``FilterParams.barrier`` without a filter (never read)."""


def filter_params(problem: Problem) -> FilterParams:
    """:class:`FilterParams` of ``problem.safety`` (off: placeholders).

    ``on`` is True for the decentralized filter only; the centralized one (a QP per
    step, Clarabel) runs in Python on the compiled law's output.
    """
    n = problem.n_vehicles
    flt = getattr(problem, "safety", None)
    stats = np.zeros(N_STATS)
    if flt is None:
        return FilterParams(False, NO_BARRIER, np.zeros((0, 6)), 0, 0, stats)
    geom, ms, mc, prm = flt.kernel_args(n)
    return FilterParams(flt.mode == "decentralized", prm, _c(geom), int(ms), int(mc), stats)


def recording(n_steps: int, record_every: int, n: int, *, tracked: bool = False) -> Recording:
    """Preallocated samples at every ``record_every``-th step and the last one (``tracked``:
    record the reference Eq. 8 tracks as the leader, :class:`Recording`)."""
    every = max(1, int(record_every))
    rec = np.arange(0, n_steps + 1, every, dtype=np.int64)
    if rec[-1] != n_steps:
        rec = np.append(rec, np.int64(n_steps))
    r = len(rec)
    return Recording(
        steps=_c(rec, np.int64), p=np.empty((r, n, 3)), v=np.empty((r, n, 3)),
        u=np.zeros((r, n, 3)), leader_p=np.empty((r, 3)), leader_v=np.empty((r, 3)),
        slot_of=np.empty((r, n), dtype=np.int64), alive=np.empty((r, n), dtype=np.bool_),
        tracked=bool(tracked),
    )  # fmt: skip


def allocation_state(problem: Problem, slots: np.ndarray, *, in_kernel: bool) -> AllocationState:
    """:class:`AllocationState` of ``problem``'s allocator on the slot set ``slots``.

    ``in_kernel``: the caller checked that the allocator has a compiled event
    (``kernel_spec``) and takes the dense Eq. 4 matrix at this size.
    """
    alloc = problem.allocator
    params = alloc.kernel_spec(len(slots)) if in_kernel else alloc_params(0)
    renewal = getattr(alloc, "renewal_period_s", None)
    period = problem.alloc_period_s if renewal is None else renewal
    return AllocationState(
        on=bool(in_kernel),
        params=params,
        geometry=Eq4Geometry(_c(slots), problem.centre == "leader", bool(problem.planar_centre)),
        period_s=float(period),
        next_alloc_s=np.full(1, -np.inf),
        has_allocated=np.zeros(1, dtype=np.bool_),
        n_events=np.zeros(1, dtype=np.int64),
        rng_state=np.zeros(6, dtype=np.uint64),
    )


# ---------------------------------------------------------------------------- calls


def _layout_key(a):
    """What numba's type of ``a`` depends on, cheaply: arrays by dtype, ndim and flags
    (contiguity, writeability, alignment); structures by class and fields; scalars by
    class."""
    if isinstance(a, np.ndarray):
        return (a.dtype.str, a.ndim, a.flags.num)
    if isinstance(a, tuple):
        return (type(a), *map(_layout_key, a))
    return type(a)


class KernelCall:
    """Call a compiled function with its arguments' numba types computed cheaply.

    numba types a named tuple field by field in Python at every call (about 1 us per
    field, more for arrays).  Here each argument gets a small integer token: a
    structure seen before (the same object: the structures of a run are built once) by
    its identity, anything else by :func:`_layout_key` (the fields' classes, dtypes and
    array flags, which decide numba's type); ``numba.typeof`` runs once per token, and
    the compiled specialisation of a token tuple is called directly
    (``Dispatcher.compile`` + ``get_overload``).  The token tables are shared by every
    ``KernelCall``.
    """

    _MAX_BY_ID = 512  # structures remembered by identity (then forgotten, recomputed)
    _tokens: ClassVar[dict[tuple, int]] = {}  # layout key -> token
    _types: ClassVar[list] = []  # token -> numba type
    _by_id: ClassVar[dict[int, tuple]] = {}  # id -> (structure, token)

    def __init__(self, dispatcher) -> None:
        self.dispatcher = dispatcher
        self._entries: dict[tuple, object] = {}  # token tuple -> compiled entry point

    @classmethod
    def _token(cls, a) -> int:
        structure = isinstance(a, tuple)
        if structure:
            hit = cls._by_id.get(id(a))
            if hit is not None and hit[0] is a:
                return hit[1]
        key = _layout_key(a)
        tok = cls._tokens.get(key)
        if tok is None:
            tok = cls._tokens[key] = len(cls._types)
            cls._types.append(typeof(a))
        if structure:
            if len(cls._by_id) >= cls._MAX_BY_ID:
                cls._by_id.clear()
            cls._by_id[id(a)] = (a, tok)  # the object is kept: its id is not reused
        return tok

    def __call__(self, *args):
        toks = tuple(map(self._token, args))
        entry = self._entries.get(toks)
        if entry is None:
            sig = tuple(self._types[t] for t in toks)
            self.dispatcher.compile(sig)
            entry = self._entries[toks] = self.dispatcher.get_overload(sig)
        return entry(*args)
