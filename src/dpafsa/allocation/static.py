"""Static position allocation (SPA baseline, Sec. 4.1 of the DPAF-SA paper)."""

from __future__ import annotations

import numpy as np

from dpafsa.allocation.registry import assignment_cost, check_cost, register_allocator
from dpafsa.types import AllocationContext, Assignment

__all__ = ["StaticAllocator"]


@register_allocator("static")
class StaticAllocator:
    """Vehicle i keeps slot i for the whole run (MODEL.md sec. 12, "SPA").

    The first call (``previous is None``) assigns vehicle i to slot i; every
    later call returns ``previous`` unchanged, so when vehicles are lost the
    survivors keep the slots they had.
    """

    def __repr__(self) -> str:
        return "StaticAllocator()"

    def kernel_spec(self, n_slots: int):
        """Parameters of the compiled event (``event_kernels.allocate_event``)."""
        from dpafsa.allocation.event_kernels import ALLOC_STATIC, alloc_params

        return alloc_params(ALLOC_STATIC)

    def allocate(
        self,
        cost: np.ndarray,
        previous: np.ndarray | None,
        *,
        rng: np.random.Generator | None = None,
        context: AllocationContext | None = None,
    ) -> Assignment:
        """Return the fixed assignment.

        Parameters
        ----------
        cost : (N, S) float64, N <= S
            Cost matrix of Eq. 4 [m]; used only to validate and to report the cost.
        previous : (N,) int64 or None
            Slot of each vehicle from the last call; ``None`` on the first call.
        rng : numpy.random.Generator, optional
            Ignored (deterministic allocator).
        context : AllocationContext, optional
            Ignored.

        Returns
        -------
        Assignment
            ``slot_of = arange(N)`` on the first call, else a copy of ``previous``.
        """
        cost, previous = check_cost(cost, previous)
        n = cost.shape[0]
        slot_of = np.arange(n, dtype=np.int64) if previous is None else previous.copy()
        return Assignment(slot_of=slot_of, cost=assignment_cost(cost, slot_of))
