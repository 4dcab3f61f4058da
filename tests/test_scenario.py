"""Scenario files: schema, one-line errors, overrides, dump/load, build, seeding, built-ins."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dpafsa.allocation import available_allocators
from dpafsa.control.escape import EscapeParams
from dpafsa.formation import PAPER_SQUARE
from dpafsa.methods import METHODS
from dpafsa.scenario import (
    ScenarioConfig,
    ScenarioError,
    apply_overrides,
    build_problem,
    builtin_names,
    dump_scenario,
    list_scenarios,
    load_scenario,
    prepare_run,
    run_rng,
    scenario_text,
    trial_rngs,
    validate_scenario,
)
from dpafsa.sim import Problem

BUILTINS = builtin_names()


def _one_line(err: pytest.ExceptionInfo) -> str:
    msg = str(err.value)
    assert "\n" not in msg, msg
    return msg


# ----------------------------------------------------------------------------- built-ins
def test_expected_builtins_exist():
    assert {"paper-open", "paper-obstacles", "apf-trap", "large-swarm"} <= set(BUILTINS)
    listed = dict(list_scenarios())
    assert set(listed) == set(BUILTINS)
    assert all(desc and "\n" not in desc for desc in listed.values())


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_name_matches_file_and_text_is_commented(name):
    cfg = load_scenario(name)
    assert cfg.name == name
    text = scenario_text(name)
    assert text.lstrip().startswith("#")
    if name.startswith("paper-"):
        assert "not in the paper; our default" in text


@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("name", BUILTINS)
def test_every_builtin_builds_for_every_method(name, method):
    assert METHODS[method].allocator in available_allocators()  # every preset's is registered
    cfg = load_scenario(name)
    for field in (None, "classic"):
        prob = build_problem(cfg, method=method, field=field)
        assert isinstance(prob, Problem)
        assert prob.p0.shape == (cfg.n_vehicles, 3) and prob.v0.shape == prob.p0.shape
        assert prob.slots.shape == (cfg.n_slots, 3) and cfg.n_slots >= cfg.n_vehicles
        assert prob.meta["method"] == method
        assert prob.meta["field"] == (field or METHODS[method].field)
        assert (prob.escape is not None) == METHODS[method].escape
        assert type(prob.field).__name__ == ("ClassicField" if field else "CotangentField")
        assert prob.fail_time_s.shape == (cfg.n_vehicles,)
        np.testing.assert_array_equal(prob.p0, cfg.vehicles.positions())


def test_paper_values_reach_the_problem():
    prob = build_problem(load_scenario("paper-open"))
    np.testing.assert_array_equal(prob.slots, PAPER_SQUARE)
    np.testing.assert_array_equal(prob.p0[0], [20, -50, 20])
    p, v = prob.leader.state(10.0)
    np.testing.assert_allclose(v, [3, 3, 0])
    np.testing.assert_allclose(p, [30, 30, 40])
    assert prob.topology.pinned.tolist() == [True] + [False] * 7  # Eq. 9 chain
    assert prob.allocator.t_initial == 500 and prob.allocator.cooling == 0.95
    assert prob.allocator.inner_iterations == 100
    assert prob.r_o_m == 0.06 and prob.d_min_m == 1.0
    assert prob.field.r_o_m == 0.06
    assert (prob.dt_s, prob.t_end_s, prob.alloc_period_s) == (0.02, 60.0, 0.1)


def test_paper_obstacles_shares_the_paper_open_choices():
    a = load_scenario("paper-open").model_dump()
    b = load_scenario("paper-obstacles").model_dump()
    for key in ("run", "leader", "formation", "topology", "allocation", "field", "control"):
        assert a[key] == b[key], key
    for key in ("escape", "safety", "metrics", "faults"):
        assert a[key] == b[key], key
    # only paper-obstacles jitters its obstacles per Monte Carlo trial
    assert a["randomisation"] == {**b["randomisation"], "obstacle_jitter_sigma_m": 0.0}
    assert {k: v for k, v in a["vehicles"].items() if k != "initial_positions_m"} == {
        k: v for k, v in b["vehicles"].items() if k != "initial_positions_m"
    }
    assert a["sim"]["dt_s"] == b["sim"]["dt_s"] and b["sim"]["t_end_s"] == 120.0


def test_paper_obstacles_short_is_paper_obstacles_cut_to_its_first_cluster():
    full = load_scenario("paper-obstacles").model_dump()
    short = load_scenario("paper-obstacles-short").model_dump()
    for key in set(full) - {"name", "description", "obstacles", "sim"}:
        assert full[key] == short[key], key
    assert short["sim"] == {**full["sim"], "t_end_s": 60.0}
    for kind in ("spheres", "cylinders", "boxes"):  # the first of each: cluster 1
        assert short["obstacles"][kind] == full["obstacles"][kind][:1], kind
    kinds = ("spheres", "cylinders", "boxes")
    rest = {k: v for k, v in full["obstacles"].items() if k not in kinds}
    assert rest == {k: short["obstacles"][k] for k in rest}


# the table in paper-obstacles.yaml: obstacle column path -> {paper slot number: time [s]}
# obstacle -> {slot it blocks (paper numbering): time of closest approach [s]}, as in the YAML table
OBSTACLE_TABLE = {
    "obstacles.cylinders[0]": {2: 20, 6: 40},
    "obstacles.spheres[0]": {4: 30},
    "obstacles.boxes[0]": {8: 35},
    "obstacles.spheres[1]": {2: 60, 6: 80},
    "obstacles.cylinders[1]": {1: 65, 7: 75},
    "obstacles.boxes[1]": {3: 70, 5: 80},
}
# paper-obstacles-short.yaml's table: the first cluster (t = 20-40 s) only
SHORT_TABLE = {k: v for k, v in OBSTACLE_TABLE.items() if k.endswith("[0]")}


@pytest.mark.parametrize(
    ("name", "table"), [("paper-obstacles", OBSTACLE_TABLE), ("paper-obstacles-short", SHORT_TABLE)]
)
def test_paper_obstacles_geometry_matches_its_table(name, table):
    cfg = load_scenario(name)
    prob = build_problem(cfg)
    t = np.arange(0.0, cfg.sim.t_end_s + 1e-9, 0.05)
    lead = np.stack([prob.leader.state(x)[0] for x in t])
    blocked: dict[str, dict[int, float]] = {}
    for j, c in enumerate(prob.slots):
        d = prob.obstacles.distance(lead + c)  # (T, M)
        for col in range(d.shape[1]):
            if d[:, col].min() < 0:  # the slot path passes through the obstacle
                path = cfg.obstacles.column_path(col)
                blocked.setdefault(path, {})[j + 1] = float(t[np.argmin(d[:, col])])
            else:  # any other slot keeps well clear of its surface
                assert d[:, col].min() > 8.0, (cfg.obstacles.column_path(col), j + 1)
    assert set(blocked) == set(table)
    for path, slots in table.items():
        assert set(blocked[path]) == set(slots), path
        for slot, t_hit in slots.items():
            assert abs(blocked[path][slot] - t_hit) <= 1.0, (path, slot, blocked[path][slot])
    times = [x for s in table.values() for x in s.values()]
    assert all(20 <= x <= 40 or 60 <= x <= 80 for x in times)
    assert max(times) < cfg.sim.t_end_s
    kinds = set(prob.obstacles.kinds())
    assert kinds == {"sphere", "cylinder", "box"}


def test_apf_trap_wall_blocks_every_start_to_slot_line():
    cfg = load_scenario("apf-trap")
    prob = build_problem(cfg)
    lead_p, lead_v = prob.leader.state(0.0)
    np.testing.assert_array_equal(lead_v, 0.0)
    assert prob.topology.pinned.all() and len(prob.topology.receivers) == 0
    goal = lead_p + prob.slots
    s = np.linspace(0.0, 1.0, 201)[:, None]
    for i in range(cfg.n_vehicles):
        seg = prob.p0[i] + s * (goal[i] - prob.p0[i])
        assert prob.obstacles.distance(seg).min() < 0  # the straight line goes through the wall
    # the wall's face is flat where the UAVs meet it: its nearest edge is >= 10 m away
    lo, hi = prob.obstacles.bounding_boxes()
    assert np.all(prob.p0[:, 0] - lo[0, 0] >= 10) and np.all(hi[0, 0] - prob.p0[:, 0] >= 10)


def test_large_swarm_scale():
    cfg = load_scenario("large-swarm")
    assert cfg.n_vehicles == 1000 and cfg.vehicles.initial_positions_m is None
    prob = build_problem(cfg)
    assert prob.p0.shape == (1000, 3)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(prob.p0).query(prob.p0, k=2)
    assert d[:, 1].min() >= 2 * cfg.safety.d_min_m


# ----------------------------------------------------------------------------- dump / load
@pytest.mark.parametrize("name", BUILTINS)
def test_dump_load_round_trip(name, tmp_path):
    cfg = load_scenario(
        name, overrides=["run.trial=4", "faults.vehicle_failures=[{vehicle: 0, t_s: 3}]"]
    )
    text = dump_scenario(cfg)
    path = tmp_path / "resolved.yaml"
    path.write_text(text)
    back = load_scenario(path)
    assert back == cfg
    assert dump_scenario(back) == text
    plain = yaml.safe_load(text)  # plain PyYAML reads it too (no custom tags)
    assert plain["control"]["k_u1"] == cfg.control.k_u1
    assert plain["escape"] == cfg.escape.model_dump()  # every default echoed


def test_minimal_file_gets_defaults_and_file_stem_name(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(
        "vehicles:\n  initial_positions_m: [[0, 0, 0], [5, 0, 0]]\nformation: {shape: line}\n"
    )
    cfg = load_scenario(path)
    assert cfg.name == "tiny" and cfg.run.method == "dpaf-sa"
    assert cfg.sim.dt_s == 0.02 and cfg.safety.d_min_m == 1.0 and cfg.vehicles.radius_m == 0.06
    assert cfg.escape.model_dump() == dataclasses.asdict(EscapeParams())
    assert cfg.allocation.sa.t_min == 1e-3
    np.testing.assert_array_equal(build_problem(cfg).v0, 0.0)


def test_yaml_1e3_is_a_float(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(
        "vehicles: {initial_positions_m: [[0, 0, 0]]}\nformation: {shape: line}\n"
        "allocation: {sa: {t_min: 1e-4}}\n"
    )
    assert load_scenario(path).allocation.sa.t_min == 1e-4


# ----------------------------------------------------------------------------- overrides
def test_overrides_apply():
    cfg = load_scenario(
        "paper-open",
        overrides=[
            "sim.t_end_s=20",
            "control.k_u1=0.4",
            "run.seed=3",
            "run.field=classic",
            "allocation.sa.move_probabilities=[0.5, 0.25, 0.25]",
        ],
    )
    assert cfg.sim.t_end_s == 20.0 and cfg.control.k_u1 == 0.4 and cfg.run.seed == 3
    assert build_problem(cfg).meta["field"] == "classic"
    one = load_scenario("apf-trap", overrides=["vehicles.initial_positions_m=[[0, -30, 40]]"])
    assert one.n_vehicles == 1 and one.n_slots == 1
    obs = load_scenario("paper-obstacles", overrides=["obstacles.spheres[0].radius_m=8"])
    assert obs.obstacles.spheres[0].radius_m == 8.0
    grid = load_scenario("large-swarm", overrides=["vehicles.initial_grid.n=50"])
    assert grid.n_vehicles == 50


def test_overrides_create_missing_sections():
    data = {"vehicles": {"initial_positions_m": [[0, 0, 0]]}, "formation": {"shape": "line"}}
    out = apply_overrides(data, ["control.k_u2=2", "escape.stall_time_s=4"])
    assert out["control"] == {"k_u2": 2} and "control" not in data
    cfg = validate_scenario(out | {"name": "x"})
    assert cfg.control.k_u2 == 2.0 and cfg.escape.stall_time_s == 4.0


@pytest.mark.parametrize(
    ("override", "path", "fragment"),
    [
        ("sim.foo=1", "sim.foo", "allowed: dt_s, t_end_s, record_every"),
        ("nosuch=1", "nosuch", "unknown key"),
        ("sim.dt_s.x=1", "sim.dt_s", "no sub-keys"),
        ("sim.t_end_s=abc", "sim.t_end_s", "expected a number"),
        ("sim.t_end_s=-5", "sim.t_end_s", "allowed: > 0"),
        ("run.method=nope", "run.method", "allowed: 'dpaf-sa'"),
        ("run.seed=1.5", "run.seed", "expected an integer"),
        ("obstacles.spheres[9].radius_m=1", "obstacles.spheres[9]", "out of range"),
        ("sim.t_end_s", "override", "dotted.key=value"),
        ("sim..t_end_s=3", "override", "malformed"),
        ("sim.t_end_s=[1, 2", "override sim.t_end_s", "YAML syntax error"),
    ],
)
def test_bad_overrides_fail_with_one_line(override, path, fragment):
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper-obstacles", overrides=[override])
    msg = _one_line(err)
    assert msg.startswith("paper-obstacles: ")
    assert path in msg and fragment in msg, msg


def test_overrides_must_be_a_list_of_strings():
    with pytest.raises(TypeError):
        load_scenario("paper-open", overrides="sim.t_end_s=3")


# ----------------------------------------------------------------------------- bad files
BASE = {
    "name": "base",
    "vehicles": {"initial_positions_m": [[0, 0, 40], [10, 0, 40], [20, 0, 40]]},
    "leader": {"start_m": [10, 30, 40], "velocity_mps": [0, 0, 0]},
    "formation": {"shape": "line", "spacing_m": 10},
    "obstacles": {"spheres": [{"centre_m": [10, 15, 40], "radius_m": 3}]},
}


def _edit(path: str, value):
    """A copy of BASE with the dotted ``path`` (list indices as ints after '#') set."""
    data = copy.deepcopy(BASE)
    node = data
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    for k in keys[:-1]:
        if isinstance(k, str):
            node = node.setdefault(k, {})
        else:
            node = node[k]
    node[keys[-1]] = value
    return data


BAD_FILES = [
    # (case id, yaml text or data, expected path, expected fragment)
    ("unknown top-level key", _edit("colour", "red"), "colour", "allowed: name, description, run"),
    ("unknown nested key", _edit("sim.dt", 0.1), "sim.dt", "allowed: dt_s"),
    ("wrong type", _edit("sim.t_end_s", "long"), "sim.t_end_s", "expected a number"),
    ("float for int", _edit("sim.record_every", 2.5), "sim.record_every", "expected an integer"),
    ("bool for int", _edit("run.seed", True), "run.seed", "expected an integer"),
    ("out of range", _edit("vehicles.radius_m", -1.0), "vehicles.radius_m", "allowed: > 0"),
    ("negative seed", _edit("run.seed", -1), "run.seed", "allowed: >= 0"),
    ("sa cooling >= 1", _edit("allocation.sa.cooling", 1.0), "allocation.sa.cooling", "< 1"),
    (
        "explicit slots < vehicles",
        _edit("formation", {"shape": "explicit", "slots_m": [[0, 0, 0], [9, 0, 0]]}),
        "formation.slots_m",
        "has 2 slots but there are 3 vehicles",
    ),
    ("paper-square with 3", _edit("formation.shape", "paper-square"), "formation.shape", "8"),
    ("n_slots < vehicles", _edit("formation.n_slots", 2), "formation.n_slots", "need >= 3"),
    ("NaN scalar", "NAN_SCALAR", "sim.dt_s", "finite"),
    ("NaN in a list", "NAN_LIST", "vehicles.initial_positions_m[1][1]", "finite"),
    ("inf", "INF", "leader.start_m[2]", "finite"),
    (
        "overlapping starts",
        _edit("vehicles.initial_positions_m", [[0, 0, 40], [10, 0, 40], [10.2, 0, 40]]),
        "vehicles.initial_positions_m[1]",
        "0.2 m from [2]; need >= safety.d_min_m = 1.0",
    ),
    (
        "start inside an obstacle",
        _edit("obstacles.spheres.0.centre_m", [10, 1, 40]),
        "vehicles.initial_positions_m[1]",
        "inside obstacles.spheres[0]",
    ),
    (
        "start too close to an obstacle",
        _edit("obstacles.spheres.0.centre_m", [0, 3.5, 40]),
        "vehicles.initial_positions_m[0]",
        "0.5 m from obstacles.spheres[0]",
    ),
    ("bad YAML syntax", "name: x\nvehicles: [\n  - a: 1\n b: 2\n", "line", "YAML syntax error"),
    ("duplicate key", "name: x\nsim: {dt_s: 0.1}\nsim: {dt_s: 0.2}\n", "line 3", "duplicate key"),
    ("not a mapping", "- 1\n- 2\n", "(top level)", "expected a mapping of sections, got list"),
    ("empty file", "", "(top level)", "empty file"),
    ("unknown method", _edit("run.method", "pso"), "run.method", "allowed: 'dpaf-sa'"),
    ("unknown field", _edit("run.field", "gauss"), "run.field", "'classic' or 'cotangent'"),
    ("unknown shape", _edit("formation.shape", "hexagon"), "formation.shape", "allowed:"),
    (
        "topology matrix wrong shape",
        _edit("topology", {"kind": "matrix", "matrix": [[0, 1], [1, 0]], "pinned": [True] * 3}),
        "topology.matrix",
        "expected shape (3, 3)",
    ),
    (
        "topology matrix with kind chain",
        _edit("topology", {"kind": "chain", "matrix": [[0, 0, 0]] * 3}),
        "topology.matrix",
        "only used with topology.kind = matrix",
    ),
    (
        "topology not rooted",
        _edit(
            "topology",
            {
                "kind": "matrix",
                "matrix": [[0, 0, 0], [0, 0, 0], [0, 1, 0]],
                "pinned": [True, False, False],
            },
        ),
        "topology",
        "cannot be reached from the leader",
    ),
    (
        "matrix entry not 0/1",
        _edit("topology", {"kind": "matrix", "matrix": [[0, 2, 0]] * 3, "pinned": [True] * 3}),
        "topology.matrix[0][1]",
        "allowed: <= 1",
    ),
    (
        "move probabilities",
        _edit("allocation.sa.move_probabilities", [0.5, 0.5, 0.5]),
        "allocation.sa.move_probabilities",
        "must sum to 1",
    ),
    (
        "t_min >= t_initial",
        _edit("allocation.sa.t_min", 600.0),
        "allocation.sa.t_min",
        "< t_initial",
    ),
    (
        "failure out of range",
        _edit("faults.vehicle_failures", [{"vehicle": 3, "t_s": 5.0}]),
        "faults.vehicle_failures[0].vehicle",
        "allowed: 0..2",
    ),
    (
        "failure twice",
        _edit("faults.vehicle_failures", [{"vehicle": 1, "t_s": 5.0}, {"vehicle": 1, "t_s": 6.0}]),
        "faults.vehicle_failures[1].vehicle",
        "fails twice",
    ),
    (
        "influence <= radius",
        _edit("field.influence_uav_m", 0.05),
        "field.influence_uav_m",
        "> vehicles.radius_m",
    ),
    ("d_min <= 2 r_o", _edit("safety.d_min_m", 0.1), "safety.d_min_m", "2 * vehicles.radius_m"),
    ("t_end <= dt", _edit("sim.t_end_s", 0.01), "sim.t_end_s", "> sim.dt_s"),
    ("vec of 2", _edit("leader.start_m", [0, 0]), "leader.start_m", "allowed: 3 items"),
    ("missing vehicles", {"name": "x"}, "vehicles", "required field is missing"),
    (
        "positions and grid",
        _edit("vehicles.initial_grid", {"n": 3, "spacing_m": 5}),
        "vehicles.initial_positions_m",
        "exactly one of",
    ),
    (
        "velocities count",
        _edit("vehicles.initial_velocities_m_s", [[0, 0, 0]]),
        "vehicles.initial_velocities_m_s",
        "has 1 rows but there are 3 vehicles",
    ),
    (
        "waypoints unused",
        _edit("leader.waypoints_m", [[0, 0, 0], [1, 0, 0]]),
        "leader.waypoints_m",
        "only used",
    ),
    ("waypoint leader no speed", _edit("leader.kind", "waypoints"), "leader.waypoints_m", ">= 2"),
    (
        "cylinder z",
        _edit(
            "obstacles.cylinders",
            [{"centre_m": [50, 50], "radius_m": 1, "z_min_m": 5, "z_max_m": 5}],
        ),
        "obstacles.cylinders[0].z_max_m",
        "must be > z_min_m",
    ),
    (
        "box inverted",
        _edit("obstacles.boxes", [{"min_m": [0, 50, 0], "max_m": [1, 40, 1]}]),
        "obstacles.boxes[0].max_m",
        "y = 40",
    ),
    ("escape rule of the core", _edit("escape.cooling", 1.5), "escape.cooling", "(0, 1)"),
    ("bad name", _edit("name", "my scenario"), "name", "allowed: letters"),
]


def _bad_text(spec) -> str:
    if spec == "NAN_SCALAR":
        return yaml.safe_dump(_edit("sim.dt_s", 0.1)).replace("dt_s: 0.1", "dt_s: .nan")
    if spec == "NAN_LIST":
        return yaml.safe_dump(BASE).replace("- 10\n    - 0\n", "- 10\n    - .nan\n", 1)
    if spec == "INF":
        return yaml.safe_dump(_edit("leader.start_m", [10, 30, 12345])).replace("12345", ".inf")
    return spec if isinstance(spec, str) else yaml.safe_dump(spec)


def test_base_scenario_is_valid():
    cfg = validate_scenario(BASE)
    assert cfg.n_vehicles == 3 and cfg.n_slots == 3
    build_problem(cfg)


@pytest.mark.parametrize(
    ("case", "spec", "path", "fragment"), BAD_FILES, ids=[c[0] for c in BAD_FILES]
)
def test_bad_scenario_file_one_line_error(case, spec, path, fragment, tmp_path):
    file = tmp_path / "bad.yaml"
    file.write_text(_bad_text(spec))
    with pytest.raises(ScenarioError) as err:
        load_scenario(file)
    msg = _one_line(err)
    assert msg.startswith(f"{file}: "), msg
    assert f": {path}" in msg and fragment in msg, msg
    assert err.value.source == str(file) and isinstance(err.value, ValueError)


def test_missing_file_and_unknown_builtin(tmp_path):
    with pytest.raises(ScenarioError) as err:
        load_scenario(tmp_path / "nope.yaml")
    assert "no such file" in _one_line(err)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"name: x\n\xff\xfe\x00")
    with pytest.raises(ScenarioError) as err:
        load_scenario(binary)
    assert _one_line(err).startswith(f"{binary}: (file): not UTF-8 text")
    with pytest.raises(ScenarioError) as err:
        load_scenario(tmp_path)  # a directory
    assert _one_line(err).startswith(f"{tmp_path}: (file): cannot read")
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper-closed")
    msg = _one_line(err)
    assert msg.startswith("paper-closed: ") and "allowed: " in msg
    assert all(name in msg for name in BUILTINS)
    with pytest.raises(ScenarioError):
        scenario_text("paper-closed")


def test_build_rejects_unknown_method_and_field():
    cfg = load_scenario("paper-open")
    with pytest.raises(ScenarioError) as err:
        build_problem(cfg, method="pso")
    assert "run.method" in _one_line(err) and "dpaf-sa" in str(err.value)
    with pytest.raises(ScenarioError) as err:
        build_problem(cfg, field="gauss")
    assert "run.field" in _one_line(err)
    with pytest.raises(TypeError):
        build_problem(cfg, rng=np.random.RandomState(0))


def test_faults_reach_the_problem():
    cfg = validate_scenario(_edit("faults.vehicle_failures", [{"vehicle": 2, "t_s": 4.5}]))
    np.testing.assert_array_equal(build_problem(cfg).fail_time_s, [np.inf, np.inf, 4.5])


def test_escape_section_mirrors_escape_params():
    from dpafsa.scenario.schema_control import EscapeConfig

    assert list(EscapeConfig.model_fields) == [f.name for f in dataclasses.fields(EscapeParams)]
    cfg = load_scenario("apf-trap")
    params = build_problem(cfg).escape
    assert params == EscapeParams(**cfg.escape.model_dump())
    assert build_problem(cfg, method="hungarian-dp").escape is None


# ----------------------------------------------------------------------------- seeding
def test_trial_rngs_deterministic_and_distinct():
    a_s, a_r = trial_rngs(7, 3)
    b_s, b_r = trial_rngs(7, 3)
    assert a_s.integers(1 << 62) == b_s.integers(1 << 62)
    assert a_r.integers(1 << 62) == b_r.integers(1 << 62)
    draws = {trial_rngs(7, t)[k].integers(1 << 62) for t in range(10) for k in (0, 1)}
    assert len(draws) == 20  # independent per trial and per stream
    assert trial_rngs(8, 3)[0].integers(1 << 62) != trial_rngs(7, 3)[0].integers(1 << 62)


def test_trial_rngs_equal_spawned_children():
    child = np.random.SeedSequence(11).spawn(5)[4]
    s, r = (np.random.default_rng(x) for x in child.spawn(2))
    t_s, t_r = trial_rngs(11, 4)
    assert s.integers(1 << 62) == t_s.integers(1 << 62)
    assert r.integers(1 << 62) == t_r.integers(1 << 62)


def test_run_rng_and_bad_seeds():
    assert run_rng(5).integers(1 << 62) == np.random.default_rng(
        np.random.SeedSequence(5)
    ).integers(1 << 62)
    for bad in (-1, 1.5, True, None):
        with pytest.raises(ValueError):
            trial_rngs(bad, 0)
        with pytest.raises(ValueError):
            trial_rngs(0, bad)


# ----------------------------------------------------------------------------- randomisation
@pytest.mark.parametrize("name", ["paper-open", "paper-obstacles", "apf-trap"])
def test_randomisation_only_with_rng_and_keeps_separation(name):
    cfg = load_scenario(name)
    nominal = build_problem(cfg)
    np.testing.assert_array_equal(nominal.p0, cfg.vehicles.positions())
    assert nominal.meta["randomised"] is False
    a = build_problem(cfg, rng=np.random.default_rng(1))
    b = build_problem(cfg, rng=np.random.default_rng(1))
    c = build_problem(cfg, rng=np.random.default_rng(2))
    np.testing.assert_array_equal(a.p0, b.p0)
    assert not np.array_equal(a.p0, nominal.p0) and not np.array_equal(a.p0, c.p0)
    assert a.meta["randomised"] is True
    for prob in (a, c):
        d = np.linalg.norm(prob.p0[:, None] - prob.p0[None], axis=2) + np.eye(len(prob.p0)) * 1e9
        assert d.min() >= 2 * cfg.safety.d_min_m
        if len(prob.obstacles):
            assert prob.obstacles.distance(prob.p0).min() >= cfg.safety.d_min_m
    # the noise has the configured scale
    noise = np.concatenate(
        [build_problem(cfg, rng=np.random.default_rng(s)).p0 - nominal.p0 for s in range(40)]
    )
    assert 1.5 < noise.std() < 2.5


def test_randomisation_redraws_close_starts():
    pts = [[0, 0, 40], [2.5, 0, 40], [30, 0, 40]]
    cfg = validate_scenario(
        _edit("vehicles.initial_positions_m", pts)
        | {"randomisation": {"initial_position_sigma_m": 1.0}}
    )
    for seed in range(20):
        p0 = build_problem(cfg, rng=np.random.default_rng(seed)).p0
        assert np.linalg.norm(p0[0] - p0[1]) >= 2.0


def test_randomisation_gives_up_with_a_clear_error():
    pts = [[0, 0, 40], [1.5, 0, 40], [30, 0, 40]]  # valid nominally (>= d_min), never >= 2 d_min
    cfg = validate_scenario(
        _edit("vehicles.initial_positions_m", pts)
        | {"randomisation": {"initial_position_sigma_m": 0.0, "max_redraws": 5}}
    )
    build_problem(cfg)
    with pytest.raises(ScenarioError) as err:
        build_problem(cfg, rng=np.random.default_rng(0))
    msg = _one_line(err)
    assert "randomisation.initial_position_sigma_m" in msg and "5 redraws" in msg


def test_obstacle_jitter():
    cfg = load_scenario("paper-obstacles", overrides=["randomisation.obstacle_jitter_sigma_m=2"])
    nominal = build_problem(cfg)
    a = build_problem(cfg, rng=np.random.default_rng(3))
    moved = a.obstacles.spheres_c - nominal.obstacles.spheres_c
    assert np.any(moved[:, :2] != 0) and np.all(moved[:, 2] == 0)  # horizontal only
    np.testing.assert_array_equal(a.obstacles.spheres_r, nominal.obstacles.spheres_r)
    fixed = load_scenario("paper-obstacles", overrides=["randomisation.obstacle_jitter_sigma_m=0"])
    still = build_problem(fixed, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(still.obstacles.spheres_c, nominal.obstacles.spheres_c)


def test_prepare_run_seeding():
    cfg = load_scenario("paper-open", overrides=["run.seed=9"])
    prob, rng = prepare_run(cfg)
    np.testing.assert_array_equal(prob.p0, cfg.vehicles.positions())
    assert rng.integers(1 << 62) == run_rng(9).integers(1 << 62)
    prob, rng = prepare_run(cfg, trial=2)
    scen, sim = trial_rngs(9, 2)
    np.testing.assert_array_equal(prob.p0, build_problem(cfg, rng=scen).p0)
    assert rng.integers(1 << 62) == sim.integers(1 << 62)
    assert prob.meta["trial"] == 2 and prob.meta["seed"] == 9
    by_cfg, _ = prepare_run(load_scenario("paper-open", overrides=["run.seed=9", "run.trial=2"]))
    np.testing.assert_array_equal(by_cfg.p0, prob.p0)


def test_config_is_closed_and_frozen():
    cfg = load_scenario("paper-open")
    with pytest.raises(Exception):  # noqa: B017 - pydantic raises ValidationError on frozen models
        cfg.sim = None
    assert isinstance(cfg, ScenarioConfig)


def test_short_simulation_smoke():
    from dpafsa.sim import simulate

    cfg = load_scenario("paper-obstacles", overrides=["sim.t_end_s=0.2"])
    prob, rng = prepare_run(cfg)
    res = simulate(prob, rng=rng)
    assert res.trajectory.p.shape == (11, 8, 3)


def _leaf_keys(d, prefix=""):
    out = []
    for k, v in d.items():
        out.append(f"{prefix}{k}")
        if isinstance(v, dict):
            out += _leaf_keys(v, f"{prefix}{k}.")
    return out


_FUZZ_KEYS = {
    name: sorted(set(_leaf_keys(yaml.safe_load(dump_scenario(load_scenario(name))))))
    for name in ("paper-open", "paper-obstacles", "apf-trap")
}
_FUZZ_VALUES = st.one_of(
    st.integers(-(10**6), 10**6).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(
        ["", "null", "true", "[]", "{}", "{a: 1}", "nan", "-1", "0", "1e309", "abc", "[1, 2]"]
        + ["[[0,0,0]]", "[1, 2, 3]", "[[1,2,3],[4,5,6]]", "[", "{", "'", "- x"]
    ),
    st.text(max_size=12),
)


def _override_loads_or_fails_with_one_line(name, data, value) -> None:
    key = data.draw(st.sampled_from(_FUZZ_KEYS[name]))
    try:
        cfg = load_scenario(name, overrides=[f"{key}={value}"])
        build_problem(cfg, method=cfg.run.method, field=cfg.run.field)
    except ScenarioError as exc:
        msg = str(exc)
        assert msg.startswith(f"{name}: ") and "\n" not in msg.strip(), msg


_FUZZ_GIVEN = given(name=st.sampled_from(sorted(_FUZZ_KEYS)), data=st.data(), value=_FUZZ_VALUES)


# derandomized: the suite draws the same 300 examples on every run (CI stays reproducible);
# the opt-in slow variant below draws fresh ones every time to keep hunting
@settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@_FUZZ_GIVEN
def test_property_any_override_loads_or_fails_with_one_line(name, data, value) -> None:
    """Property: `--set KEY=VALUE` with any key of the resolved scenario and any value
    either gives a runnable problem or one ScenarioError line naming the file; never
    another exception (the CLI turns ScenarioError into `error: ...`, exit 2)."""
    _override_loads_or_fails_with_one_line(name, data, value)


@pytest.mark.slow
@settings(max_examples=3000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@_FUZZ_GIVEN
def test_property_any_override_random_examples(name, data, value) -> None:
    """The same property on fresh random examples (opt-in: ``pytest -m slow``)."""
    _override_loads_or_fails_with_one_line(name, data, value)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("obstacles.dense.density_per_ha=1e9", "asks for 1000000000 obstacles; allowed: at most"),
        ("obstacles.dense.max_draws=1000000", "allowed: <= 100000"),
        ("obstacles.random.max_redraws=1000000", "allowed: <= 100000"),
    ],
)
def test_unbounded_scene_sizes_are_rejected_in_one_line(override, message) -> None:
    """Regression (found by the fuzz above): a huge dense-scene density asked numpy for
    23 GB and raised MemoryError instead of a one-line error."""
    with pytest.raises(ScenarioError, match=message) as exc:
        load_scenario("paper-open", overrides=[override])
    assert "\n" not in str(exc.value)


# ------------------------------------------------------------------ random obstacle field
_RANDOM = [
    "obstacles.random.count=15",
    "obstacles.random.region_min_m=[30, 30]",
    "obstacles.random.region_max_m=[200, 200]",
    "obstacles.random.clearance_m=4",
]


def _cyl(problem):
    o = problem.obstacles
    return np.column_stack([o.cyl_c, o.cyl_r])


def test_random_obstacle_field_is_seeded_clear_and_added_to_the_listed_ones() -> None:
    cfg = load_scenario("paper-obstacles", overrides=_RANDOM)
    base = build_problem(load_scenario("paper-obstacles"))
    a, b = build_problem(cfg), build_problem(cfg)
    assert len(a.obstacles) == len(base.obstacles) + 15
    np.testing.assert_array_equal(_cyl(a), _cyl(b))  # deterministic
    other = build_problem(
        load_scenario("paper-obstacles", overrides=[*_RANDOM, "obstacles.random.seed=1"])
    )
    assert not np.array_equal(_cyl(a), _cyl(other))
    n_fixed = len(cfg.obstacles.cylinders)
    cyl = _cyl(a)[n_fixed:]
    assert np.all((cyl[:, :2] >= 30) & (cyl[:, :2] <= 200))
    assert np.all((cyl[:, 2] >= 2.0) & (cyl[:, 2] <= 6.0))
    # brute force: every random cylinder keeps the clearance from the starts and each other
    from dpafsa.fields import ObstacleSet

    for k, (x, y, r) in enumerate(cyl):
        one = ObstacleSet.from_lists(cylinders=[((x, y), r, 0.0, 80.0)])
        assert one.distance(a.p0).min() >= 4.0
        for x2, y2, r2 in cyl[k + 1 :]:
            assert np.hypot(x - x2, y - y2) - r - r2 >= 4.0
    # ... and from the listed obstacles (their surface distance at points on its surface)
    fixed = base.obstacles
    for x, y, r in cyl:
        ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        for z in np.linspace(0, 80, 9):
            ring = np.column_stack([x + r * np.cos(ang), y + r * np.sin(ang), np.full(24, z)])
            assert fixed.distance(ring).min() >= 4.0 - 1e-9


def test_random_obstacle_field_per_trial_is_paired_and_count_zero_changes_nothing() -> None:
    cfg = load_scenario("paper-obstacles", overrides=[*_RANDOM, "obstacles.random.per_trial=true"])
    fields = []
    for trial in (0, 1):
        one = build_problem(cfg, rng=trial_rngs(0, trial)[0])
        two = build_problem(cfg, method="hungarian-dp", rng=trial_rngs(0, trial)[0])
        np.testing.assert_array_equal(_cyl(one), _cyl(two))  # the same field for every method
        fields.append(_cyl(one))
    assert not np.array_equal(fields[0], fields[1])  # a new field in every trial
    # count 0 (the default): the problem is the one without the section
    zero = build_problem(load_scenario("paper-obstacles", overrides=["obstacles.random.seed=5"]))
    base = build_problem(load_scenario("paper-obstacles"))
    np.testing.assert_array_equal(_cyl(zero), _cyl(base))


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        (["obstacles.random.count=400", "obstacles.random.region_max_m=[60, 60]"], "placed only"),
        (["obstacles.random.radius_range_m=[3, 1]"], "need 0 < min <= max"),
        (["obstacles.random.region_max_m=[-5, 100]"], "must be > region_min_m x"),
        (["obstacles.random.z_range_m=[10, 10]"], "must be > z_min"),
        (["obstacles.random.count=-1"], "obstacles.random.count"),
    ],
)
def test_random_obstacle_field_bad_input_is_one_line(overrides, fragment) -> None:
    with pytest.raises(ScenarioError) as err:
        build_problem(load_scenario("paper-open", overrides=overrides))
    msg = str(err.value)
    assert "obstacles.random" in msg and fragment in msg and "\n" not in msg, msg
