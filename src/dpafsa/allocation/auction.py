"""Cold-start seed for the exact sparse solver: an epsilon-scaling auction on points.

Not in the paper.  After a shape change of thousands of vehicles (grid ->
rings, a 8 m grid -> a 6 m grid) every vehicle's optimal slot can lie far
beyond its nearest ones, and the prices must move everywhere: shortest
augmenting paths from zero prices on a k-nearest-slot graph then search much
of the swarm per path (measured: ~8 minutes at N = 10,000).  This module
computes near-optimal prices first, with Bertsekas' forward auction and
epsilon scaling, on the *full* N x S problem ``c_ij = |x_i - y_j|``, without
a cost matrix; :func:`~dpafsa.allocation.sparse_assignment.solve_points`
then takes them as a warm start, adds each vehicle's auction slot to its
candidates, and finishes with its exact solve and full-problem certificate.
The auction only decides speed; the optimum and its certificate come from
the exact solver.

Method (Bertsekas, "The auction algorithm: a distributed relaxation method
for the assignment problem", Ann. Oper. Res. 14, 1988; min-cost form):

- every unassigned vehicle i bids for the slot minimising ``c_ij + p_j`` and
  raises its price by ``(second best - best) + eps``; the slot's previous
  holder becomes unassigned (Gauss-Seidel, a FIFO queue of unassigned rows).
  A phase ends when every vehicle holds a slot; the result is eps-optimal
  (within ``N eps`` of the optimum).
- eps scaling: phases with ``eps0, eps0 / theta, ...`` down to ``eps_end``,
  keeping the prices and restarting the assignment, so the late (fine)
  phases start from prices that are already nearly right.
- one bid without scanning all S slots: the slots are cut into blocks of
  ~``block`` slots (strips in x, then blocks in y), each with its bounding box
  and its lowest price, so ``dist(x_i, box) + min price`` is a lower bound of
  ``c_ij + p_j`` over the block.  Blocks are scanned in order of that bound
  until it exceeds the second best found; the bid is the same as a full
  scan's (ties aside: the lower slot index in block order wins).
- N < S: S - N dummy bidders with cost 0 for every slot make the problem
  square (a forward auction with kept prices is not eps-optimal for
  rectangular problems otherwise); their bids need only the block minima.
- switching cost: with ``previous`` and ``switch_price`` the bid minimises
  ``c_ij + lam_i [j != previous_i] + p_j`` (the previous slot is checked
  first, then blocks with bound ``- lam_i`` removed only for that slot).

Defaults (not in the paper; measured on grid -> rings and 8 m -> 6 m grid
changes at N = 1,000 .. 10,000, ``python -m dpafsa.bench.scale``):
``eps0`` = 4 slot pitches (pitch = ``sqrt(area / S)``, the slots' mean
spacing), ``eps_end = eps0 / 1000``, ``theta = 8``, ``block = 64``.  Measured
on the swarm-10k grid -> rings change: eps0 of 1 pitch needs 80 bids per
vehicle (4.1 s), 4 pitches 45 (2.2 s), 8-16 pitches 50; eps_end = eps0 / 100
leaves more to the exact polish, eps0 / 4000 spends more bids.

Deterministic: no random numbers; the same inputs give the same bids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from dpafsa.allocation._block_kernels import box_dist, slot_blocks

__all__ = ["AuctionSeed", "auction_points", "slot_pitch"]

#: not in the paper; our default (module docstring): eps0 = EPS0_PITCHES slot pitches
EPS0_PITCHES = 4.0
#: not in the paper; our default (module docstring): eps_end = eps0 / EPS_RATIO
EPS_RATIO = 1000.0
#: not in the paper; our default: eps shrinks by this factor per phase
THETA = 8.0
#: not in the paper; our default: slots per block of the bid's lower bounds
BLOCK = 64


@dataclass(frozen=True)
class AuctionSeed:
    """Result of :func:`auction_points`.

    slot_of : (N,) int64, distinct slots (an eps_end-optimal assignment).
    prices : (S,) float64, auction prices p (min-cost form: a vehicle pays
        ``c_ij + p_j``); the dual slot prices of the exact solver are ``-p``.
    eps_end : float, final eps [m]: ``sum c <= optimum + N eps_end``.
    bids, phases : int, work done.
    """

    slot_of: np.ndarray
    prices: np.ndarray
    eps_end: float
    bids: int
    phases: int


@njit(cache=True)
def _phase(x, yp, price, block_of, bstart, box_lo, box_hi, bmin, prev, lam, eps, owner, held):
    """One auction phase (all rows unassigned at the start); returns the number of bids.

    ``yp``, ``price``, ``owner``, ``prev`` are in block order; ``bmin`` the
    lowest price per block.  Rows ``i >= len(x)`` of ``held`` are dummy
    bidders with cost 0 for every slot (N < S: they make the problem square,
    so the result is eps-optimal for the real rows too).  On return
    ``held[i]`` is row i's slot.
    """
    n_real, d = x.shape
    n = held.shape[0]
    n_b = bstart.shape[0] - 1
    queue = np.empty(n, np.int64)
    for i in range(n):
        queue[i] = i
        held[i] = -1
    for j in range(owner.shape[0]):
        owner[j] = -1
    lb = np.empty(n_b)
    done = np.zeros(n_b, np.bool_)
    head = 0
    count = n
    bids = 0
    while count > 0:
        i = queue[head]
        head = head + 1 if head + 1 < n else 0
        count -= 1
        best = np.inf
        second = np.inf
        jb = -1
        real = i < n_real
        pj = prev[i] if real else -1
        if pj >= 0:  # the previous slot carries no switching price
            acc = 0.0
            for k in range(d):
                t = x[i, k] - yp[pj, k]
                acc += t * t
            best = math.sqrt(acc) + price[pj] - lam[i]
            jb = pj
        for b in range(n_b):  # a dummy bidder (cost 0): the block's lowest price
            lb[b] = (box_dist(x, i, box_lo, box_hi, b) if real else 0.0) + bmin[b]
            done[b] = False
        while True:
            m = np.inf
            mb = -1
            for b in range(n_b):
                if not done[b] and lb[b] < m:
                    m = lb[b]
                    mb = b
            if mb < 0 or m >= second:
                break
            done[mb] = True
            for j in range(bstart[mb], bstart[mb + 1]):
                if j == pj:
                    continue
                acc = 0.0
                for k in range(d if real else 0):
                    t = x[i, k] - yp[j, k]
                    acc += t * t
                w = math.sqrt(acc) + price[j]
                if w < second:
                    if w < best:
                        second = best
                        best = w
                        jb = j
                    else:
                        second = w
        if second == np.inf:  # a single slot
            second = best
        price[jb] += second - best + eps
        b = block_of[jb]
        low = np.inf
        for j in range(bstart[b], bstart[b + 1]):
            low = min(low, price[j])
        bmin[b] = low
        loser = owner[jb]
        owner[jb] = i
        held[i] = jb
        bids += 1
        if loser >= 0:
            held[loser] = -1
            q = head + count
            if q >= n:
                q -= n
            queue[q] = loser
            count += 1
    return bids


def slot_pitch(y: np.ndarray) -> float:
    """Mean slot spacing [m]: sqrt(area / S) on the two widest axes; length / (S - 1) on a line."""
    span = np.sort(np.ptp(y, axis=0))[::-1]
    span = span[span > 1e-9 * max(float(span[0]) if len(span) else 0.0, 1.0)]
    s = y.shape[0]
    if len(span) == 0:
        return 1.0
    if len(span) == 1:
        return float(span[0]) / max(s - 1, 1)
    return math.sqrt(float(span[0] * span[1]) / s)


def auction_points(
    x: np.ndarray,
    y: np.ndarray,
    previous: np.ndarray | None = None,
    *,
    switch_price: float | np.ndarray = 0.0,
    eps0: float | None = None,
    eps_end: float | None = None,
    theta: float = THETA,
    block: int = BLOCK,
) -> AuctionSeed:
    """Eps-optimal assignment of points ``x`` (N, d) to ``y`` (S, d), N <= S, and its prices.

    Minimises ``sum_i |x_i - y_slot_of[i]| (+ switch_price_i [slot_of[i] !=
    previous_i])`` to within ``N * eps_end``.  Inputs are assumed checked
    (finite, N <= S, ``previous`` distinct or -1) by the caller,
    :func:`~dpafsa.allocation.sparse_assignment.solve_points`.  See the
    module docstring for the method and the defaults.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    n, s = x.shape[0], y.shape[0]
    if n > s or n == 0:
        raise ValueError(f"auction_points: need 1 <= N <= S, got N = {n}, S = {s}")
    if eps0 is None:
        eps0 = EPS0_PITCHES * slot_pitch(y)
    if eps_end is None:
        eps_end = eps0 / EPS_RATIO
    if not (eps0 > 0 and eps_end > 0 and theta > 1 and block >= 1):
        raise ValueError("auction_points: need eps0 > 0, eps_end > 0, theta > 1, block >= 1")
    perm, bstart, box_lo, box_hi = slot_blocks(y, int(block))
    yp = np.ascontiguousarray(y[perm])
    block_of = np.repeat(np.arange(len(bstart) - 1, dtype=np.int64), np.diff(bstart))
    pos = np.empty(s, np.int64)
    pos[perm] = np.arange(s)
    prev = np.full(n, -1, np.int64)
    lam = np.zeros(n)
    if previous is not None:
        previous = np.asarray(previous, dtype=np.int64)
        has = previous >= 0
        prev[has] = pos[previous[has]]
        lam = np.broadcast_to(np.asarray(switch_price, dtype=np.float64), (n,)).copy()
        lam[~has] = 0.0
    price = np.zeros(s)
    bmin = np.zeros(len(bstart) - 1)
    owner = np.empty(s, np.int64)
    held = np.empty(s, np.int64)  # rows n..s-1: dummy bidders (N < S)
    eps = float(eps0)
    bids = phases = 0
    while True:
        bids += _phase(x, yp, price, block_of, bstart, box_lo, box_hi, bmin, prev, lam, eps,
                       owner, held)  # fmt: skip
        phases += 1
        if eps <= eps_end:
            break
        eps = max(eps / theta, eps_end)
    prices = np.empty(s)
    prices[perm] = price
    return AuctionSeed(
        slot_of=perm[held[:n]], prices=prices, eps_end=float(eps_end), bids=int(bids), phases=phases
    )
