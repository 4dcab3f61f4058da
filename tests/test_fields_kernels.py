"""Differential tests of the compiled dpafsa.fields kernels against NumPy references.

Oracles: ``ObstacleSet._distance_and_gradient_numpy`` (the NumPy SDF),
``forces._repulsive_force_numpy`` (KD-tree pairs with ``field.potential`` /
``field.dpotential``) and a dense all-pairs NumPy brute force written here.
"""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from dpafsa.fields import (
    ClassicField,
    CotangentField,
    ObstacleSet,
    kernels,
    repulsive_force,
)
from dpafsa.fields import forces as forces_module

CLASSIC = ClassicField(k_r=2.0, influence_uav_m=5.0, influence_obs_m=8.0)
COT = CotangentField(k=1.5, influence_uav_m=5.0, influence_obs_m=8.0, r_o_m=0.06)
FIELDS = {"classic": CLASSIC, "cotangent": COT}
FIELD_IDS = list(FIELDS)
PAIRS = ("uav", "obstacle")

# Dyadic coordinates: lattice points hit surfaces, edges, corners, mid-planes
# and equal-distance ties exactly.
WORLD6 = ObstacleSet.from_lists(
    spheres=[((0.0, 0.0, 10.0), 2.0), ((12.0, -3.0, 6.0), 1.0)],
    cylinders=[((5.0, 5.0), 1.5, 0.0, 12.0), ((-3.0, 2.0), 0.75, 1.0, 2.0)],
    boxes=[((-8.0, 3.0, 0.0), (-4.0, 7.0, 9.0)), ((1.0, -6.0, 2.0), (3.0, -5.0, 2.5))],
)


def lattice_near(obs: ObstacleSet, step: float = 0.25, margin: float = 1.0) -> np.ndarray:
    """Lattice points (spacing ``step``) in each obstacle's bounding box grown by ``margin``."""
    lo, hi = obs.bounding_boxes()
    out = []
    for a, b in zip(lo - margin, hi + margin, strict=True):
        axes = [np.arange(np.floor(a[k] / step), np.ceil(b[k] / step) + 1) * step for k in range(3)]
        out.append(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3))
    return np.concatenate(out)


def random_world(rng: np.random.Generator) -> ObstacleSet:
    """Random mix of 0-3 spheres, cylinders and boxes (some kinds may be absent)."""
    ms, mc, mb = rng.integers(0, 4, size=3)
    return ObstacleSet.from_lists(
        spheres=[(rng.uniform(-5, 5, 3), rng.uniform(0.2, 3)) for _ in range(ms)],
        cylinders=[
            (rng.uniform(-5, 5, 2), rng.uniform(0.2, 3), z0, z0 + rng.uniform(0.2, 6))
            for z0 in rng.uniform(-3, 3, mc)
        ],
        boxes=[
            (c - h, c + h)
            for c, h in zip(rng.uniform(-5, 5, (mb, 3)), rng.uniform(0.2, 3, (mb, 3)), strict=True)
        ],
    )


