"""apf-trap: the traditional field stalls at a local minimum; DPAF-SA's escape gets out."""

import numpy as np
import pytest

from dpafsa.experiments.runner import run_config
from dpafsa.metrics import formation_error
from dpafsa.scenario import load_scenario


def _run(method, field=None, seed=0, trial=None, scenario="apf-trap"):
    sets = [f"run.method={method}", f"run.seed={seed}"]
    if trial is not None:
        sets.append(f"run.trial={trial}")
    if field:
        sets.append(f"run.field={field}")
    return run_config(load_scenario(scenario, overrides=sets))


def test_classic_static_stalls_in_front_of_the_wall():
    out = _run("static", "classic")
    traj = out.result.trajectory
    _, err = formation_error(traj)
    last = traj.t >= traj.t[-1] - 30.0
    assert out.metrics.t_conv_s is None
    assert np.all(err[last] > 15.0)  # far from the slots for the whole last 30 s ...
    speed = np.linalg.norm(traj.v[last], axis=2)
    assert speed.max() < 0.05  # ... and not moving: a stall, not a slow approach
    d = out.problem.obstacles.distance(traj.p[-1])
    assert np.all((d > 0) & (d < out.problem.field.cutoff("obstacle")))  # held by the field


@pytest.mark.parametrize("seed", [0, 1])
def test_dpaf_sa_escapes_and_converges(seed):
    out = _run("dpaf-sa", seed=seed)
    assert out.result.escape["accepted"] >= 1
    assert out.metrics.t_conv_s is not None
    assert out.metrics.collisions == 0
    _, err = formation_error(out.result.trajectory)
    assert err[-1] < 1.0


def test_escape_is_what_frees_them():
    """Same field as dpaf-sa with the escape off (hungarian-dp): still stuck."""
    out = _run("hungarian-dp")
    assert out.metrics.t_conv_s is None


@pytest.mark.parametrize("trial", [5, 6, 8])
def test_an_escape_out_of_reach_goes_round_instead_of_receding(trial):
    """Regression: in these Monte Carlo trials (seed 0) one vehicle backed out of the
    wall's reach along the backward part of its escape direction and kept receding
    (155 m away at t = 120 s) without ever converging; escape step 4 now removes the
    backward component out of every obstacle's reach."""
    out = _run("dpaf-sa", trial=trial)
    assert out.metrics.t_conv_s is not None
    p = out.result.trajectory.p
    assert p[:, :, 1].min() > -60.0  # never far behind the 30 m start line (y = -30)


def test_concave_cup_static_stalls_and_dpaf_sa_gets_out():
    """apf-cup (a U-shaped cup around the stall point): no escape, no way out."""
    stuck = _run("static", scenario="apf-cup")
    assert stuck.metrics.t_conv_s is None
    _, err = formation_error(stuck.result.trajectory)
    assert err[-1] > 15.0
    out = _run("dpaf-sa", scenario="apf-cup")
    assert out.result.escape["accepted"] >= 1
    assert out.metrics.t_conv_s is not None and out.metrics.collisions == 0
