"""Slot topology (Eq. 3, Eq. 9): which slots each slot listens to.

Edges are between *slots*, not vehicles: a UAV exchanges information with the
UAVs currently assigned to the neighbouring slots (paper Fig. 2b).  The graph
is stored as a directed edge list ``(receiver, sender)`` so that N = 10,000
needs no dense matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TOPOLOGIES = ("chain", "all-pinned", "ring", "complete", "matrix")


@dataclass(frozen=True)
class SlotTopology:
    """Directed slot graph.

    receivers, senders : (E,) int64; edge k means slot ``receivers[k]`` uses the
        state of slot ``senders[k]`` (a_ij = 1 with i = receiver, j = sender).
    pinned : (S,) bool; a_i0 = 1, slot i sees the virtual leader.
    """

    n_slots: int
    receivers: np.ndarray
    senders: np.ndarray
    pinned: np.ndarray

    def adjacency(self) -> np.ndarray:
        """Dense (S, S) a_ij (rows receive), for small S and for tests."""
        a = np.zeros((self.n_slots, self.n_slots))
        a[self.receivers, self.senders] = 1.0
        return a

    def laplacian(self) -> np.ndarray:
        """L = D - A with in-degree D (Eq. 3)."""
        a = self.adjacency()
        return np.diag(a.sum(axis=1)) - a


def make_topology(kind: str, n_slots: int, *, matrix=None, pinned=None) -> SlotTopology:
    """Build a slot topology.

    kind : ``chain`` (Eq. 9: leader -> slot 0 -> slot 1 -> ... , only slot 0
        pinned), ``all-pinned`` (every slot sees the leader, no slot edges),
        ``ring`` (chain plus last -> first, slot 0 pinned), ``complete`` (every
        slot sees every other, slot 0 pinned), ``matrix`` (explicit (S, S)
        0/1 ``matrix``, rows receive, with explicit ``pinned``).
    """
    if kind not in TOPOLOGIES:
        raise ValueError(f"topology.kind: unknown {kind!r}; allowed: {', '.join(TOPOLOGIES)}")
    s = n_slots
    idx = np.arange(s, dtype=np.int64)
    pin = np.zeros(s, dtype=bool)
    if kind == "chain":
        rec, snd = idx[1:], idx[:-1]
        pin[0] = True
    elif kind == "all-pinned":
        rec = snd = np.zeros(0, dtype=np.int64)
        pin[:] = True
    elif kind == "ring":
        rec, snd = idx, np.roll(idx, 1)
        if s == 1:
            rec = snd = np.zeros(0, dtype=np.int64)
        pin[0] = True
    elif kind == "complete":
        r, c = np.meshgrid(idx, idx, indexing="ij")
        off = r != c
        rec, snd = r[off], c[off]
        pin[0] = True
    else:
        if matrix is None or pinned is None:
            raise ValueError("topology: kind 'matrix' needs both 'matrix' and 'pinned'")
        a = np.asarray(matrix, dtype=np.float64)
        if a.shape != (s, s):
            raise ValueError(f"topology.matrix: expected shape ({s}, {s}), got {a.shape}")
        if not np.all((a == 0) | (a == 1)) or np.any(np.diag(a) != 0):
            raise ValueError("topology.matrix: entries must be 0 or 1 with a zero diagonal")
        pin = np.asarray(pinned, dtype=bool)
        if pin.shape != (s,):
            raise ValueError(f"topology.pinned: expected {s} booleans, got shape {pin.shape}")
        rec, snd = np.nonzero(a)
        rec, snd = rec.astype(np.int64), snd.astype(np.int64)
    topo = SlotTopology(s, np.asarray(rec, np.int64), np.asarray(snd, np.int64), pin)
    _check_rooted(topo)
    return topo


def _check_rooted(topo: SlotTopology) -> None:
    """Every slot must be reachable from the leader, or its error never converges."""
    reached = topo.pinned.copy()
    for _ in range(topo.n_slots):
        new = reached.copy()
        new[topo.receivers[reached[topo.senders]]] = True
        if np.array_equal(new, reached):
            break
        reached = new
    if not reached.all():
        bad = np.flatnonzero(~reached)[:5].tolist()
        raise ValueError(
            f"topology: slots {bad} cannot be reached from the leader (no pinned path); "
            "pin them or add edges"
        )