def assert_sdf_matches_reference(obs: ObstacleSet, p: np.ndarray) -> None:
    d, g = obs.distance_and_gradient(p)
    d_ref, g_ref = obs._distance_and_gradient_numpy(p)
    assert d.shape == d_ref.shape == (p.shape[0], len(obs))
    assert g.shape == g_ref.shape == (p.shape[0], len(obs), 3)
    np.testing.assert_allclose(d, d_ref, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(g, g_ref, rtol=0.0, atol=1e-12)
    # distance() is the same kernel without the gradient: identical bits.
    np.testing.assert_array_equal(obs.distance(p), d)


# ---------------------------------------------------------------------------- SDF kernel


def test_sdf_kernel_matches_numpy_on_random_points():
    rng = np.random.default_rng(20)
    p = rng.uniform((-12, -10, -3), (16, 12, 16), (5000, 3))
    assert_sdf_matches_reference(WORLD6, p)
    d = WORLD6.distance(p)
    assert np.count_nonzero(d < 0.0) > 50  # inside points are part of the sample


def test_sdf_kernel_matches_numpy_on_lattice_ties():
    p = lattice_near(WORLD6)
    assert p.shape[0] > 10_000
    assert_sdf_matches_reference(WORLD6, p)
    d, g = WORLD6.distance_and_gradient(p)
    # Coverage: exact surface points, edges/corners (diagonal gradients) and centres/axes.
    assert np.count_nonzero(d == 0.0) > 500
    diagonal = np.count_nonzero(np.abs(g) > 0.0, axis=-1) >= 2
    assert np.count_nonzero(diagonal & (d > 0.0)) > 500
    for c in WORLD6.spheres_c:
        assert np.any(np.all(p == c, axis=1))
    for c in WORLD6.cyl_c:
        assert np.count_nonzero(np.all(p[:, :2] == c, axis=1)) > 20


@pytest.mark.parametrize("seed", range(12))
def test_sdf_kernel_matches_numpy_on_random_worlds(seed):
    rng = np.random.default_rng(100 + seed)
    obs = random_world(rng)
    p = np.concatenate([rng.uniform(-9, 9, (600, 3)), rng.uniform(-3, 3, (300, 3))])
    if len(obs):
        lo, hi = obs.bounding_boxes()
        # Points on bounding-box corners and face centres: edges, caps and rims.
        corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
        p = np.concatenate([p, *(lo[m] + corners * (hi[m] - lo[m]) for m in range(len(obs)))])
        p = np.concatenate([p, 0.5 * (lo + hi), 0.5 * (lo + hi) + [0.0, 0.0, 1e-9]])
    assert_sdf_matches_reference(obs, p)


def test_sdf_kernel_single_kind_and_empty_sets():
    rng = np.random.default_rng(21)
    p = rng.uniform(-6, 6, (400, 3))
    for obs in (
        ObstacleSet.from_lists(spheres=[((0.0, 1.0, 2.0), 1.5)]),
        ObstacleSet.from_lists(cylinders=[((0.5, 0.0), 2.0, -1.0, 3.0)]),
        ObstacleSet.from_lists(boxes=[((-1.0, -2.0, -3.0), (1.0, 2.0, 3.0))]),
        ObstacleSet.empty(),
    ):
        assert_sdf_matches_reference(obs, p)
        assert_sdf_matches_reference(obs, np.zeros((0, 3)))


def _tie_case(obs: ObstacleSet, point, d_want: float, g_want) -> None:
    d, g = obs.distance_and_gradient(np.array([point], dtype=float))
    d_ref, g_ref = obs._distance_and_gradient_numpy(np.array([point], dtype=float))
    assert d[0, 0] == d_want == d_ref[0, 0]
    np.testing.assert_array_equal(g[0, 0], g_want)
    np.testing.assert_array_equal(g_ref[0, 0], g_want)


def test_documented_tie_breaks_exactly():
    sphere = ObstacleSet.from_lists(spheres=[((1.0, 2.0, 3.0), 2.0)])
    _tie_case(sphere, (1.0, 2.0, 3.0), -2.0, (1, 0, 0))  # centre: +x
    cyl = ObstacleSet.from_lists(cylinders=[((0.0, 0.0), 1.0, 0.0, 4.0)])
    _tie_case(cyl, (0.0, 0.0, 2.0), -1.0, (1, 0, 0))  # axis, nearest the side: +x
    _tie_case(cyl, (0.5, 0.0, 3.5), -0.5, (1, 0, 0))  # side and cap equidistant: side
    _tie_case(cyl, (0.0, 0.0, 5.0), 1.0, (0, 0, 1))  # above the cap on the axis
    squat = ObstacleSet.from_lists(cylinders=[((0.0, 0.0), 2.0, -1.0, 1.0)])
    _tie_case(squat, (0.0, 0.0, 0.0), -1.0, (0, 0, 1))  # axis at the mid-plane: cap, +z
    _tie_case(squat, (0.0, 0.5, 0.0), -1.0, (0, 0, 1))
    box = ObstacleSet.from_lists(boxes=[((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))])
    _tie_case(box, (0.0, 0.0, 0.0), -1.0, (1, 0, 0))  # centre: first axis, + side
    _tie_case(box, (0.0, -0.5, -0.5), -0.5, (0, -1, 0))  # y and z tie: y
    _tie_case(box, (0.5, 0.0, 0.5), -0.5, (1, 0, 0))  # x and z tie: x
    _tie_case(box, (0.0, 0.0, -0.5), -0.5, (0, 0, -1))
    _tie_case(box, (1.0, 1.0, 1.0), 0.0, (1, 0, 0))  # on a corner: inside rule, x
    slab = ObstacleSet.from_lists(boxes=[((-2.0, -1.0, -3.0), (2.0, 1.0, 3.0))])
    _tie_case(slab, (0.0, 0.0, 0.0), -1.0, (0, 1, 0))  # y mid-plane: + side


def test_sdf_kernel_non_finite_points_like_reference():
    p = np.array(
        [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [-np.inf, 1.0, 2.0], [np.nan] * 3, [0, 0, np.inf]]
    )
    d, g = WORLD6.distance_and_gradient(p)
    with np.errstate(invalid="ignore"):
        d_ref, g_ref = WORLD6._distance_and_gradient_numpy(p)
    np.testing.assert_array_equal(d, d_ref)
    np.testing.assert_array_equal(g, g_ref)


def test_sdf_kernel_accepts_any_layout():
    rng = np.random.default_rng(22)
    base = rng.uniform(-10, 10, (50, 6))
    strided = base[:, ::2]
    assert not strided.flags.c_contiguous
    ro = np.ascontiguousarray(strided)
    ro.setflags(write=False)
    d, g = WORLD6.distance_and_gradient(np.ascontiguousarray(strided))
    for q in (strided, ro, strided.tolist(), np.asfortranarray(strided)):
        d_q, g_q = WORLD6.distance_and_gradient(q)
        np.testing.assert_array_equal(d_q, d)
        np.testing.assert_array_equal(g_q, g)
    np.testing.assert_array_equal(
        WORLD6.distance(np.zeros((3, 3), dtype=int)), WORLD6.distance(np.zeros((3, 3)))
    )


def test_obstacles_pickle_and_translate_keep_kernel_geometry():
    rng = np.random.default_rng(23)
    p = rng.uniform(-10, 10, (100, 3))
    clone = pickle.loads(pickle.dumps(WORLD6))
    np.testing.assert_array_equal(clone.distance(p), WORLD6.distance(p))
    moved = WORLD6.translated(rng.normal(size=(len(WORLD6), 3)))
    assert_sdf_matches_reference(moved, p)


# ---------------------------------------------------------------------------- field kernels


def rho_samples(field, pair: str) -> np.ndarray:
    cut, contact = field.cutoff(pair), field.contact(pair)
    edge = field._kernel_params()[PAIRS.index(pair), kernels.PAR_RHO_MIN]
    special = [
        -100.0, -1.0, 0.0, contact, np.nextafter(edge, 0.0), edge, np.nextafter(edge, 1.0),
        np.nextafter(cut, 0.0), cut, np.nextafter(cut, np.inf), 2 * cut, 1e9, np.inf, np.nan,
    ]  # fmt: skip
    return np.concatenate([special, np.linspace(-1.0, 1.2 * cut, 400)])


@pytest.mark.parametrize("name", FIELD_IDS)
@pytest.mark.parametrize("pair", PAIRS)
def test_field_kernel_matches_potential_and_dpotential(name, pair):
    field = FIELDS[name]
    par = field._kernel_params()
    row = PAIRS.index(pair)
    rho = rho_samples(field, pair)
    got = np.array([kernels.field_value(float(r), par, row) for r in rho])
    np.testing.assert_allclose(got[:, 0], field.potential(rho, pair=pair), rtol=1e-12, atol=0)
    np.testing.assert_allclose(got[:, 1], field.dpotential(rho, pair=pair), rtol=1e-12, atol=0)
    beyond = ~(rho < field.cutoff(pair))
    assert np.all(got[beyond] == 0.0)


def test_kernel_params_layout():
    c = CLASSIC._kernel_params()
    assert c.shape == (2, kernels.N_PAR) and not c.flags.writeable
    np.testing.assert_array_equal(c[:, kernels.PAR_KIND], kernels.KIND_CLASSIC)
    np.testing.assert_array_equal(c[:, kernels.PAR_CUTOFF], [5.0, 8.0])
    np.testing.assert_array_equal(c[:, kernels.PAR_RHO_MIN], ClassicField.RHO_MIN_M)
    t = COT._kernel_params()
    np.testing.assert_array_equal(t[:, kernels.PAR_KIND], kernels.KIND_COTANGENT)
    for row, pair in enumerate(PAIRS):
        c_, w, outer = COT.band(pair)
        assert t[row, kernels.PAR_CONTACT] == c_ and t[row, kernels.PAR_WIDTH] == w
        assert t[row, kernels.PAR_CUTOFF] == outer == COT.cutoff(pair)
        assert t[row, kernels.PAR_RHO_MIN] == c_ + COT.CONTACT_CLAMP_FRACTION * w
    assert t[0, kernels.PAR_K] == COT.k
    # Derived copies recompute, pickles keep them.
    assert dataclasses.replace(COT, k=3.0)._kernel_params()[1, kernels.PAR_K] == 3.0
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(COT))._kernel_params(), t)


