"""Reproduce's "Guaranteed separation" section (``--safety-study``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dpafsa.experiments.executors import SerialExecutor
from dpafsa.experiments.montecarlo import run_experiments
from dpafsa.experiments.reproduce import ReproduceError, reproduce
from dpafsa.experiments.reproduce import safety as sf
from dpafsa.experiments.reproduce.plan import QUICK_OVERRIDES


def _trial_files(folder, method):
    return [json.loads(p.read_text()) for p in sorted((folder / "trials" / method).glob("*.json"))]


def test_the_section_runs_end_to_end_and_its_numbers_come_from_the_trial_files(tmp_path):
    out = tmp_path / "safety"
    plan = sf.prepare_safety_study(out, scenes=2, seed=0, overrides=QUICK_OVERRIDES[sf.SCENARIO])
    assert [p[sf.FILTER_KEY] for p in plan.points] == list(sf.FILTERS)
    assert run_experiments(plan.experiments, SerialExecutor()) == 2 * 3 * 2
    study = sf.finish_safety_study(plan, out, figures=True, point_figures=False)
    assert (out / "sweep.csv").is_file()
    assert study.figure.stat().st_size > 1000
    assert [(r.method, r.filter) for r in study.rows] == [
        (m, f) for m in sf.SAFETY_METHODS for f in sf.FILTERS
    ]
    # differential oracle: every statistic recomputed from the trial files
    for e, point in zip(plan.experiments, plan.points, strict=True):
        for m in sf.SAFETY_METHODS:
            recs = _trial_files(e.out, m)
            assert len(recs) == 2
            r = study.row(m, point[sf.FILTER_KEY])
            mets = [x["metrics"] for x in recs]
            d = np.array([x["d_min_m"] for x in mets])
            assert r.collisions == sum(x["collisions"] > 0 for x in mets)
            assert r.violations == sum(
                x["d_min_violations_uav"] > 0 or x["d_min_violations_obs"] > 0 for x in mets
            )
            assert r.d_min_quantiles() == pytest.approx(
                (d.min(), np.percentile(d, 1), np.median(d))
            )
            assert r.not_converged == sum(x["t_conv_s"] is None for x in mets)
            if point[sf.FILTER_KEY] == sf.FILTER_OFF:
                assert r.fallbacks is None
                assert all(not x.get("safety_filter") for x in recs)
            else:
                assert r.fallbacks == sum(x["safety_filter"]["fallbacks"] for x in recs)
    # paired ratios, brute force over the scene pairs
    on_folder, off_folder = (
        plan.experiments[plan.points.index({sf.FILTER_KEY: f})].out
        for f in (sf.FILTER_ON, sf.FILTER_OFF)
    )
    for c in study.costs:
        on, off = _trial_files(on_folder, c.method), _trial_files(off_folder, c.method)
        rt = [
            a["metrics"]["t_conv_s"] / b["metrics"]["t_conv_s"]
            for a, b in zip(on, off, strict=True)
            if a["metrics"]["t_conv_s"] is not None and b["metrics"]["t_conv_s"] is not None
        ]
        assert c.n == len(rt)
        assert c.t_conv_median == (pytest.approx(np.median(rt)) if rt else None)
    # the section, its goal sentence and its JSON
    sec = sf.safety_section(study, tmp_path)
    assert sec.title == "Guaranteed separation (not in the paper)" and sec.anchor == "safety"
    (table,) = sec.tables
    assert len(table.rows) == 3 * 2
    want = all(
        r.collisions == 0 and r.violations == 0 for r in study.rows if r.filter == sf.FILTER_ON
    )
    assert study.goal_met == want
    assert any(p.startswith("**The goal holds**" if want else "**The goal does not hold**")
               for p in sec.paragraphs)  # fmt: skip
    doc = json.loads(json.dumps(study.to_dict()))
    assert doc["goal_met"] == want and len(doc["cells"]) == 6


def test_goal_sentence_names_the_failing_cells():
    def row(method, filt, coll, viol):
        return sf.Row(method, filt, 2, coll, viol, (1.5, 2.0), (None, 10.0), (None, 0.1),
                      None, None, 1.0)  # fmt: skip

    rows = [row(m, f, 0, 0) for m in sf.SAFETY_METHODS for f in sf.FILTERS]
    study = sf.SafetyStudy(sf.Path("x"), 2, rows, [])
    assert study.goal_met and "holds" in sf.goal_sentence(study)
    rows[3] = row("hungarian-dp", sf.FILTER_ON, 1, 2)
    study = sf.SafetyStudy(sf.Path("x"), 2, rows, [])
    assert not study.goal_met
    assert "hungarian-dp 1 scenes with a collision, 2 with a d_min" in sf.goal_sentence(study)


def test_reproduce_refuses_bad_safety_options(tmp_path):
    with pytest.raises(ReproduceError, match="--safety-scenes needs --safety-study"):
        reproduce(tmp_path / "a", safety_scenes=3, progress=False)
    with pytest.raises(ReproduceError, match="--safety-scenes must be an integer >= 1"):
        reproduce(tmp_path / "b", safety_study=True, safety_scenes=0, progress=False)
    assert not any((tmp_path / d).exists() for d in "ab")


@pytest.mark.parametrize(
    "args, message",
    [
        (["--safety-scenes", "3"], "error: --safety-scenes needs --safety-study"),
        (["--safety-study", "--safety-scenes", "-1"],
         "error: --safety-scenes must be an integer >= 1, got -1"),
    ],
)  # fmt: skip
def test_cli_bad_safety_options_one_line_exit_2(tmp_path, args, message):
    from typer.testing import CliRunner

    from dpafsa.cli import app

    res = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path / "r"), *args])
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [message]


@pytest.mark.slow  # ~10 s: the whole quick reproduce (the section itself is tested above)
def test_reproduce_quick_with_the_safety_study_writes_its_section(tmp_path):
    res = reproduce(tmp_path / "r", quick=True, trials=1, workers=1, progress=False,
                    safety_study=True, safety_scenes=2)  # fmt: skip
    md = res.md_path.read_text()
    assert "## Guaranteed separation (not in the paper)" in md
    assert "--safety-study --safety-scenes 2" in md
    doc = json.loads((res.out / "reproduce.json").read_text())
    assert len(doc["safety_study"]["cells"]) == 6
    assert (res.out / "safety" / "figures" / "d_min_distribution.png").is_file()


def test_paired_cost_is_scene_by_scene_over_the_scenes_where_both_converge():
    def row(filt, t_conv, f_rmse):
        n = len(t_conv)
        return sf.Row("static", filt, n, 0, 0, (2.0,) * n, t_conv, f_rmse, None, None, 1.0)

    on = row(sf.FILTER_ON, (90.0, None, 60.0, 50.0), (0.2, None, 0.3, 0.1))
    off = row(sf.FILTER_OFF, (45.0, 80.0, 60.0, None), (0.1, 0.4, 0.6, 0.2))
    c = sf.paired_cost(on, off)
    # scenes 0 and 2 converge in both runs: ratios 2 and 1 (T_Conv), 2 and 0.5 (F_RMSE)
    assert c.n == 2
    assert (c.t_conv_median, c.t_conv_mean) == pytest.approx((1.5, 1.5))
    assert (c.f_rmse_median, c.f_rmse_mean) == pytest.approx((1.25, 1.25))
    assert on.not_converged == 1 and on.t_conv_median_s() == pytest.approx(60.0)
    none = sf.paired_cost(row(sf.FILTER_ON, (None,), (None,)), row(sf.FILTER_OFF, (1.0,), (1.0,)))
    assert none.n == 0 and none.t_conv_median is None
