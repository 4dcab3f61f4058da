"""Which reference each method allocates against (docs/MODEL.md sec. 17)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from dpafsa.allocation.cost import swarm_cost
from dpafsa.experiments.runner import resolved_yaml, run_config
from dpafsa.methods import METHODS, MethodSpec, register_method, resolve_method
from dpafsa.scenario import (
    ScenarioError,
    allocation_centre,
    build_problem,
    dump_scenario,
    load_scenario,
    validate_scenario,
)
from dpafsa.scenario.io import parse_yaml
from dpafsa.sim import simulate

#: the preset readings of docs/MODEL.md sec. 17 (a change here must change the docs too)
READING = {
    "dpaf-sa": "centroid",
    "hungarian-dp": "leader",
    "static": "leader",
    "milp": "leader",
    "sparse-dp": "centroid",
    "consistent-dp": "centroid",
    "dpaf-sa-penalised": "centroid",
}
SHIFT_M = np.array([37.0, -21.0, 4.0])


def test_presets_carry_the_documented_reading():
    assert {m: METHODS[m].centre for m in READING} == READING
    # a plug-in's spec without the field keeps what every method used before it existed
    assert MethodSpec("x", "hungarian", "cotangent", False, "d").centre == "centroid"
    # --field keeps the preset's centre
    assert resolve_method("hungarian-dp", "classic").centre == "leader"


@pytest.mark.parametrize("scenario", ["paper-open", "paper-obstacles"])
def test_preset_default_and_explicit_scenario_value_override(scenario):
    cfg = load_scenario(scenario)
    assert cfg.allocation.centre == "method"
    for m, want in READING.items():
        prob = build_problem(cfg, method=m)
        assert prob.centre == want and prob.meta["centre"] == want
    for value in ("centroid", "leader"):
        cfg = load_scenario(scenario, overrides=[f"allocation.centre={value}"])
        for m in READING:
            assert build_problem(cfg, method=m).centre == value
            assert allocation_centre(cfg, METHODS[m]) == value
    # the schema default is the preset's reading too (a file without the key)
    data = parse_yaml(dump_scenario(load_scenario(scenario)), source="x.yaml")
    del data["allocation"]["centre"]
    cfg = validate_scenario(data, source="x.yaml")
    assert cfg.allocation.centre == "method"
    assert build_problem(cfg, method="hungarian-dp").centre == "leader"


def _first_cost(problem, shift):
    p = np.ascontiguousarray(problem.p0 + shift)
    leader_p, _ = problem.leader.state(0.0)
    idx = np.arange(len(p), dtype=np.int64)
    return swarm_cost(
        p, idx, np.ascontiguousarray(problem.slots), centre=problem.centre,
        leader_p=leader_p, planar=problem.planar_centre,
    )[0]  # fmt: skip


def _first_assignment(problem, shift):
    short = replace(problem, p0=problem.p0 + shift, t_end_s=0.1, record_every=1)
    return simulate(short, rng=np.random.default_rng(0)).trajectory.slot_of[0]


def test_centroid_reading_is_translation_invariant_and_leader_is_not():
    """Shifting every vehicle: nothing changes on the centroid; the leader cost changes."""
    cfg = load_scenario("paper-obstacles")
    centroid = build_problem(cfg, method="dpaf-sa")  # preset reading: centroid
    leader = build_problem(cfg, method="hungarian-dp")  # preset reading: leader
    assert (centroid.centre, leader.centre) == ("centroid", "leader")
    c0, c1 = _first_cost(centroid, 0.0), _first_cost(centroid, SHIFT_M)
    np.testing.assert_allclose(c1, c0, rtol=0, atol=1e-12)
    # hungarian-dp forced onto the centroid allocates the same under the shift ...
    hd_c = build_problem(
        load_scenario("paper-obstacles", overrides=["allocation.centre=centroid"]),
        method="hungarian-dp",
    )
    np.testing.assert_array_equal(_first_assignment(hd_c, SHIFT_M), _first_assignment(hd_c, 0.0))
    # ... on the leader the cost moves by the shift: every d_ij changes
    l0, l1 = _first_cost(leader, 0.0), _first_cost(leader, SHIFT_M)
    assert np.all(np.abs(l1 - l0) > 1e-6)
    # and on the nominal paper-obstacles starts the two references pick other slots
    # (vehicles 0 and 4 swap; tests/golden/paper-obstacles-hungarian-dp-leader-trial3-6s)
    assert not np.array_equal(_first_assignment(leader, 0.0), _first_assignment(hd_c, 0.0))


def test_metrics_and_resolved_scenario_record_the_reference_used():
    cfg = load_scenario("paper-open", overrides=["run.method=hungarian-dp", "sim.t_end_s=0.5"])
    out = run_config(cfg)
    assert out.metrics_document()["allocation_centre"] == "leader"
    text = resolved_yaml(cfg)
    assert "# allocation.centre: method -> leader (the reading of run.method 'hungarian-dp'" in text
    again = validate_scenario(parse_yaml(text, source="s.yaml"), source="s.yaml")
    assert again == cfg  # the comment does not change what the file means
    forced = load_scenario(
        "paper-open",
        overrides=["allocation.centre=centroid", "run.method=hungarian-dp", "sim.t_end_s=0.5"],
    )
    assert run_config(forced).metrics_document()["allocation_centre"] == "centroid"
    assert "allocation.centre: method ->" not in resolved_yaml(forced)
    json.dumps(out.metrics_document())  # JSON-ready


def test_bad_centre_values_are_one_line_errors():
    with pytest.raises(ScenarioError) as exc:
        load_scenario("paper-open", overrides=["allocation.centre=median"])
    msg = str(exc.value)
    assert "\n" not in msg and "allocation.centre" in msg
    assert all(v in msg for v in ("'method'", "'centroid'", "'leader'"))
    with pytest.raises(ValueError, match=r"^method 'bad-centre': centre 'median'; allowed: "
                       r"centroid, leader$"):  # fmt: skip
        register_method(MethodSpec("bad-centre", "hungarian", "cotangent", False, "d", "median"))
    assert "bad-centre" not in METHODS


def test_cli_bad_centre_exit_2(tmp_path):
    from typer.testing import CliRunner

    from dpafsa.cli import app

    res = CliRunner().invoke(app, ["run", "paper-open", "--set", "allocation.centre=x",
                                   "--out", str(tmp_path / "r")])  # fmt: skip
    assert res.exit_code == 2
    (line,) = res.output.strip().splitlines()
    assert line.startswith("error: paper-open: allocation.centre: ") and "'leader'" in line


def test_centre_section_states_what_differs_and_what_does_not():
    """The section's statement and tables follow the numbers (synthetic paired trials)."""
    from dpafsa.experiments.reproduce import evaluate_claims, load_paper_results
    from dpafsa.experiments.reproduce.centre import METRICS, CentreStudy, centre_section
    from dpafsa.experiments.stats import paired_comparison

    paper = load_paper_results()
    rng = np.random.default_rng(3)
    ours = {k: list(rng.uniform(1.0, 2.0, 30)) for k in METRICS}
    # A: hungarian-dp flies what dpaf-sa flies; B: its F_RMSE doubles in 7 of 30 trials
    hd_b = {k: list(v) for k, v in ours.items()}
    hd_b["f_rmse_m"] = [2.0 * x if i < 7 else x for i, x in enumerate(ours["f_rmse_m"])]
    vals = {
        "A": {"dpaf-sa": ours, "hungarian-dp": ours},
        "B": {"dpaf-sa": ours, "hungarian-dp": hd_b},
    }
    paired = {r: {k: paired_comparison(v["dpaf-sa"][k], v["hungarian-dp"][k]) for k in METRICS}
              for r, v in vals.items()}  # fmt: skip
    open_t = {r: {"dpaf-sa": 36.0, "hungarian-dp": 36.0} for r in "AB"}
    claims = {r: evaluate_claims(paper, mc_paired=paired[r], open_t_conv=open_t[r],
                                 open_t_end_s=60.0) for r in "AB"}  # fmt: skip
    centres = {
        "A": {s: {"dpaf-sa": "centroid", "hungarian-dp": "centroid"}
              for s in ("paper-obstacles", "paper-open")},
        "B": {s: {"dpaf-sa": "centroid", "hungarian-dp": "leader"}
              for s in ("paper-obstacles", "paper-open")},
    }  # fmt: skip
    means = {r: {m: {k: float(np.mean(v[m][k])) for k in METRICS} for m in v}
             for r, v in vals.items()}  # fmt: skip
    study = CentreStudy(trials=30, main=centres["B"], centres=centres, means=means,
                        paired=paired, open_t_conv=open_t, claims=claims,
                        trials_differing={"dpaf-sa": 0, "hungarian-dp": 7})  # fmt: skip
    assert study.main_reading == "B" and not study.identical
    verdict = {r: {c.id: c.verdict for c in claims[r]}["f_rmse"] for r in "AB"}
    assert verdict == {"A": "does not reproduce", "B": "reproduces"}
    assert study.verdicts_differ == ["f_rmse"]
    sec = centre_section(study)
    text = " ".join(sec.paragraphs)
    assert "hungarian-dp (A: centroid, B: leader)" in text
    assert "hungarian-dp: 7 of 30 trials" in text and "verdicts differ for: f_rmse" in text
    assert "Nothing differs" not in text and "The other sections use reading B" in text
    claims_table, means_table = sec.tables
    assert (
        claims_table.rows[0][4] == "does not reproduce" and claims_table.rows[0][7] == "reproduces"
    )
    row = next(r for r in means_table.rows if r[0] == "F_RMSE (m)")
    assert row[1] == row[2] == row[3] and row[4] != row[3]  # only hungarian-dp B moved
    json.dumps(study.to_dict())
    same = replace(
        study,
        claims={"A": claims["A"], "B": claims["A"]},
        paired={"A": paired["A"], "B": paired["A"]},
        trials_differing={"dpaf-sa": 0, "hungarian-dp": 0},
    )
    assert same.identical and "**Nothing differs**" in " ".join(centre_section(same).paragraphs)
