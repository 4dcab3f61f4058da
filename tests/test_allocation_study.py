"""The gap-column scenario and reproduce's "Where allocation matters"."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from dpafsa.experiments.executors import SerialExecutor
from dpafsa.experiments.montecarlo import run_experiments
from dpafsa.experiments.reproduce import ReproduceError, reproduce
from dpafsa.experiments.reproduce import allocation as al
from dpafsa.experiments.stats import paired_comparison
from dpafsa.scenario import build_problem, load_scenario

# ----------------------------------------------------------------------------- gap-column


def _gap_geometry():
    cfg = load_scenario("gap-column")
    v = np.asarray(cfg.leader.velocity_mps)
    x0 = float(cfg.leader.start_m[0])
    walls = [(np.asarray(b.min_m), np.asarray(b.max_m)) for b in cfg.obstacles.boxes]
    return cfg, v, x0, walls


def test_gap_column_geometry_matches_its_comments():
    """The times in the file's header follow from the file's own numbers."""
    cfg, v, x0, walls = _gap_geometry()
    assert v[1] == v[2] == 0 and v[0] > 0  # flies along x
    (col, square) = cfg.formation.schedule
    column = np.asarray(col.slots_m)
    assert np.all(column[:, 1:] == 0)  # on the flight line
    wall_x0 = min(w[0][0] for w in walls)
    wall_x1 = max(w[1][0] for w in walls)
    gap_lo = max(w[1][1] for w in walls if w[1][1] < 0)
    gap_hi = min(w[0][1] for w in walls if w[0][1] > 0)
    r_obs = cfg.field.influence_obs_m
    # the square (corners at +-30 m) does not fit the gap, the column does, with d_min to spare
    sq = build_problem(load_scenario("gap-column"), method="static", field=None, rng=None).slots
    assert np.abs(sq[:, 1]).max() > gap_hi and gap_hi - gap_lo > 2 * cfg.safety.d_min_m
    # the front slot meets the walls' field after the change to the column ...
    t_front = (wall_x0 - r_obs - x0 - column[:, 0].max()) / v[0]
    assert t_front == pytest.approx(100 / 3) and t_front > col.t_s + 20
    # ... and the tail has left it before the square is re-formed, its rear corners clear
    t_tail = (wall_x1 + r_obs - x0 - column[:, 0].min()) / v[0]
    assert t_tail == pytest.approx(70.0) and t_tail < square.t_s
    assert x0 + v[0] * square.t_s + sq[:, 0].min() > wall_x1 + r_obs
    assert cfg.sim.t_end_s > square.t_s + 30


def test_gap_column_flies_the_column_through_the_gap_and_reforms_the_square():
    from dpafsa.experiments.runner import run_config
    from dpafsa.metrics import formation_error

    cfg = load_scenario("gap-column", overrides=["run.method=hungarian-dp"])
    out = run_config(cfg)
    tr = out.result.trajectory
    t = np.asarray(tr.t)
    assert tr.slots.shape == (24, 3)  # square, column, square (three sets of 8)
    column = (t > 10.0 + 1e-9) & (t < 72.0 - 1e-9)
    s = tr.slot_of[column]
    assert s.min() >= 8 and s.max() < 16  # the column's slots between the changes
    assert tr.slot_of[-1].min() >= 16  # the square's again at the end
    m = out.metrics_document()["metrics"]
    assert m["collisions"] == 0 and m["d_min_m"] > cfg.safety.d_min_m
    # the column has formed before the front UAV meets the walls' field (t = 33.3 s)
    k = np.searchsorted(t, 33.0)
    x = tr.p[k] - tr.leader_p[k] - tr.slots[tr.slot_of[k]]
    assert np.linalg.norm(x, axis=1).max() < 2.5
    # every UAV inside the walls' x range flies within the gap
    (w0, w1) = cfg.obstacles.boxes
    inside = (tr.p[:, :, 0] > w0.min_m[0]) & (tr.p[:, :, 0] < w0.max_m[0])
    assert inside.any() and np.abs(tr.p[:, :, 1][inside]).max() < w0.min_m[1] - 1.0
    # the square re-forms behind the walls: E(t) ends below eps and stays there
    _, big_e = formation_error(tr)
    assert big_e[np.searchsorted(t, 80.0)] > 5 * cfg.metrics.eps_m  # re-forming after 72 s
    assert big_e[-1] < cfg.metrics.eps_m and m["t_settle_s"] is not None
    assert m["t_settle_s"] > 72.0


# ----------------------------------------------------------------------------- the study
def _cell(stats, paired, trials=30, latency=0.1, sigma=0.5):
    return al.Cell("paper-obstacles-noisy", latency, sigma, trials, Path("."), stats, paired, {})


def _paired(new: dict, base: dict) -> dict:
    return {"consistent-dp": {k: paired_comparison(new[k], base[k]) for k in new}}


def test_goal_check_ratios_of_the_paired_means_and_verdicts():
    base = {"f_rmse_m": [2.0, 2.2, None], "d_min_m": [2.0, 2.0, 2.0],
            "t_conv_s": [50.0, 60.0, None], "switches": [40.0, 38.0, 42.0]}  # fmt: skip
    new = {"f_rmse_m": [1.0, 1.1, 5.0], "d_min_m": [3.0, 3.2, 2.8],
           "t_conv_s": [50.0, 60.0, 70.0], "switches": [3.0, 4.0, 2.0]}  # fmt: skip
    g = al.goal_check(_cell({}, _paired(new, base)))
    got = {i.metric: (i.ratio, i.met) for i in g.items}
    # the third trial is left out of F_RMSE and T_Conv: hungarian-dp is undefined there
    assert got["f_rmse_m"] == (pytest.approx(1.05 / 2.1), True)
    assert got["d_min_m"] == (pytest.approx(1.5), True)
    assert got["t_conv_s"] == (pytest.approx(1.0), True)
    assert got["switches"] == (pytest.approx(3.0 / 40.0), True)
    assert g.met
    assert not al.goal_check(_cell({}, _paired(new, base), trials=10)).met  # asks for 30
    new["f_rmse_m"] = [1.2, 1.3, 1.0]
    new["t_conv_s"] = [None, None, None]
    g = al.goal_check(_cell({}, _paired(new, base)))
    got = {i.metric: i.met for i in g.items}
    assert got == {"f_rmse_m": False, "d_min_m": True, "t_conv_s": None, "switches": True}
    assert not g.met
    base["switches"] = new["switches"] = [0.0, 0.0, 0.0]  # 0 of 0 switches is within 10 %
    assert {i.metric: i.met for i in al.goal_check(_cell({}, _paired(new, base))).items}[
        "switches"
    ] is True


def test_cell_verdict_follows_the_reproduce_rule():
    a, b = [1.0, 1.1, 0.9, 1.05, 0.95], [2.0, 2.2, 1.9, 2.1, 2.05]
    lower = paired_comparison(a, b)
    c = _cell({}, {"dpaf-sa": {"f_rmse_m": lower, "d_min_m": lower}})
    assert al.cell_verdict(c, "dpaf-sa", "f_rmse_m", -46.1) == "holds"
    assert al.cell_verdict(c, "dpaf-sa", "d_min_m", 39.6) == "opposite"
    same = paired_comparison(a, a)
    c = _cell({}, {"dpaf-sa": {"f_rmse_m": same}})
    assert al.cell_verdict(c, "dpaf-sa", "f_rmse_m", -46.1) == "no difference"
    assert al.cell_verdict(c, "dpaf-sa", "d_min_m", 39.6) == "undefined"
    none = paired_comparison([None, None], [1.0, 2.0])
    c = _cell({}, {"dpaf-sa": {"f_rmse_m": none}})
    assert al.cell_verdict(c, "dpaf-sa", "f_rmse_m", -46.1) == "undefined"


def _synthetic_summary(values: dict) -> dict:
    """A compare summary (as ``Experiment.finalize`` returns) of per-trial ``values``."""
    from dpafsa.experiments.stats import describe

    return {
        "per_method": {
            m: {
                "stats": {k: describe(v) for k, v in values[m].items()},
                "status_counts": {"ok": len(values[m]["switches"])},
            }
            for m in values
        },  # fmt: skip
        "paired": [
            {
                "method_a": m,
                "method_b": "hungarian-dp",
                "metric": k,
                **paired_comparison(values[m][k], values["hungarian-dp"][k]),
            }
            for m in values
            if m != "hungarian-dp"
            for k in values[m]
        ],  # fmt: skip
    }


#: consistent-dp / hungarian-dp per metric in the synthetic compensated cells (all met)
_COMPENSATED_RATIOS = {"f_rmse_m": 0.5, "d_min_m": 1.5, "t_conv_s": 0.9, "switches": 0.05}


def _synthetic_values(point: dict, trials: int, rng) -> dict:
    """Per method and metric: at 100 ms without compensation nothing converges; with it
    consistent-dp beats hungarian-dp by _COMPENSATED_RATIOS; at 0 ms they tie but for
    the switches."""
    lat = float(point[al.LATENCY_KEY])
    comp = point.get(al.COMPENSATION_KEY, "none")
    lo_hi = {"f_rmse_m": (1, 3), "d_min_m": (2, 3), "t_conv_s": (50, 110), "switches": (5, 10)}
    base = {k: rng.uniform(lo, hi, trials) for k, (lo, hi) in lo_hi.items()}
    if lat > 0 and comp == "none":
        base["f_rmse_m"] = base["t_conv_s"] = [None] * trials
    out = {}
    for m in al.STUDY_METHODS:
        v = {k: list(x) for k, x in base.items()}
        if m == "consistent-dp":
            factors = _COMPENSATED_RATIOS if comp == "extrapolate" else {"switches": 0.05}
            for k, f in factors.items():
                v[k] = [None if x is None else f * x for x in v[k]]
        out[m] = v
    return out


def test_compensated_cells_are_built_labelled_and_goal_checked_without_simulation(tmp_path):
    from types import SimpleNamespace

    from dpafsa.experiments.sweep import grid_points

    rng = np.random.default_rng(0)
    trials = al.GOAL_TRIALS
    scene = next(s for s in al.study_scenarios() if s.label == al.GOAL_SCENE)
    grids = al.study_grids(("0", "0.5"), al.LATENCIES_S, al.COMPENSATIONS)
    assert [c for c, _ in grids] == ["none", "extrapolate"]
    assert grids[1][1][al.LATENCY_KEY] == [x for x in al.LATENCIES_S if float(x) > 0]
    cells = []
    for comp, grid in grids[::-1]:  # the compensated sweep first: the study sorts
        points = grid_points(grid)
        plan = SimpleNamespace(
            points=points,
            experiments=[SimpleNamespace(trials=trials, out=tmp_path / comp / str(i))
                         for i in range(len(points))],
        )  # fmt: skip
        cells += al.cells_of(scene, plan, [_synthetic_summary(_synthetic_values(p, trials, rng))
                                           for p in points])  # fmt: skip
    study = al.study_from_cells(tmp_path, [scene], cells)
    assert [(c.condition, c.sigma_m) for c in study.cells] == [
        (k, x) for k in ("0 ms", "100 ms", "100 ms + extrapolate") for x in (0.0, 0.5)]  # fmt: skip
    assert [c.compensation for c in study.cells] == ["none"] * 4 + ["extrapolate"] * 2
    # the Goal at 100 ms as stated: undefined F_RMSE, T_Conv -> not met
    g = study.goal
    assert (g.latency_s, g.compensation, g.sigma_m) == (0.1, "none", al.GOAL_SIGMA_M)
    assert {i.metric: i.met for i in g.items} == {
        "f_rmse_m": None, "d_min_m": False, "t_conv_s": None, "switches": True}  # fmt: skip
    assert not g.met
    # with compensation: every ratio as constructed, every bound met
    gc = study.goal_compensated
    assert (gc.latency_s, gc.compensation, gc.condition) == (0.1, "extrapolate",
                                                             "100 ms + extrapolate")  # fmt: skip
    for i in gc.items:
        assert i.ratio == pytest.approx(_COMPENSATED_RATIOS[i.metric]) and i.met
        assert i.n_new == trials
    assert gc.met
    assert study.goal_context.condition == "0 ms" and not study.goal_context.met
    # the report says so, per bound, with the numbers
    sec = al.allocation_section(study, tmp_path)
    titles = [t.title for t in sec.tables]
    assert any(t.startswith("Goal (as stated") and "latency 100 ms," in t and
               t.endswith("NOT MET") for t in titles)  # fmt: skip
    assert any(t.startswith("Goal's bounds with latency compensation")
               and "latency 100 ms + extrapolate," in t and t.endswith(": MET")
               for t in titles)  # fmt: skip
    assert any(t.startswith("Same bounds at 0 ms") for t in titles)
    (comp_line,) = [p for p in sec.paragraphs if p.startswith("**Goal with latency comp")]
    assert "100 ms + extrapolate: met**" in comp_line
    for i in gc.items:
        assert f"= {i.ratio:.3f}, bound {i.op} {i.bound:g}: met" in comp_line
    (goal_line,) = [p for p in sec.paragraphs if p.startswith("**Goal at")]
    assert "100 ms: not met**" in goal_line and "F_RMSE (m) undefined" in goal_line
    assert any("100 ms + extrapolate" in p for p in sec.paragraphs if "extrapolate`" in p)
    (table,) = [t for t in sec.tables if t.title.startswith(al.GOAL_SCENE)]
    assert [r[0] for r in table.rows][::4] == [c.condition for c in study.cells]
    doc = json.loads(json.dumps(study.to_dict()))
    assert doc["goal_compensated"]["compensation"] == "extrapolate"
    assert doc["goal_compensated"]["met"] and not doc["goal"]["met"]
    assert doc["goal_latency_0"]["latency_s"] == 0.0


def test_the_study_runs_end_to_end_and_its_numbers_come_from_the_trials(tmp_path):
    out = tmp_path / "allocation"
    short = {s.label: ("sim.t_end_s=1",) for s in al.study_scenarios()}

    def prepare():
        return al.prepare_allocation_study(
            out, trials=2, seed=0, overrides=short, sigmas=("1",), latencies=("0", "0.1")
        )

    plans = prepare()
    # per scene: 0 and 100 ms without compensation, 100 ms with it (not 0 ms again)
    n = run_experiments([e for _, p in plans for e in p.experiments], SerialExecutor())
    assert n == 3 * 3 * 4 * 2
    again = prepare()  # a resume finds every trial on disk and runs none
    assert sum(p.n_done for _, p in again) == n
    assert run_experiments([e for _, p in again for e in p.experiments], SerialExecutor()) == 0
    study = al.finish_allocation_study(plans, out, figures=True, point_figures=False)
    assert len(study.cells) == 9 and study.goal is None  # no 0.5 m / 100 ms cell here
    conds = [(c.scene, c.condition) for c in study.cells]
    assert conds == [(s.label, k) for s in al.study_scenarios()
                     for k in ("0 ms", "100 ms", "100 ms + extrapolate")]  # fmt: skip
    for key in al.STUDY_METRICS:
        assert (out / "figures" / f"{key}_vs_noise.png").stat().st_size > 1000
    for s in al.study_scenarios():
        assert (out / s.label / "sweep.csv").is_file()
        assert (out / "extrapolate" / s.label / "sweep.csv").is_file()
    # every cell's runs saw its own compensation, and the compensated cells' only
    for c in study.cells:
        text = (c.folder / "scenario.yaml").read_text()
        assert f"neighbour_compensation: {c.compensation}" in text
        assert f"neighbour_latency_s: {c.latency_s}" in text
        assert (c.compensation == "extrapolate") == (out / "extrapolate" in c.folder.parents)
    # differential oracle: the cell statistics recomputed from trials.csv
    for c in study.cells:
        rows = list(csv.DictReader((c.folder / "trials.csv").read_text().splitlines()))
        col = {m: [r for r in rows if r["method"] == m] for m in al.STUDY_METHODS}
        for key in ("switches", "d_min_m"):
            vals = {m: [float(r[key]) for r in col[m]] for m in al.STUDY_METHODS}
            for m in al.STUDY_METHODS:
                assert c.stats[m][key]["mean"] == pytest.approx(np.mean(vals[m]))
            want = paired_comparison(vals["consistent-dp"], vals["hungarian-dp"])
            got = c.paired["consistent-dp"][key]
            assert got["mean_diff"] == pytest.approx(want["mean_diff"])
    # the noise scene sees paper-obstacles-noisy's sensing section, the grid its sigma
    gap = next(c for c in study.cells if c.scene == "gap-column" and c.sigma_m == 1.0)
    text = (gap.folder / "scenario.yaml").read_text()
    noisy = load_scenario("paper-obstacles-noisy").sensing
    assert f"neighbour_loss: {noisy.neighbour_loss}" in text
    assert "position_sigma_m: 1.0" in text
    # the report section and its JSON
    sec = al.allocation_section(study, tmp_path)
    assert sec.anchor == "allocation" and len(sec.tables) == 3
    assert all(len(t.rows) == 3 * 4 for t in sec.tables)
    assert {r[0] for t in sec.tables for r in t.rows} == {"0 ms", "100 ms",
                                                          "100 ms + extrapolate"}  # fmt: skip
    assert any("undefined" in p or "differs" in p or "holds" in p for p in sec.paragraphs)
    n_hit = sum(c.status_counts[m].get("collision", 0) for c in study.cells for m in c.stats)
    (line,) = [p for p in sec.paragraphs if p.startswith("**Collisions**")]
    assert ("none in any cell" in line) == (n_hit == 0)
    (line,) = [p for p in sec.paragraphs if p.startswith("**Latency compensation**")]
    for s in al.study_scenarios():  # converged trials per condition, from the cells
        want = ", ".join(
            f"{c.stats['hungarian-dp']['t_conv_s']['n']} / "
            f"{c.stats['consistent-dp']['t_conv_s']['n']} of 2 at {c.condition}"
            for c in study.cells
            if c.scene == s.label
        )
        assert f"{s.label}: {want}" in line
    doc = json.loads(json.dumps(study.to_dict()))
    assert [(c["condition"], c["compensation"]) for c in doc["cells"][:3]] == [
        ("0 ms", "none"), ("100 ms", "none"), ("100 ms + extrapolate", "extrapolate")]  # fmt: skip
    assert doc["goal"] is doc["goal_compensated"] is doc["goal_latency_0"] is None


def test_reproduce_refuses_bad_allocation_options(tmp_path):
    with pytest.raises(ReproduceError, match="--allocation-trials needs --allocation-study"):
        reproduce(tmp_path / "a", allocation_trials=3, progress=False)
    with pytest.raises(ReproduceError, match="--allocation-trials must be an integer >= 1"):
        reproduce(tmp_path / "b", allocation_study=True, allocation_trials=0, progress=False)
    with pytest.raises(ReproduceError, match="give every scene"):
        reproduce(tmp_path / "c", allocation_study=True, allocation_trials={"x": 1},
                  progress=False)  # fmt: skip
    assert not any((tmp_path / d).exists() for d in "abc")


@pytest.mark.parametrize(
    "args, message",
    [
        (["--allocation-trials", "3"], "error: --allocation-trials needs --allocation-study"),
        (["--allocation-study", "--allocation-trials", "0"],
         "error: --allocation-trials must be an integer >= 1, got 0 (paper-obstacles-noisy)"),
    ],
)  # fmt: skip
def test_cli_bad_allocation_options_one_line_exit_2(tmp_path, args, message):
    from typer.testing import CliRunner

    from dpafsa.cli import app

    res = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path / "r"), *args])
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [message]


@pytest.mark.slow
def test_reproduce_quick_with_the_allocation_study_writes_its_section(tmp_path):
    res = reproduce(tmp_path / "r", quick=True, trials=1, workers=1, progress=False,
                    allocation_study=True, allocation_trials=1)  # fmt: skip
    md = res.md_path.read_text()
    assert "## Where allocation matters (not in the paper)" in md
    assert "### gap-column (1 paired trials per cell)" in md
    doc = json.loads((res.out / "reproduce.json").read_text())
    cells = doc["allocation_study"]["cells"]
    # quick grid: sigma 0, 1 m x latency 0, 100 ms, 100 ms + extrapolate
    assert len(cells) == 3 * 2 * 3
    assert sum(c["compensation"] == "extrapolate" for c in cells) == 3 * 2
    assert "| 100 ms + extrapolate | 1 | consistent-dp |" in md
    for key in al.STUDY_METRICS:
        assert (res.out / "allocation" / "figures" / f"{key}_vs_noise.png").is_file()
    assert f"({key}_vs_noise.png)" in md or "vs_noise.png" in md
