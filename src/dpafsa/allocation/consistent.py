"""Temporally consistent allocation: Eq. 4 plus a price on switching slots (not in the paper).

The paper credits DPAF-SA's consistency to SA "using the previous solution as
prior knowledge"; its energy (J_d of Eq. 4) does not reward keeping a slot,
so an SA that reaches the optimum is exactly as memoryless as Hungarian.
Here the memory is part of the problem.  With ``previous`` the slot each
vehicle held after the last allocation, the penalised energy is

    J_lambda(slot_of) = sum_i cost[i, slot_of[i]] + price_m * #{i : slot_of[i] != previous[i]}

(``price_m`` [m of cost] per vehicle that changes slot).  The switching term
is linear in the assignment, so J_lambda is itself a linear assignment problem
on the augmented matrix ``cost + price_m * (1 - onehot(previous))``, solved
exactly by :func:`scipy.optimize.linear_sum_assignment`.  A hysteresis margin
then decides: the new assignment replaces ``previous`` only if it improves the
total by more than ``margin_m``, ``J(previous) - J_lambda(new) > margin_m``
(``previous`` switches nobody, so its penalised energy is its plain cost).

:class:`ConsistentAllocator` solves this exactly; :class:`PenalisedAnnealingAllocator`
minimises the same J_lambda with the paper's SA (warm-started from ``previous``)
and applies the same margin rule, so the two differ only in the solver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from dpafsa.allocation.annealing import SimulatedAnnealingAllocator
from dpafsa.allocation.registry import assignment_cost, check_cost, register_allocator
from dpafsa.allocation.sparse_assignment import SlotGrid, complete_with_free_slots, solve_points
from dpafsa.types import AllocationContext, Assignment

__all__ = [
    "ConsistentAllocator",
    "PenalisedAnnealingAllocator",
    "SwitchingCost",
    "switching_cost_matrix",
]


def _check_price(name: str, value: float) -> float:
    """A number >= 0 (``inf`` allowed: never switch once allocated), or raise naming ``name``."""
    if isinstance(value, bool):
        raise ValueError(f"{name}: expected a number >= 0, got {value!r}")
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number >= 0, got {value!r}") from None
    if math.isnan(value) or value < 0.0:
        raise ValueError(f"{name}: must be >= 0 (inf allowed), got {value!r}")
    return value


@dataclass(frozen=True)
class SwitchingCost:
    """The switching terms added to Eq. 4 (not in the paper).

    Parameters
    ----------
    price_m : float
        Price per vehicle whose slot changes [m of Eq. 4 cost], >= 0; ``inf``
        keeps the first assignment for good.
    margin_m : float
        Hysteresis margin [m of total cost], >= 0: a new assignment is taken
        only when it lowers the penalised total by more than this.
    """

    price_m: float = 1.0
    margin_m: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "price_m", _check_price("price_m", self.price_m))
        object.__setattr__(self, "margin_m", _check_price("margin_m", self.margin_m))

    def energy(self, cost: np.ndarray, slot_of: np.ndarray, previous: np.ndarray | None) -> float:
        """J_lambda of ``slot_of``: its Eq. 4 cost plus ``price_m`` per switched vehicle."""
        base = assignment_cost(cost, slot_of)
        if previous is None:
            return base
        n_sw = int(np.count_nonzero(slot_of != previous))
        return base + (self.price_m * n_sw if n_sw else 0.0)

    def decide(
        self,
        cost: np.ndarray,
        candidate: np.ndarray,
        previous: np.ndarray,
    ) -> tuple[np.ndarray, dict]:
        """Apply the margin: ``candidate`` if it improves on ``previous`` by > ``margin_m``.

        Returns the chosen (N,) int64 slots (a new array) and the ``info`` of the
        decision: ``penalised`` (J_lambda of the candidate), ``keep_cost``
        (J of ``previous``), ``improvement`` (their difference), ``switched``
        (vehicles that changed slot) and ``kept`` (previous kept).
        """
        keep = assignment_cost(cost, previous)
        pen = self.energy(cost, candidate, previous)
        improvement = keep - pen
        take = improvement > self.margin_m and not np.array_equal(candidate, previous)
        chosen = candidate.copy() if take else previous.copy()
        info = {
            "penalised": float(pen),
            "keep_cost": float(keep),
            "improvement": float(improvement),
            "switched": int(np.count_nonzero(chosen != previous)),
            "kept": not take,
        }
        return chosen, info


def switching_cost_matrix(cost: np.ndarray, previous: np.ndarray, price_m: float) -> np.ndarray:
    """``cost + price_m`` everywhere except at each vehicle's previous slot, (N, S) float64.

    Finite ``price_m`` only (an infinite price is handled by keeping ``previous``).
    """
    aug = cost + price_m
    rows = np.arange(cost.shape[0])
    aug[rows, previous] = cost[rows, previous]
    return aug


def _solve_lsap(cost: np.ndarray) -> np.ndarray:
    rows, cols = linear_sum_assignment(cost)
    slot_of = np.empty(cost.shape[0], dtype=np.int64)
    slot_of[rows] = cols
    return slot_of


@register_allocator("consistent")
@dataclass(frozen=True)
class ConsistentAllocator:
    """Exact optimum of Eq. 4 plus a switching price, with a hysteresis margin (not in the paper).

    Without ``previous`` (first call) this is the Hungarian optimum of Eq. 4.
    With it: the exact minimiser of J_lambda (module docstring) by
    ``linear_sum_assignment`` on the augmented matrix, taken only if it beats
    ``previous`` by more than ``margin_m``.  ``price_m = margin_m = 0`` gives
    Hungarian's optimal cost (and its assignment whenever the optimum is
    unique; on a tie ``previous`` is kept).

    Parameters
    ----------
    price_m : float
        Price per vehicle that changes slot [m], >= 0 (inf: never switch).
    margin_m : float
        Hysteresis margin on the total [m], >= 0.
    """

    price_m: float = 1.0
    margin_m: float = 0.0
    #: warm start of :meth:`allocate_points` (slot grid, last chosen slots, prices);
    #: speed only, never compared
    _points_state: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        sw = SwitchingCost(self.price_m, self.margin_m)
        object.__setattr__(self, "price_m", sw.price_m)
        object.__setattr__(self, "margin_m", sw.margin_m)

    @property
    def switching(self) -> SwitchingCost:
        return SwitchingCost(self.price_m, self.margin_m)

    def kernel_spec(self, n_slots: int):
        """Parameters of the compiled event (``event_kernels.allocate_event``)."""
        from dpafsa.allocation.event_kernels import ALLOC_CONSISTENT, alloc_params

        return alloc_params(ALLOC_CONSISTENT, price_m=self.price_m, margin_m=self.margin_m)

    def allocate_points(
        self,
        x: np.ndarray,
        y: np.ndarray,
        previous: np.ndarray | None,
        *,
        rng: np.random.Generator | None = None,
    ) -> Assignment:
        """The same decision from positions, without the dense matrix (scales to 10,000).

        J_lambda is minimised exactly by the sparse solver
        (:func:`~dpafsa.allocation.sparse_assignment.solve_points` with
        ``switch_price = price_m``, certified on the full problem), then the
        margin rule applies as in :meth:`allocate`.  ``x`` (N, d): positions
        relative to the formation centre; ``y`` (S, d): slot offsets
        (``c_ij = |x_i - y_j|``, Eq. 4).  The solver's prices warm-start the
        next call only when it continues from this call's result (as
        ``exact-sparse`` does).  ``rng`` is ignored.
        """
        x = np.ascontiguousarray(x, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64)
        st = self._points_state
        if st.get("grid") is None or not st["grid"].matches(y):
            st.clear()
            st["grid"] = SlotGrid(y)
        if previous is not None:
            previous = np.asarray(previous, dtype=np.int64)

        def costs(slot_of):
            d = x - y[slot_of]
            return np.sqrt(np.einsum("nk,nk->n", d, d))

        if previous is None:
            res = solve_points(x, y, None, grid=st["grid"])
            chosen = complete_with_free_slots(res.slot_of, len(y))  # FAILED: free slots
            prices = res.prices
            info = {}
        else:
            cand, prices, certified = previous, None, True  # infinite price: keep previous
            if not math.isinf(self.price_m):
                last = st.get("slot_of")
                same = last is not None and np.array_equal(last, previous)
                res = solve_points(
                    x, y, previous, switch_price=self.price_m,
                    prices=st.get("prices") if same else None, grid=st["grid"],
                )  # fmt: skip
                cand, prices, certified = res.slot_of, res.prices, bool(res.certified)
                if np.any(cand < 0):  # FAILED (no certificate beyond dense_limit)
                    cand, prices = previous, None
            keep = float(costs(previous).sum())
            n_sw = int(np.count_nonzero(cand != previous))
            pen = float(costs(cand).sum()) + (self.price_m * n_sw if n_sw else 0.0)
            improvement = keep - pen
            take = improvement > self.margin_m and n_sw > 0
            chosen = cand.copy() if take else previous.copy()
            info = {
                "penalised": pen,
                "keep_cost": keep,
                "improvement": improvement,
                "switched": int(np.count_nonzero(chosen != previous)),
                "kept": not take,
                "certified": certified,
            }
        st["slot_of"], st["prices"] = chosen.copy(), prices
        return Assignment(slot_of=chosen, cost=float(costs(chosen).sum()), n_evals=1, info=info)

    def allocate(
        self,
        cost: np.ndarray,
        previous: np.ndarray | None,
        *,
        rng: np.random.Generator | None = None,
        context: AllocationContext | None = None,
    ) -> Assignment:
        """Solve min J_lambda exactly and apply the margin.

        Parameters
        ----------
        cost : (N, S) float64, N <= S
            Cost matrix of Eq. 4 [m].
        previous : (N,) int64 or None
            Slot of each vehicle after the last allocation.
        rng, context : ignored (deterministic allocator).

        Returns
        -------
        Assignment
            ``cost`` is the plain Eq. 4 cost of the result; ``info`` holds
            ``penalised``, ``keep_cost``, ``improvement``, ``switched`` and
            ``kept`` (:meth:`SwitchingCost.decide`; empty on the first call).
        """
        cost, previous = check_cost(cost, previous)
        if previous is None:
            slot_of = _solve_lsap(cost)
            return Assignment(slot_of=slot_of, cost=assignment_cost(cost, slot_of), n_evals=1)
        sw = self.switching
        if math.isinf(sw.price_m):
            candidate = previous
        else:
            candidate = _solve_lsap(switching_cost_matrix(cost, previous, sw.price_m))
        slot_of, info = sw.decide(cost, candidate, previous)
        return Assignment(
            slot_of=slot_of, cost=assignment_cost(cost, slot_of), n_evals=1, info=info
        )


@register_allocator("sa-penalised")
@dataclass(frozen=True)
class PenalisedAnnealingAllocator:
    """The paper's SA (Eq. 5, Table 2) on the penalised energy J_lambda (not in the paper).

    The paper's "previous solution as prior knowledge" made explicit: the
    annealing is warm-started from ``previous`` as in DPAF-SA, but its energy
    is J_lambda (module docstring), passed to
    :class:`~dpafsa.allocation.annealing.SimulatedAnnealingAllocator` as the
    augmented cost matrix; the best assignment it finds then goes through the
    same margin rule as :class:`ConsistentAllocator`.  The first call (no
    ``previous``) anneals plain Eq. 4 from the identity, as ``sa`` does.

    Parameters
    ----------
    price_m, margin_m : switching price and margin (:class:`SwitchingCost`).
    t_initial, cooling, inner_iterations, t_min, move_probabilities, certify :
        the SA schedule (:class:`SimulatedAnnealingAllocator`; Table 2 defaults).
    """

    price_m: float = 1.0
    margin_m: float = 0.0
    t_initial: float = 500.0
    cooling: float = 0.95
    inner_iterations: int = 100
    t_min: float = 1e-3
    move_probabilities: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    certify: bool = True

    def __post_init__(self) -> None:
        sw = SwitchingCost(self.price_m, self.margin_m)
        object.__setattr__(self, "price_m", sw.price_m)
        object.__setattr__(self, "margin_m", sw.margin_m)
        sa = self.annealer
        object.__setattr__(self, "move_probabilities", sa.move_probabilities)

    @property
    def switching(self) -> SwitchingCost:
        return SwitchingCost(self.price_m, self.margin_m)

    def kernel_spec(self, n_slots: int):
        """Parameters of the compiled event (``event_kernels.allocate_event``) for S slots."""
        from dpafsa.allocation.event_kernels import ALLOC_SA_PENALISED, alloc_params

        return alloc_params(
            ALLOC_SA_PENALISED, price_m=self.price_m, margin_m=self.margin_m,
            sa=self.annealer._sa_params(n_slots),
        )  # fmt: skip

    @property
    def annealer(self) -> SimulatedAnnealingAllocator:
        return SimulatedAnnealingAllocator(
            t_initial=self.t_initial,
            cooling=self.cooling,
            inner_iterations=self.inner_iterations,
            t_min=self.t_min,
            move_probabilities=self.move_probabilities,
            certify=self.certify,
        )

    def allocate(
        self,
        cost: np.ndarray,
        previous: np.ndarray | None,
        *,
        rng: np.random.Generator,
        context: AllocationContext | None = None,
    ) -> Assignment:
        """Anneal J_lambda from ``previous`` and apply the margin.

        Parameters
        ----------
        cost : (N, S) float64, N <= S
            Cost matrix of Eq. 4 [m].
        previous : (N,) int64 or None
            Slot of each vehicle after the last allocation (warm start).
        rng : numpy.random.Generator
            Exactly one draw per call (the SA kernel's seed), also with an
            infinite price, so the generator advances the same way in every case.
        context : ignored.

        Returns
        -------
        Assignment
            ``cost`` is the plain Eq. 4 cost; ``info`` holds the SA's
            ``accepted``, ``outer_steps``, ``t_final``, ``seed`` and, after
            the first call, the decision of :meth:`SwitchingCost.decide`.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        cost, previous = check_cost(cost, previous)
        sa = self.annealer
        if previous is None:
            res = sa.allocate(cost, None, rng=rng)
            return Assignment(
                slot_of=res.slot_of,
                cost=assignment_cost(cost, res.slot_of),
                n_evals=res.n_evals,
                info=dict(res.info),
            )
        sw = self.switching
        if math.isinf(sw.price_m):
            # Nothing can beat previous; draw the seed all the same (one draw per call).
            seed = int(rng.integers(0, 2**63 - 1))
            slot_of, info = sw.decide(cost, previous, previous)
            info = {"seed": seed, **info}
            return Assignment(slot_of=slot_of, cost=assignment_cost(cost, slot_of), info=info)
        res = sa.allocate(switching_cost_matrix(cost, previous, sw.price_m), previous, rng=rng)
        slot_of, info = sw.decide(cost, np.asarray(res.slot_of, dtype=np.int64), previous)
        return Assignment(
            slot_of=slot_of,
            cost=assignment_cost(cost, slot_of),
            n_evals=res.n_evals,
            info={**res.info, **info},
        )
