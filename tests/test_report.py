"""Report, replay and claim logic of ``dpafsa reproduce`` (Chromium: see test_browser.py)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from dpafsa.experiments import reproduce as rp
from dpafsa.experiments.reproduce.context import ReportContext
from dpafsa.experiments.stats import paired_comparison
from dpafsa.fields import ObstacleSet
from dpafsa.types import Trajectory
from dpafsa.viz import replay, report

SLOTS = np.array(
    [
        [0, 30, 0],
        [30, 30, 0],
        [30, 0, 0],
        [30, -30, 0],
        [0, -30, 0],
        [-30, -30, 0],
        [-30, 0, 0],
        [-30, 30, 0],
    ],
    dtype=float,
)


def fake_trajectory(n_t: int = 120, *, lose: int | None = None) -> Trajectory:
    """Eight UAVs flying exponentially into the paper square behind a (3, 3, 0) m/s leader."""
    t = np.arange(n_t) * 0.25
    leader = np.column_stack([3 * t, 3 * t, np.full(n_t, 40.0)])
    rng = np.random.default_rng(1)
    p0 = np.column_stack([rng.uniform(-60, 60, (8, 2)), rng.uniform(10, 70, 8)])
    w = 1.0 - np.exp(-t / 6.0)
    target = leader[:, None, :] + SLOTS[None]
    p = p0[None] * (1 - w[:, None, None]) + target * w[:, None, None]
    alive = np.ones((n_t, 8), dtype=bool)
    slot_of = np.tile(np.arange(8), (n_t, 1))
    if lose is not None:
        alive[n_t // 2 :, lose] = False
        slot_of[n_t // 2 :, lose] = -1
    return Trajectory(
        t=t, p=p, v=np.zeros_like(p), u=np.zeros_like(p), leader_p=leader,
        leader_v=np.tile([3.0, 3.0, 0.0], (n_t, 1)), slot_of=slot_of, slots=SLOTS, alive=alive,
    )  # fmt: skip


OBSTACLES = ObstacleSet.from_lists(
    spheres=[((60.0, 60.0, 40.0), 8.0)],
    cylinders=[((120.0, 100.0), 6.0, 0.0, 80.0)],
    boxes=[((180.0, 150.0, 20.0), (200.0, 170.0, 60.0))],
)


# ----------------------------------------------------------------------------- replay
def test_replay_has_frames_slider_buttons_and_obstacles():
    traj = fake_trajectory(400)
    fig = replay.replay_figure(traj, OBSTACLES, title="t", max_frames=50)
    assert len(fig.frames) == 50
    assert all(tuple(f.traces) == replay.ANIMATED_TRACES for f in fig.frames)
    slider = fig.layout.sliders[0]
    assert len(slider.steps) == len(fig.frames)
    assert list(slider.steps[0].args[0]) == [fig.frames[0].name]
    assert slider.steps[-1].label == f"{traj.t[-1]:.1f}"  # last sample is always a frame
    labels = [b.label for b in fig.layout.updatemenus[0].buttons]
    assert any("play" in s for s in labels) and any("pause" in s for s in labels)
    meshes = {d.name: d for d in fig.data if d.type == "mesh3d"}
    assert set(meshes) == {"spheres (1)", "cylinders (1)", "boxes (1)"}
    # Frame 0 shows the starts; the last frame the final positions.
    uav0, uav_last = fig.frames[0].data[1], fig.frames[-1].data[1]
    np.testing.assert_allclose(np.asarray(uav0.x), traj.p[0, :, 0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(uav_last.z), traj.p[-1, :, 2], rtol=1e-6)


def test_replay_short_trajectory_uses_every_sample_and_no_obstacles():
    traj = fake_trajectory(30)
    fig = replay.replay_figure(traj, None, max_frames=150)
    assert len(fig.frames) == 30
    assert not [d for d in fig.data if d.type == "mesh3d"]
    with pytest.raises(ValueError, match="max_frames"):
        replay.replay_figure(traj, None, max_frames=1)


def test_replay_hides_lost_vehicles():
    traj = fake_trajectory(40, lose=2)
    fig = replay.replay_figure(traj, None)
    last = fig.frames[-1].data[1]
    assert np.isnan(np.asarray(last.x)[2]) and np.isfinite(np.asarray(last.x)[3])
    assert "lost" in last.text[2]


def test_obstacle_meshes_match_the_geometry():
    sphere, cyl, box = replay.obstacle_traces(OBSTACLES)
    xyz = np.column_stack([sphere.x, sphere.y, sphere.z]).astype(float)
    np.testing.assert_allclose(np.linalg.norm(xyz - [60, 60, 40], axis=1), 8.0, rtol=1e-5)
    xyz = np.column_stack([cyl.x, cyl.y, cyl.z]).astype(float)
    r = np.hypot(xyz[:, 0] - 120, xyz[:, 1] - 100)
    assert np.all((np.isclose(r, 6.0, rtol=1e-5)) | (r < 1e-4))
    assert set(np.round(xyz[:, 2], 4)) == {0.0, 80.0}
    corners = {tuple(c) for c in np.column_stack([box.x, box.y, box.z]).astype(float)}
    assert corners == {(x, y, z) for x in (180, 200) for y in (150, 170) for z in (20, 60)}
    assert len(box.i) == 12  # two triangles per face
    for mesh in (sphere, cyl, box):
        assert max(max(mesh.i), max(mesh.j), max(mesh.k)) < len(mesh.x)


def test_write_replay_html_is_offline(tmp_path):
    path = replay.write_replay_html(tmp_path / "r.html", fake_trajectory(20), OBSTACLES)
    text = path.read_text()
    assert not re.search(r"<script[^>]+src=", text)


# ----------------------------------------------------------------------------- claims
PAPER = rp.load_paper_results()


def test_paper_data_headline_percentages_follow_from_its_own_means():
    text = PAPER["monte_carlo"]["text_means"]
    claims = {c["id"]: c for c in PAPER["claims"]}
    for cid, key in (("f_rmse", "f_rmse_m"), ("d_min", "d_min_m")):
        a, b = text["dpaf-sa"][key], text["hungarian-dp"][key]
        assert 100 * (a - b) / b == pytest.approx(claims[cid]["paper_pct"], abs=0.05)
    t = PAPER["obstacle_free"]["t_conv_s"]
    red = 100 * (t["hungarian-dp"] - t["dpaf-sa"]) / t["hungarian-dp"]
    assert red == pytest.approx(claims["convergence"]["paper_pct"], abs=0.2)
    assert {c["paper_pct"] for c in PAPER["claims"] if c.get("headline", True)} == {
        -46.1, 39.6, 24.5,
    }  # fmt: skip


def _paired(a, b):
    return {key: paired_comparison(a[key], b[key]) for key in a}


def _mc_values(seed: int = 0):
    rng = np.random.default_rng(seed)
    good = {
        "f_rmse_m": list(0.8 + 0.05 * rng.standard_normal(12)),
        "d_min_m": list(3.1 + 0.1 * rng.standard_normal(12)),
        "t_conv_s": list(39.7 + 0.3 * rng.standard_normal(12)),
    }
    bad = {
        "f_rmse_m": list(1.5 + 0.05 * rng.standard_normal(12)),
        "d_min_m": list(2.2 + 0.1 * rng.standard_normal(12)),
        "t_conv_s": list(37.8 + 0.3 * rng.standard_normal(12)),
    }
    return good, bad


def _by_id(claims):
    return {c.id: c for c in claims}


def test_claim_verdicts_are_computed_and_flip_when_the_methods_swap():
    ours, theirs = _mc_values()
    fast = {"dpaf-sa": 17.0, "hungarian-dp": 22.5, "milp": None, "static": 40.0}
    got = _by_id(
        rp.evaluate_claims(
            PAPER, mc_paired=_paired(ours, theirs), open_t_conv=fast, open_t_end_s=60.0
        )
    )
    assert {c.verdict for c in got.values()} == {"reproduces"}
    assert got["f_rmse"].ours_pct == pytest.approx(
        100
        * (np.mean(ours["f_rmse_m"]) - np.mean(theirs["f_rmse_m"]))
        / np.mean(theirs["f_rmse_m"])
    )
    lo, hi = got["d_min"].ci_pct
    assert lo < got["d_min"].ours_pct < hi
    assert got["convergence"].ours_pct == pytest.approx(100 * 5.5 / 22.5)
    assert got["f_rmse"].p_value < 0.05 and got["f_rmse"].n == 12

    swapped = {"dpaf-sa": 22.5, "hungarian-dp": 17.0}
    flipped = _by_id(
        rp.evaluate_claims(
            PAPER, mc_paired=_paired(theirs, ours), open_t_conv=swapped, open_t_end_s=60.0
        )
    )
    assert {c.verdict for c in flipped.values()} == {"does not reproduce"}
    assert flipped["f_rmse"].ours_pct > 0 and flipped["d_min"].ours_pct < 0


def test_same_sign_without_significance_does_not_reproduce():
    rng = np.random.default_rng(3)
    a = {"f_rmse_m": list(1.0 + rng.standard_normal(6))}
    b = {"f_rmse_m": [x + 0.01 * (1 if k % 2 else -0.5) for k, x in enumerate(a["f_rmse_m"])]}
    paired = _paired(a, b)
    c = _by_id(rp.evaluate_claims(PAPER, mc_paired=paired, open_t_conv={}, open_t_end_s=1.0))
    if paired["f_rmse_m"]["rel_diff_pct"] < 0:
        assert c["f_rmse"].p_value >= 0.05
        assert c["f_rmse"].verdict == "does not reproduce"
        assert "not significant" in c["f_rmse"].reason
    else:
        assert c["f_rmse"].verdict == "does not reproduce"


def test_undefined_numbers_are_inconclusive_and_non_convergence_is_handled():
    none = {"f_rmse_m": [None] * 5, "d_min_m": [1.0] * 5, "t_conv_s": [None] * 5}
    c = _by_id(
        rp.evaluate_claims(PAPER, mc_paired=_paired(none, none), open_t_conv={}, open_t_end_s=60.0)
    )
    assert c["f_rmse"].verdict == "inconclusive"
    assert c["d_min"].verdict == "does not reproduce"  # zero difference: no sign
    assert c["convergence"].verdict == "inconclusive"
    hd_never = {"dpaf-sa": 20.0, "hungarian-dp": None}
    c = _by_id(rp.evaluate_claims(PAPER, mc_paired={}, open_t_conv=hd_never, open_t_end_s=60.0))
    assert c["convergence"].verdict == "reproduces"
    assert c["convergence"].ours_pct == pytest.approx(100 * 40 / 60)
    assert "lower bound" in c["convergence"].reason
    ours_never = {"dpaf-sa": None, "hungarian-dp": 20.0}
    c = _by_id(rp.evaluate_claims(PAPER, mc_paired={}, open_t_conv=ours_never, open_t_end_s=60.0))
    assert c["convergence"].verdict == "does not reproduce"


# ----------------------------------------------------------------------------- open defaults
def test_scan_yaml_comments():
    text = (
        "# top: file header\n\n"
        "# control: gains are not in the paper.\n\n"
        "sim:\n"
        "  dt_s: 0.02   # not in the paper; our default: 50 Hz\n"
        "  # block comment\n"
        "  # over two lines\n"
        "  t_end_s: 60\n"
        "safety:\n"
        "  d_min_m: 1.0  # paper, Table 2\n"
    )
    notes, sections = rp.scan_yaml_comments(text)
    assert notes["sim.dt_s"] == "not in the paper; our default: 50 Hz"
    assert notes["sim.t_end_s"] == "block comment over two lines"
    assert notes["safety.d_min_m"] == "paper, Table 2"
    assert sections == {
        "top": "top: file header",
        "control": "control: gains are not in the paper.",
    }


def test_open_defaults_of_the_builtin_scenarios():
    from dpafsa.scenario import load_scenario, scenario_text

    cfg = load_scenario("paper-open", overrides=["sim.t_end_s=5"])
    file_cfg = load_scenario("paper-open")
    got = {
        d.key: d
        for d in rp.open_defaults(
            cfg, scenario_text("paper-open"), other_texts=[scenario_text("paper-obstacles")],
            file_cfg=file_cfg,
        )
    }  # fmt: skip
    for key in ("sim.dt_s", "leader.start_m", "vehicles.v_max_mps", "metrics.eps_m",
                "control.k_u1", "allocation.sa.t_min"):  # fmt: skip
        assert key in got, key
    assert got["sim.dt_s"].value == cfg.sim.dt_s
    assert "not in the paper" in got["sim.dt_s"].note
    assert got["control.k_u1"].value == cfg.control.k_u1
    assert got["sim.t_end_s"].overridden and got["sim.t_end_s"].file_value == file_cfg.sim.t_end_s
    assert not got["sim.dt_s"].overridden
    for paper_key in ("safety.d_min_m", "vehicles.radius_m", "allocation.sa.t_initial",
                      "leader.velocity_mps", "vehicles.initial_positions_m"):  # fmt: skip
        assert paper_key not in got, paper_key
    # a disabled random obstacle field (count 0) is not a default in force ...
    obs = scenario_text("paper-obstacles")
    keys = {d.key for d in rp.open_defaults(load_scenario("paper-obstacles"), obs)}
    assert not any(k.startswith("obstacles.random.") for k in keys)
    # ... an enabled one is listed
    on = load_scenario("paper-obstacles", overrides=["obstacles.random.count=3"])
    keys = {d.key for d in rp.open_defaults(on, obs)}
    assert "obstacles.random.count" in keys and "obstacles.random.clearance_m" in keys


# ----------------------------------------------------------------------------- report files
def _png(tmp_path: Path) -> Path:
    from dpafsa.viz.figures import plot_error_overlay

    t = np.linspace(0, 10, 50)
    return plot_error_overlay({"a": (t, np.exp(-t))}, tmp_path / "figs" / "e.png", eps_m=0.1)


def _report_data(tmp_path: Path, claims) -> report.ReportData:
    png = _png(tmp_path)
    sec = report.Section(
        title="Claims",
        paragraphs=("Some `code` and **bold** <b>escaped</b>.",),
        tables=(rp.claims_table(claims),),
        figures=(report.FigureGrid((report.FigureRef(png, "an E(t) curve"),), columns=1),),
        replays=(
            report.Replay("fake run", fake_trajectory(60), OBSTACLES, max_frames=20),
            report.Replay("fake run 2", fake_trajectory(30), None, max_frames=20),
        ),
        details=(report.Details("resolved scenario x yaml", "sim:\n  dt_s: 0.02\n"),),
    )
    return report.ReportData(title="T", sections=(sec,), meta=(("k", "v"),), summary=("s",))


def test_write_report_offline_html_and_markdown(tmp_path):
    ours, theirs = _mc_values()
    claims = rp.evaluate_claims(
        PAPER, mc_paired=_paired(ours, theirs), open_t_conv={"dpaf-sa": 17.0,
        "hungarian-dp": 22.5}, open_t_end_s=60.0,
    )  # fmt: skip
    out = tmp_path / "rep"
    html_path, md_path = report.write_report(out, _report_data(out, claims))
    html = html_path.read_text()
    # Offline: no remote scripts or styles, plotly.js inlined exactly once.
    assert not re.search(r"<script[^>]+src=", html)
    from plotly.offline import get_plotlyjs

    bundle = get_plotlyjs()
    assert html.count(bundle) == 1
    page = html.replace(bundle, "")
    assert not re.search(r"(src|href)=[\"']?(https?:)?//", page)
    assert html.count('class="replay"') == 2
    assert page.count("data:image/png;base64,") == 1
    assert "&lt;b&gt;escaped&lt;/b&gt;" in html and "<code>code</code>" in html
    assert "<details><summary>resolved scenario x yaml</summary>" in html
    # Verdict rows are coloured by the computed verdict.
    assert html.count('<tr class="ok">') == len(claims)
    md = md_path.read_text()
    assert "](figs/e.png)" in md and (out / "figs" / "e.png").is_file()
    assert str(tmp_path) not in md
    assert "| reproduces |" in md and "```yaml" in md
    assert "open `report.html`" in md
    assert oct(html_path.stat().st_mode & 0o777) == "0o644"


def test_report_verdict_flips_with_swapped_numbers(tmp_path):
    ours, theirs = _mc_values()
    claims = rp.evaluate_claims(
        PAPER, mc_paired=_paired(theirs, ours), open_t_conv={"dpaf-sa": 22.5,
        "hungarian-dp": 17.0}, open_t_end_s=60.0,
    )  # fmt: skip
    md = report.render_markdown(
        report.ReportData("T", (report.Section("c", tables=(rp.claims_table(claims),)),)), tmp_path
    )
    assert "| reproduces |" not in md
    assert md.count("| does not reproduce |") == len(claims)


# ----------------------------------------------------------------------------- reproduce
@pytest.fixture()
def quick_out(quick_reproduce):
    """reproduce(quick=True, trials=2, workers=1): the folder test_browser.py opens too."""
    return quick_reproduce


def test_quick_reproduce_writes_everything(quick_out):
    out, res = quick_out
    assert res.html_path == out / "report.html" and res.md_path.is_file()
    for scen, methods in ((rp.OPEN_SCENARIO, rp.OPEN_METHODS),
                          (rp.OBSTACLE_SCENARIO, rp.OBSTACLE_METHODS)):  # fmt: skip
        for m in methods:
            folder = out / "runs" / f"{scen}-{m}"
            assert (folder / "metrics.json").is_file() and (folder / "trajectory.npz").is_file()
    assert (out / "montecarlo" / "summary.json").is_file()
    for name in rp.TRAP_SCENARIOS:  # the trap compares (beyond the paper)
        summary = json.loads((out / "traps" / name / "summary.json").read_text())
        assert set(summary["per_method"]) == set(rp.TRAP_METHODS)
    assert (out / "reproduce.json").is_file()
    doc = json.loads((out / "reproduce.json").read_text())
    assert set(doc["traps"]) == set(rp.TRAP_SCENARIOS)
    # the optional studies run only when asked
    assert doc["allocation_study"] is None and doc["safety_study"] is None
    assert not (out / "allocation").exists() and not (out / "safety").exists()
    assert [c.id for c in res.claims] == [c["id"] for c in PAPER["claims"]]
    md = res.md_path.read_text()
    assert "QUICK MODE" in md and "Ambiguity of the +24.5 % convergence claim" in md
    assert "Where the escape matters (not in the paper)" in md and "| apf-cup | static |" in md
    assert "`sim.dt_s`" in md and "override for this run" in md
    for rel in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md):
        assert (out / rel).is_file(), rel
    html = res.html_path.read_text()
    assert html.count('class="replay"') == len(rp.OPEN_METHODS) + len(rp.OBSTACLE_METHODS)
    assert not re.search(r"<script[^>]+src=", html)


def _trial_values(folder, method, key):
    files = sorted((folder / "trials" / method).glob("trial-*.json"))
    return [json.loads(f.read_text())["metrics"][key] for f in files]


def test_quick_reproduce_reports_both_allocation_references(quick_out):
    """Section "Allocation reference: both readings": its numbers from the trial files."""
    from dpafsa.experiments.reproduce.centre import METRICS

    out, res = quick_out
    doc = json.loads((out / "reproduce.json").read_text())["allocation_reference"]
    assert doc["main_reading"] == "B"  # the paper files say centre: method
    obs = rp.OBSTACLE_SCENARIO
    assert doc["centres"]["A"][obs] == {"dpaf-sa": "centroid", "hungarian-dp": "centroid"}
    assert doc["centres"]["B"][obs] == {"dpaf-sa": "centroid", "hungarian-dp": "leader"}
    # only hungarian-dp under reading A ran again (Monte Carlo and the open single run)
    extra = out / "centre" / "A"
    assert [p.name for p in (extra / "montecarlo" / "trials").iterdir()] == ["hungarian-dp"]
    assert [p.name for p in (extra / "runs").iterdir()] == [f"{rp.OPEN_SCENARIO}-hungarian-dp"]
    assert not (out / "centre" / "B").exists()
    text = (extra / "montecarlo" / "scenario.yaml").read_text()
    assert "\n  centre: centroid\n" in text  # the allocation section of the resolved file
    main, alt = out / "montecarlo", extra / "montecarlo"
    for key in ("d_min_m", "switches"):  # defined in every (short) trial
        for reading, folder in (("A", alt), ("B", main)):
            want = np.mean(_trial_values(folder, "hungarian-dp", key))
            assert doc["means"][reading]["hungarian-dp"][key] == pytest.approx(want, rel=1e-12)
        want = np.mean(_trial_values(main, "dpaf-sa", key))
        assert doc["means"]["A"]["dpaf-sa"][key] == doc["means"]["B"]["dpaf-sa"][key]
        assert doc["means"]["A"]["dpaf-sa"][key] == pytest.approx(want, rel=1e-12)
    a = {k: _trial_values(alt, "hungarian-dp", k) for k in METRICS}
    b = {k: _trial_values(main, "hungarian-dp", k) for k in METRICS}
    differ = sum(any(a[k][i] != b[k][i] for k in METRICS) for i in range(2))
    assert doc["trials_differing"] == {"dpaf-sa": 0, "hungarian-dp": differ}
    open_b = json.loads((out / "runs" / f"{rp.OPEN_SCENARIO}-hungarian-dp" / "metrics.json")
                        .read_text())  # fmt: skip
    open_a = json.loads((extra / "runs" / f"{rp.OPEN_SCENARIO}-hungarian-dp" / "metrics.json")
                        .read_text())  # fmt: skip
    assert (open_a["allocation_centre"], open_b["allocation_centre"]) == ("centroid", "leader")
    assert doc["open_t_conv_s"]["A"]["hungarian-dp"] == open_a["metrics"]["t_conv_s"]
    assert [c["id"] for c in doc["claims"]["A"]] == [c["id"] for c in doc["claims"]["B"]]
    md = res.md_path.read_text()
    sec = md.split("## Allocation reference: both readings", 1)[1].split("\n## ", 1)[0]
    assert "verdict A" in sec and "verdict B" in sec and "The other sections use reading B" in sec
    if doc["identical"]:
        assert "**Nothing differs**" in sec
    else:
        assert f"hungarian-dp: {differ} of 2 trials" in sec


def test_reproduce_resumes_and_interrupted_run_leaves_no_report(quick_out, monkeypatch):
    out, _ = quick_out
    import dpafsa.experiments.montecarlo as mc
    from dpafsa.experiments.results_folder import ExperimentError

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(mc, "run_experiments", boom)
    with pytest.raises(KeyboardInterrupt):
        rp.reproduce(out, quick=True, workers=1, progress=False, trials=2)
    assert not (out / "report.html").exists() and not (out / "report.md").exists()
    monkeypatch.undo()
    lines = []
    res = rp.reproduce(out, quick=True, workers=1, progress=lines.append, trials=2)
    assert res.singles_reused == len(rp.OPEN_METHODS) + len(rp.OBSTACLE_METHODS)
    trap_trials = 2 * len(rp.TRAP_SCENARIOS) * len(rp.TRAP_METHODS)
    centre_trials = 2  # hungarian-dp on the centroid (reading A; centre.py)
    assert res.trials_ran == 0
    assert res.trials_reused == 2 * len(rp.MC_METHODS) + trap_trials + centre_trials
    assert res.html_path.is_file()
    assert any(line.startswith("reused ") for line in lines)
    # Another experiment in the same folder fails before anything runs or is deleted.
    before = res.html_path.stat().st_mtime_ns
    with pytest.raises(ExperimentError, match="or delete .*montecarlo to redo"):
        rp.reproduce(out, quick=True, workers=1, progress=False, trials=2, seed=1)
    assert res.html_path.stat().st_mtime_ns == before


def test_reproduce_refuses_a_foreign_folder_and_bad_options(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(rp.ReproduceError, match="not a dpafsa reproduce folder"):
        rp.reproduce(tmp_path, quick=True, progress=False)
    with pytest.raises(rp.ReproduceError, match="--trials"):
        rp.reproduce(tmp_path / "x", trials=0, progress=False)
    assert not (tmp_path / "x").exists()


def test_identical_outcomes_are_stated():
    zero = {"n": 5, "mean_diff": 0.0, "std_diff": 0.0, "method_a": "dpaf-sa",
            "method_b": "hungarian-dp"}  # fmt: skip
    differ = {**zero, "mean_diff": 0.1, "std_diff": 0.2}
    summary = {
        "paired": [{**zero, "metric": "f_rmse_m"}, {**differ, "metric": "d_min_m"}],
        "per_method": {m: {"stats": {"switches": {"mean": 0.0}}} for m in rp.MC_METHODS},
    }
    ctx = ReportContext(
        out=Path("."), paper=PAPER, trials=5, seed=0, quick=False, singles={},
        mc_summary=summary, mc_folder=Path("mc"), claims=[], overrides={}, timings={},
        executor_desc="",
    )  # fmt: skip
    (line,) = rp.identical_outcomes(ctx)
    assert "identical F_RMSE (m) in every paired trial" in line and "D_Min" not in line
    summary["paired"] = [{**differ, "metric": "f_rmse_m"}]
    assert rp.identical_outcomes(ctx) == []


def test_cli_reproduce(quick_out, tmp_path):
    from typer.testing import CliRunner

    from dpafsa.cli import app

    runner = CliRunner()
    (tmp_path / "f").write_text("x")
    res = runner.invoke(app, ["reproduce", "--out", str(tmp_path / "f"), "--quick"])
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [
        f"error: --out: {tmp_path / 'f'} is a file, not a folder"
    ]
    out, _ = quick_out
    res = runner.invoke(app, ["reproduce", "--out", str(out), "--quick", "--trials", "2",
                              "--workers", "1"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "does not reproduce" in res.output or "reproduces" in res.output
    assert "report:" in res.output and (out / "report.html").is_file()


def test_single_runs_are_reused_only_with_the_same_scenario_and_code(quick_out, monkeypatch):
    out, _ = quick_out
    folder = out / "runs" / f"{rp.OPEN_SCENARIO}-static"
    text = (folder / "scenario.yaml").read_text()
    assert rp.runs.reusable_run(folder, text) is not None
    assert rp.runs.reusable_run(folder, text + "# edited\n") is None
    monkeypatch.setattr(rp.runs, "code_fingerprint", lambda: {"sha256": "other code"})
    assert rp.runs.reusable_run(folder, text) is None
