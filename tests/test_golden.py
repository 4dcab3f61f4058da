"""Golden regressions: a few short runs must keep their trajectories.

Tolerances: rtol 1e-9 / atol 1e-7 m on positions (the runs are deterministic; the
slack only absorbs last-bit differences between CPUs and BLAS builds), exact
slot assignments.  After an intended change, regenerate with tests/make_golden.py.
"""

from pathlib import Path

import numpy as np
import pytest
from make_golden import GOLDEN, golden_run

HERE = Path(__file__).with_name("golden")


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden_trajectory(name):
    ref = np.load(HERE / f"{name}.npz")
    tr = golden_run(name)
    every = max(1, len(tr.t) // 60)
    np.testing.assert_array_equal(tr.t[::every], ref["t"])
    np.testing.assert_array_equal(tr.slot_of[::every], ref["slot_of"])
    np.testing.assert_allclose(tr.p[::every], ref["p"], rtol=1e-9, atol=1e-7)
