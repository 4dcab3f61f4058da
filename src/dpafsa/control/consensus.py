"""The fused consensus law of Eq. 8 (MODEL.md sec. 8)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dpafsa.dynamics import saturate_norm
from dpafsa.formation.topology import SlotTopology


@dataclass(frozen=True)
class ConsensusGains:
    """Gains of Eq. 8: k_u1 (position consensus and leader pinning), k_u2
    (velocity damping towards the leader velocity), k_u3 (repulsive force).

    k_u0 : the gain of the leader (pinning) term a_i0 (p_i - p_0 - c_i) alone, or
        None (the default) for k_u1, Eq. 8 as printed (MODEL.md sec. 8).  Not in
        the paper; a reading option (MODEL.md sec. 18).  :attr:`k_pin` is the gain
        the pinning term uses.

    saturate_consensus : if True (our default, not in the paper) the position
        terms of Eq. 8 (the two k_u1 terms) are saturated to a_max *before* the
        damping and repulsive terms are added, then the sum is saturated again.
        Without it a large formation error (k_u1 |x| can be tens of m/s^2)
        drowns the repulsion and vehicles fly into obstacles; saturating only the
        position part keeps the k_u2 damping intact (saturating the whole
        consensus part removes damping near a stall point and the vehicle
        oscillates in front of an obstacle forever).  False gives the literal
        Eq. 8 followed by one saturation.
    """

    k_u1: float
    k_u2: float
    k_u3: float
    saturate_consensus: bool = True
    k_u0: float | None = None

    def __post_init__(self) -> None:
        for name in ("k_u1", "k_u2", "k_u3"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val >= 0):
                raise ValueError(f"control.{name}: must be a finite number >= 0, got {val!r}")
        if self.k_u1 == 0 or self.k_u2 == 0:
            raise ValueError("control: k_u1 and k_u2 must be > 0 for the formation to converge")
        k0 = self.k_u0
        if k0 is not None and (isinstance(k0, bool) or not (np.isfinite(k0) and k0 > 0)):
            raise ValueError(f"control.k_u0: must be a finite number > 0 or null, got {k0!r}")

    @property
    def k_pin(self) -> float:
        """The gain of Eq. 8's leader (pinning) term: k_u0, or k_u1 when k_u0 is None."""
        return self.k_u1 if self.k_u0 is None else self.k_u0


def vehicle_of_slot(slot_of: np.ndarray, n_slots: int) -> np.ndarray:
    """Inverse of ``slot_of``: (S,) vehicle index per slot, -1 for an empty slot."""
    inv = np.full(n_slots, -1, dtype=np.int64)
    ok = slot_of >= 0
    inv[slot_of[ok]] = np.flatnonzero(ok)
    return inv


def consensus_input(
    p: np.ndarray,
    v: np.ndarray,
    offsets: np.ndarray,
    slot_of: np.ndarray,
    leader_p: np.ndarray,
    leader_v: np.ndarray,
    topology: SlotTopology,
    gains: ConsensusGains,
    force: np.ndarray,
    a_max_mps2: float,
    *,
    position: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 8, then saturation |u_i| <= a_max (see ``ConsensusGains.saturate_consensus``).

    u_i = - k_u1 sum_j a_ij [(p_i - c_i) - (p_j - c_j)] - k_u0 a_i0 (p_i - p_0 - c_i)
          - k_u2 (v_i - v_0) + k_u3 F_i

    with k_u0 = ``gains.k_pin`` (k_u1 unless ``gains.k_u0`` is set).  ``leader_p``,
    ``leader_v`` are the reference the law tracks: the virtual leader's state, or
    the reference moved towards the dynamic virtual centre
    (``control.virtual_centre_weight``, ``pipeline.tracked_reference``), which the
    caller computes.

    Parameters
    ----------
    p, v : (N, 3) positions [m] and velocities [m/s].
    offsets : (N, 3) c_i, the leader-relative offset each vehicle tracks [m]
        (its slot's offset, plus an escape detour when one is active).
    slot_of : (N,) slot of each vehicle, -1 for a lost vehicle (its row of u is 0).
    leader_p, leader_v : (3,) p_0, v_0.
    topology : slot graph; a_ij is taken through the current assignment
        (vehicle i listens to the vehicles now in the slots its slot listens to).
    force : (N, 3) F_i, the repulsive force -grad U (Eq. 6 or Eq. 7).
    position : (N, 3) the position terms if already computed by
        :func:`position_terms` for the same arguments (saves recomputing them).

    Notes
    -----
    Orphan rule (not in the paper): a vehicle whose slot is not pinned and none
    of whose sender slots is occupied (possible only after a vehicle is lost and
    fewer vehicles than slots remain) is pinned to the leader, whose trajectory
    every vehicle knows (Sec. 4.1); otherwise its error could never decay.
    """
    if position is None:
        position = position_terms(
            p, offsets, slot_of, leader_p, topology, gains.k_u1, k_u0=gains.k_pin
        )
    u_pos = position
    if gains.saturate_consensus:
        u_pos = saturate_norm(u_pos, a_max_mps2)
    u = u_pos - gains.k_u2 * (v - leader_v) + gains.k_u3 * force
    u[slot_of < 0] = 0.0
    return saturate_norm(u, a_max_mps2)


def position_terms(
    p: np.ndarray,
    offsets: np.ndarray,
    slot_of: np.ndarray,
    leader_p: np.ndarray,
    topology: SlotTopology,
    k_u1: float,
    *,
    k_u0: float | None = None,
) -> np.ndarray:
    """The two position terms of Eq. 8, unsaturated, (N, 3) [m/s^2]:
    -k_u1 sum_j a_ij [(p_i - c_i) - (p_j - c_j)] - k_u0 a_i0 (p_i - p_0 - c_i),
    k_u0 = k_u1 when None (Eq. 8 as printed)."""
    n = p.shape[0]
    alive = slot_of >= 0
    x = p - offsets - leader_p  # leader-relative formation error of each vehicle
    inv = vehicle_of_slot(slot_of, topology.n_slots)
    vr, vs = inv[topology.receivers], inv[topology.senders]
    ok = (vr >= 0) & (vs >= 0)
    vr, vs = vr[ok], vs[ok]
    acc = np.zeros((n, 3))
    np.add.at(acc, vr, x[vr] - x[vs])
    has_sender = np.zeros(n, dtype=bool)
    has_sender[vr] = True
    pinned = np.zeros(n, dtype=bool)
    pinned[alive] = topology.pinned[slot_of[alive]]
    pinned |= alive & ~has_sender
    k_pin = k_u1 if k_u0 is None else k_u0
    u_pos = -k_u1 * acc - k_pin * pinned[:, None] * x
    u_pos[~alive] = 0.0
    return u_pos
