"""Neighbour search and repulsive forces of the compiled control step (private).

Swarms of up to ``prm[P_DENSE_LIMIT]`` alive vehicles test all pairs; larger
ones use a cell list (:func:`cell_pairs`), so the cost grows with the number of
close pairs, not N^2.  Both give the pairs in the same order (i ascending, then
j ascending) with the same inclusion test, so the forces agree bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dpafsa.fields.kernels import PAR_CUTOFF, ROW_UAV, add_obstacles, add_pair, dense_pair_forces

#: not in the paper; our default: :func:`cell_pairs` indexes its cells with a dense table
#: (counting sort, no binary search) while the cell box holds at most this many cells per
#: alive vehicle (plus ``_DENSE_CELLS_MIN``); a sparser swarm uses sorted cell keys.
_DENSE_CELLS_PER_VEHICLE = 32
_DENSE_CELLS_MIN = 4096
#: candidates sorted by insertion up to this many (typical: a handful), else by ``sort``
_INSERTION_MAX = 32


@njit(cache=True)
def cell_pairs(p, alive, range_m):
    """Pairs (P, 2) int64, i < j, of alive rows of ``p`` within ``range_m`` (a cell list).

    Cells are cubes of edge ``range_m``, so every pair within range lies in the
    same or an adjacent cell.  The three cells of a row along x are contiguous
    in cell-key order, so each vehicle's candidates come from 9 key ranges: read
    from a dense cell table (counting sort) when the swarm's cell box is small
    (``_DENSE_CELLS_PER_VEHICLE``), else found by binary search over the sorted
    keys.  Sorted by i, then j (the order of an all-pairs double loop); a pair
    counts when ``dx^2 + dy^2 + dz^2 <= range^2``, summed in axis order (the
    test of ``cKDTree.query_pairs``).
    """
    n = p.shape[0]
    idx = np.flatnonzero(alive)
    na = idx.size
    if na < 2:
        return np.zeros((0, 2), dtype=np.int64)
    cut2 = range_m * range_m
    lo = np.empty(3)
    for c in range(3):
        m = p[idx[0], c]
        for a in range(na):
            m = min(m, p[idx[a], c])
        lo[c] = m
    cell = np.empty((n, 3), dtype=np.int64)
    ext = np.zeros(3, dtype=np.int64)
    finite = True
    for a in range(na):
        i = idx[a]
        for c in range(3):
            finite = finite and math.isfinite(p[i, c])
            q = np.int64(math.floor((p[i, c] - lo[c]) / range_m))
            cell[i, c] = q
            ext[c] = max(ext[c], q + 3)
    keys = np.empty(na, dtype=np.int64)
    for a in range(na):
        i = idx[a]
        keys[a] = (cell[i, 2] * ext[1] + cell[i, 1]) * ext[0] + cell[i, 0]
    # ext[c] >= 3, so the product is computed in floats first (it may overflow int64);
    # a non-finite position (a row the caller counts alive regardless, e.g. the safety
    # filter's) has no cell: only the sorted keys take it, as before
    dense = finite and float(ext[0]) * float(ext[1]) * float(ext[2]) <= (
        _DENSE_CELLS_PER_VEHICLE * na + _DENSE_CELLS_MIN
    )
    if dense:  # cell_start[key] .. cell_start[key + 1]: the vehicles of cell `key`
        n_cells = ext[0] * ext[1] * ext[2]
        cell_start = np.zeros(n_cells + 1, dtype=np.int64)
        for a in range(na):
            cell_start[keys[a] + 1] += 1
        for key in range(n_cells):
            cell_start[key + 1] += cell_start[key]
        fill = cell_start[:-1].copy()
        svid = np.empty(na, dtype=np.int64)
        for a in range(na):
            svid[fill[keys[a]]] = idx[a]
            fill[keys[a]] += 1
        skeys = keys  # (unused on this path)
    else:
        order = np.argsort(keys, kind="mergesort")
        skeys = keys[order]
        svid = idx[order]
        cell_start = np.zeros(1, dtype=np.int64)
    cand = np.empty(na, dtype=np.int64)
    out = np.empty((max(16, 8 * na), 2), dtype=np.int64)
    n_out = 0
    for a in range(na):
        i = idx[a]
        cx = cell[i, 0]
        x0 = max(cx - 1, 0)
        nc = 0
        if cx < 0 or cell[i, 1] < 0 or cell[i, 2] < 0:
            continue  # no cell (a non-finite position): no pairs, as every cell it has is < 0
        for dz in range(-1, 2):
            cz = cell[i, 2] + dz
            if cz < 0:
                continue
            for dy in range(-1, 2):
                cy = cell[i, 1] + dy
                if cy < 0:
                    continue
                base = (cz * ext[1] + cy) * ext[0]
                if dense:  # cx + 2 <= ext[0] - 1: still in this x row
                    b, b_end = cell_start[base + x0], cell_start[base + cx + 2]
                else:
                    b = np.searchsorted(skeys, base + x0)
                    b_end = np.searchsorted(skeys, base + cx + 2)
                for t in range(b, b_end):
                    if svid[t] > i:
                        cand[nc] = svid[t]
                        nc += 1
        if nc <= _INSERTION_MAX:
            for b in range(1, nc):
                val = cand[b]
                t = b
                while t > 0 and cand[t - 1] > val:
                    cand[t] = cand[t - 1]
                    t -= 1
                cand[t] = val
        else:
            cand[:nc].sort()
        for b in range(nc):
            j = cand[b]
            dx_ = p[i, 0] - p[j, 0]
            dy_ = p[i, 1] - p[j, 1]
            dz_ = p[i, 2] - p[j, 2]
            if dx_ * dx_ + dy_ * dy_ + dz_ * dz_ <= cut2:
                if n_out == out.shape[0]:
                    bigger = np.empty((2 * out.shape[0], 2), dtype=np.int64)
                    bigger[:n_out] = out[:n_out]
                    out = bigger
                out[n_out, 0] = i
                out[n_out, 1] = j
                n_out += 1
    return out[:n_out].copy()


@njit(cache=True)
def cell_forces(p, alive, par, force, potential):
    """UAV-pair forces of every alive pair within the UAV cutoff, pairs from :func:`cell_pairs`.

    Added in the all-pairs kernel's order, so both give the same forces bit for
    bit.  Returns the number of pairs.
    """
    pairs = cell_pairs(p, alive, par[ROW_UAV, PAR_CUTOFF])
    for k in range(pairs.shape[0]):
        add_pair(p, pairs[k, 0], pairs[k, 1], par, force, potential)
    return pairs.shape[0]


@njit(cache=True, inline="always")
def repulsion(p, alive, par, geom, ms, mc, dense_limit, force, potential, obstacle_force):
    """Eq. 6/7 forces of UAV pairs and obstacles (``fields.repulsive_force``), zeroed first."""
    force[:] = 0.0
    potential[:] = 0.0
    obstacle_force[:] = 0.0
    n_alive = 0
    for i in range(alive.shape[0]):
        n_alive += alive[i]
    if n_alive <= dense_limit:
        n_pairs = dense_pair_forces(p, alive, par, force, potential)
    else:
        n_pairs = cell_forces(p, alive, par, force, potential)
    n_obs = add_obstacles(p, alive, geom, ms, mc, par, force, potential, obstacle_force)
    return n_pairs, n_obs
