"""Compiled kernels of the SA allocator (:mod:`dpafsa.allocation.annealing`).

The Metropolis bracket on ``-ln(u)``, the packed small kernel (S <= 16) with
its move table, and the general kernel, drawing from SplitMix64
(:mod:`dpafsa.numerics.splitmix`); see the annealing module's docstring for the
method.  Split from it by responsibility (kernels here, the allocator and its
checks there).  Public for the allocator, the compiled allocation event
(:mod:`dpafsa.allocation.event_kernels`) and the SA benchmark
(:mod:`dpafsa.bench.allocation`, which times the kernels' parts).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from dpafsa.numerics.splitmix import splitmix64, unit_float

NO_PREVIOUS = np.zeros(0, dtype=np.int64)
"""``previous`` of :func:`anneal_small` on a first call (no warm start)."""

# Bit masks and shifts of the draws (SplitMix64 outputs, dpafsa.numerics.splitmix).
_LO32 = np.uint64(0xFFFFFFFF)
_SH32 = np.uint64(32)
_M4 = np.uint64(15)
_SH4 = np.uint64(4)
_ONE = np.uint64(1)
_C16 = np.uint64(16)

# Bracket of -ln(u) for the Metropolis test u < exp(-x) <=> x < -ln(u): for u in
# [j, j + 1) / 2**10 (j = the top 10 bits of u), _LNU_LO[j] < -ln(u) <= _LNU_HI[j], with a
# relative margin of 1e-9 on both sides (far above the rounding of -ln, of the bin edges
# or of libm's exp).  So x = de / T < _LNU_LO[j] accepts, x >= _LNU_HI[j] rejects, and
# only the moves in between (probability 2**-10 of the uphill moves) need exp itself:
# the decisions are exactly those of ``u < exp(-x)``.  The bounds depend on u only, so
# with the draws pipelined they are ready before de is.
_LNU_BITS = 10
_LNU_SHIFT = np.uint64(64 - _LNU_BITS)
_LNU_EDGES = np.arange(2**_LNU_BITS + 1) / 2.0**_LNU_BITS
with np.errstate(divide="ignore"):
    _LNU_LO = -np.log(_LNU_EDGES[1:]) * (1.0 - 1e-9)
    _LNU_HI = -np.log(_LNU_EDGES[:-1]) * (1.0 + 1e-9)  # [0] = inf: u < 2**-10 never rejects here
SMALL_MAX_SLOTS = 16
"""Most slots of :func:`anneal_small`: it packs S positions of 4 bits in one uint64."""

CERTIFY_REL = 1e-9
"""Relative gap of :func:`warm_start_certified`: the runner-up must be worse than the warm
start by more than ``CERTIFY_REL * sum_i max_j |cost[i, j]|`` (rounding of a sum of at
most 16 terms is below 4e-15 of that)."""

CERTIFIED = -1
"""``accepted`` of :func:`anneal_small` when the anneal was not run because
:func:`warm_start_certified` proved its answer (then ``outer`` is 0 and ``t_last`` is
``t_initial``)."""


@njit(cache=True)
def energy(cost, perm, n):
    """Exact energy ``sum_{k<n} cost[k, perm[k]]``, summed in index order."""
    e = 0.0
    for k in range(n):
        e += cost[k, perm[k]]
    return e


@njit(cache=True)
def warm_start_certified(cost, previous):
    """True if the anneal from ``previous`` provably returns ``previous`` itself.

    The anneal replaces the warm start only by an assignment of strictly lower
    computed energy.  This shows that none exists: every other assignment is worse
    than ``previous`` by more than a margin (:data:`CERTIFY_REL` of the cost scale)
    far above rounding.

    Any other assignment differs from ``previous`` by disjoint exchanges, each one
    an assignment of its own: a cycle (vehicles take each other's slots) or a chain
    (a vehicle takes a free slot, another takes its slot, ..., the first slot of the
    chain falls free).  Its excess energy is the sum of the exchanges' excesses, so
    the runner-up is a single exchange: the minimum-weight cycle of the graph whose
    nodes are the vehicles and, when S > N, one node F for the free slots, with
    edge a -> b of weight ``cost[a, previous[b]] - cost[a, previous[a]]`` (a takes b's
    slot), a -> F the best free slot's ``cost[a, f] - cost[a, previous[a]]`` and
    F -> b of weight 0 (b's slot falls free).  Floyd-Warshall finds it in
    O((N + 1)^3) (a few hundred additions at N = 8; the N + 1 exact solves this
    replaced cost ~10x more); a negative cycle (``previous`` not the optimum) gives
    a negative minimum.  The minimum, less a bound on its rounding, must exceed the
    margin.  Returns False (the caller then anneals as always) on any doubt:
    ``previous`` not the optimum, a runner-up within the margin (ties, near-ties, a
    flat cost).  ``cost`` (N, S) finite, 1 <= N <= S; ``previous`` (N,) distinct
    slots in [0, S).
    """
    n, s = cost.shape
    scale = 0.0
    for i in range(n):
        m = 0.0
        for j in range(s):
            m = max(m, abs(cost[i, j]))
        scale += m
    free = s > n
    nodes = n + 1 if free else n
    held = np.zeros(s, dtype=np.bool_)
    for i in range(n):
        held[previous[i]] = True
    d = np.empty((nodes, nodes))
    for a in range(n):
        own = cost[a, previous[a]]
        for b in range(n):
            d[a, b] = np.inf if a == b else cost[a, previous[b]] - own
        if free:
            best = np.inf
            for f in range(s):
                if not held[f]:
                    best = min(best, cost[a, f] - own)
            d[a, n] = best
    if free:
        for b in range(n):
            d[n, b] = 0.0
        d[n, n] = np.inf
    for k in range(nodes):  # Floyd-Warshall: d[i, j] the lightest walk i -> j
        for i in range(nodes):
            dik = d[i, k]
            if dik == np.inf:
                continue
            for j in range(nodes):
                x = dik + d[k, j]
                if x < d[i, j]:
                    d[i, j] = x
    gap = np.inf
    for i in range(nodes):
        gap = min(gap, d[i, i])
    # each edge weight and each partial sum of a cycle (<= nodes edges, every vehicle
    # once, |terms| summing to <= 2 scale) rounds by <= eps of the running magnitude
    rounding = 4.0 * (nodes + 1) * np.finfo(np.float64).eps * scale
    return gap - rounding > CERTIFY_REL * scale


@njit(cache=True)
def anneal_kernel(
    cost, perm, n, t_initial, cooling, inner_iterations, t_min, c_swap, c_reversal, seed
):
    """Anneal ``perm`` in place; return the best vehicle slots seen and run statistics.

    Parameters
    ----------
    cost : (N, S) float64, C-contiguous
    perm : (S,) int64
        Initial permutation (warm start); modified in place.
    n : int
        Number of vehicles N >= 1 (requires S >= 2).
    t_initial, cooling, inner_iterations, t_min : schedule (see the allocator).
    c_swap, c_reversal : float
        Cumulative move probabilities: swap if u < c_swap, reversal if
        u < c_reversal, insertion otherwise.
    seed : uint64
        SplitMix64 seed.

    Returns
    -------
    best : (N,) int64, e_best : float, accepted : int, outer : int, t_last : float
    """
    s = perm.shape[0]
    n_u = np.uint64(n)
    s_minus_1 = np.uint64(s - 1)
    state = np.uint64(seed)
    e_cur = energy(cost, perm, n)
    e_best = e_cur
    best = perm[:n].copy()
    accepted = 0
    outer = 0
    t = t_initial
    t_last = t_initial
    while t >= t_min:
        inv_t = 1.0 / t
        for _ in range(inner_iterations):
            state, z = splitmix64(state)
            u_move = unit_float(z)
            # One 64-bit draw gives two 32-bit indices (multiply-shift, exact in uint64):
            # a uniform in [0, N) is always a vehicle position, b uniform in [0, S) minus a.
            state, z = splitmix64(state)
            a = np.int64(((z >> _SH32) * n_u) >> _SH32)
            b = np.int64(((z & _LO32) * s_minus_1) >> _SH32)
            if b >= a:
                b += 1
            # Energy change over the touched vehicle positions (< n) only; free
            # positions (>= n) carry no cost.
            if u_move < c_swap:
                kind = 0
                p_a = perm[a]
                p_b = perm[b]
                de = cost[a, p_b] - cost[a, p_a]
                if b < n:
                    de += cost[b, p_a] - cost[b, p_b]
            elif u_move < c_reversal:
                kind = 1
                # Positions i < j exchange entries pairwise, from the outside in;
                # once i reaches the free positions both ends are free.
                i = min(a, b)
                j = max(a, b)
                de = 0.0
                while i < j and i < n:
                    p_i = perm[i]
                    p_j = perm[j]
                    de += cost[i, p_j] - cost[i, p_i]
                    if j < n:
                        de += cost[j, p_i] - cost[j, p_j]
                    i += 1
                    j -= 1
            else:
                # Remove the entry at a and re-insert it at b, shifting the ones between.
                kind = 2
                de = 0.0
                if a < b:
                    for k in range(a, min(b, n)):
                        de += cost[k, perm[k + 1]] - cost[k, perm[k]]
                    if b < n:
                        de += cost[b, perm[a]] - cost[b, perm[b]]
                else:
                    de += cost[b, perm[a]] - cost[b, perm[b]]
                    for k in range(b + 1, a + 1):
                        de += cost[k, perm[k - 1]] - cost[k, perm[k]]

            # Metropolis rule, Eq. 5 (Boltzmann constant 1, energies in metres); a
            # downhill move draws no uniform.
            if de < 0.0:
                accept = True
            else:
                state, z = splitmix64(state)
                accept = _metropolis(de, inv_t, z)
            if not accept:
                continue

            accepted += 1
            if kind == 0:
                perm[a], perm[b] = perm[b], perm[a]
            elif kind == 1:
                i = min(a, b)
                j = max(a, b)
                while i < j:
                    perm[i], perm[j] = perm[j], perm[i]
                    i += 1
                    j -= 1
            else:
                moved = perm[a]
                if a < b:
                    for k in range(a, b):
                        perm[k] = perm[k + 1]
                else:
                    for k in range(a, b, -1):
                        perm[k] = perm[k - 1]
                perm[b] = moved

            e_cur += de
            if e_cur < e_best:
                # Candidate best: recompute exactly (also removes drift of the running
                # sum) and replace only if strictly better, so ties keep the warm start.
                e_cur = energy(cost, perm, n)
                if e_cur < e_best:
                    e_best = e_cur
                    best[:] = perm[:n]
        t_last = t
        t *= cooling
        outer += 1
    return best, e_best, accepted, outer, t_last


@njit(cache=True)
def _metropolis(de, inv_t, z):
    """Metropolis rule of Eq. 5: accept if ``de < 0`` or ``u < exp(-de / T)``.

    ``inv_t`` is 1 / T; ``u`` is the top 53 bits of ``z`` as a float in [0, 1).
    ``exp`` is evaluated only when x = de / T lies inside the bracket
    ``[_LNU_LO[j], _LNU_HI[j])`` of u's bin j, so the result is exactly that of the
    plain comparison (for every input: both use the same x).  A downhill move needs
    no separate test: x < 0 <= the lower bound accepts it (one branch decides, not a
    second one on the sign of de, which is a coin flip at high T).
    """
    j = z >> _LNU_SHIFT
    x = de * inv_t
    if x < _LNU_LO[j]:
        return True
    if x >= _LNU_HI[j]:
        return False
    return unit_float(z) < np.exp(-x)


@njit(cache=True)
def _packed_energy(c16, packed, n):
    """Energy of a packed permutation on the padded cost: even and odd positions apart."""
    e0 = 0.0
    e1 = 0.0
    k = 0
    while k + 1 < n:
        e0 += c16[np.uint64(16 * k) + ((packed >> np.uint64(4 * k)) & _M4)]
        e1 += c16[np.uint64(16 * k + 16) + ((packed >> np.uint64(4 * k + 4)) & _M4)]
        k += 2
    if k < n:
        e0 += c16[np.uint64(16 * k) + ((packed >> np.uint64(4 * k)) & _M4)]
    return e0 + e1


@njit(cache=True)
def _moved_energy(c16, packed, table, row, width):
    """Energy after the move in table row ``row``: even and odd positions summed apart.

    ``width`` (8 or 16, a constant at each call site, so the loop is unrolled) covers
    the N vehicle positions; rows k >= N of ``c16`` are zero and add exact zeros.
    """
    e0 = 0.0
    e1 = 0.0
    for k in range(0, width, 2):
        idx = row + np.uint64(k)
        ck = np.uint64(16 * k)
        e0 += c16[ck + ((packed >> np.uint64(table[idx])) & _M4)]
        e1 += c16[ck + _C16 + ((packed >> np.uint64(table[idx + _ONE])) & _M4)]
    return e0 + e1


@njit(cache=True)
def _apply_move(packed, table, row, width):
    """The packed permutation after the move in table row ``row``.

    ``width`` (8 or 16) >= S; the nibbles S .. width - 1 get a copy of position 0,
    which no table row and no energy ever reads.
    """
    moved = np.uint64(0)
    for k in range(width):
        moved |= ((packed >> np.uint64(table[row + np.uint64(k)])) & _M4) << np.uint64(4 * k)
    return moved


@njit(cache=True)
def _draw_move(state, thr1, thr2, pairs):
    """One move's two draws: ``(state, table row start, uniform's 64-bit source)``.

    The first output gives the kind (low 32 bits against the thresholds) and the
    pair (high 32 bits, multiply-shift onto the ``pairs`` = N (S - 1) pairs); the
    second is the Metropolis uniform's source (top 53 bits, see :func:`unit_float`).
    """
    state, z = splitmix64(state)
    r = z & _LO32
    kind = np.uint64(r >= thr1) + np.uint64(r >= thr2)
    row = (kind * pairs + (((z >> _SH32) * pairs) >> _SH32)) << _SH4
    state, z_u = splitmix64(state)
    return state, row, z_u


@njit(cache=True)
def anneal_small(
    cost,
    previous,
    has_previous,
    t_initial,
    cooling,
    inner_iterations,
    t_min,
    thr1,
    thr2,
    seed,
    table,
    certify,
):
    """Check the inputs, build the warm start and anneal, for S <= 16 slots.

    Parameters
    ----------
    cost : (N, S) float64, C-contiguous, 1 <= N <= S <= 16, S >= 2
    previous : (N,) int64
        Warm start (ignored unless ``has_previous``); identity otherwise.
    t_initial, cooling, inner_iterations, t_min : schedule (see the allocator).
    thr1, thr2 : uint64
        Move kind from a 32-bit uniform r: swap if r < thr1, reversal if
        r < thr2, insertion otherwise (thresholds = cumulative probability * 2**32).
    seed : uint64
        SplitMix64 seed.
    table : (3 * N * (S - 1) * 16,) uint8
        :func:`move_table` for (N, S): shift (4 * source position) of every
        position, per move.
    certify : bool
        With a warm start, first try :func:`warm_start_certified`; where it holds, the
        anneal's answer is known (the warm start, bit for bit the same slots and
        energy) and the moves are not run.

    Returns
    -------
    ok : bool (False: a cost entry is not finite or ``previous`` is not N distinct
    slots in [0, S); nothing was run), best : (N,) int64, e_best : float,
    accepted : int (:data:`CERTIFIED` if certified), outer : int, t_last : float

    Every move draws two 64-bit numbers: the first gives the move kind (low 32
    bits) and the pair (a, b) (high 32 bits, multiply-shift onto the N (S - 1)
    pairs), the second the Metropolis uniform (top 53 bits).
    """
    n, s = cost.shape
    best = np.zeros(n, dtype=np.int64)
    for i in range(n):
        for j in range(s):
            if not math.isfinite(cost[i, j]):
                return False, best, 0.0, 0, 0, t_initial
    # Warm start: previous, then the free slots in ascending order.
    packed = np.uint64(0)
    used = np.uint64(0)
    if has_previous:
        for k in range(n):
            p = previous[k]
            if p < 0 or p >= s or (used >> np.uint64(p)) & np.uint64(1):
                return False, best, 0.0, 0, 0, t_initial
            used |= np.uint64(1) << np.uint64(p)
            packed |= np.uint64(p) << np.uint64(4 * k)
        k = n
        for p in range(s):
            if not (used >> np.uint64(p)) & np.uint64(1):
                packed |= np.uint64(p) << np.uint64(4 * k)
                k += 1
    else:
        for k in range(s):
            packed |= np.uint64(k) << np.uint64(4 * k)

    # Cost rows padded to 16 columns (and with zero rows up to ``width`` vehicle
    # positions) in one flat array: the row stride and the number of terms are
    # compile-time constants, so the evaluation is unrolled and addresses cost[k, p]
    # with one load.
    narrow = s <= 8
    width = 8 if narrow else 16
    c16 = np.zeros(16 * width)
    for i in range(n):
        for j in range(s):
            c16[16 * i + j] = cost[i, j]
    pairs = np.uint64(n * (s - 1))
    state = np.uint64(seed)
    e_cur = _packed_energy(c16, packed, n)
    if certify and has_previous and warm_start_certified(cost, previous):
        best[:] = previous
        return True, best, e_cur, CERTIFIED, 0, t_initial
    e_best = e_cur
    best_packed = packed
    accepted = 0
    outer = 0
    t = t_initial
    t_last = t_initial
    state, row_next, z_next = _draw_move(state, thr1, thr2, pairs)
    while t >= t_min:
        inv_t = 1.0 / t
        for _ in range(inner_iterations):
            # Software pipelining: the next move's random numbers are drawn before this
            # move's accept branch, so a mispredicted branch does not also wait for the
            # generator.  The stream is the same (one extra, unused move at the end).
            row, z_u = row_next, z_next
            state, row_next, z_next = _draw_move(state, thr1, thr2, pairs)
            # Energy of the moved permutation, over all N vehicle positions: no branch
            # depends on the move kind or on its segment.
            if narrow:
                e_new = _moved_energy(c16, packed, table, row, 8)
            else:
                e_new = _moved_energy(c16, packed, table, row, 16)
            if not _metropolis(e_new - e_cur, inv_t, z_u):
                continue
            accepted += 1
            if narrow:
                packed = _apply_move(packed, table, row, 8)
            else:
                packed = _apply_move(packed, table, row, 16)
            e_cur = e_new
            # e_cur is the exact energy of packed (no running sum), so this is the
            # strict comparison that keeps the warm start on ties.
            if e_cur < e_best:
                e_best = e_cur
                best_packed = packed
        t_last = t
        t *= cooling
        outer += 1
    for k in range(n):
        best[k] = np.int64((best_packed >> np.uint64(4 * k)) & _M4)
    return True, best, e_best, accepted, outer, t_last


@lru_cache(maxsize=32)
def move_table(n: int, s: int) -> np.ndarray:
    """Every move of the small kernel as the shift ``4 * source`` of each position.

    Row ``(kind * N + a) * (S - 1) + b'`` (kind 0 swap, 1 reversal, 2 insertion;
    a in [0, N) a vehicle position; b = b' if b' < a else b' + 1, so b != a) holds,
    for every position k < S, 4 times the position whose entry position k holds
    after the move; rows are padded to 16 bytes (so a row starts at ``16 * row``).
    Built once per (N, S) and cached; read-only, flat (3 N (S - 1) * 16,) uint8.
    """
    a = np.repeat(np.arange(n), s - 1)
    bp = np.tile(np.arange(s - 1), n)
    b = bp + (bp >= a)
    lo, hi = np.minimum(a, b)[:, None], np.maximum(a, b)[:, None]
    k = np.arange(s)[None, :]
    inside = (k >= lo) & (k <= hi)
    a_, b_ = a[:, None], b[:, None]
    swap = np.where(k == a_, b_, np.where(k == b_, a_, k))
    reversal = np.where(inside, lo + hi - k, k)
    step = np.where(a_ < b_, 1, -1)
    insertion = np.where(k == b_, a_, np.where(inside, k + step, k))
    table = np.zeros((3 * n * (s - 1), 16), dtype=np.uint8)
    table[:, :s] = 4 * np.concatenate([swap, reversal, insertion])
    table = table.ravel()
    table.flags.writeable = False
    return table
