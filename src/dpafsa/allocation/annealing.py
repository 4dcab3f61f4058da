"""Simulated-annealing allocation with warm start (Eq. 5, Fig. 3, Fig. 4 of the DPAF-SA paper).

The state is a permutation ``perm`` of all S slots; its first N entries are
the slots of the N vehicles (``slot_of = perm[:N]``) and the remaining S - N
entries are the free slots.  The energy is ``E = sum_i cost[i, perm[i]]``
(J_d of Eq. 4).  Three neighbour moves (Fig. 3) are drawn with configurable
probabilities: swap two entries, reverse a segment, and remove one entry and
re-insert it elsewhere.  Moves are accepted with the Metropolis rule of Eq. 5
and the temperature follows the geometric schedule of Table 2.

The whole annealing loop is one compiled numba kernel.  Random numbers come
from a SplitMix64 generator implemented inside the kernel and seeded by one
raw 64-bit draw from the caller's ``numpy.random.Generator``, so a result
depends only on the generator's state and the inputs, not on the process or
the machine.

Two kernels implement the same chain:

* ``anneal_small`` (S <= 16, the paper's swarm): the permutation is packed
  into one 64-bit integer (4 bits per position) and every move, whatever its
  kind, is a row of a precomputed table giving the source position of every
  position (:func:`move_table`).  Evaluating a move is a fixed-length loop
  over the N vehicle positions, so the random choice of the move kind and of
  its segment costs no mispredicted branches (docs/performance.md, "What one SA
  reallocation costs").
* ``anneal_kernel`` (any S, used for S > 16): incremental energy changes over
  the touched segment only, O(segment) per move instead of O(N).

Both accept with ``u < exp(-dE / T)``; ``exp`` is only called when dE / T falls
inside a narrow bracket, a table of bounds on ``-ln(u)`` for u's bin
(:data:`_LNU_LO`, :data:`_LNU_HI`), which gives exactly the decision the
comparison with ``exp`` gives.  The small kernel draws the next move's numbers
before the current move's accept branch (software pipelining), so the
bracket is ready before dE is and a mispredicted branch does not wait for the
generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dpafsa.allocation.annealing_kernels import (
    CERTIFIED,
    NO_PREVIOUS,
    SMALL_MAX_SLOTS,
    anneal_kernel,
    anneal_small,
    energy,
    move_table,
)
from dpafsa.allocation.registry import check_cost, register_allocator
from dpafsa.types import AllocationContext, Assignment

__all__ = ["SimulatedAnnealingAllocator"]


def _initial_permutation(previous: np.ndarray | None, n: int, s: int) -> np.ndarray:
    """Warm start: ``previous`` then the free slots in ascending order (identity if None)."""
    if previous is None:
        return np.arange(s, dtype=np.int64)
    free = np.ones(s, dtype=bool)
    free[previous] = False
    return np.concatenate([previous, np.flatnonzero(free)]).astype(np.int64)


def _check_positive_finite(name: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
    return value


@register_allocator("sa")
@dataclass(frozen=True)
class SimulatedAnnealingAllocator:
    """Simulated annealing over slot permutations, warm-started from the last allocation.

    Minimises J_d of Eq. 4 with the Metropolis rule of Eq. 5 of the DPAF-SA
    paper: a move with energy change dE is accepted if dE < 0, else with
    probability ``exp(-dE / T)`` (Boltzmann constant 1).  After every
    ``inner_iterations`` moves (L_iter) the temperature is multiplied by
    ``cooling`` (k); annealing stops once T < ``t_min``.  The defaults are
    Table 2 of the paper (T_c = 500, k = 0.95, L_iter = 100) plus the
    proposals of MODEL.md sec. 6 for what the paper leaves open
    (T_min = 1e-3, i.e. 256 outer steps and 25,600 moves; moves 1/3 each).

    The best permutation seen is returned; it replaces the warm start only
    when strictly better, so equal-cost alternatives never make a vehicle
    switch slots (temporal consistency).

    Parameters
    ----------
    t_initial : float
        Initial temperature T_c [m of cost], > 0.
    cooling : float
        Annealing coefficient k, in (0, 1).
    inner_iterations : int
        Moves per temperature L_iter, >= 1.
    t_min : float
        Stop temperature, in (0, t_initial).
    move_probabilities : (float, float, float)
        Probabilities of (swap, segment reversal, insertion) moves (Fig. 3);
        non-negative, summing to 1.
    certify : bool
        S <= 16 with a warm start: before annealing, check whether the answer is
        already known (``annealing_kernels.warm_start_certified``: the warm start is
        the exact optimum and every other assignment is worse by a clear margin, so
        the anneal, which keeps the warm start unless it sees a strictly lower
        energy, would return it).  Then the moves are skipped: the same slots, the
        same energy and the same one draw from ``rng``; only ``info`` differs
        (``certified`` True, ``accepted`` -1, ``outer_steps`` 0, ``n_evals`` 0).
        Not in the paper, which anneals at every event; ``False`` runs every move.

    Notes
    -----
    With fewer vehicles than slots (N < S) the permutation also holds the
    free slots at positions N..S-1, so moves can hand a vehicle a free slot.
    The first index of every move is a vehicle position, so no move is spent
    permuting free slots among themselves.

    Each call takes exactly one raw 64-bit draw from ``rng``
    (``rng.bit_generator.random_raw()``, which advances the generator as one
    ``rng.integers`` call does) as the kernel's SplitMix64 state; the result
    is bit-identical for the same generator state and inputs (up to the
    platform's ``exp``, which would have to differ in the last bit exactly at
    an acceptance threshold to matter).  ``cost`` of the result is the
    kernel's energy of ``slot_of`` (S <= 16: even and odd vehicles summed
    apart, then added; else summed in vehicle order).
    """

    t_initial: float = 500.0
    cooling: float = 0.95
    inner_iterations: int = 100
    t_min: float = 1e-3
    move_probabilities: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    certify: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.certify, bool | np.bool_):
            raise ValueError(f"certify: expected true or false, got {self.certify!r}")
        object.__setattr__(self, "certify", bool(self.certify))
        t_initial = _check_positive_finite("t_initial", self.t_initial)
        t_min = _check_positive_finite("t_min", self.t_min)
        if t_min >= t_initial:
            raise ValueError(f"t_min: must be < t_initial={t_initial!r}, got {t_min!r}")
        cooling = _check_positive_finite("cooling", self.cooling)
        if cooling >= 1.0:
            raise ValueError(f"cooling: must be in (0, 1), got {cooling!r}")
        iters = self.inner_iterations
        if isinstance(iters, bool) or not isinstance(iters, int | np.integer) or iters < 1:
            raise ValueError(f"inner_iterations: must be an integer >= 1, got {iters!r}")
        try:
            probs = np.asarray(self.move_probabilities, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(
                f"move_probabilities: expected three numbers, got {self.move_probabilities!r}"
            ) from None
        if probs.shape != (3,):
            raise ValueError(
                "move_probabilities: expected three numbers (swap, reversal, insertion), "
                f"got {self.move_probabilities!r}"
            )
        if not np.all(np.isfinite(probs)) or np.any(probs < 0.0):
            raise ValueError(
                f"move_probabilities: entries must be finite and >= 0, got {probs.tolist()}"
            )
        if abs(probs.sum() - 1.0) > 1e-9:
            raise ValueError(f"move_probabilities: must sum to 1, got sum {probs.sum()!r}")
        probs = probs / probs.sum()
        object.__setattr__(self, "t_initial", t_initial)
        object.__setattr__(self, "t_min", t_min)
        object.__setattr__(self, "cooling", cooling)
        object.__setattr__(self, "inner_iterations", int(iters))
        object.__setattr__(self, "move_probabilities", tuple(float(x) for x in probs))
        # Small kernel: move kind from a 32-bit uniform r, swap if r < thr1, reversal if
        # r < thr2 (cumulative probabilities times 2**32, rounded down; thr2 from
        # 1 - p_insertion, so a zero probability never draws its move).
        thr1 = min(int(probs[0] * 2.0**32), 2**32)
        thr2 = min(int((1.0 - probs[2]) * 2.0**32), 2**32)
        object.__setattr__(self, "_thresholds", (np.uint64(thr1), np.uint64(max(thr1, thr2))))

    def kernel_spec(self, n_slots: int):
        """Parameters of the compiled event (``event_kernels.allocate_event``) for S slots."""
        from dpafsa.allocation.event_kernels import ALLOC_SA, alloc_params

        return alloc_params(ALLOC_SA, sa=self._sa_params(n_slots))

    def _sa_params(self, n_slots: int):
        from dpafsa.allocation.event_kernels import sa_params

        return sa_params(
            t_initial=self.t_initial, cooling=self.cooling,
            inner_iterations=self.inner_iterations, t_min=self.t_min,
            move_probabilities=self.move_probabilities, thresholds=self._thresholds,
            n_slots=n_slots, certify=self.certify,
        )  # fmt: skip

    def allocate(
        self,
        cost: np.ndarray,
        previous: np.ndarray | None,
        *,
        rng: np.random.Generator,
        context: AllocationContext | None = None,
    ) -> Assignment:
        """Anneal from ``previous`` (or the identity) and return the best assignment seen.

        Parameters
        ----------
        cost : (N, S) float64, N <= S
            Cost matrix of Eq. 4 [m].
        previous : (N,) int64 or None
            Slot of each vehicle from the last call (warm start); ``None``
            starts from vehicle i -> slot i.
        rng : numpy.random.Generator
            Source of the kernel seed (exactly one raw 64-bit draw per call).
        context : AllocationContext, optional
            Ignored.

        Returns
        -------
        Assignment
            ``n_evals`` is the number of moves evaluated; ``info`` holds
            ``accepted`` (accepted moves), ``outer_steps`` (temperatures
            visited), ``t_final`` (last temperature at which moves were
            evaluated), ``seed`` (the kernel seed, to replay the call) and
            ``certified`` (the moves were skipped, see ``certify``).
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        # Fast path for what the controller passes (C-contiguous float64 cost, int64 or
        # no previous): the compiled small kernel checks finiteness and the previous
        # slots itself and reports a failure, which check_cost then explains.
        if not (
            type(cost) is np.ndarray
            and cost.dtype == np.float64
            and cost.ndim == 2
            and cost.flags.c_contiguous
            and (
                previous is None
                or (
                    type(previous) is np.ndarray
                    and previous.dtype == np.int64
                    and previous.shape == cost.shape[:1]
                )
            )
        ):
            cost, previous = check_cost(cost, previous)
            cost = np.ascontiguousarray(cost)
        n, s = cost.shape
        # One raw 64-bit draw: the kernel's SplitMix64 state.
        seed = int(rng.bit_generator.random_raw())
        if 1 <= n <= s <= SMALL_MAX_SLOTS and s >= 2:
            ok, best, e_best, accepted, outer, t_last = anneal_small(
                cost,
                NO_PREVIOUS if previous is None else previous,
                previous is not None,
                self.t_initial,
                self.cooling,
                self.inner_iterations,
                self.t_min,
                self._thresholds[0],
                self._thresholds[1],
                np.uint64(seed),
                move_table(n, s),
                self.certify,
            )
            if not ok:
                check_cost(cost, previous)  # raises the message for what is wrong
                raise RuntimeError("SA kernel refused inputs that check_cost accepts")
        else:
            cost, previous = check_cost(cost, previous)
            perm = _initial_permutation(previous, n, s)
            if n == 0 or s == 1:
                best, e_best, accepted, outer, t_last = perm[:n].copy(), 0.0, 0, 0, self.t_initial
                e_best = energy(cost, perm, n)
            else:
                p_swap, _, p_insertion = self.move_probabilities
                # Cumulative threshold taken as 1 - p_insertion, so p_insertion = 0 never
                # inserts.
                best, e_best, accepted, outer, t_last = anneal_kernel(
                    cost,
                    perm,
                    n,
                    self.t_initial,
                    self.cooling,
                    self.inner_iterations,
                    self.t_min,
                    p_swap,
                    1.0 - p_insertion,
                    np.uint64(seed),
                )
        info = {
            "accepted": accepted,
            "outer_steps": outer,
            "t_final": t_last,
            "seed": seed,
            "certified": accepted == CERTIFIED,
        }
        return Assignment(
            slot_of=best, cost=e_best, n_evals=outer * self.inner_iterations, info=info
        )
