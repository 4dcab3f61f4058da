"""Tests for dpafsa.fields: potentials (Eq. 6, Eq. 7), obstacle SDFs, swarm forces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from dpafsa.fields import (
    ClassicField,
    CotangentField,
    ForceResult,
    ObstacleSet,
    RepulsiveField,
    available_fields,
    make_field,
    point_potential,
    repulsive_force,
)
from dpafsa.fields import forces as forces_module

PAIRS = ("uav", "obstacle")
CLASSIC = ClassicField(k_r=2.0, influence_uav_m=5.0, influence_obs_m=8.0)
COT = CotangentField(k=1.5, influence_uav_m=5.0, influence_obs_m=8.0, r_o_m=0.06)
FIELDS = {"classic": CLASSIC, "cotangent": COT}
FIELD_IDS = list(FIELDS)


def clamp_edge(field, pair: str) -> float:
    """Smallest separation at which the field is not clamped."""
    if isinstance(field, ClassicField):
        return field.RHO_MIN_M
    c, w, _ = field.band(pair)
    return c + field.CONTACT_CLAMP_FRACTION * w


def interior(field, pair: str, n: int = 200) -> np.ndarray:
    """Separations strictly inside the active band, away from clamp and cutoff."""
    lo, hi = clamp_edge(field, pair), field.cutoff(pair)
    return np.linspace(lo + 0.01 * (hi - lo), hi - 0.01 * (hi - lo), n)


def world() -> ObstacleSet:
    return ObstacleSet.from_lists(
        spheres=[((0.0, 0.0, 10.0), 2.0), ((12.0, -3.0, 6.0), 1.0)],
        cylinders=[((5.0, 5.0), 1.5, 0.0, 12.0)],
        boxes=[((-8.0, 3.0, 0.0), (-4.0, 7.0, 9.0))],
    )


# ---------------------------------------------------------------------------- potentials


@pytest.mark.parametrize("name", FIELD_IDS)
@pytest.mark.parametrize("pair", PAIRS)
def test_dpotential_matches_central_differences(name, pair):
    field = FIELDS[name]
    rho = interior(field, pair)
    h = 1e-6 * np.maximum(rho, 1.0)
    fd = (field.potential(rho + h, pair=pair) - field.potential(rho - h, pair=pair)) / (2 * h)
    np.testing.assert_allclose(field.dpotential(rho, pair=pair), fd, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("name", FIELD_IDS)
@pytest.mark.parametrize("pair", PAIRS)
def test_zero_at_and_beyond_cutoff(name, pair):
    field = FIELDS[name]
    cut = field.cutoff(pair)
    rho = np.array([cut, np.nextafter(cut, np.inf), 1.001 * cut, 2 * cut, 1e9, np.inf])
    assert np.all(field.potential(rho, pair=pair) == 0.0)
    assert np.all(field.dpotential(rho, pair=pair) == 0.0)
    just_inside = np.nextafter(cut, 0.0)
    assert field.dpotential(just_inside, pair=pair) < 0.0


def test_cotangent_cutoffs_follow_eq7():
    r_o = COT.r_o_m
    assert COT.cutoff("uav") == COT.influence_uav_m + r_o
    assert COT.cutoff("obstacle") == COT.influence_obs_m
    assert COT.contact("uav") == 2 * r_o
    assert COT.contact("obstacle") == r_o
    assert CLASSIC.cutoff("uav") == 5.0 and CLASSIC.cutoff("obstacle") == 8.0


@pytest.mark.parametrize("pair", PAIRS)
def test_cotangent_vanishes_continuously_at_outer_edge(pair):
    cut = COT.cutoff(pair)
    assert COT.potential(cut, pair=pair) == 0.0
    assert 0.0 < COT.potential(cut - 1e-9, pair=pair) < 1e-8
    # The paper's field has a force jump at the edge: the inside limit is -k pi / (2 w).
    _, w, _ = COT.band(pair)
    inside = COT.dpotential(cut - 1e-12, pair=pair)
    assert inside == pytest.approx(-COT.k * math.pi / (2 * w), rel=1e-9)


@pytest.mark.parametrize("name", FIELD_IDS)
@pytest.mark.parametrize("pair", PAIRS)
def test_monotone_decreasing_inside_band(name, pair):
    field = FIELDS[name]
    lo, hi = clamp_edge(field, pair), field.cutoff(pair)
    rho = np.linspace(lo, hi, 2001)[1:-1]
    u = field.potential(rho, pair=pair)
    assert np.all(np.diff(u) < 0.0)
    assert np.all(u > 0.0)
    assert np.all(field.dpotential(rho, pair=pair) < 0.0)


@pytest.mark.parametrize("name", FIELD_IDS)
@pytest.mark.parametrize("pair", PAIRS)
def test_finite_and_maximal_at_and_inside_contact(name, pair):
    field = FIELDS[name]
    edge = clamp_edge(field, pair)
    contact = field.contact(pair)
    rho = np.array([edge, 0.5 * (edge + contact), contact, contact - 0.01, 0.0, -1.0, -100.0])
    u = field.potential(rho, pair=pair)
    du = field.dpotential(rho, pair=pair)
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(du))
    assert np.all(u == field.potential(edge, pair=pair))
    assert np.all(du == field.dpotential(edge, pair=pair))
    assert np.all(du < 0.0)
    band = interior(field, pair)
    assert u[0] > field.potential(band, pair=pair).max()
    assert abs(du[0]) > np.abs(field.dpotential(band, pair=pair)).max()


def test_eq7_hand_computed_values():
    # r_o = 0.5, R_uav = 3.5: c = 1, w = 3; at rho = 2.5 the angle is pi/4, cot = 1.
    f = CotangentField(k=2.0, influence_uav_m=3.5, influence_obs_m=2.5, r_o_m=0.5)
    assert f.potential(2.5, pair="uav") == pytest.approx(2.0, rel=1e-12)
    assert f.dpotential(2.5, pair="uav") == pytest.approx(-2.0 * (math.pi / 6) / 0.5, rel=1e-12)
    # rho = 2: angle pi/6, cot = sqrt(3).
    assert f.potential(2.0, pair="uav") == pytest.approx(2.0 * math.sqrt(3.0), rel=1e-12)
    # Obstacle: c = r_o = 0.5, w = R_obs - r_o = 2; rho = 1.5 gives angle pi/4.
    assert f.potential(1.5, pair="obstacle") == pytest.approx(2.0, rel=1e-12)
    assert f.dpotential(1.5, pair="obstacle") == pytest.approx(-2.0 * (math.pi / 4) / 0.5)
    assert f.potential(4.0, pair="uav") == 0.0  # R_uav + r_o
    assert f.potential(2.5, pair="obstacle") == 0.0  # R_obs


def test_eq6_hand_computed_values():
    f = ClassicField(k_r=2.0, influence_uav_m=4.0, influence_obs_m=1.0)
    assert f.potential(2.0, pair="uav") == pytest.approx(0.5 * 2.0 * 0.25**2)
    assert f.dpotential(2.0, pair="uav") == pytest.approx(-2.0 * 0.25 / 4.0)
    assert f.potential(0.5, pair="obstacle") == pytest.approx(0.5 * 2.0 * 1.0**2)
    assert f.potential(1.0, pair="obstacle") == 0.0


def test_vectorised_shapes_and_scalars():
    rho = np.linspace(0.0, 10.0, 12).reshape(3, 4)
    for field in FIELDS.values():
        assert isinstance(field, RepulsiveField)
        for pair in PAIRS:
            assert field.potential(rho, pair=pair).shape == (3, 4)
            assert field.dpotential(rho, pair=pair).shape == (3, 4)
            assert np.ndim(field.potential(1.0, pair=pair)) == 0
            assert field.potential([1.0, 2.0], pair=pair).shape == (2,)


@pytest.mark.parametrize("name", FIELD_IDS)
@pytest.mark.parametrize("bad", ["UAV", "obs", "", None, 1])
def test_bad_pair_rejected(name, bad):
    field = FIELDS[name]
    for call in (
        lambda: field.potential(1.0, pair=bad),
        lambda: field.dpotential(1.0, pair=bad),
        lambda: field.cutoff(bad),
    ):
        with pytest.raises(ValueError, match="pair"):
            call()


@pytest.mark.parametrize(
    ("params", "bad"),
    [
        ({"k_r": 0.0}, "k_r"),
        ({"k_r": -1.0}, "k_r"),
        ({"k_r": float("nan")}, "k_r"),
        ({"influence_uav_m": 0.0}, "influence_uav_m"),
        ({"influence_obs_m": -2.0}, "influence_obs_m"),
        ({"influence_obs_m": float("inf")}, "influence_obs_m"),
    ],
)
def test_classic_rejects_bad_params(params, bad):
    base = {"k_r": 1.0, "influence_uav_m": 5.0, "influence_obs_m": 5.0}
    with pytest.raises(ValueError, match=bad):
        ClassicField(**{**base, **params})


@pytest.mark.parametrize(
    ("params", "bad"),
    [
        ({"k": 0.0}, "k"),
        ({"r_o_m": 0.0}, "r_o_m"),
        ({"r_o_m": -0.1}, "r_o_m"),
        ({"influence_uav_m": 0.06}, "influence_uav_m"),
        ({"influence_uav_m": 0.01}, "influence_uav_m"),
        ({"influence_obs_m": 0.05}, "influence_obs_m"),
        ({"influence_obs_m": float("nan")}, "influence_obs_m"),
    ],
)
def test_cotangent_rejects_bad_params(params, bad):
    base = {"k": 1.0, "influence_uav_m": 5.0, "influence_obs_m": 5.0, "r_o_m": 0.06}
    with pytest.raises(ValueError, match=bad):
        CotangentField(**{**base, **params})


def test_non_numeric_params_rejected():
    with pytest.raises(TypeError, match="k_r"):
        ClassicField(k_r="1", influence_uav_m=5.0, influence_obs_m=5.0)
    with pytest.raises(TypeError, match="k"):
        CotangentField(k=True, influence_uav_m=5.0, influence_obs_m=5.0, r_o_m=0.06)


def test_registry():
    assert available_fields() == ["classic", "cotangent"]
    f = make_field("cotangent", k=1.5, influence_uav_m=5.0, influence_obs_m=8.0, r_o_m=0.06)
    assert f == COT and f.name == "cotangent"
    assert make_field("classic", k_r=2.0, influence_uav_m=5.0, influence_obs_m=8.0) == CLASSIC
    with pytest.raises(ValueError, match="classic, cotangent"):
        make_field("khatib", k_r=1.0)
    with pytest.raises(TypeError, match="unknown parameter"):
        make_field("classic", k_r=1.0, influence_uav_m=5.0, influence_obs_m=5.0, r_o_m=0.1)
    with pytest.raises(TypeError, match="missing parameter"):
        make_field("classic", k_r=1.0)


# ---------------------------------------------------------------------------- obstacles


def _check(obs, p, d_want, g_want):
    d, g = obs.distance_and_gradient(np.atleast_2d(p))
    assert d[0, 0] == pytest.approx(d_want, abs=1e-12)
    np.testing.assert_allclose(g[0, 0], g_want, atol=1e-12)


def test_sphere_hand_computed():
    obs = ObstacleSet.from_lists(spheres=[((1.0, 2.0, 3.0), 2.0)])
    _check(obs, (4.0, 2.0, 3.0), 1.0, (1, 0, 0))
    _check(obs, (1.0, 2.0, 6.0), 1.0, (0, 0, 1))
    _check(obs, (1.0, 1.0, 3.0), -1.0, (0, -1, 0))
    _check(obs, (1.0, 2.0, 3.0), -2.0, (1, 0, 0))  # centre: +x tie-break
    _check(obs, (3.0, 4.0, 3.0 + 2 * math.sqrt(2)), 2.0, (0.5, 0.5, math.sqrt(0.5)))


def test_cylinder_hand_computed():
    obs = ObstacleSet.from_lists(cylinders=[((0.0, 0.0), 1.0, 0.0, 4.0)])
    s2 = math.sqrt(0.5)
    _check(obs, (3.0, 0.0, 2.0), 2.0, (1, 0, 0))  # outside the side
    _check(obs, (0.0, -2.5, 1.0), 1.5, (0, -1, 0))
    _check(obs, (0.2, 0.0, 6.0), 2.0, (0, 0, 1))  # above the top cap
    _check(obs, (0.0, 0.3, -1.0), 1.0, (0, 0, -1))  # below the bottom cap
    _check(obs, (2.0, 0.0, 5.0), math.sqrt(2.0), (s2, 0, s2))  # beyond the rim edge
    _check(obs, (0.0, -4.0, -4.0), 5.0, (0, -0.6, -0.8))  # beyond the bottom rim
    _check(obs, (0.5, 0.0, 2.0), -0.5, (1, 0, 0))  # inside, nearest the side
    _check(obs, (0.0, 0.1, 3.8), -0.2, (0, 0, 1))  # inside, nearest the top cap
    _check(obs, (0.0, 0.0, 2.0), -1.0, (1, 0, 0))  # axis: +x tie-break
    _check(obs, (1.0, 0.0, 4.0), 0.0, (1, 0, 0))  # on the rim: side wins ties


def test_box_hand_computed():
    obs = ObstacleSet.from_lists(boxes=[((0.0, 0.0, 0.0), (2.0, 4.0, 6.0))])
    s2 = math.sqrt(0.5)
    _check(obs, (1.5, 2.0, 3.0), -0.5, (1, 0, 0))  # inside, nearest +x face
    _check(obs, (1.0, 0.5, 3.0), -0.5, (0, -1, 0))  # inside, nearest -y face
    _check(obs, (1.0, 2.0, -2.0), 2.0, (0, 0, -1))  # outside a face
    _check(obs, (3.0, 5.0, 3.0), math.sqrt(2.0), (s2, s2, 0))  # beyond an edge
    _check(obs, (-1.0, -2.0, 8.0), 3.0, (-1 / 3, -2 / 3, 2 / 3))  # beyond a corner
    _check(obs, (2.0, 1.0, 1.0), 0.0, (1, 0, 0))  # on a face


def test_column_order_len_kinds_bounding_boxes():
    obs = world()
    assert len(obs) == 4
    assert obs.kinds() == ["sphere", "sphere", "cylinder", "box"]
    lo, hi = obs.bounding_boxes()
    np.testing.assert_allclose(lo[0], (-2, -2, 8))
    np.testing.assert_allclose(hi[1], (13, -2, 7))
    np.testing.assert_allclose(lo[2], (3.5, 3.5, 0))
    np.testing.assert_allclose(hi[2], (6.5, 6.5, 12))
    np.testing.assert_allclose(lo[3], (-8, 3, 0))
    p = np.random.default_rng(1).uniform(-15, 15, (40, 3))
    d = obs.distance(p)
    assert d.shape == (40, 4)
    for m, kind in enumerate(obs.kinds()):
        assert kind in ("sphere", "cylinder", "box")
        inside_box = np.all((p >= lo[m]) & (p <= hi[m]), axis=1)
        assert np.all(d[~inside_box, m] > 0.0)  # outside the bounding box is outside


def test_empty_set():
    obs = ObstacleSet.empty()
    assert len(obs) == 0 and obs.kinds() == []
    d, g = obs.distance_and_gradient(np.zeros((5, 3)))
    assert d.shape == (5, 0) and g.shape == (5, 0, 3)
    lo, hi = obs.bounding_boxes()
    assert lo.shape == (0, 3) and hi.shape == (0, 3)


def _surface_samples(obs: ObstacleSet, h: float) -> list[np.ndarray]:
    """Dense surface points of each obstacle (column order), spacing about h."""
    out = []
    for c, r in zip(obs.spheres_c, obs.spheres_r, strict=True):
        n = int(4 * math.pi * r * r / h**2)
        k = np.arange(n) + 0.5
        phi = np.arccos(1 - 2 * k / n)
        th = math.pi * (1 + 5**0.5) * k
        out.append(
            c
            + r * np.column_stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])
        )
    for c, r, z0, z1 in zip(obs.cyl_c, obs.cyl_r, obs.cyl_z0, obs.cyl_z1, strict=True):
        th = np.linspace(0, 2 * math.pi, int(2 * math.pi * r / h), endpoint=False)
        zs = np.linspace(z0, z1, int((z1 - z0) / h) + 1)
        tt, zz = np.meshgrid(th, zs)
        side = np.column_stack(
            [c[0] + r * np.cos(tt.ravel()), c[1] + r * np.sin(tt.ravel()), zz.ravel()]
        )
        g = np.arange(-r, r + h, h)
        xx, yy = np.meshgrid(g, g)
        keep = xx**2 + yy**2 <= r * r
        disc = np.column_stack([c[0] + xx[keep], c[1] + yy[keep]])
        caps = [np.column_stack([disc, np.full(len(disc), z)]) for z in (z0, z1)]
        rim = [
            np.column_stack([c[0] + r * np.cos(th), c[1] + r * np.sin(th), np.full(th.size, z)])
            for z in (z0, z1)
        ]
        out.append(np.concatenate([side, *caps, *rim]))
    for lo, hi in zip(obs.box_lo, obs.box_hi, strict=True):
        axes = [np.linspace(lo[k], hi[k], int((hi[k] - lo[k]) / h) + 1) for k in range(3)]
        faces = []
        for k in range(3):
            a, b = [axes[j] for j in range(3) if j != k]
            aa, bb = np.meshgrid(a, b)
            for v in (lo[k], hi[k]):
                pts = np.empty((aa.size, 3))
                pts[:, [j for j in range(3) if j != k]] = np.column_stack([aa.ravel(), bb.ravel()])
                pts[:, k] = v
                faces.append(pts)
        out.append(np.concatenate(faces))
    return out


def _inside(obs: ObstacleSet, p: np.ndarray) -> np.ndarray:
    cols = []
    for c, r in zip(obs.spheres_c, obs.spheres_r, strict=True):
        cols.append(np.linalg.norm(p - c, axis=1) < r)
    for c, r, z0, z1 in zip(obs.cyl_c, obs.cyl_r, obs.cyl_z0, obs.cyl_z1, strict=True):
        cols.append((np.linalg.norm(p[:, :2] - c, axis=1) < r) & (p[:, 2] > z0) & (p[:, 2] < z1))
    for lo, hi in zip(obs.box_lo, obs.box_hi, strict=True):
        cols.append(np.all((p > lo) & (p < hi), axis=1))
    return np.column_stack(cols)


def test_sdf_matches_brute_force_surface_sampling():
    obs = ObstacleSet.from_lists(
        spheres=[((0.0, 0.0, 0.0), 1.0)],
        cylinders=[((3.0, 0.0), 0.8, -1.0, 1.5)],
        boxes=[((-4.0, -1.0, -0.5), (-2.5, 1.0, 1.0))],
    )
    h = 0.02
    samples = _surface_samples(obs, h)
    rng = np.random.default_rng(7)
    p = rng.uniform((-6, -3, -3), (6, 3, 3), (300, 3))
    d = obs.distance(p)
    for m, pts in enumerate(samples):
        brute, _ = cKDTree(pts).query(p)
        np.testing.assert_allclose(np.abs(d[:, m]), brute, atol=h)
    np.testing.assert_array_equal(d < 0, _inside(obs, p))


def test_sdf_gradient_matches_finite_differences():
    obs = world()
    rng = np.random.default_rng(3)
    p = rng.uniform((-12, -8, -3), (16, 10, 15), (400, 3))
    d, g = obs.distance_and_gradient(p)
    np.testing.assert_allclose(np.linalg.norm(g, axis=-1), 1.0, rtol=1e-12)
    h = 1e-6
    fwd, bwd = np.empty_like(g), np.empty_like(g)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fwd[..., k] = (obs.distance(p + e) - d) / h
        bwd[..., k] = (d - obs.distance(p - e)) / h
    # Away from the medial axis (kinks) the one-sided differences agree.
    smooth = np.all(np.abs(fwd - bwd) < 1e-4, axis=-1)
    assert smooth.mean() > 0.9
    np.testing.assert_allclose(g[smooth], (0.5 * (fwd + bwd))[smooth], atol=1e-5)
    # Inside points are included, not only the (smooth) exterior.
    assert np.count_nonzero(smooth & (d < 0)) > 5


def test_obstacle_validation():
    with pytest.raises(ValueError, match="spheres_r"):
        ObstacleSet.from_lists(spheres=[((0, 0, 0), 0.0)])
    with pytest.raises(ValueError, match="cyl_r"):
        ObstacleSet.from_lists(cylinders=[((0, 0), -1.0, 0.0, 1.0)])
    with pytest.raises(ValueError, match="cyl_z1"):
        ObstacleSet.from_lists(cylinders=[((0, 0), 1.0, 2.0, 2.0)])
    with pytest.raises(ValueError, match="box_hi"):
        ObstacleSet.from_lists(boxes=[((0, 0, 0), (1, 0, 1))])
    with pytest.raises(ValueError, match="spheres_c"):
        ObstacleSet.from_lists(spheres=[((0, np.nan, 0), 1.0)])
    with pytest.raises(ValueError, match="spheres_c"):
        ObstacleSet.from_lists(spheres=[((0, 0), 1.0)])
    with pytest.raises(ValueError, match=r"cylinders\[0\]"):
        ObstacleSet.from_lists(cylinders=[((0, 0), 1.0, 2.0)])
    with pytest.raises(ValueError, match="count"):
        ObstacleSet(
            spheres_c=np.zeros((2, 3)),
            spheres_r=np.ones(1),
            cyl_c=np.zeros((0, 2)),
            cyl_r=np.zeros(0),
            cyl_z0=np.zeros(0),
            cyl_z1=np.zeros(0),
            box_lo=np.zeros((0, 3)),
            box_hi=np.zeros((0, 3)),
        )
    with pytest.raises(ValueError, match="p"):
        world().distance(np.zeros((3, 2)))


def test_obstacle_arrays_are_read_only():
    obs = world()
    with pytest.raises(ValueError):
        obs.spheres_r[0] = 5.0


def test_translated_and_jittered():
    obs = world()
    p = np.random.default_rng(0).uniform(-10, 10, (30, 3))
    off = np.array([[1, 2, 3], [0, 0, 0], [-1, 0.5, 2], [4, -4, 1]], dtype=float)
    moved = obs.translated(off)
    # Moving obstacle m by off_m equals moving the query point by -off_m.
    for m in range(len(obs)):
        np.testing.assert_allclose(
            moved.distance(p + off[m])[:, m], obs.distance(p)[:, m], atol=1e-12
        )
    np.testing.assert_allclose(obs.translated([0, 0, 0]).distance(p), obs.distance(p))
    with pytest.raises(ValueError, match="offsets"):
        obs.translated(np.zeros((2, 3)))

    a = obs.jittered(np.random.default_rng(5), 0.5)
    b = obs.jittered(np.random.default_rng(5), 0.5)
    np.testing.assert_array_equal(a.distance(p), b.distance(p))
    assert not np.allclose(a.spheres_c, obs.spheres_c)
    np.testing.assert_array_equal(a.spheres_c[:, 2], obs.spheres_c[:, 2])  # horizontal only
    np.testing.assert_array_equal(a.cyl_z0, obs.cyl_z0)
    c = obs.jittered(np.random.default_rng(5), 0.5, horizontal_only=False)
    assert not np.allclose(c.box_lo[:, 2], obs.box_lo[:, 2])
    np.testing.assert_array_equal(
        obs.jittered(np.random.default_rng(1), 0.0).distance(p), obs.distance(p)
    )
    with pytest.raises(ValueError, match="sigma_m"):
        obs.jittered(np.random.default_rng(1), -1.0)
    with pytest.raises(TypeError, match="rng"):
        obs.jittered(1, 0.5)


# ---------------------------------------------------------------------------- forces


def brute_force(p, field, obstacles, alive=None):
    """Dense O(N^2) reference for repulsive_force."""
    n = p.shape[0]
    alive = np.ones(n, bool) if alive is None else alive
    force = np.zeros((n, 3))
    pot = np.zeros(n)
    for i in range(n):
        if not alive[i]:
            continue
        for j in range(n):
            if j == i or not alive[j]:
                continue
            diff = p[i] - p[j]
            r = np.linalg.norm(diff)
            pot[i] += field.potential(r, pair="uav")
            force[i] -= field.dpotential(r, pair="uav") * diff / r
        if obstacles is not None and len(obstacles):
            d, g = obstacles.distance_and_gradient(p[i : i + 1])
            pot[i] += field.potential(d[0], pair="obstacle").sum()
            force[i] -= (field.dpotential(d[0], pair="obstacle")[:, None] * g[0]).sum(axis=0)
    return force, pot


@pytest.mark.parametrize("name", FIELD_IDS)
def test_two_uavs_analytic(name):
    field = FIELDS[name]
    rng = np.random.default_rng(11)
    for r in interior(field, "uav", 7):
        e = rng.normal(size=3)
        e /= np.linalg.norm(e)
        p = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]) - np.array([np.zeros(3), r * e])
        res = repulsive_force(p, field, None)
        assert isinstance(res, ForceResult) and res.n_pairs == 1
        want = -field.dpotential(r, pair="uav") * (p[0] - p[1]) / np.linalg.norm(p[0] - p[1])
        np.testing.assert_allclose(res.force[0], want, rtol=1e-9)
        np.testing.assert_allclose(res.force[1], -want, rtol=1e-9)
        np.testing.assert_allclose(res.potential, field.potential(r, pair="uav"), rtol=1e-9)


@pytest.mark.parametrize("name", FIELD_IDS)
def test_zero_force_at_and_beyond_cutoff(name):
    field = FIELDS[name]
    cut = field.cutoff("uav")
    for r in (cut, 1.5 * cut):
        res = repulsive_force(np.array([[0.0, 0, 0], [r, 0, 0]]), field, None)
        assert np.all(res.force == 0.0) and np.all(res.potential == 0.0)


@pytest.mark.parametrize("name", FIELD_IDS)
def test_newton_third_law(name):
    field = FIELDS[name]
    p = np.random.default_rng(2).uniform(-6, 6, (60, 3))
    res = repulsive_force(p, field, None)
    assert res.n_pairs > 30
    scale = np.abs(res.force).max()
    np.testing.assert_allclose(res.force.sum(axis=0), 0.0, atol=1e-10 * scale)


@pytest.mark.parametrize("name", FIELD_IDS)
@pytest.mark.parametrize("with_obstacles", [False, True])
def test_kdtree_equals_dense_brute_force(name, with_obstacles):
    field = FIELDS[name]
    obs = world() if with_obstacles else None
    rng = np.random.default_rng(4)
    p = rng.uniform((-10, -6, 0), (14, 10, 14), (60, 3))
    alive = rng.random(60) > 0.2
    for a in (None, alive):
        res = repulsive_force(p, field, obs, alive=a)
        f_ref, u_ref = brute_force(p, field, obs, a)
        scale = max(np.abs(f_ref).max(), 1.0)
        np.testing.assert_allclose(res.force, f_ref, rtol=1e-9, atol=1e-12 * scale)
        np.testing.assert_allclose(res.potential, u_ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", FIELD_IDS)
def test_force_is_minus_gradient_of_point_potential(name):
    field = FIELDS[name]
    obs = world()
    rng = np.random.default_rng(9)
    p = rng.uniform((-10, -6, 0), (14, 10, 14), (25, 3))
    res = repulsive_force(p, field, obs)
    h = 1e-6
    checked = 0
    for i in range(p.shape[0]):
        others = np.delete(p, i, axis=0)
        r = np.linalg.norm(others - p[i], axis=1)
        d = obs.distance(p[i : i + 1])[0]
        # Skip the cot field's force jump at the cutoff and the clamp zones.
        if np.any(np.abs(r - field.cutoff("uav")) < 1e-3) or np.any(
            np.abs(d - field.cutoff("obstacle")) < 1e-3
        ):
            continue
        if np.any(r < 0.5) or np.any(d < 0.5):
            continue
        u0 = point_potential(p[i : i + 1], field, obs, others)[0]
        assert u0 == pytest.approx(res.potential[i], rel=1e-12, abs=1e-15)
        q = p[i] + np.vstack([h * np.eye(3), -h * np.eye(3)])
        u = point_potential(q, field, obs, others)
        grad = (u[:3] - u[3:]) / (2 * h)
        np.testing.assert_allclose(res.force[i], -grad, rtol=1e-5, atol=1e-7)
        checked += 1
    assert checked >= 10


def test_point_potential_inf_at_and_inside_contact():
    obs = ObstacleSet.from_lists(spheres=[((0.0, 0.0, 0.0), 1.0)])
    field = CotangentField(k=1.0, influence_uav_m=5.0, influence_obs_m=8.0, r_o_m=0.25)
    r_o = field.r_o_m  # exactly representable, so "at contact" is exact
    others = np.array([[10.0, 0.0, 0.0]])
    q = np.array(
        [
            [10.0 - 2 * r_o, 0.0, 0.0],  # UAV contact
            [10.0 - r_o, 0.0, 0.0],  # UAV overlap
            [10.0, 0.0, 0.0],  # coincident
            [1.0 + r_o, 0.0, 0.0],  # obstacle contact
            [0.5, 0.0, 0.0],  # inside the obstacle
            [5.0, 0.0, 0.0],  # free
            [5.0, 50.0, 0.0],  # far away
        ]
    )
    u = point_potential(q, field, obs, others)
    assert np.all(np.isinf(u[:5]))
    assert np.isfinite(u[5]) and u[5] > 0.0
    assert u[6] == 0.0
    assert point_potential(q, field, None, np.empty((0, 3)))[6] == 0.0
    assert point_potential(np.empty((0, 3)), field, obs, others).shape == (0,)
    just_outside = np.array([[10.0 - 2 * r_o - 1e-6, 0.0, 0.0]])
    assert np.isfinite(point_potential(just_outside, field, obs, others)[0])
    uc = point_potential(np.array([[0.0, 0.0, 0.0]]), CLASSIC, None, np.zeros((1, 3)))
    assert np.isinf(uc[0])


@pytest.mark.parametrize("name", FIELD_IDS)
def test_point_potential_dense_and_kdtree_paths_agree(name, monkeypatch):
    field = FIELDS[name]
    rng = np.random.default_rng(12)
    q = rng.uniform(-8, 8, (40, 3))
    others = rng.uniform(-8, 8, (50, 3))
    others[0] = q[3]  # coincident: +inf on both paths
    dense = point_potential(q, field, world(), others)
    monkeypatch.setattr(forces_module, "DENSE_PAIR_LIMIT", 0)
    tree = point_potential(q, field, world(), others)
    assert np.isinf(dense[3]) and np.isinf(tree[3])
    np.testing.assert_allclose(tree, dense, rtol=1e-12)


def test_dead_vehicles_neither_feel_nor_exert():
    field = COT
    obs = world()
    rng = np.random.default_rng(6)
    p = rng.uniform(-5, 5, (20, 3))
    alive = np.ones(20, bool)
    alive[[3, 7, 8]] = False
    p_nan = p.copy()
    p_nan[7] = np.nan
    res = repulsive_force(p_nan, field, obs, alive=alive)
    sub = repulsive_force(p[alive], field, obs)
    np.testing.assert_array_equal(res.force[~alive], 0.0)
    np.testing.assert_array_equal(res.potential[~alive], 0.0)
    np.testing.assert_allclose(res.force[alive], sub.force, rtol=1e-12)
    np.testing.assert_allclose(res.potential[alive], sub.potential, rtol=1e-12)
    assert res.n_pairs == sub.n_pairs


@pytest.mark.parametrize("name", FIELD_IDS)
def test_coincident_uavs_deterministic(name):
    field = FIELDS[name]
    p = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    res = repulsive_force(p, field, None)
    assert np.all(np.isfinite(res.force)) and res.n_pairs == 3
    f_max = -field.dpotential(0.0, pair="uav")
    np.testing.assert_allclose(res.force[:, 1:], 0.0)
    np.testing.assert_allclose(res.force[:, 0], [2 * f_max, 0.0, -2 * f_max])
    np.testing.assert_array_equal(res.force, repulsive_force(p, field, None).force)


def test_uav_inside_obstacle_pushed_out():
    obs = ObstacleSet.from_lists(boxes=[((0.0, 0.0, 0.0), (10.0, 10.0, 10.0))])
    p = np.array([[9.0, 5.0, 4.0], [5.0, 0.5, 5.0]])
    res = repulsive_force(p, COT, obs)
    assert np.all(np.isfinite(res.force))
    np.testing.assert_allclose(res.force[0] / np.linalg.norm(res.force[0]), (1, 0, 0))
    np.testing.assert_allclose(res.force[1] / np.linalg.norm(res.force[1]), (0, -1, 0))
    assert res.n_obstacle_pairs == 2


def test_small_and_empty_swarms():
    for n in (0, 1):
        res = repulsive_force(np.zeros((n, 3)), COT, world())
        assert res.force.shape == (n, 3) and res.potential.shape == (n,) and res.n_pairs == 0
    a = repulsive_force(np.ones((4, 3)) * np.arange(4)[:, None], COT, None)
    b = repulsive_force(np.ones((4, 3)) * np.arange(4)[:, None], COT, ObstacleSet.empty())
    np.testing.assert_array_equal(a.force, b.force)


def test_scales_to_ten_thousand():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 300, (10_000, 3))
    obs = ObstacleSet.from_lists(spheres=[((150.0, 150.0, 150.0), 20.0)])
    res = repulsive_force(p, COT, obs)
    assert res.force.shape == (10_000, 3) and np.all(np.isfinite(res.force))
    assert 0 < res.n_pairs < 10_000
    assert res.n_obstacle_pairs > 0


def test_force_input_validation():
    with pytest.raises(ValueError, match="p"):
        repulsive_force(np.zeros((3, 2)), COT, None)
    with pytest.raises(ValueError, match="alive"):
        repulsive_force(np.zeros((3, 3)), COT, None, alive=np.ones(3))
    with pytest.raises(ValueError, match="alive"):
        repulsive_force(np.zeros((3, 3)), COT, None, alive=np.ones(2, bool))
    with pytest.raises(ValueError, match="non-finite"):
        repulsive_force(np.array([[0, 0, 0], [np.nan, 0, 0]]), COT, None)
    with pytest.raises(TypeError, match="obstacles"):
        repulsive_force(np.zeros((3, 3)), COT, [((0, 0, 0), 1.0)])
    with pytest.raises(ValueError, match="others"):
        point_potential(np.zeros((1, 3)), COT, None, np.zeros(3))


# ---------------------------------------------------------------------------- properties

coord = st.floats(-20.0, 20.0, allow_nan=False)
point = st.tuples(coord, coord, coord)
length = st.floats(0.2, 6.0)


@st.composite
def single_obstacle(draw):
    kind = draw(st.sampled_from(["sphere", "cylinder", "box"]))
    c = draw(st.tuples(*(st.floats(-5.0, 5.0),) * 3))
    if kind == "sphere":
        return ObstacleSet.from_lists(spheres=[(c, draw(length))])
    if kind == "cylinder":
        return ObstacleSet.from_lists(cylinders=[(c[:2], draw(length), c[2], c[2] + draw(length))])
    half = np.array([draw(length), draw(length), draw(length)])
    return ObstacleSet.from_lists(boxes=[(np.array(c) - half, np.array(c) + half)])


@settings(deadline=None, max_examples=60)
@given(obs=single_obstacle(), q=point, name=st.sampled_from(FIELD_IDS))
def test_property_force_finite_and_points_away(obs, q, name):
    field = FIELDS[name]
    p = np.array([q])
    res = repulsive_force(p, field, obs)
    _, g = obs.distance_and_gradient(p)
    f = res.force[0]
    assert np.all(np.isfinite(f)) and np.isfinite(res.potential[0])
    assert f @ g[0, 0] >= 0.0
    np.testing.assert_allclose(np.cross(f, g[0, 0]), 0.0, atol=1e-9 * (1 + np.abs(f).max()))


@settings(deadline=None, max_examples=30)
@given(
    pts=st.lists(point, min_size=2, max_size=12),
    obs=single_obstacle(),
    name=st.sampled_from(FIELD_IDS),
)
def test_property_swarm_forces_finite(pts, obs, name):
    field = FIELDS[name]
    p = np.array(pts) * 0.2
    res = repulsive_force(p, field, obs)
    assert np.all(np.isfinite(res.force)) and np.all(np.isfinite(res.potential))
    assert np.all(res.potential >= 0.0)
    only_uav = repulsive_force(p, field, None)
    scale = 1.0 + np.abs(only_uav.force).max()
    np.testing.assert_allclose(only_uav.force.sum(axis=0), 0.0, atol=1e-9 * scale)
