"""The shared compiled primitives of dpafsa.numerics against NumPy, over special values.

The signed distances are tested against the NumPy reference in tests/test_fields_kernels.py,
pairwise_sum against ndarray.sum in tests/test_step_kernel.py and splitmix64 against a
pure-Python SplitMix64 in tests/test_allocation.py.
"""

import itertools

import numpy as np

from dpafsa.numerics.geometry import pack_geometry, sdf_at_least, sdf_one, sum_sq
from dpafsa.numerics.scalar import maximum, minimum
from dpafsa.numerics.splitmix import unit_float

SPECIAL = [-np.inf, -1.5, -0.0, 0.0, 5e-324, 1.5, np.inf, np.nan]


def _same(a: float, b: float) -> bool:
    """Equal values, NaN equal to NaN (the sign of a zero is not compared)."""
    if np.isnan(a) or np.isnan(b):
        return bool(np.isnan(a) and np.isnan(b))
    return a == b


def test_maximum_and_minimum_are_numpys_on_every_pair_of_special_values():
    for a, b in itertools.product(SPECIAL, repeat=2):
        assert _same(maximum(a, b), float(np.maximum(a, b))), (a, b)
        assert _same(minimum(a, b), float(np.minimum(a, b))), (a, b)


def test_a_tie_of_signed_zeros_returns_the_first_argument():
    # the documented difference from NumPy: only the sign of a zero result
    for a, b in [(-0.0, 0.0), (0.0, -0.0)]:
        assert np.signbit(maximum(a, b)) == np.signbit(a)
        assert np.signbit(minimum(a, b)) == np.signbit(a)


def test_sum_sq_is_the_x_z_then_y_association():
    rng = np.random.default_rng(0)
    v = rng.standard_normal((2000, 3)) * rng.uniform(1e-3, 1e3, (2000, 1))
    for x, y, z in v:
        assert sum_sq(x, y, z) == (x * x + z * z) + y * y


def test_unit_float_takes_the_top_53_bits():
    assert unit_float(np.uint64(0)) == 0.0
    assert unit_float(np.uint64(2**11 - 1)) == 0.0  # the low 11 bits are dropped
    assert unit_float(np.uint64(2**11)) == 2.0**-53
    assert unit_float(np.uint64(2**64 - 1)) == 1.0 - 2.0**-53  # < 1
    assert unit_float(np.uint64(2**63)) == 0.5


def _obstacles(rng):
    """2 spheres, 2 cylinders, 2 boxes of random size around the origin: (geom, ms, mc)."""
    c = rng.uniform(-20, 20, (6, 3))
    h = rng.uniform(0.5, 10, (2, 3))
    z0 = rng.uniform(-10, 0, 2)
    geom = pack_geometry(
        c[:2], rng.uniform(0.5, 8, 2), c[2:4, :2], rng.uniform(0.5, 8, 2), z0,
        z0 + rng.uniform(1, 20, 2), c[4:] - h, c[4:] + h,
    )  # fmt: skip
    return np.ascontiguousarray(geom), 2, 2


def test_sdf_at_least_never_claims_a_distance_the_sdf_does_not_reach():
    # brute force over random points and points placed at d ~ limit (moved along the
    # gradient, then by a few ulps either way): True implies sdf_one's d >= limit
    rng = np.random.default_rng(5)
    n_true = n_edge = 0
    for _ in range(20):
        geom, ms, mc = _obstacles(rng)
        limit = float(rng.choice([0.0, 0.5, 15.0, rng.uniform(0, 30)]))
        for m in range(geom.shape[0]):
            for q in rng.uniform(-60, 60, (60, 3)):
                d, gx, gy, gz = sdf_one(*q, geom, m, ms, mc)
                on = q + (limit - d) * np.array([gx, gy, gz])
                for x in (q, on, *(np.nextafter(on, on + s * 1e3) for s in (-1, 1))):
                    claim = sdf_at_least(*x, geom, m, ms, mc, limit)
                    d_x = sdf_one(*x, geom, m, ms, mc)[0]
                    assert not claim or d_x >= limit, (m, x, d_x, limit)
                    n_true += claim
                    n_edge += abs(d_x - limit) < 1e-6
    assert n_true > 1000 and n_edge > 1000  # the bound prunes, and the edge was visited


def test_sdf_at_least_is_false_when_in_doubt():
    rng = np.random.default_rng(6)
    geom, ms, mc = _obstacles(rng)
    far = (1e6, 1e6, 1e6)
    for m in range(geom.shape[0]):
        assert sdf_at_least(*far, geom, m, ms, mc, 15.0)
        assert not sdf_at_least(*far, geom, m, ms, mc, -1.0)  # limit < 0
        assert not sdf_at_least(*far, geom, m, ms, mc, np.nan)
        assert not sdf_at_least(np.nan, *far[1:], geom, m, ms, mc, 15.0)
        assert not sdf_at_least(*far[:2], np.nan, geom, m, ms, mc, 15.0)
