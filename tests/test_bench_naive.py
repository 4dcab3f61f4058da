"""The benchmark yardstick flies the same trajectory as dpafsa (an independent oracle too)."""

import numpy as np
import pytest

from dpafsa.bench.naive import naive_run
from dpafsa.scenario import build_problem, load_scenario
from dpafsa.sim import simulate


@pytest.mark.parametrize("method,alloc", [("hungarian-dp", "hungarian"), ("static", "static")])
def test_naive_loop_flies_dpafsas_trajectory(method, alloc):
    cfg = load_scenario("paper-obstacles", overrides=[f"run.method={method}", "sim.t_end_s=20"])
    prob = build_problem(cfg, method=method, field=None, rng=None)
    ours = simulate(prob, rng=np.random.default_rng(0)).trajectory.p
    naive = naive_run(prob, allocation=alloc)["p"]
    assert naive.shape == ours.shape
    np.testing.assert_allclose(naive, ours, rtol=0, atol=1e-6)
    assert np.abs(ours[-1] - ours[0]).max() > 10  # it really flew
