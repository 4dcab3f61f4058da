"""Losing a vehicle mid-flight: the survivors are reallocated and the formation re-converges."""

import numpy as np
import pytest

from dpafsa.experiments.runner import run_config
from dpafsa.metrics import formation_error
from dpafsa.scenario import load_scenario

LOSS = "faults.vehicle_failures=[{vehicle: 3, t_s: 8.0}]"


@pytest.mark.parametrize("method", ["dpaf-sa", "hungarian-dp"])
def test_survivors_reallocate_and_converge(method):
    cfg = load_scenario("paper-open", overrides=[f"run.method={method}", LOSS])
    out = run_config(cfg)
    tr = out.result.trajectory
    after = tr.t >= 8.0
    assert not tr.alive[after, 3].any() and tr.alive[~after, 3].all()
    assert np.all(tr.slot_of[after, 3] == -1)
    # the dead vehicle is frozen where it failed and ignored by the metrics
    np.testing.assert_array_equal(tr.p[after, 3], tr.p[after][0, 3][None].repeat(after.sum(), 0))
    live = tr.slot_of[after][:, [0, 1, 2, 4, 5, 6, 7]]
    assert np.all(live >= 0) and all(len(set(row)) == 7 for row in live)
    _, err = formation_error(tr)
    assert np.isfinite(err).all() and err[-1] < 1.0
    assert out.metrics.t_settle_s is not None and out.metrics.collisions == 0


def test_static_survivors_keep_their_slots():
    cfg = load_scenario("paper-open", overrides=["run.method=static", LOSS])
    tr = run_config(cfg).result.trajectory
    expected = np.arange(8)
    expected[3] = -1
    np.testing.assert_array_equal(tr.slot_of[-1], expected)
