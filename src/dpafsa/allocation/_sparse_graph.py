"""Candidate graph and cost oracles of the sparse exact assignment (see sparse_assignment.py).

:class:`SlotGrid` (a cell list over the slots), the two cost oracles
(points: ``c_ij = |x_i - y_j|`` from the cell list; dense: rows of a matrix)
with their k-nearest, ball and certificate queries, the CSR candidate graph
:class:`_Graph`, its initial edges and the full-problem certificate check
:func:`_certify` used by :func:`dpafsa.allocation.sparse_assignment._solve`.
"""

from __future__ import annotations

import numpy as np

from dpafsa.allocation import _block_kernels as _bk
from dpafsa.allocation import _sparse_kernels as _k

#: not in the paper; our default: at most this many slots per leaf of the certificate's
#: k-d tree (``_block_kernels.slot_tree``)
TREE_LEAF = 8

# --------------------------------------------------------------------------- cost oracles


class SlotGrid:
    """Cell list over the slot points ``y`` (S, d), reusable across calls with the same slots.

    About two slots per cell; k-NN by ring search and ball queries are
    compiled (``_sparse_kernels.grid_knn`` / ``grid_ball``).  Measured 10x
    faster than ``scipy.spatial.cKDTree.query`` for 10,000 slots on a grid
    (bench_scale), which is why it replaces the KD-tree here.
    """

    def __init__(self, y: np.ndarray) -> None:
        self.y = np.ascontiguousarray(y, dtype=np.float64)
        if self.y.ndim != 2 or self.y.shape[0] == 0:
            raise ValueError(f"y: expected a non-empty (S, d) array, got shape {self.y.shape}")
        self.lo, self.h, self.nc, self.cell_start, self.cell_pts = _k.grid_build(self.y)
        self._tree = None

    @property
    def tree(self):
        """``(perm, start, end, lo, hi, first_leaf)`` of ``_block_kernels.slot_tree`` (built
        once)."""
        if self._tree is None:
            self._tree = _bk.slot_tree(self.y, TREE_LEAF)
        return self._tree

    def matches(self, y: np.ndarray) -> bool:
        """True if this grid was built over exactly ``y``."""
        return y.shape == self.y.shape and np.array_equal(y, self.y)


class _PointCosts:
    """c_ij = |x_i - y_j| with k-NN and ball queries from a :class:`SlotGrid`."""

    def __init__(self, x, grid):
        self.x, self.grid, self.y = x, grid, grid.y
        self.n, self.s = x.shape[0], grid.y.shape[0]
        # cell assignment of a point on a cell face may be off by rounding
        self.slack = 1e-12 * (1.0 + grid.h + float(np.abs(grid.lo).max()))

    def knn(self, rows, k):
        if k >= self.s:
            cols = np.broadcast_to(np.arange(self.s, dtype=np.int64), (len(rows), self.s))
            return np.ascontiguousarray(cols), np.full(len(rows), np.inf)
        g = self.grid
        idx, kth = _k.grid_knn(
            np.ascontiguousarray(self.x[rows]), self.y, g.lo, g.h, g.nc, g.cell_start,
            g.cell_pts, int(k),
        )  # fmt: skip
        return idx, kth - self.slack

    def edge_cost(self, rows, cols):
        diff = self.x[rows] - self.y[cols]
        return np.sqrt(np.einsum("ek,ek->e", diff, diff))

    def violations(self, rows, thresh, prev, v):
        """Pairs (row, slot != prev) with c - v[slot] < thresh (+ slack); thresh per row.

        Scanned over the k-d tree of the slots (``_block_kernels.tree_violations``):
        a subtree whose box distance minus its top price reaches the threshold
        is skipped, which keeps the scan short when the prices span far more
        than a slot spacing (after a shape change).
        """
        perm, start, end, lo, hi, first_leaf = self.grid.tree
        return _bk.tree_violations(
            self.x, np.ascontiguousarray(rows, dtype=np.int64),
            np.ascontiguousarray(thresh + self.slack), prev, v, perm, start, end, lo, hi,
            first_leaf, self.y,
        )  # fmt: skip

    def near(self, rows, radius):
        """Pairs (row, slot) with |x_row - y_slot| <= radius (+ slack), radius per row."""
        g = self.grid
        return _k.grid_ball(
            self.x, np.ascontiguousarray(rows, dtype=np.int64),
            np.ascontiguousarray(radius + self.slack), self.y, g.lo, g.h, g.nc,
            g.cell_start, g.cell_pts,
        )  # fmt: skip


