"""The registered allocator ``exact-sparse``: the sparse solver with warm prices kept.

Split from :mod:`dpafsa.allocation.sparse_assignment` (the solver); this
module keeps the state between calls (last assignment, prices, slot grid).
"""

from __future__ import annotations

import math

import numpy as np

from dpafsa.allocation import sparse_assignment as _sa
from dpafsa.allocation.registry import assignment_cost, check_cost, register_allocator
from dpafsa.allocation.sparse_assignment import DEFAULT_K, SlotGrid, SparseAssignment
from dpafsa.types import AllocationContext, Assignment, Status

__all__ = ["SparseExactAllocator"]


def _to_assignment(res: SparseAssignment, cost_of) -> Assignment:
    slot_of = _sa.complete_with_free_slots(res.slot_of, len(res.prices))  # FAILED: free slots
    info = {
        "certified": res.certified,
        "objective": res.objective,
        "rounds": res.rounds,
        "augmentations": res.augmentations,
        "n_edges": res.n_edges,
        "k_max": res.k_max,
        **res.info,
    }
    return Assignment(
        slot_of=slot_of,
        cost=cost_of(slot_of),
        status=res.status,
        message=res.message,
        n_evals=res.augmentations,
        info=info,
    )


@register_allocator("exact-sparse")
class SparseExactAllocator:
    """Exact Eq. 4 assignment that scales to 10,000 vehicles (warm-started, certified).

    Not in the paper (its baselines are SA and the dense Hungarian method).
    Every call returns a minimum-cost assignment (the same total as
    :func:`scipy.optimize.linear_sum_assignment`), certified by LP duality on
    the full N x S problem; see the module docstring for the method and the
    fallback.  The slot prices of the last result are kept and warm-start the
    next call **only** when that call continues from it (``previous`` equals
    the last returned ``slot_of``, possibly with lost vehicles' rows removed);
    a first call (``previous is None``) always starts cold, so a run is a
    deterministic function of its inputs and never of an earlier run.

    Parameters
    ----------
    k : int
        Initial nearest-slot candidates per vehicle (default 8, grown where needed).
    switch_price : float
        Price of leaving the previous slot [m of cost], the temporally
        consistent objective ``c_ij + switch_price [j != previous_i]``;
        0 (default) is plain Eq. 4.  ``Assignment.cost`` is always the Eq. 4
        cost; ``info["objective"]`` includes the switching cost.

    Two entry points:

    - ``allocate(cost, previous, *, rng, context)`` (the Allocator protocol):
      reads the dense matrix (k cheapest per row by ``argpartition``; the
      certificate scans only rows it cannot bound).  Exact for any matrix.
    - ``allocate_points(x, y, previous, *, rng=None)``: positions only, no
      dense matrix: ``c_ij = |x_i - y_j|``.  For Eq. 4 pass
      ``x = p_alive - centre`` (N, 3) and ``y = slot offsets`` (S, 3), the
      values ``cost_matrix`` subtracts (then the costs agree with it
      bit for bit); for ``planar_centre`` pass their first two columns.
      The cell list over ``y`` is built once and reused while ``y`` is unchanged.
    """

    def __init__(self, k: int = DEFAULT_K, switch_price: float = 0.0) -> None:
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
            raise ValueError(f"k: must be an integer >= 1, got {k!r}")
        try:
            lam = float(switch_price)
        except (TypeError, ValueError):
            raise ValueError(f"switch_price: expected a number, got {switch_price!r}") from None
        if not (math.isfinite(lam) and lam >= 0.0):
            raise ValueError(f"switch_price: must be finite and >= 0, got {switch_price!r}")
        self.k = int(k)
        self.switch_price = lam
        self._last_slot_of: np.ndarray | None = None
        self._last_prices: np.ndarray | None = None
        self._grid: SlotGrid | None = None

    def __repr__(self) -> str:
        return f"SparseExactAllocator(k={self.k}, switch_price={self.switch_price})"

    def reset(self) -> None:
        """Forget the warm start (the next call starts cold)."""
        self._last_slot_of = None
        self._last_prices = None

    def _warm_prices(self, previous: np.ndarray | None, s: int) -> np.ndarray | None:
        last, prices = self._last_slot_of, self._last_prices
        if previous is None or last is None or prices is None or prices.shape != (s,):
            return None
        row_of = np.full(s, -1, dtype=np.int64)
        row_of[last] = np.arange(len(last))
        rows = row_of[previous]
        if np.any(rows < 0) or np.any(np.diff(rows) <= 0):
            return None
        return prices

    def _remember(self, res: SparseAssignment) -> None:
        if res.status == Status.OK:
            self._last_slot_of = res.slot_of.copy()
            self._last_prices = res.prices.copy()
        else:
            self.reset()

    def allocate(
        self,
        cost: np.ndarray,
        previous: np.ndarray | None,
        *,
        rng: np.random.Generator | None = None,
        context: AllocationContext | None = None,
    ) -> Assignment:
        """Minimum-cost assignment of the dense Eq. 4 matrix (Allocator protocol).

        Parameters
        ----------
        cost : (N, S) float64, N <= S
            Cost matrix of Eq. 4 [m].
        previous : (N,) int64 or None
            Slot of each vehicle from the last call; selects the warm start
            and the slot without switching price.
        rng : numpy.random.Generator, optional
            Ignored (deterministic allocator).
        context : AllocationContext, optional
            Ignored (use :meth:`allocate_points` to skip the dense matrix).

        Returns
        -------
        Assignment
            ``n_evals`` = augmenting paths; ``info``: certified, objective,
            rounds, augmentations, n_edges, k_max, warm, warm_matched,
            rows_ball_checked.
        """
        cost, previous = check_cost(cost, previous)
        warm = self._warm_prices(previous, cost.shape[1])
        res = _sa.solve_dense(cost, previous, switch_price=self.switch_price, prices=warm, k=self.k)
        self._remember(res)
        return _to_assignment(res, lambda slot_of: assignment_cost(cost, slot_of))

    def allocate_points(
        self,
        x: np.ndarray,
        y: np.ndarray,
        previous: np.ndarray | None,
        *,
        rng: np.random.Generator | None = None,
    ) -> Assignment:
        """Minimum-total-distance assignment from positions, without a dense matrix.

        Parameters
        ----------
        x : (N, d) float64
            Vehicle positions relative to the formation centre [m]
            (``p[alive] - centre``; x-y only for the planar form).
        y : (S, d) float64, S >= N
            Slot offsets [m] (same columns as ``x``).
        previous : (N,) int64 or None
            As in :meth:`allocate`.
        rng : numpy.random.Generator, optional
            Ignored.

        Returns
        -------
        Assignment
            As :meth:`allocate`; ``cost`` is ``sum_i |x_i - y_slot_of[i]|``.
        """
        y = np.ascontiguousarray(y, dtype=np.float64)
        x = np.ascontiguousarray(x, dtype=np.float64)
        if previous is not None:
            previous = np.asarray(previous, dtype=np.int64)
            n, s = x.shape[0], y.shape[0]
            if previous.shape != (n,):
                raise ValueError(f"previous: expected shape ({n},), got {previous.shape}")
            if np.any(previous < 0) or np.any(previous >= s) or len(np.unique(previous)) != n:
                raise ValueError(f"previous: must be {n} distinct slot indices in [0, {s})")
        if self._grid is None or not self._grid.matches(y):
            self._grid = SlotGrid(y)
            self.reset()
        warm = self._warm_prices(previous, y.shape[0])
        res = _sa.solve_points(
            x, y, previous, switch_price=self.switch_price, prices=warm, k=self.k,
            grid=self._grid,
        )  # fmt: skip
        self._remember(res)

        def cost_of(slot_of):
            d = x - y[slot_of]
            return float(np.sqrt(np.einsum("nk,nk->n", d, d)).sum())

        return _to_assignment(res, cost_of)
