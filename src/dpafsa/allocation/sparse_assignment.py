"""Exact, warm-started assignment on a sparse candidate graph, certified on the full problem.

Solves the linear assignment problem of Eq. 4 of the DPAF-SA paper (N vehicles
to S >= N slots, minimum total distance) exactly, for N up to ~10,000, without
building the dense (N, S) cost matrix:

1. **Candidate graph.**  Each vehicle gets its ``k`` nearest slots (a
   compiled cell-list query, :class:`SlotGrid`; measured ~5x faster than
   ``scipy.spatial.cKDTree.query`` at 10,000 slots), plus its previous slot.
   A call without warm prices starts from ``4 k`` candidates.
2. **Shortest augmenting paths** (Jonker-Volgenant / successive shortest
   paths, compiled with numba) on that graph, keeping dual prices: slot
   prices ``v`` (S,) and vehicle duals ``u`` (N,) with ``u_i + v_j <= c_ij`` on
   every candidate edge, equality on the assignment, and (N < S) every free
   slot at the largest price.
3. **Warm start.**  The slot prices of the previous call seed the next one:
   after the swarm moved ~1 m most vehicles' previous slots are still tight,
   so only a few augmenting paths are needed.
4. **Certificate of optimality on the full problem.**  The assignment is
   optimal for all N x S pairs if ``c_ij - v_j >= u_i`` also holds for every
   pair outside the graph.  Since ``v_j <= v_max``, a pair with
   ``c_ij >= u_i + v_max`` cannot violate it; the k-NN query already proves
   ``c_ij >= r_k(i)`` (distance to the k-th nearest slot) for every
   non-candidate, so only rows with ``r_k(i) < u_i + v_max`` need a ball
   query of radius ``u_i + v_max`` (cell list), whose slots are checked one by one.
   Together with complementary slackness this is LP duality: no assignment
   is cheaper than ``sum_i u_i + sum_{j assigned} v_j`` (the free slots sit
   at the top price), which the returned assignment attains.
5. **Fallback when the certificate fails** (documented policy, not in the
   paper): the violating pairs are added to the graph and the solve resumes
   from the current prices; a free vehicle whose search tree reaches no free
   slot doubles ``k`` for every vehicle of that tree.  Both steps only add
   edges, so the loop ends (at worst with the full graph).  The problem is
   handed to :func:`scipy.optimize.linear_sum_assignment` on the dense
   matrix (status FALLBACK, still exact, no prices kept) if ``N * S <=
   dense_limit`` and either ``max_rounds`` rounds passed or the graph holds
   more than a quarter of all pairs (then the dense solver is the faster
   one, e.g. grid -> line, where every vehicle's nearest slots are the same
   few).  Beyond ``dense_limit`` (N = S = 5,000) the status is FAILED
   (``solve_*`` leave unmatched rows at -1; the allocator gives them the
   free slots in index order, a valid but not optimal assignment); not
   observed in the benchmarks, where the loop always certified.

Cold start (a call without warm prices; not in the paper, our policy):
after a shape change of thousands of vehicles every vehicle's optimal slot
can lie far beyond its nearest ones and the prices must move everywhere, so
zero prices on the k-NN graph make each augmenting path search much of the
swarm (measured: 17 s at N = 4,096, about 8 minutes at 10,000).  Such calls
are seeded by an eps-scaling auction on the full problem
(:mod:`dpafsa.allocation.auction`): its prices become the warm start and each
vehicle's auction slot a candidate edge; steps 2-5 then make the result exact
and certify it as for any warm start.  ``cold_start="auto"`` takes the
auction when N >= 1,000 and :func:`coarse_moved_share` says more than 6 % of
the vehicles must leave their coarse cell (a reshuffle); a scattered start
near the slots keeps the k-NN start, which is faster there.

Switching cost (the temporally consistent objective):
``cost'_ij = c_ij + switch_price_i * [j != previous_i]``; the previous slot is
always a candidate edge, and the certificate subtracts the switching price
from the radius, so exactness holds for that objective too.

Tolerance: a pair counts as violating only if ``c_ij - v_j < u_i - tol`` with
``tol = 1e-9 * (1 + max candidate cost)`` (floating-point rounding of the
duals); the returned total is then within ``N * tol`` of the optimum
(measured: equal to scipy's to ~1e-12 relative).

Public functions
----------------
:func:`solve_points` (positions, no dense matrix) and :func:`solve_dense`
(a dense cost matrix) return a :class:`SparseAssignment`; the registered
allocator ``exact-sparse`` (:class:`SparseExactAllocator`) wraps them and
carries the prices from one call to the next.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from dpafsa.allocation import _sparse_kernels as _k
from dpafsa.allocation._sparse_graph import (
    SlotGrid,
    _certify,
    _DenseCosts,
    _Graph,
    _initial_edges,
    _PointCosts,
)
from dpafsa.allocation.auction import auction_points
from dpafsa.types import Status

__all__ = [
    "COLD_STARTS",
    "SlotGrid",
    "SparseAssignment",
    "check_certificate",
    "coarse_moved_share",
    "complete_with_free_slots",
    "solve_dense",
    "solve_points",
]

#: not in the paper; our default: 8 nearest slots per vehicle. Measured on
#: warm grid problems (bench_scale): the certificate passes without growth,
#: and a larger k only makes the graph (and every Dijkstra) bigger.
DEFAULT_K = 8
#: rounds of (augment, certify, add edges) before the dense fallback; each
#: round at least doubles k for some rows or adds violating pairs.
DEFAULT_MAX_ROUNDS = 40
#: largest N * S solved densely as a last resort (2.5e7 float64 = 200 MB).
DEFAULT_DENSE_LIMIT = 25_000_000
_REL_TOL = 1e-9
#: not in the paper; our default: a call without warm prices starts from 4 k
#: candidates (measured after a shape change, N = 1000 grid -> denser grid:
#: k = 8 needs 8 growth rounds and 6.7 s, k = 32 six rounds and 0.6 s).
_COLD_K_FACTOR = 4
#: not in the paper; our default: once the candidate graph holds a quarter of
#: all N x S pairs (e.g. grid -> line, where every vehicle's nearest slots
#: are the same few), the dense scipy solve is faster than the sparse one.
_DENSE_FRACTION = 0.25
#: cold-start choices of :func:`solve_points`
COLD_STARTS = ("auto", "auction", "knn")
#: not in the paper; our default (module docstring, "Cold start"): below this N
#: the k-NN cold start is fast enough everywhere measured.
AUCTION_MIN_N = 1000
#: not in the paper; our default: "auto" takes the auction when more than this
#: share of the vehicles must leave their coarse cell (:func:`coarse_moved_share`;
#: measured <= 0.05 for scattered starts, >= 0.09 for shape changes).
AUCTION_MOVED_SHARE = 0.06


@dataclass(frozen=True)
class SparseAssignment:
    """Result of :func:`solve_points` / :func:`solve_dense`.

    slot_of : (N,) int64, slot of each vehicle (distinct).
    cost : float, Eq. 4 total ``sum_i c_i,slot_of[i]`` [m] (without switching cost).
    objective : float, the minimised total incl. switching cost [m].
    prices : (S,) float64, slot duals v (max 0); pass them as ``prices`` of the next call.
    row_duals : (N,) float64, vehicle duals u.
    status : OK (certified optimal), FALLBACK (dense scipy solve), FAILED.
    certified : the full-problem dual certificate held (always True for OK).
    n_edges : candidate edges at the end; rounds : solve/certify rounds;
    augmentations : shortest augmenting paths; k_max : largest k any row reached.
    """

    slot_of: np.ndarray
    cost: float
    objective: float
    prices: np.ndarray
    row_duals: np.ndarray
    status: Status = Status.OK
    message: str = ""
    certified: bool = True
    n_edges: int = 0
    rounds: int = 0
    augmentations: int = 0
    k_max: int = 0
    info: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- core solve


def _solve(
    oracle, previous, switch_price, prices, k, max_rounds, dense_limit, dense_matrix, seed=None
):
    n, s = oracle.n, oracle.s
    prev = np.full(n, -1, np.int64) if previous is None else np.asarray(previous, np.int64)
    lam = np.zeros(n)
    if previous is not None:
        lam = np.broadcast_to(np.asarray(switch_price, dtype=np.float64), (n,)).copy()
        lam[prev < 0] = 0.0
    if n == 0:
        empty = np.empty(0, np.int64)
        v0 = np.zeros(s) if prices is None else np.asarray(prices, np.float64).copy()
        return SparseAssignment(empty, 0.0, 0.0, v0, np.empty(0))
    rect = n < s
    seed_slots = None
    if seed is not None:  # an auction seed: its prices warm-start, its slots are candidates
        prices, seed_slots = -seed.prices, seed.slot_of
    warm = prices is not None
    if not warm:
        k = _COLD_K_FACTOR * k
    k = int(min(max(k, 1), s))
    rows, cols, kth, k_row = _initial_edges(oracle, n, k, prev, seed_slots)
    costs = oracle.edge_cost(rows, cols)
    graph = _Graph(n, s, rows, cols, costs, prev, lam)
    tol = _REL_TOL * (1.0 + float(np.max(np.abs(graph.w))) if len(graph.w) else 1.0)

    if prices is None:
        v = np.zeros(s)
    else:
        v = np.asarray(prices, dtype=np.float64).copy()
        if v.shape != (s,) or not np.all(np.isfinite(v)):
            raise ValueError(f"prices: expected {s} finite slot prices, got shape {v.shape}")
        v -= v.max()
    u = np.empty(n)
    row_match = np.full(n, -1, np.int64)
    col_match = np.full(s, -1, np.int64)
    if seed_slots is not None:
        _k.seed_match(graph.indptr, graph.col, graph.w, v, seed_slots, u, row_match, col_match)
        top = float(v.max())  # keep the top price at 0 (u_i + v_j unchanged)
        v -= top
        u += top
        _k.repair(
            graph.indptr, graph.col, graph.w, graph.rev_ptr, graph.rev_edge, graph.erow,
            u, v, row_match, col_match, np.arange(n, dtype=np.int64), rect,
        )  # fmt: skip
    else:
        _k.init_match(graph.indptr, graph.col, graph.w, v, prev, u, row_match, col_match)
    if warm and seed_slots is None:
        # Prices only fall during a solve, so after a transition they keep a stale
        # spread (measured: 138 m on large-swarm once converged), which widens every
        # certificate ball.  Zero prices win when they match every vehicle at the
        # start (a converged swarm: the certificate then holds at once, 5 ms instead
        # of 45 ms).  Otherwise the warm prices stay: zero prices that match as many
        # vehicles or a few more throw the price spread away mid-reshuffle and cost
        # 2-4x the augmentations (measured on swarm-10k, 60-140 s).
        u0 = np.empty(n)
        r0 = np.full(n, -1, np.int64)
        c0 = np.full(s, -1, np.int64)
        v0 = np.zeros(s)
        _k.init_match(graph.indptr, graph.col, graph.w, v0, prev, u0, r0, c0)
        if np.all(r0 >= 0):
            v, u, row_match, col_match = v0, u0, r0, c0
            warm = False
    if warm:  # prices from outside: free columns to the top price
        _k.repair(
            graph.indptr, graph.col, graph.w, graph.rev_ptr, graph.rev_edge, graph.erow,
            u, v, row_match, col_match, np.empty(0, np.int64), rect,
        )  # fmt: skip
    warm_matched = int((row_match >= 0).sum())
    n_aug = 0
    rounds = 0
    checked = 0
    certified = False
    # Incremental certificate: a row checked against all slots stays valid while
    # its u does not rise and no price rises (prices only fall in augment_all;
    # repair lowers u, but raises free slots' prices when N < S).
    u_seen = np.full(n, -np.inf)
    v_seen = None
    while rounds < max_rounds:
        if rounds and len(graph.col) > _DENSE_FRACTION * n * s and n * s <= dense_limit:
            break  # nearly dense: scipy's dense solver is faster than sparse Dijkstra here
        rounds += 1
        grow = np.zeros(n, dtype=np.bool_)
        aug, fail = _k.augment_all(
            graph.indptr, graph.col, graph.w, u, v, row_match, col_match, grow
        )
        if fail < 0:
            raise RuntimeError("sparse assignment: heap overflow (internal error)")
        n_aug += aug
        if fail > 0:
            new_rows, new_cols = [], []
            grow_rows = np.flatnonzero(grow)
            for kk in np.unique(k_row[grow_rows]):
                sel = grow_rows[k_row[grow_rows] == kk]
                k_new = int(min(2 * kk, s))
                c, kth_new = oracle.knn(sel, k_new)
                kth[sel] = kth_new
                k_row[sel] = c.shape[1]
                new_rows.append(np.repeat(sel, c.shape[1]))
                new_cols.append(c.ravel())
            add_r = np.concatenate(new_rows)
            add_c = np.concatenate(new_cols)
        else:
            need = None
            if v_seen is not None and not np.any(v > v_seen):
                need = ~(u <= u_seen)
            add_r, add_c, n_checked = _certify(oracle, graph, u, v, kth, tol, need)
            checked += n_checked
            u_seen = np.where(need, u, u_seen) if need is not None else u.copy()
            v_seen = v.copy()
            if len(add_r) == 0:
                certified = bool(not rect or v[col_match < 0].min() >= v.max() - tol)
                if certified:
                    break
                raise RuntimeError("sparse assignment: free slot below the top price (internal)")
        touched = graph.add(add_r, add_c, oracle.edge_cost(add_r, add_c))
        _k.repair(
            graph.indptr, graph.col, graph.w, graph.rev_ptr, graph.rev_edge, graph.erow,
            u, v, row_match, col_match, touched, rect,
        )  # fmt: skip

    info = {
        "warm": warm,  # the given prices were used (not replaced by zero prices)
        "warm_matched": warm_matched,
        "rows_ball_checked": int(checked),
        "cold_start": "auction" if seed is not None else ("warm" if prices is not None else "knn"),
    }
    if seed is not None:
        info.update(auction_bids=seed.bids, auction_phases=seed.phases)
    if certified:
        slot_of = row_match.copy()
        c_true = oracle.edge_cost(np.arange(n), slot_of)
        total = float(c_true.sum())
        obj = total + float((lam * (slot_of != prev)).sum())
        return SparseAssignment(
            slot_of=slot_of,
            cost=total,
            objective=obj,
            prices=v,
            row_duals=u,
            status=Status.OK,
            certified=True,
            n_edges=len(graph.col),
            rounds=rounds,
            augmentations=n_aug,
            k_max=int(k_row.max()),
            info=info,
        )
    # the diagnostics of a result without a certificate (FAILED, FALLBACK)
    unproven = dict(
        prices=v, row_duals=u, certified=False, n_edges=len(graph.col), rounds=rounds,
        augmentations=n_aug, k_max=int(k_row.max()), info=info,
    )  # fmt: skip
    if n * s > dense_limit:
        return SparseAssignment(
            slot_of=np.where(row_match >= 0, row_match, -1),
            cost=math.nan,
            objective=math.nan,
            status=Status.FAILED,
            message=(
                f"no certificate after {rounds} rounds and N*S = {n * s} > dense_limit "
                f"= {dense_limit}"
            ),
            **unproven,
        )
    full = dense_matrix() + lam[:, None]
    if previous is not None:
        has = prev >= 0
        full[np.flatnonzero(has), prev[has]] -= lam[has]
    _, slot_of = linear_sum_assignment(full)
    slot_of = slot_of.astype(np.int64)
    c_true = oracle.edge_cost(np.arange(n), slot_of)
    return SparseAssignment(
        slot_of=slot_of,
        cost=float(c_true.sum()),
        objective=float(full[np.arange(n), slot_of].sum()),
        status=Status.FALLBACK,
        message=(
            f"no certificate after {rounds} rounds with {len(graph.col)} candidate edges "
            f"({len(graph.col) / (n * s):.0%} of all pairs); solved densely with scipy"
        ),
        **unproven,
    )


def complete_with_free_slots(slot_of: np.ndarray, s: int) -> np.ndarray:
    """``slot_of`` with its unmatched rows (-1, a FAILED result) given the free slots in order."""
    if not np.any(slot_of < 0):
        return slot_of
    slot_of = slot_of.copy()
    free = np.ones(s, dtype=bool)
    free[slot_of[slot_of >= 0]] = False
    holes = np.flatnonzero(slot_of < 0)
    slot_of[holes] = np.flatnonzero(free)[: len(holes)]
    return slot_of


def _check_common(n, s, previous, switch_price, k, max_rounds):
    if n > s:
        raise ValueError(f"vehicles: {n} vehicles but only {s} slots; need vehicles <= slots")
    if previous is not None:
        previous = np.asarray(previous)
        if previous.shape != (n,) or not np.issubdtype(previous.dtype, np.integer):
            raise ValueError(f"previous: expected ({n},) integer slots (-1 = none), got shape "
                             f"{previous.shape} dtype {previous.dtype}")  # fmt: skip
        previous = previous.astype(np.int64)
        given = previous[previous >= 0]
        if np.any(previous < -1) or np.any(given >= s) or len(np.unique(given)) != len(given):
            raise ValueError(f"previous: must be distinct slot indices in [0, {s}) or -1")
    lam = np.asarray(switch_price, dtype=np.float64)
    if lam.shape not in ((), (n,)) or not np.all(np.isfinite(lam)) or np.any(lam < 0):
        raise ValueError(
            f"switch_price: expected a finite number >= 0 or ({n},) of them, got {switch_price!r}"
        )
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
        raise ValueError(f"k: must be an integer >= 1, got {k!r}")
    if (
        isinstance(max_rounds, bool)
        or not isinstance(max_rounds, int | np.integer)
        or max_rounds < 1
    ):
        raise ValueError(f"max_rounds: must be an integer >= 1, got {max_rounds!r}")
    return previous, lam


def solve_points(
    x: np.ndarray,
    y: np.ndarray,
    previous: np.ndarray | None = None,
    *,
    switch_price: float | np.ndarray = 0.0,
    prices: np.ndarray | None = None,
    k: int = DEFAULT_K,
    grid: SlotGrid | None = None,
    max_rounds: int = DEFAULT_MAX_ROUNDS,
    dense_limit: int = DEFAULT_DENSE_LIMIT,
    cold_start: str = "auto",
) -> SparseAssignment:
    """Exact min-total-distance assignment of points ``x`` to ``y`` without a dense matrix.

    Minimises ``sum_i |x_i - y_slot_of[i]| + switch_price_i * [slot_of[i] != previous_i]``
    over injective maps (N <= S).  With ``x = p - centre`` and ``y = offsets``
    (or ``x = p`` and ``y = desired``) this is Eq. 4 of the DPAF-SA paper;
    for the paper's planar form pass the x-y columns only.

    Parameters
    ----------
    x : (N, d) float64
        Vehicle positions [m], d >= 1 (2 or 3 in practice).
    y : (S, d) float64
        Slot positions [m], S >= N.
    previous : (N,) int, optional
        Previous slot of each vehicle, -1 for none; always a candidate edge,
        and the slot that carries no switching price.
    switch_price : float or (N,) float, >= 0
        Price of leaving the previous slot [m of cost]; 0 = plain Eq. 4.
        Ignored where ``previous`` is None or -1.
    prices : (S,) float64, optional
        Warm start: the ``prices`` of an earlier result (any real vector is
        valid; only speed depends on it, never the optimum).
    k : int
        Initial candidates per vehicle (nearest slots), grown where needed.
    grid : SlotGrid, optional
        A cell list over ``y`` to reuse between calls (built if None).
    max_rounds, dense_limit : int
        Fallback policy (module docstring).
    cold_start : {"auto", "auction", "knn"}
        How a call without ``prices`` starts: "auction" seeds the prices and a
        candidate per vehicle with :func:`~dpafsa.allocation.auction.auction_points`
        (an eps-scaling auction on the full problem); "knn" starts from zero
        prices on ``4 k`` nearest slots; "auto" takes the auction when
        N >= :data:`AUCTION_MIN_N` and the problem is a reshuffle
        (:func:`coarse_moved_share` > :data:`AUCTION_MOVED_SHARE`; module
        docstring, "Cold start").  Never changes the optimum, only the time.

    Returns
    -------
    SparseAssignment
    """
    if cold_start not in COLD_STARTS:
        raise ValueError(f"cold_start: {cold_start!r}; allowed: {', '.join(COLD_STARTS)}")
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise ValueError(f"x, y: expected (N, d) and (S, d) arrays, got {x.shape} and {y.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("x, y: contain NaN or infinite entries")
    n, s = x.shape[0], y.shape[0]
    previous, lam = _check_common(n, s, previous, switch_price, k, max_rounds)
    if s == 0:
        raise ValueError("y: needs at least one slot")
    if grid is None:
        grid = SlotGrid(y)
    elif not grid.matches(y):
        raise ValueError("grid: built over other slots than y")
    oracle = _PointCosts(x, grid)

    def dense():
        diff = x[:, None, :] - y[None, :, :]
        return np.sqrt(np.einsum("nsk,nsk->ns", diff, diff))

    seed = None
    if prices is None and n and _use_auction(cold_start, x, y):
        seed = auction_points(x, y, previous, switch_price=lam)
    return _solve(oracle, previous, lam, prices, k, max_rounds, dense_limit, dense, seed)


def _use_auction(cold_start, x, y):
    """The cold-start rule of :func:`solve_points` (module docstring, "Cold start")."""
    if cold_start != "auto":
        return cold_start == "auction"
    return x.shape[0] >= AUCTION_MIN_N and coarse_moved_share(x, y) > AUCTION_MOVED_SHARE


def coarse_moved_share(x: np.ndarray, y: np.ndarray, cells: int = 8) -> float:
    """Share of the vehicles that must leave their coarse cell, a reshuffle measure.

    The bounding box of ``x`` and ``y`` (first two columns) is cut into
    ``cells x cells`` cells; ``sum_c max(0, #x in c - #y in c) / N`` vehicles
    have no slot in their own cell, whatever the assignment.  Measured: 0.02-0.05
    with vehicles scattered 3-10 m about an 8 m slot grid (N = 1,000-10,000),
    0.09-0.14 for grid -> rings, 0.36-0.43 for an 8 m -> 6 m grid, 0.87 for
    grid -> line.
    """
    d = min(2, x.shape[1])
    lo = np.minimum(x[:, :d].min(axis=0), y[:, :d].min(axis=0))
    hi = np.maximum(x[:, :d].max(axis=0), y[:, :d].max(axis=0))
    span = np.where(hi > lo, hi - lo, 1.0)

    def counts(p):
        c = np.clip(((p[:, :d] - lo) / span * cells).astype(np.int64), 0, cells - 1)
        key = c[:, 0] * cells + (c[:, 1] if d > 1 else 0)
        return np.bincount(key, minlength=cells * cells)

    return float(np.maximum(counts(x) - counts(y), 0).sum() / max(x.shape[0], 1))


def solve_dense(
    cost: np.ndarray,
    previous: np.ndarray | None = None,
    *,
    switch_price: float | np.ndarray = 0.0,
    prices: np.ndarray | None = None,
    k: int = DEFAULT_K,
    max_rounds: int = DEFAULT_MAX_ROUNDS,
    dense_limit: int = DEFAULT_DENSE_LIMIT,
) -> SparseAssignment:
    """The same solver on a dense (N, S) cost matrix (any finite costs, N <= S).

    Candidates are each row's ``k`` cheapest columns; the certificate scans
    the rows whose k-th cost is below their dual radius.  Parameters as
    :func:`solve_points`.
    """
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    if cost.ndim != 2:
        raise ValueError(f"cost: expected a 2-D (vehicles, slots) array, got shape {cost.shape}")
    if not np.all(np.isfinite(cost)):
        raise ValueError("cost: contains NaN or infinite entries")
    n, s = cost.shape
    previous, lam = _check_common(n, s, previous, switch_price, k, max_rounds)
    oracle = _DenseCosts(cost)
    return _solve(oracle, previous, lam, prices, k, max_rounds, dense_limit, lambda: cost.copy())


def check_certificate(
    x: np.ndarray,
    y: np.ndarray,
    slot_of: np.ndarray,
    prices: np.ndarray,
    previous: np.ndarray | None = None,
    *,
    switch_price: float | np.ndarray = 0.0,
    grid: SlotGrid | None = None,
) -> tuple[bool, int]:
    """Does ``prices`` prove ``slot_of`` optimal for the full point problem?

    The LP-duality certificate of :func:`solve_points`, on its own: with
    ``u_i = c'_i,slot_of[i] - v_slot_of[i]`` (``c'`` incl. switching cost), the
    assignment is optimal iff ``c'_ij - v_j >= u_i - tol`` for all N x S pairs
    and every free slot has the largest price.  Checked with ball queries of
    radius ``u_i + max(v) - switch_price_i`` (no dense matrix).

    Returns
    -------
    (ok, n_violations) : bool, int
        ``n_violations`` counts violating pairs plus free slots below the top price.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    slot_of = np.asarray(slot_of, dtype=np.int64)
    v = np.asarray(prices, dtype=np.float64)
    n, s = x.shape[0], y.shape[0]
    if slot_of.shape != (n,) or v.shape != (s,):
        raise ValueError(f"slot_of, prices: expected ({n},) and ({s},), got "
                         f"{slot_of.shape} and {v.shape}")  # fmt: skip
    previous, lam = _check_common(n, s, previous, switch_price, 1, 1)
    prev = np.full(n, -1, np.int64) if previous is None else previous
    lam = np.broadcast_to(lam, (n,)).copy() if previous is not None else np.zeros(n)
    lam[prev < 0] = 0.0
    grid = SlotGrid(y) if grid is None else grid
    oracle = _PointCosts(x, grid)
    rows = np.arange(n, dtype=np.int64)
    c_own = oracle.edge_cost(rows, slot_of) + lam * (slot_of != prev)
    u = c_own - v[slot_of]
    tol = _REL_TOL * (1.0 + float(np.max(np.abs(c_own)) if n else 0.0))
    vmax = float(v.max())
    r, c = oracle.near(rows, np.maximum(u + vmax - lam + tol, 0.0))
    cost = oracle.edge_cost(r, c) + lam[r] * (c != prev[r])
    n_bad = int(np.count_nonzero(cost - v[c] < u[r] - tol))
    free = np.ones(s, dtype=bool)
    free[slot_of] = False
    n_bad += int(np.count_nonzero(v[free] < vmax - tol))
    return n_bad == 0, n_bad
