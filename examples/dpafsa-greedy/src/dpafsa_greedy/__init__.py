"""Example dpafsa plug-in: greedy nearest-slot allocation as method ``greedy-dp``.

Importing this module (what the ``dpafsa.plugins`` entry point does) registers
the allocator ``greedy`` and the preset ``greedy-dp`` (greedy allocation, the
improved field of Eq. 7, no escape).  The allocator follows the protocol of
:class:`dpafsa.allocation.registry.Allocator`: it gets the Eq. 4 cost matrix
and the previous assignment and returns an :class:`dpafsa.types.Assignment`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dpafsa.allocation import register_allocator
from dpafsa.allocation.registry import assignment_cost, check_cost
from dpafsa.methods import MethodSpec, register_method
from dpafsa.types import AllocationContext, Assignment


@register_allocator("greedy")
@dataclass(frozen=True)
class GreedyAllocator:
    """Repeatedly give the globally cheapest remaining (vehicle, slot) pair (ties: lowest index)."""

    def allocate(
        self,
        cost: np.ndarray,
        previous: np.ndarray | None,
        *,
        rng: np.random.Generator,
        context: AllocationContext | None = None,
    ) -> Assignment:
        cost, previous = check_cost(cost, previous)
        n, s = cost.shape
        slot_of = np.full(n, -1, dtype=np.int64)
        work = cost.copy()
        for _ in range(n):
            i, j = np.unravel_index(int(np.argmin(work)), work.shape)
            slot_of[i] = j
            work[i, :] = np.inf
            work[:, j] = np.inf
        return Assignment(slot_of=slot_of, cost=assignment_cost(cost, slot_of))


register_method(
    MethodSpec("greedy-dp", "greedy", "cotangent", False, "greedy nearest-slot + improved field")
)