class DoubledCotangent(CotangentField):
    """Overrides the formulas: the kernels must not be used for it."""

    def potential(self, rho, *, pair):
        return 2.0 * super().potential(rho, pair=pair)

    def dpotential(self, rho, *, pair):
        return 2.0 * super().dpotential(rho, pair=pair)


class PlainField:
    """A RepulsiveField by protocol only (no ``_kernel_params``): Eq. 6 with half the gain."""

    name = "plain"

    def potential(self, rho, *, pair):
        return 0.5 * CLASSIC.potential(rho, pair=pair)

    def dpotential(self, rho, *, pair):
        return 0.5 * CLASSIC.dpotential(rho, pair=pair)

    def cutoff(self, pair):
        return CLASSIC.cutoff(pair)

    def contact(self, pair):
        return CLASSIC.contact(pair)


def test_fields_without_kernel_params_use_their_own_formulas():
    doubled = DoubledCotangent(k=1.5, influence_uav_m=5.0, influence_obs_m=8.0, r_o_m=0.06)
    assert doubled._kernel_params() is None
    p = np.random.default_rng(24).uniform((-10, -6, 0), (14, 10, 14), (30, 3))
    for special, base, factor in ((doubled, COT, 2.0), (PlainField(), CLASSIC, 0.5)):
        got = repulsive_force(p, special, WORLD6)
        want = repulsive_force(p, base, WORLD6)
        np.testing.assert_allclose(got.force, factor * want.force, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(got.potential, factor * want.potential, rtol=1e-12)
        np.testing.assert_allclose(
            got.obstacle_force, factor * want.obstacle_force, rtol=1e-12, atol=1e-300
        )
        assert got.n_pairs == want.n_pairs and got.n_obstacle_pairs == want.n_obstacle_pairs


# ---------------------------------------------------------------------------- forces


def dense_reference(p, field, obstacles, alive):
    """All-pairs NumPy brute force; also the per-vehicle sum of |term| as an error scale."""
    n = p.shape[0]
    idx = np.flatnonzero(alive)
    q = p[idx]
    na = idx.size
    diff = q[:, None, :] - q[None, :, :]
    dist = np.sqrt(np.sum(diff * diff, axis=-1))
    unit = diff / np.where(dist > 0.0, dist, 1.0)[..., None]
    order = np.arange(na)
    coincident = dist == 0.0
    # Coincident i < j: +x on i, -x on j.
    unit[coincident] = 0.0
    unit[..., 0] += np.where(coincident, np.sign(order[None, :] - order[:, None]), 0.0)
    off = ~np.eye(na, dtype=bool)
    u = np.where(off, field.potential(dist, pair="uav"), 0.0)
    du = np.where(off, field.dpotential(dist, pair="uav"), 0.0)
    f = -np.sum(du[..., None] * unit, axis=1)
    pot = u.sum(axis=1)
    mag = np.abs(du).sum(axis=1)
    n_pairs = int(np.count_nonzero(np.triu(dist <= field.cutoff("uav"), 1)))
    f_obs = np.zeros((na, 3))
    mag_obs = np.zeros(na)
    n_obs = 0
    if obstacles is not None and len(obstacles):
        d, g = obstacles._distance_and_gradient_numpy(q)
        du_o = field.dpotential(d, pair="obstacle")
        f_obs = -np.sum(du_o[..., None] * g, axis=1)
        pot = pot + field.potential(d, pair="obstacle").sum(axis=1)
        mag_obs = np.abs(du_o).sum(axis=1)
        n_obs = int(np.count_nonzero(d < field.cutoff("obstacle")))
    out = {"force": np.zeros((n, 3)), "potential": np.zeros(n), "obstacle_force": np.zeros((n, 3))}
    out["force"][idx] = f + f_obs
    out["potential"][idx] = pot
    out["obstacle_force"][idx] = f_obs
    scale = np.zeros(n)
    scale[idx] = mag + mag_obs
    scale_obs = np.zeros(n)
    scale_obs[idx] = mag_obs
    return out, n_pairs, n_obs, scale, scale_obs


def swarm(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions around WORLD6 with dead vehicles (NaN rows) and coincident UAVs."""
    rng = np.random.default_rng(seed)
    p = rng.uniform((-10, -8, -1), (14, 10, 14), (n, 3))
    alive = rng.random(n) > 0.2
    if n >= 6:
        p[[3, 5]] = p[1]  # three coincident UAVs
        alive[[1, 3, 5]] = True
        dead = np.flatnonzero(~alive)
        p[dead[: max(1, dead.size // 2)]] = np.nan
    return p, alive


def run_paths(p, field, obstacles, alive, monkeypatch):
    """repulsive_force via the dense kernel, the KD-tree kernel, the default dispatch and NumPy."""
    out = {}
    for label, limit in (("dense", 10**9), ("kdtree", -1)):
        monkeypatch.setattr(forces_module, "DENSE_FORCE_LIMIT", limit)
        out[label] = repulsive_force(p, field, obstacles, alive=alive)
    monkeypatch.undo()
    out["default"] = repulsive_force(p, field, obstacles, alive=alive)
    out["numpy"] = forces_module._repulsive_force_numpy(p, field, obstacles, alive=alive)
    return out


@pytest.mark.parametrize("name", FIELD_IDS)
@pytest.mark.parametrize("n", [0, 1, 2, 8, 64, 65, 200])
@pytest.mark.parametrize("with_obstacles", [False, True])
def test_force_paths_agree_with_brute_force(name, n, with_obstacles, monkeypatch):
    field = FIELDS[name]
    obstacles = WORLD6 if with_obstacles else None
    p, alive = swarm(n, seed=30 + n)
    ref, n_pairs, n_obs, scale, scale_obs = dense_reference(p, field, obstacles, alive)
    tol = 1e-12 * scale[:, None]
    for label, res in run_paths(p, field, obstacles, alive, monkeypatch).items():
        assert res.force.shape == (n, 3) and res.obstacle_force.shape == (n, 3), label
        assert res.n_pairs == n_pairs, label
        assert res.n_obstacle_pairs == n_obs, label
        assert np.all(np.abs(res.force - ref["force"]) <= tol), label
        assert np.all(
            np.abs(res.obstacle_force - ref["obstacle_force"]) <= 1e-12 * scale_obs[:, None]
        )
        np.testing.assert_allclose(
            res.potential, ref["potential"], rtol=1e-12, atol=0, err_msg=label
        )
        np.testing.assert_array_equal(res.force[~alive], 0.0)
        np.testing.assert_array_equal(res.potential[~alive], 0.0)
        np.testing.assert_array_equal(res.obstacle_force[~alive], 0.0)
    if n >= 8:
        assert n_pairs > 3 and (n_obs > 0 or not with_obstacles)


@pytest.mark.parametrize("name", FIELD_IDS)
def test_obstacle_force_is_the_obstacle_share(name, monkeypatch):
    field = FIELDS[name]
    p, alive = swarm(40, seed=41)
    for limit in (10**9, -1):
        monkeypatch.setattr(forces_module, "DENSE_FORCE_LIMIT", limit)
        both = repulsive_force(p, field, WORLD6, alive=alive)
        uav_only = repulsive_force(p, field, None, alive=alive)
        np.testing.assert_array_equal(uav_only.obstacle_force, 0.0)
        # force = uav share + obstacle share, up to the rounding of that one addition
        scale = np.abs(uav_only.force) + np.abs(both.obstacle_force)
        assert np.all(np.abs(both.force - both.obstacle_force - uav_only.force) <= 1e-14 * scale)
        assert np.any(both.obstacle_force != 0.0)


@pytest.mark.parametrize("name", FIELD_IDS)
@pytest.mark.parametrize("limit", [10**9, -1])
def test_coincident_uavs_deterministic_on_both_paths(name, limit, monkeypatch):
    monkeypatch.setattr(forces_module, "DENSE_FORCE_LIMIT", limit)
    field = FIELDS[name]
    p = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    res = repulsive_force(p, field, None)
    f_max = -field.dpotential(0.0, pair="uav")
    np.testing.assert_array_equal(res.force[:, 1:], 0.0)
    np.testing.assert_allclose(res.force[:, 0], [2 * f_max, 0.0, -2 * f_max], rtol=1e-15)
    assert res.n_pairs == 3


def test_dense_limit_selects_the_path(monkeypatch):
    calls = []
    real_tree = forces_module.cKDTree

    def counting_tree(data):
        calls.append(len(data))
        return real_tree(data)

    monkeypatch.setattr(forces_module, "cKDTree", counting_tree)
    limit = forces_module.DENSE_FORCE_LIMIT
    rng = np.random.default_rng(42)
    repulsive_force(rng.uniform(0, 30, (limit, 3)), COT, WORLD6)
    assert calls == []
    alive = np.ones(limit + 40, bool)
    alive[:40] = False  # only `limit` alive: still dense
    repulsive_force(rng.uniform(0, 30, (limit + 40, 3)), COT, WORLD6, alive=alive)
    assert calls == []
    repulsive_force(rng.uniform(0, 30, (limit + 1, 3)), COT, WORLD6)
    assert calls == [limit + 1]


@pytest.mark.parametrize("limit", [10**9, -1])
def test_force_validation_on_both_paths(limit, monkeypatch):
    monkeypatch.setattr(forces_module, "DENSE_FORCE_LIMIT", limit)
    p = np.zeros((5, 3))
    p[[1, 3], 2] = [np.nan, np.inf]
    with pytest.raises(ValueError, match=r"non-finite position for alive vehicle\(s\) \[1, 3\]"):
        repulsive_force(p, COT, WORLD6)
    alive = np.array([True, False, True, False, True])
    res = repulsive_force(p, COT, WORLD6, alive=alive)
    assert np.all(np.isfinite(res.force))
    none = repulsive_force(p, COT, WORLD6, alive=np.zeros(5, bool))
    np.testing.assert_array_equal(none.force, 0.0)
    assert none.n_pairs == 0 and none.n_obstacle_pairs == 0


def test_force_accepts_any_layout():
    p, alive = swarm(20, seed=43)
    want = repulsive_force(p, COT, WORLD6, alive=alive)
    wide = np.zeros((20, 6))
    wide[:, ::2] = p
    ro = p.copy()
    ro.setflags(write=False)
    alive_strided = np.repeat(alive, 2)[::2]
    for q, a in ((wide[:, ::2], alive), (ro, alive_strided), (np.asfortranarray(p), alive)):
        got = repulsive_force(q, COT, WORLD6, alive=a)
        np.testing.assert_array_equal(got.force, want.force)
        np.testing.assert_array_equal(got.potential, want.potential)
