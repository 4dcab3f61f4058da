"""Memoryless Hungarian allocation (Hungarian-DP baseline, Sec. 4.1 of the DPAF-SA paper)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from dpafsa.allocation.registry import assignment_cost, check_cost, register_allocator
from dpafsa.types import AllocationContext, Assignment

__all__ = ["HungarianAllocator"]


@register_allocator("hungarian")
class HungarianAllocator:
    """Exact linear-assignment optimum of Eq. 4 at every call (MODEL.md sec. 12).

    Uses :func:`scipy.optimize.linear_sum_assignment`; rectangular problems
    with fewer vehicles than slots leave the costliest slots free.  The
    allocator has no memory: ``previous`` is validated but does not influence
    the result, so equal-cost ties may switch slots from one call to the next.
    """

    def __repr__(self) -> str:
        return "HungarianAllocator()"

    def kernel_spec(self, n_slots: int):
        """Parameters of the compiled event (``event_kernels.allocate_event``)."""
        from dpafsa.allocation.event_kernels import ALLOC_HUNGARIAN, alloc_params

        return alloc_params(ALLOC_HUNGARIAN)

    def allocate(
        self,
        cost: np.ndarray,
        previous: np.ndarray | None,
        *,
        rng: np.random.Generator | None = None,
        context: AllocationContext | None = None,
    ) -> Assignment:
        """Solve the linear assignment problem of Eq. 4 exactly.

        Parameters
        ----------
        cost : (N, S) float64, N <= S
            Cost matrix of Eq. 4 [m].
        previous : (N,) int64 or None
            Validated, otherwise ignored (memoryless).
        rng : numpy.random.Generator, optional
            Ignored (deterministic allocator).
        context : AllocationContext, optional
            Ignored.

        Returns
        -------
        Assignment
            The minimum-cost assignment; ``n_evals = 1`` (one exact solve).
        """
        cost, _ = check_cost(cost, previous)
        rows, cols = linear_sum_assignment(cost)
        # For N <= S SciPy returns rows == arange(N); index by rows to be explicit.
        slot_of = np.empty(cost.shape[0], dtype=np.int64)
        slot_of[rows] = cols
        return Assignment(slot_of=slot_of, cost=assignment_cost(cost, slot_of), n_evals=1)
