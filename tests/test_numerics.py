"""The shared compiled primitives of dpafsa.numerics against NumPy, over special values.

The signed distances are tested against the NumPy reference in tests/test_fields_kernels.py,
pairwise_sum against ndarray.sum in tests/test_step_kernel.py and splitmix64 against a
pure-Python SplitMix64 in tests/test_allocation.py.
"""

import itertools

import numpy as np

from dpafsa.numerics.geometry import sum_sq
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
