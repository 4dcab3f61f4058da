"""obstacles.dense: a random dense scene per run or per Monte Carlo trial."""

import numpy as np
import pytest

from dpafsa.scenario import ScenarioError, build_problem, load_scenario, trial_rngs


def _obstacles(trial, overrides=()):
    cfg = load_scenario("safety-forest", overrides=list(overrides))
    scen_rng, _ = trial_rngs(0, trial)
    return build_problem(cfg, method="static", field=None, rng=scen_rng).obstacles


def test_a_new_forest_per_trial_and_the_same_for_a_trial():
    a, b, c = _obstacles(1), _obstacles(1), _obstacles(2)
    assert len(a) >= 10 and set(a.kinds()) == {"sphere", "cylinder", "box"}
    np.testing.assert_array_equal(a._geometry, b._geometry)
    assert a._geometry.shape != c._geometry.shape or not np.array_equal(a._geometry, c._geometry)
    # every start keeps the clearance (the safety experiment's premise)
    cfg = load_scenario("safety-forest")
    assert a.distance(cfg.vehicles.positions()).min() >= cfg.obstacles.dense.clearance_m


def test_density_zero_is_off_and_listed_obstacles_are_kept():
    assert len(_obstacles(0, ["obstacles.dense.density_per_ha=0"])) == 0
    both = _obstacles(0, ["obstacles.spheres=[{centre_m: [300, 0, 40], radius_m: 2}]"])
    assert both.kinds().count("sphere") >= 1 and both.spheres_c[0][0] == 300


@pytest.mark.parametrize(
    "override, field",
    [
        ("obstacles.dense.density_per_ha=-1", "obstacles.dense.density_per_ha"),
        ("obstacles.dense.region_max_m=[10, 300]", "obstacles.dense.region_max_m"),
        ("obstacles.dense.size_range_m=[3, 1]", "obstacles.dense.size_range_m"),
        ("obstacles.dense.kind_weights=[0, 0, 0]", "obstacles.dense.kind_weights"),
        ("obstacles.dense.gap=1", "gap"),
    ],
)
def test_bad_values_give_one_line(override, field):
    with pytest.raises(ScenarioError) as err:
        load_scenario("safety-forest", overrides=[override])
    assert field in str(err.value) and "\n" not in str(err.value)