class _DenseCosts:
    """c_ij read from a dense (N, S) matrix; k-NN and the certificate scan its rows."""

    def __init__(self, matrix):
        self.matrix = matrix
        self.n, self.s = matrix.shape
        self.slack = 0.0

    def knn(self, rows, k):
        sub = self.matrix[rows]
        if k >= self.s:
            cols = np.broadcast_to(np.arange(self.s, dtype=np.int64), (len(rows), self.s))
            return np.ascontiguousarray(cols), np.full(len(rows), np.inf)
        idx = np.argpartition(sub, k - 1, axis=1)[:, :k].astype(np.int64)
        kth = np.take_along_axis(sub, idx, axis=1).max(axis=1)
        return idx, kth

    def edge_cost(self, rows, cols):
        return self.matrix[rows, cols]

    def violations(self, rows, thresh, prev, v):
        sub = self.matrix[rows] - v[None, :]
        bad = sub < thresh[:, None]
        has = prev[rows] >= 0
        bad[np.flatnonzero(has), prev[rows][has]] = False
        r, c = np.nonzero(bad)
        return rows[r], c.astype(np.int64)


# --------------------------------------------------------------------------- graph


class _Graph:
    """CSR candidate graph with switching-adjusted weights and its reverse view.

    Built and extended by compiled kernels (``_sparse_kernels.csr_build`` /
    ``csr_append``): each row's edges keep the order they were added in, the
    order of a stable sort by row of all edges so far.
    """

    def __init__(self, n, s, rows, cols, costs, prev, lam):
        self.n, self.s, self.prev, self.lam = n, s, prev, lam
        self.switching = _k.Switching(prev, lam)
        edges = _k.Edges(
            np.ascontiguousarray(rows, dtype=np.int64),
            np.ascontiguousarray(cols, dtype=np.int64),
            np.ascontiguousarray(costs, dtype=np.float64),
        )
        self._set(_k.csr_build(n, s, edges, self.switching))

    def _set(self, graph):
        self.graph = graph
        self.indptr, self.col, self.c, self.w = graph.indptr, graph.col, graph.c, graph.w
        self.sorted_keys = graph.sorted_keys
        rev = _k.reverse_adjacency(graph.indptr, graph.col, self.s)
        self.rev_ptr, self.rev_edge, self.erow = rev

    def contains(self, rows, cols):
        keys = rows * self.s + cols
        pos = np.searchsorted(self.sorted_keys, keys)
        pos = np.minimum(pos, len(self.sorted_keys) - 1)
        return self.sorted_keys[pos] == keys

    def add(self, rows, cols, costs):
        """Add edges not present yet; return the rows that got new edges."""
        if len(rows) == 0:
            return np.empty(0, np.int64)
        keys = rows * self.s + cols
        keys, first = np.unique(keys, return_index=True)
        rows, cols, costs = rows[first], cols[first], costs[first]
        new = ~self.contains(rows, cols)
        if not new.any():
            return np.empty(0, np.int64)
        rows, cols = np.ascontiguousarray(rows[new]), np.ascontiguousarray(cols[new])
        edges = _k.Edges(rows, cols, np.ascontiguousarray(costs[new], dtype=np.float64))
        self._set(_k.csr_append(self.graph, self.s, edges, self.switching))
        return np.unique(rows)


def _initial_edges(oracle, n, k, prev, seed=None):
    """k nearest slots of every row plus its previous slot and its ``seed`` slot (if given)."""
    cols, kth = oracle.knn(np.arange(n), k)
    kk = cols.shape[1]
    extras = [prev] if seed is None else [prev, seed]
    table = [cols]
    for ex in extras:
        missing = (ex >= 0) & ~(cols == ex[:, None]).any(axis=1)
        table.append(np.where(missing, ex, -1)[:, None])
    if seed is not None:  # the seed slot equal to the previous slot: keep one copy
        table[2][table[2][:, 0] == table[1][:, 0]] = -1
    table = np.concatenate(table, axis=1)
    mask = table >= 0
    rows = np.repeat(np.arange(n, dtype=np.int64), mask.sum(axis=1))
    flat = table[mask]
    return rows, flat, kth, np.full(n, kk, dtype=np.int64)


def _certify(oracle, graph, u, v, kth, tol, need=None):
    """Full-problem dual feasibility; return violating pairs (rows, cols) outside the graph.

    A pair outside the graph (so not the previous slot: the switching price
    applies) violates if ``c_ij + lam_i - v_j < u_i - tol``.  Rows whose k-th
    neighbour is at least ``u_i - lam_i + v_max`` away cannot have one.
    ``need`` (N,) bool, optional: check only these rows (the others were
    checked before and neither their ``u`` rose nor any price, so they still hold).
    """
    vmax = float(v.max())
    lam = graph.lam
    thresh = u - lam - tol
    cand = kth < thresh + vmax + 2.0 * tol
    rows = np.flatnonzero(cand if need is None else cand & need)
    if len(rows) == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64), 0
    r, c = oracle.violations(rows, thresh[rows], graph.prev, v)
    if len(r):
        # within rounding a candidate edge may show up; it is feasible by construction
        outside = ~graph.contains(r, c)
        r, c = r[outside], c[outside]
    return r, c, len(rows)
