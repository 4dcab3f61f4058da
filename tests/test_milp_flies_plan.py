"""The MILP baseline flies its plan through the compiled step, end to end."""

import numpy as np
import pytest

from dpafsa.experiments.runner import run_config
from dpafsa.scenario import load_scenario


def _run(*overrides):
    return run_config(load_scenario("paper-open", overrides=["sim.t_end_s=8", *overrides]))


def test_track_plan_follows_the_plan_and_slot_is_hungarian():
    plan = _run("run.method=milp")
    slot = _run("run.method=milp", "allocation.milp.track=slot")
    hd = _run("run.method=hungarian-dp")
    doc = plan.metrics_document()["milp"]
    # renewed every planning step (1 s): 8 plans in 8 s, all solved within the node budget
    assert doc["track"] == "plan" and doc["plans"] == 8 and doc["status"] == {"ok": 8}
    assert doc["time_limit_cut"] == 0
    te = doc["tracking_error"]
    assert te["samples"] == 8 * 400 and 0 < te["rms_m"] < 0.5 and te["max_m"] < 3.0
    # track: slot keeps the old behaviour: Hungarian-DP's trajectory bit for bit
    np.testing.assert_array_equal(slot.result.trajectory.p, hd.result.trajectory.p)
    assert slot.metrics_document()["milp"]["tracking_error"] == {}
    # flying the plan is a different flight, into the same slots
    tp, th = plan.result.trajectory, hd.result.trajectory
    assert np.abs(tp.p - th.p).max() > 1.0
    np.testing.assert_array_equal(tp.slot_of[-1], th.slot_of[-1])
    # run again: the machine-independent parts of the MILP block and the flight are the same
    again = _run("run.method=milp")
    assert again.metrics_document()["milp"] == doc
    np.testing.assert_array_equal(again.result.trajectory.p, tp.p)


@pytest.mark.slow  # a re-check: test_dask flies milp (plan tracking) trials on two worker
# processes against this process bit for bit, test_milp_plan solves the budget in two processes
def test_plan_tracking_trials_bit_identical_on_one_and_two_workers(tmp_path):
    """The node budget (not wall time) decides the plans: 1 worker == 2 worker processes."""
    import json

    from dpafsa.experiments.executors import ProcessExecutor, SerialExecutor
    from dpafsa.experiments.montecarlo import run_compare
    from dpafsa.experiments.trials import deterministic_view

    kw = dict(methods=["milp"], trials=2, overrides=["sim.t_end_s=5"], figures=False)
    run_compare("paper-open", out=tmp_path / "one", executor=SerialExecutor(), **kw)
    with ProcessExecutor(2) as ex:
        run_compare("paper-open", out=tmp_path / "two", executor=ex, **kw)
    for k in range(2):
        a, b = (json.loads((tmp_path / d / "trials" / "milp" / f"trial-{k:04d}.json").read_text())
                for d in ("one", "two"))  # fmt: skip
        assert a["milp"]["track"] == "plan" and a["milp"]["plans"] == 5
        assert deterministic_view(a) == deterministic_view(b)


def test_plan_tracking_error_is_counted_once_per_step_on_escape_proposal_steps():
    """The escape's re-entry (proposal draws from Python, the step recomputed) must not
    count the plan-tracking error of that step twice: every vehicle is planned and alive
    at every step, so there are exactly N x steps samples (main counted 492 of 300)."""
    from dataclasses import replace

    from dpafsa.control.escape import EscapeParams
    from dpafsa.scenario import build_problem
    from dpafsa.sim import simulate

    near_the_wall = "vehicles.initial_positions_m=[[-10,-8,40],[0,-8,40],[10,-8,40]]"
    cfg = load_scenario("apf-trap", overrides=["run.method=milp", "sim.t_end_s=2", near_the_wall])
    prob = build_problem(cfg, method="milp", field=None, rng=None)
    # an escape that stalls at once: proposals on many steps
    esc = EscapeParams(stall_error_m=0.0, stall_speed_mps=1e3, stall_time_s=0.05, retry_s=0.02)
    res = simulate(replace(prob, escape=esc), rng=np.random.default_rng(0))
    assert res.escape["accepted"] + res.escape["rejected"] > 10  # the re-entry happened
    assert res.milp["tracking_error"]["samples"] == prob.n_vehicles * prob.n_steps
