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


@njit(cache=True)
def cell_pairs(p, alive, range_m):
    """Pairs (P, 2) int64, i < j, of alive rows of ``p`` within ``range_m`` (a cell list).

    Cells are cubes of edge ``range_m``, so every pair within range lies in the
    same or an adjacent cell; vehicles are sorted by cell key and each vehicle's
    candidates come from binary searches over the 27 cells around it.  Sorted by
    i, then j (the order of an all-pairs double loop); a pair counts when
    ``dx^2 + dy^2 + dz^2 <= range^2``, summed in axis order (the test of
    ``cKDTree.query_pairs``).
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
    for a in range(na):
        i = idx[a]
        for c in range(3):
            q = np.int64(math.floor((p[i, c] - lo[c]) / range_m))
            cell[i, c] = q
            ext[c] = max(ext[c], q + 3)
    keys = np.empty(na, dtype=np.int64)
    for a in range(na):
        i = idx[a]
        keys[a] = (cell[i, 2] * ext[1] + cell[i, 1]) * ext[0] + cell[i, 0]
    order = np.argsort(keys, kind="mergesort")
    skeys = keys[order]
    svid = idx[order]
    cand = np.empty(na, dtype=np.int64)
    out = np.empty((max(16, 8 * na), 2), dtype=np.int64)
    n_out = 0
    for a in range(na):
        i = idx[a]
        nc = 0
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    cx, cy, cz = cell[i, 0] + dx, cell[i, 1] + dy, cell[i, 2] + dz
                    if cx < 0 or cy < 0 or cz < 0:
                        continue
                    key = (cz * ext[1] + cy) * ext[0] + cx
                    b = np.searchsorted(skeys, key)
                    while b < na and skeys[b] == key:
                        if svid[b] > i:
                            cand[nc] = svid[b]
                            nc += 1
                        b += 1
        js = np.sort(cand[:nc])
        for b in range(nc):
            j = js[b]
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
