"""The layout of one agent's observation vector (fixed size, documented in docs/learning.md)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ObservationLayout"]

#: Own part of the row: formation error (3) [m], velocity relative to the leader (3) [m/s],
#: slot offset (3) [m].
OWN = 9
#: Per neighbour: p_j - p_i (3) [m], v_j - v_i (3) [m/s], mask (1).
PER_NEIGHBOUR = 7
#: Per obstacle point: nearest surface point - p_i (3) [m], mask (1).
PER_OBSTACLE = 4


@dataclass(frozen=True)
class ObservationLayout:
    """Where each quantity sits in an agent's observation row (float32, ENU frame).

    ======================  =================================  =====================
    slice                   content                            unit
    ======================  =================================  =====================
    ``error``               e_i = p_i - (p_leader + c_i)       m
    ``velocity``            v_i - v_leader                     m/s
    ``slot``                c_i, the slot offset               m
    ``neighbour(q)``        q-th nearest alive vehicle j:      m, m/s, 1
                            p_j - p_i, v_j - v_i, mask
    ``obstacle(q)``         q-th nearest obstacle: nearest     m, 1
                            surface point - p_i, mask
    ======================  =================================  =====================

    Entries for a neighbour or obstacle that does not exist are zeros (mask 0);
    a vehicle without a slot (before the first allocation) has zero error and
    slot; a dead vehicle's row is zeros.
    """

    k_neighbours: int
    m_obstacle_points: int

    @property
    def size(self) -> int:
        """D = 9 + 7 k + 4 m."""
        return OWN + PER_NEIGHBOUR * self.k_neighbours + PER_OBSTACLE * self.m_obstacle_points

    error = slice(0, 3)
    velocity = slice(3, 6)
    slot = slice(6, 9)

    def neighbour(self, q: int) -> slice:
        """The q-th nearest neighbour's 7 entries (0 <= q < k)."""
        if not 0 <= q < self.k_neighbours:
            raise IndexError(f"neighbour {q}: the layout has {self.k_neighbours}")
        a = OWN + PER_NEIGHBOUR * q
        return slice(a, a + PER_NEIGHBOUR)

    def obstacle(self, q: int) -> slice:
        """The q-th nearest obstacle point's 4 entries (0 <= q < m)."""
        if not 0 <= q < self.m_obstacle_points:
            raise IndexError(f"obstacle {q}: the layout has {self.m_obstacle_points}")
        a = OWN + PER_NEIGHBOUR * self.k_neighbours + PER_OBSTACLE * q
        return slice(a, a + PER_OBSTACLE)
