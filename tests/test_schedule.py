"""In-flight reconfiguration: formation.schedule (shape and spacing changes at given times)."""

import numpy as np
import pytest

from dpafsa.scenario import ScenarioError, build_problem, load_scenario
from dpafsa.sim import simulate

SCHEDULE = (
    "formation.schedule=[{t_s: 6.0, shape: line, spacing_m: 12.0},"
    " {t_s: 12.0, shape: wedge, spacing_m: 10.0}]"
)


def _problem(method, t_end):
    cfg = load_scenario("paper-open", overrides=[f"run.method={method}", f"sim.t_end_s={t_end}",
                                                 SCHEDULE])  # fmt: skip
    return build_problem(cfg, method=method, field=None, rng=None)


def _run(method="hungarian-dp", t_end=18.0):
    prob = _problem(method, t_end)
    return prob, simulate(prob, rng=np.random.default_rng(0))


def test_slots_switch_at_the_scheduled_times():
    prob, res = _run()
    tr = res.trajectory
    assert tr.slots.shape == (24, 3)  # three sets of 8, stacked (Problem.all_slots)
    np.testing.assert_array_equal(tr.slots[8:16], prob.schedule[0].slots)
    for t0, t1, lo in ((0.0, 6.0, 0), (6.0, 12.0, 8), (12.0, 18.0, 16)):
        rows = (tr.t >= t0 + 1e-9) & (tr.t < t1 - 1e-9)
        s = tr.slot_of[rows]
        assert s.min() >= lo and s.max() < lo + 8  # only this epoch's slots
        assert all(len(set(r)) == 8 for r in s)  # a permutation at every sample
    # an allocation runs at each change (and every period): 0.1 s periods + 0 extra here
    assert res.alloc_status["ok"] == 180


def test_schedule_compiled_equals_reference():
    from reference_law import fly_reference

    prob, a = _run("dpaf-sa", t_end=14.0)
    b = fly_reference(prob, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(a.trajectory.slot_of, b["slot_of"])
    np.testing.assert_allclose(a.trajectory.p, b["p"], rtol=1e-12, atol=1e-9)


def test_the_formation_reforms_after_a_change():
    _, res = _run(t_end=40.0)
    tr = res.trajectory
    x = tr.p - tr.leader_p[:, None, :] - tr.slots[tr.slot_of]
    err = np.linalg.norm(x, axis=2).max(axis=1)
    k6 = np.searchsorted(tr.t, 6.0)
    assert err[k6 + 1] > err[k6 - 1] + 1.0  # the new shape is far from the old one
    assert err[-1] < err[k6 + 1]


@pytest.mark.parametrize(
    "override, path",
    [
        ("formation.schedule=[{t_s: 5.0, shape: line}, {t_s: 5.0, shape: grid}]",
         "formation.schedule[1].t_s"),
        ("formation.schedule=[{t_s: 0.0, shape: line}]", "formation.schedule.0.t_s"),
        ("formation.schedule=[{t_s: 5.0, shape: line, n_slots: 3}]",
         "formation.schedule[0].n_slots"),
        ("formation.schedule=[{t_s: 5.0, shape: hexagon}]", "formation.schedule.0.shape"),
        ("formation.schedule=[{t_s: 5.0, shape: line, colour: red}]", "colour"),
    ],
)  # fmt: skip
def test_bad_schedules_name_the_field(override, path):
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper-open", overrides=[override])
    msg = str(err.value)
    assert "\n" not in msg
    assert path.split(".")[-1].split("[")[0] in msg and "formation" in msg


@pytest.mark.parametrize("n", [1, 2, 7, 8, 100, 1000])
def test_rings_shape(n):
    from scipy.spatial.distance import pdist

    from dpafsa.formation import make_slots

    s = make_slots("rings", n, spacing_m=8.0)
    assert s.shape == (n, 3) and np.all(s[:, 2] == 0)
    if n > 1:
        assert pdist(s).min() >= 8.0 * 2 * np.sin(np.pi / 6.3) - 1e-9  # >= the densest ring's chord
        r = np.linalg.norm(s[:, :2], axis=1)
        np.testing.assert_allclose(r / 8.0, np.round(r / 8.0), atol=1e-9)  # on rings 8 m apart
