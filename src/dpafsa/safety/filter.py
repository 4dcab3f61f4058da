"""Safety filter after Eq. 8: parameters, the Python wrapper and the centralized form.

Not in the DPAF-SA paper; the barrier math is in :mod:`dpafsa.safety.barrier`
and docs/MODEL.md ("Safety filter (not in the paper)").

- :class:`SafetyParams` holds the barrier parameters (validated, field-named errors).
- :class:`SafetyFilter` ``.filter(p, v, u_nom, alive) -> SafetyResult`` runs the
  decentralized kernel (:func:`~dpafsa.safety.barrier.filter_decentralized`) or the
  centralized QP (:func:`filter_centralized`, Clarabel, imported on first use).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from dpafsa.numerics.geometry import NO_GEOMETRY
from dpafsa.safety import barrier as _b

__all__ = [
    "FILTER_MODES",
    "SafetyFilter",
    "SafetyParams",
    "SafetyResult",
    "candidate_pairs",
    "filter_centralized",
]

FILTER_MODES = ("decentralized", "centralized")

ALL_PAIRS_MAX_N = 64
"""Largest swarm for which ``pairs="auto"`` checks all pairs instead of a KD-tree query."""


@dataclass(frozen=True)
class SafetyParams:
    """Parameters of the braking-distance barrier filter.

    Attributes
    ----------
    a_max_mps2, v_max_mps : float
        Input and speed limits of Eq. 1 [m/s^2], [m/s], > 0.
    ds_uav_m : float
        D_s between UAV centres [m], > 0 (scenario: d_min + margin).
    ds_obs_m : float
        D_s from a UAV centre to an obstacle surface [m], > 0.
    dt_s : float
        Control step [s], > 0 (used for the checks below and the default ranges).
    gamma_per_s : float
        Class-K gain of h' >= -gamma h [1/s], > 0 and gamma dt <= 1 (a larger
        gamma lets h fall below 0 within one held step).  Not in the paper; our
        default 5 /s: h may decay with a 0.2 s time constant, ten steps of 0.02 s.
    brake_fraction : float
        a_b / a_max in (0, 1]: the deceleration each vehicle reserves for each
        barrier.  Not in the paper; our default 0.5, because then one vehicle
        alone can brake at the whole pair budget A = 2 a_b = a_max (a neighbour
        that ignores the rules or several simultaneous threats still leave a
        feasible input more often), at the price of braking earlier.
    range_uav_m, range_obs_m : float or None
        Neighbour / obstacle distances [m] beyond which no barrier is built.
        ``None``: the smallest range at which every pair outside it has h >= 0
        at any speed <= v_max (D_s + v_max^2 / a_b for pairs,
        D_s + v_max^2 / (2 a_b) for obstacles) plus one step at twice v_max
        plus 1 m; a smaller explicit value is refused, since a threat could
        then enter the range with h < 0.
    tol_mps2 : float
        Feasibility tolerance of the QP [m/s^2], >= 0; our default 1e-9.
    slack_m : float
        How far below D_s [m] a vehicle may be before it counts as inside the margin
        and takes the fallback, >= 0.  A vehicle held at the boundary by
        h' = -gamma h lands a rounding error on either side of it; without a slack it
        would alternate between the QP and full braking.  Not in the paper; our
        default 0.02 m, far above rounding and the one-step discretisation error
        measured in tests/test_safety.py, far below the default 0.25 m margin between
        D_s and d_min.
    linear_zone_m : float
        Width 2 e0 [m] of the zone above D_s where the barrier's braking curve
        sqrt(2 A (e - e0)) is continued by its tangent line k e, k = sqrt(A / (2 e0)):
        the square root's slope is infinite at the boundary, so the QP's right-hand side
        blew up for a vehicle creeping onto it (it stopped within rounding of D_s and
        then took the fallback); the tangent keeps the guarantee (braking at A still
        gives h' >= 0) and makes the approach to D_s exponential.  Needs
        k dt <= 1 for the pair budget A = 2 a_b, i.e. e0 >= a_b dt^2.  Not in the
        paper; our default 0.1 m.
    """

    a_max_mps2: float
    v_max_mps: float
    ds_uav_m: float
    ds_obs_m: float
    dt_s: float
    gamma_per_s: float = 5.0
    brake_fraction: float = 0.5
    range_uav_m: float | None = None
    range_obs_m: float | None = None
    tol_mps2: float = 1e-9
    slack_m: float = 0.02
    linear_zone_m: float = 0.1

    def __post_init__(self) -> None:
        for name in ("a_max_mps2", "v_max_mps", "ds_uav_m", "ds_obs_m", "dt_s", "gamma_per_s"):
            _positive(name, getattr(self, name))
        bf = _finite("brake_fraction", self.brake_fraction)
        if not 0.0 < bf <= 1.0:
            raise ValueError(f"brake_fraction: must be in (0, 1], got {bf!r}")
        for name in ("tol_mps2", "slack_m"):
            if _finite(name, getattr(self, name)) < 0.0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)!r}")
        lz = _positive("linear_zone_m", self.linear_zone_m)
        if 0.5 * lz < self.a_brake_mps2 * self.dt_s**2:
            raise ValueError(
                f"linear_zone_m: {lz} m gives a linear-zone gain k with k dt > 1; "
                f"allowed: >= 2 a_b dt^2 = {2.0 * self.a_brake_mps2 * self.dt_s**2:.6g} m"
            )
        if self.gamma_per_s * self.dt_s > 1.0:
            raise ValueError(
                f"gamma_per_s: gamma * dt = {self.gamma_per_s} * {self.dt_s} must be <= 1 "
                f"(allowed: gamma_per_s <= {1.0 / self.dt_s:.6g})"
            )
        for name, need in (
            ("range_uav_m", self.min_range_uav_m),
            ("range_obs_m", self.min_range_obs_m),
        ):
            val = getattr(self, name)
            if val is None:
                object.__setattr__(self, name, need + 2.0 * self.v_max_mps * self.dt_s + 1.0)
                continue
            val = _positive(name, val)
            if val < need:
                raise ValueError(
                    f"{name}: {val} m is below the smallest safe range {need:.6g} m "
                    "(D_s + stopping distance at v_max); allowed: >= that or null (default)"
                )

    @property
    def a_brake_mps2(self) -> float:
        """a_b = brake_fraction * a_max [m/s^2]."""
        return self.brake_fraction * self.a_max_mps2

    @property
    def min_range_uav_m(self) -> float:
        """D_s + e0 + (2 v_max)^2 / (2 * 2 a_b): closing at 2 v_max, both braking [m]."""
        e0 = 0.5 * self.linear_zone_m
        return self.ds_uav_m + e0 + self.v_max_mps**2 / self.a_brake_mps2

    @property
    def min_range_obs_m(self) -> float:
        """D_s + e0 + v_max^2 / (2 a_b) [m]."""
        e0 = 0.5 * self.linear_zone_m
        return self.ds_obs_m + e0 + self.v_max_mps**2 / (2.0 * self.a_brake_mps2)

    def barrier_params(self, *, all_pairs: bool) -> _b.BarrierParams:
        """The parameters of the barrier kernels (:class:`~dpafsa.safety.barrier.BarrierParams`)."""
        return _b.BarrierParams(
            a_max_mps2=float(self.a_max_mps2),
            v_max_mps=float(self.v_max_mps),
            ds_uav_m=float(self.ds_uav_m),
            ds_obs_m=float(self.ds_obs_m),
            gamma_per_s=float(self.gamma_per_s),
            range_uav_m=float(self.range_uav_m),
            range_obs_m=float(self.range_obs_m),
            a_brake_mps2=float(self.a_brake_mps2),
            all_pairs=bool(all_pairs),
            tol_mps2=float(self.tol_mps2),
            slack_m=float(self.slack_m),
            e0_m=float(0.5 * self.linear_zone_m),
        )


def _finite(name: str, val) -> float:
    if isinstance(val, bool) or not isinstance(val, int | float | np.floating | np.integer):
        raise ValueError(f"{name}: expected a number, got {val!r}")
    val = float(val)
    if not math.isfinite(val):
        raise ValueError(f"{name}: must be finite, got {val!r}")
    return val


def _positive(name: str, val) -> float:
    val = _finite(name, val)
    if val <= 0.0:
        raise ValueError(f"{name}: must be > 0, got {val!r}")
    return val


@dataclass(frozen=True)
class SafetyResult:
    """One filtered control step.

    u : (N, 3) float64, filtered inputs [m/s^2]; rows of unchanged vehicles are the
        nominal rows bit for bit.
    flags : (N,) int64, ``FLAG_UNCHANGED``, ``FLAG_MODIFIED``, ``FLAG_FALLBACK`` or
        ``FLAG_LOST`` (see :mod:`dpafsa.safety.barrier`).
    n_modified : vehicles whose input changed (fallbacks included).
    n_fallback : vehicles that took the fallback (no safe input, or inside a margin).
    n_inside : vehicles inside a margin (some d <= D_s).
    max_change_mps2, sum_change_mps2 : max and sum over vehicles of |u - u_nom|.
    status : ``"ok"``, or for the centralized form ``"solver: <status>"`` when the
        joint QP failed and the decentralized filter was used for this step.
    """

    u: np.ndarray
    flags: np.ndarray
    n_modified: int
    n_fallback: int
    n_inside: int
    max_change_mps2: float
    sum_change_mps2: float
    status: str = "ok"


def candidate_pairs(p: np.ndarray, alive: np.ndarray, range_m: float) -> np.ndarray:
    """Pairs (P, 2) int64 of vehicles within ``range_m`` with at least one alive (KD-tree)."""
    from scipy.spatial import cKDTree

    if len(p) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = cKDTree(p).query_pairs(range_m, output_type="ndarray").astype(np.int64)
    keep = alive[pairs[:, 0]] | alive[pairs[:, 1]]
    return np.ascontiguousarray(pairs[keep])


class SafetyFilter:
    """Braking-distance barrier filter for a swarm (decentralized or centralized).

    Parameters
    ----------
    params : SafetyParams
    obstacles : ``dpafsa.fields.ObstacleSet`` or None
    mode : ``"decentralized"`` (each vehicle its own 3-variable QP, exact numba
        solver) or ``"centralized"`` (one QP over all inputs, Clarabel).
    pairs : ``"auto"`` (all pairs up to ``ALL_PAIRS_MAX_N`` vehicles, else a KD-tree
        query at ``params.range_uav_m``), ``"all"`` or ``"kdtree"``.
    """

    def __init__(
        self, params: SafetyParams, obstacles=None, *, mode: str = "decentralized", pairs="auto"
    ) -> None:
        if not isinstance(params, SafetyParams):
            raise TypeError(f"params: expected SafetyParams, got {type(params).__name__}")
        if mode not in FILTER_MODES:
            raise ValueError(f"mode: got {mode!r}; allowed: 'decentralized' or 'centralized'")
        if pairs not in ("auto", "all", "kdtree"):
            raise ValueError(f"pairs: got {pairs!r}; allowed: 'auto', 'all' or 'kdtree'")
        self.params = params
        self.obstacles = obstacles
        self.mode = mode
        self.pairs = pairs
        if obstacles is None or len(obstacles) == 0:
            self.geom, self.ms, self.mc = NO_GEOMETRY.copy(), 0, 0
        else:
            self.geom = np.array(obstacles._geometry)
            self.ms, self.mc = int(obstacles._n_spheres), int(obstacles._n_cylinders)

    def __repr__(self) -> str:
        return f"SafetyFilter(mode={self.mode!r}, pairs={self.pairs!r}, params={self.params!r})"

    def kernel_args(self, n: int) -> tuple[np.ndarray, int, int, _b.BarrierParams]:
        """``(geom, ms, mc, prm)`` for :func:`~dpafsa.safety.barrier.filter_decentralized`
        at swarm size ``n`` (``prm`` in all-pairs mode when :meth:`uses_all_pairs`)."""
        return (
            self.geom,
            self.ms,
            self.mc,
            self.params.barrier_params(all_pairs=self.uses_all_pairs(n)),
        )

    def uses_all_pairs(self, n: int) -> bool:
        """Whether swarm size ``n`` is filtered without a pair list."""
        return self.pairs == "all" or (self.pairs == "auto" and n <= ALL_PAIRS_MAX_N)

    def filter(
        self, p: np.ndarray, v: np.ndarray, u_nom: np.ndarray, alive: np.ndarray | None = None
    ) -> SafetyResult:
        """Filter one control step.

        Parameters
        ----------
        p, v, u_nom : (N, 3) positions [m], velocities [m/s], nominal inputs [m/s^2].
        alive : (N,) bool or None (all alive).
        """
        p, v, u_nom = (_rows3(name, a) for name, a in (("p", p), ("v", v), ("u_nom", u_nom)))
        n = p.shape[0]
        if v.shape[0] != n or u_nom.shape[0] != n:
            raise ValueError(
                f"v, u_nom: expected {n} rows like p, got {v.shape[0]}, {u_nom.shape[0]}"
            )
        alive = np.ones(n, dtype=bool) if alive is None else np.asarray(alive, dtype=bool)
        if alive.shape != (n,):
            raise ValueError(f"alive: expected shape ({n},), got {alive.shape}")
        alive = np.ascontiguousarray(alive)
        all_pairs = self.uses_all_pairs(n)
        pairs = (
            np.zeros((0, 2), dtype=np.int64)
            if all_pairs
            else candidate_pairs(p, alive, self.params.range_uav_m)
        )
        if self.mode == "centralized":
            return filter_centralized(p, v, u_nom, alive, self, pairs=None if all_pairs else pairs)
        return _run_decentralized(p, v, u_nom, alive, self, pairs, all_pairs)


def _rows3(name: str, a) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {a.shape}")
    return a if a.flags.writeable else a.copy()


def _run_decentralized(p, v, u_nom, alive, flt: SafetyFilter, pairs, all_pairs) -> SafetyResult:
    n = p.shape[0]
    u = np.empty((n, 3))
    flags = np.empty(n, dtype=np.int64)
    stats = np.zeros(_b.N_STATS)
    prm = flt.params.barrier_params(all_pairs=all_pairs)
    _b.filter_decentralized(
        p, v, u_nom, alive, flt.geom, flt.ms, flt.mc, prm, pairs, u, flags, stats
    )
    return _result(u, flags, u_nom, int(stats[_b.STAT_INSIDE]))


def _result(u, flags, u_nom, n_inside, status="ok") -> SafetyResult:
    changed = (flags == _b.FLAG_MODIFIED) | (flags == _b.FLAG_FALLBACK)
    ch = np.linalg.norm(u[changed] - u_nom[changed], axis=1)
    return SafetyResult(
        u=u,
        flags=flags,
        n_modified=int(changed.sum()),
        n_fallback=int(np.count_nonzero(flags == _b.FLAG_FALLBACK)),
        n_inside=n_inside,
        max_change_mps2=float(ch.max()) if ch.size else 0.0,
        sum_change_mps2=float(ch.sum()),
        status=status,
    )


# ---------------------------------------------------------------------------- centralized


@njit(cache=True)
def constraint_rows(p, v, alive, geom, ms, mc, prm, pairs):
    """All barrier constraints of one step as rows on the stacked input (centralized form).

    Row r reads  c_r . u_{vi[r]} - c_r . u_{vj[r]} <= b[r]  (``vj[r] = -1``: no second
    vehicle, an obstacle or a lost neighbour), with c_r = -n (pair) or -g (obstacle), the
    full pair budget (A = 2 a_b for two alive vehicles).  ``pairs`` as in
    ``filter_decentralized``; all pairs when ``prm.all_pairs``.

    Returns ``(vi, vj, c (R, 3), b, h, e)``; ``e < -slack`` marks a vehicle inside a margin.
    """
    n = p.shape[0]
    n_obs = geom.shape[0]
    if prm.all_pairs:
        cand = np.empty((n * (n - 1) // 2, 2), dtype=np.int64)
        k = 0
        for i in range(n):
            for j in range(i + 1, n):
                cand[k, 0], cand[k, 1] = i, j
                k += 1
    else:
        cand = pairs
    cap = cand.shape[0] + n * n_obs
    vi = np.empty(cap, dtype=np.int64)
    vj = np.empty(cap, dtype=np.int64)
    c = np.empty((cap, 3))
    b = np.empty(cap)
    h = np.empty(cap)
    e = np.empty(cap)
    r = 0
    for q in range(cand.shape[0]):
        i, j = cand[q, 0], cand[q, 1]
        if not alive[i]:
            i, j = j, i
        if not alive[i]:
            continue
        nx, ny, nz, e_r, h_r, b_r, _share = _b.pair_barrier(p, v, i, j, alive[j], prm)
        if e_r == math.inf:
            continue
        vi[r], vj[r] = i, j if alive[j] else -1
        c[r, 0], c[r, 1], c[r, 2] = -nx, -ny, -nz
        b[r], h[r], e[r] = b_r, h_r, e_r
        r += 1
    bc, br = _b.bounding_spheres(geom, ms, mc)
    for i in range(n):
        if not alive[i]:
            continue
        for m in range(n_obs):
            d2 = (p[i, 0] - bc[m, 0]) ** 2 + (p[i, 1] - bc[m, 1]) ** 2 + (p[i, 2] - bc[m, 2]) ** 2
            if d2 > (prm.range_obs_m + br[m]) ** 2 * (1.0 + 1e-12):
                continue
            gx, gy, gz, e_r, h_r, b_r = _b.obstacle_barrier(p, v, i, geom, m, ms, mc, prm)
            if e_r == math.inf:
                continue
            vi[r], vj[r] = i, -1
            c[r, 0], c[r, 1], c[r, 2] = -gx, -gy, -gz
            b[r], h[r], e[r] = b_r, h_r, e_r
            r += 1
    return vi[:r], vj[:r], c[:r], b[:r], h[:r], e[:r]


def filter_centralized(
    p: np.ndarray,
    v: np.ndarray,
    u_nom: np.ndarray,
    alive: np.ndarray,
    flt: SafetyFilter,
    *,
    pairs: np.ndarray | None = None,
) -> SafetyResult:
    """One joint QP over the inputs of all alive vehicles (Clarabel interior point).

    minimise sum_i |u_i - u_nom_i|^2 subject to every pair constraint with the full
    budget, -n_ij . (u_i - u_j) <= b_ij, every obstacle constraint and the second-order
    cones |u_i| <= a_max.  Only the connected groups of vehicles (linked by pair
    constraints) that contain a constraint violated by the saturated nominal inputs are
    solved; the others keep ``u_nom`` bit for bit.  A vehicle inside a margin takes the
    decentralized fallback and its input enters its neighbours' rows as a constant.  If
    Clarabel does not report ``Solved`` the decentralized filter's inputs are used for the
    step (``status = "solver: <status>"``).

    ``pairs`` (P, 2) int64 candidate pairs, or None for all pairs.
    """
    import clarabel
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    prm_dec = flt.params.barrier_params(all_pairs=pairs is None)
    pl = np.zeros((0, 2), dtype=np.int64) if pairs is None else np.ascontiguousarray(pairs)
    n = p.shape[0]
    a_max = flt.params.a_max_mps2
    vi, vj, c, b, h, e = constraint_rows(p, v, alive, flt.geom, flt.ms, flt.mc, prm_dec, pl)
    # the decentralized step supplies fallbacks (inside a margin) and the rescue on failure
    dec = _run_decentralized(p, v, u_nom, alive, flt, pl, pairs is None)
    inside_v = np.zeros(n, dtype=bool)
    for rows_v in (vi[e < -flt.params.slack_m], vj[(e < -flt.params.slack_m) & (vj >= 0)]):
        inside_v[rows_v] = True
    fixed = ~alive | inside_v
    u_fix = np.where(~alive[:, None], 0.0, dec.u)  # lost vehicles stand still
    sat = (
        u_nom * np.minimum(1.0, a_max / np.maximum(np.linalg.norm(u_nom, axis=1), 1e-300))[:, None]
    )
    u_known = np.where(fixed[:, None], u_fix, sat)
    second = np.where(vj >= 0, vj, 0)
    lhs = np.einsum("rk,rk->r", c, u_known[vi]) - np.where(
        vj >= 0, np.einsum("rk,rk->r", c, u_known[second]), 0.0
    )
    violated = lhs > b
    u = u_nom.copy()
    flags = np.where(alive, _b.FLAG_UNCHANGED, _b.FLAG_LOST).astype(np.int64)
    u[inside_v] = dec.u[inside_v]
    flags[inside_v] = _b.FLAG_FALLBACK
    n_inside = int(inside_v.sum())
    # groups linked by pair rows between free vehicles
    free = alive & ~inside_v
    linked = (vj >= 0) & free[vi] & free[np.where(vj >= 0, vj, 0)]
    graph = sp.coo_matrix((np.ones(linked.sum()), (vi[linked], vj[linked])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    touched = np.zeros(n, dtype=bool)
    has_j = vj >= 0
    touched[label[vi[violated & free[vi]]]] = True
    touched[label[vj[violated & has_j & free[second]]]] = True
    active_v = np.flatnonzero(free & touched[label])
    if active_v.size == 0:
        return _result(u, flags, u_nom, n_inside)
    col = np.full(n, -1)
    col[active_v] = np.arange(active_v.size)
    use = (col[vi] >= 0) | ((vj >= 0) & (col[second] >= 0))
    rows_i, rows_j, rc, rb = vi[use], vj[use], c[use], b[use].copy()
    trip_r, trip_c, trip_v = [], [], []
    for sign, who in ((1.0, rows_i), (-1.0, rows_j)):
        has = who >= 0
        wc = np.where(has, col[np.where(has, who, 0)], -1)
        var = wc >= 0
        for k in range(3):
            trip_r.append(np.flatnonzero(var))
            trip_c.append(3 * wc[var] + k)
            trip_v.append(sign * rc[var, k])
        konst = has & ~var  # a fixed vehicle: its input moves to the right-hand side
        rb[konst] -= sign * np.einsum("rk,rk->r", rc[konst], u_known[who[konst]])
    m_lin = rb.size
    nv = 3 * active_v.size
    a_lin = sp.csc_matrix(
        (np.concatenate(trip_v), (np.concatenate(trip_r), np.concatenate(trip_c))),
        shape=(m_lin, nv),
    )
    # second-order cones: s = (a_max, u_i) in SOC(4)  <=>  [0; -I] u + s = [a_max; 0]
    soc_r = (4 * np.arange(active_v.size)[:, None] + 1 + np.arange(3)).ravel()
    a_soc = sp.csc_matrix((-np.ones(nv), (soc_r, np.arange(nv))), shape=(4 * active_v.size, nv))
    b_soc = np.zeros(4 * active_v.size)
    b_soc[0::4] = a_max
    a_all = sp.vstack([a_lin, a_soc], format="csc")
    b_all = np.concatenate([rb, b_soc])
    cones = [clarabel.NonnegativeConeT(m_lin)] if m_lin else []
    cones += [clarabel.SecondOrderConeT(4) for _ in range(active_v.size)]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.max_threads = 1
    y = u_nom[active_v].ravel()
    sol = clarabel.DefaultSolver(
        sp.identity(nv, format="csc"), -y, a_all, b_all, cones, settings
    ).solve()
    status = str(sol.status)
    if status != "Solved":
        return dataclasses.replace(dec, status=f"solver: {status}")
    u[active_v] = np.asarray(sol.x).reshape(-1, 3)
    flags[active_v] = _b.FLAG_MODIFIED
    return _result(u, flags, u_nom, n_inside)
