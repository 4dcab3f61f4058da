"""Everything one run needs, as constructed core objects (built by ``scenario.build_problem``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dpafsa.control.consensus import ConsensusGains
from dpafsa.control.escape import EscapeParams
from dpafsa.dynamics import DoubleIntegrator
from dpafsa.formation.topology import SlotTopology
from dpafsa.sensing import SensingParams


@dataclass(frozen=True)
class SlotEpoch:
    """From ``t_s`` on the vehicles fly ``slots`` (S_k, 3) [m] with ``topology``.

    ``base`` is the index of this set's first slot in :attr:`Problem.all_slots`
    (trajectories record slots in that global numbering).
    """

    t_s: float
    slots: np.ndarray
    topology: SlotTopology
    base: int = 0


@dataclass(frozen=True)
class Problem:
    """A fully specified formation-flight problem.

    p0, v0 : (N, 3) initial positions [m] and velocities [m/s].
    leader : object with ``state(t_s) -> (p (3,), v (3,))``.
    slots : (S, 3) slot offsets from the leader [m], S >= N.
    topology : slot graph (Eq. 3, Eq. 9).
    obstacles : ``dpafsa.fields.ObstacleSet``.
    dynamics : Eq. 1 limits.
    gains : Eq. 8 gains.
    field : repulsive field (Eq. 6 or Eq. 7).
    allocator : ``dpafsa.allocation.Allocator``.
    alloc_period_s : time between reallocations [s] (0: every control step).
    centre : ``centroid`` (dynamic virtual centre, Eq. 4) or ``leader``.
    planar_centre : centroid of x-y only (the paper's writing) if True.
    escape : local-minimum escape parameters, or None (off).
    safety : ``dpafsa.safety.SafetyFilter`` applied after Eq. 8, or None (off; not in the paper).
    dt_s, t_end_s : control/integration step and run length [s].
    record_every : keep every k-th step in the trajectory.
    r_o_m, d_min_m, eps_m : UAV radius, safety distance, convergence threshold [m].
    fail_time_s : (N,) time each vehicle fails (inf: never).
    schedule : in-flight reconfigurations after t = 0 (:class:`SlotEpoch`, times
        increasing; ``formation.schedule``); empty for a fixed formation.
    sensing : what the controller sees (:class:`dpafsa.sensing.SensingParams`);
        None = the exact, current state (the paper's model).
    virtual_centre_weight : w in [0, 1], the weight of the dynamic virtual centre in
        the reference Eq. 8 tracks (``control.pipeline.tracked_reference``); the build
        sets ``control.virtual_centre_weight`` for the methods it applies to
        (``control.virtual_centre_for``), else 0 = the leader (MODEL.md sec. 18).
    metrics_reference : ``"leader"`` (the trajectory records the virtual leader) or
        ``"tracked"`` (it records the reference Eq. 8 tracked, so the metrics measure
        against it; ``metrics.reference``).
    """

    p0: np.ndarray
    v0: np.ndarray
    leader: Any
    slots: np.ndarray
    topology: SlotTopology
    obstacles: Any
    dynamics: DoubleIntegrator
    gains: ConsensusGains
    field: Any
    allocator: Any
    alloc_period_s: float
    dt_s: float
    t_end_s: float
    r_o_m: float
    d_min_m: float
    eps_m: float = 1.0
    centre: str = "centroid"
    planar_centre: bool = False
    escape: EscapeParams | None = None
    safety: Any = None
    record_every: int = 1
    fail_time_s: np.ndarray | None = None
    name: str = ""
    meta: dict = field(default_factory=dict)
    schedule: tuple[SlotEpoch, ...] = ()
    sensing: SensingParams | None = None
    virtual_centre_weight: float = 0.0
    metrics_reference: str = "leader"

    def __post_init__(self) -> None:
        w = self.virtual_centre_weight
        if isinstance(w, bool) or not (0.0 <= w <= 1.0):
            raise ValueError(f"virtual_centre_weight: must be in [0, 1], got {w!r}")
        if self.metrics_reference not in ("leader", "tracked"):
            raise ValueError(
                f"metrics_reference: {self.metrics_reference!r}; allowed: 'leader', 'tracked'"
            )

    @property
    def epochs(self) -> tuple[SlotEpoch, ...]:
        """The slot sets in time order, the initial one first (t_s = 0), with their bases."""
        out, base = [], 0
        for e in (SlotEpoch(0.0, self.slots, self.topology), *self.schedule):
            out.append(SlotEpoch(float(e.t_s), e.slots, e.topology, base))
            base += int(e.slots.shape[0])
        return tuple(out)

    @property
    def all_slots(self) -> np.ndarray:
        """Every slot set stacked (sum S_k, 3): the ``slots`` of recorded trajectories."""
        if not self.schedule:
            return np.array(self.slots)
        return np.concatenate([np.asarray(e.slots) for e in self.epochs])

    @property
    def n_vehicles(self) -> int:
        return int(self.p0.shape[0])

    @property
    def n_steps(self) -> int:
        return int(round(self.t_end_s / self.dt_s))
