"""The readings study (``dpafsa reproduce --readings-study``): targets, claims, end to end."""

import csv
import json

import numpy as np
import pytest

from dpafsa.experiments.montecarlo import resolve_scenario
from dpafsa.experiments.readings import (
    OPEN,
    READINGS,
    SPACE,
    TOLERANCE,
    check_readings,
    claims_at,
    fit_targets,
    study_space,
)
from dpafsa.experiments.reproduce import reproduce
from dpafsa.experiments.reproduce.claims import load_paper_results
from dpafsa.experiments.reproduce.plan import ReproduceError
from dpafsa.experiments.stats import paired_comparison

PAPER = load_paper_results()


def test_fit_targets_are_the_papers_published_numbers():
    t = fit_targets(PAPER, "dpaf-sa", "hungarian-dp").targets
    assert len(t) == 8
    table5 = PAPER["monte_carlo"]["table5"]
    for method, weight, group in (("dpaf-sa", 1.0, t[:4]), ("hungarian-dp", 0.0, t[4:])):
        assert all(x.method == method and x.weight == weight for x in group)
        assert group[0].scenario == OPEN and group[0].metric == "t_conv_s"
        assert group[0].value == PAPER["obstacle_free"]["t_conv_s"][method]
        for x, metric in zip(group[1:], ("f_rmse_m", "d_min_m", "t_conv_s"), strict=True):
            assert x.scenario is None and x.metric == metric
            assert x.value == table5[method][metric]["mean"]
        for x in group:
            assert x.tolerance == pytest.approx(TOLERANCE * x.value)
    rev = fit_targets(PAPER, "hungarian-dp", None).targets
    assert [x.method for x in rev] == ["hungarian-dp"] * 4 and all(x.weight == 1 for x in rev)


@pytest.mark.parametrize("name", list(READINGS))
def test_every_reading_is_a_valid_scenario_at_both_ends_of_its_space(name):
    """A typo in a reading's overrides or searched paths fails here, not in a 2-hour study."""
    r = READINGS[name]
    space = study_space(r)
    assert [p.path for p in space.parameters[: len(SPACE)]] == [p.path for p in SPACE]
    for scenario in (r.obstacles, OPEN):
        for end in ("low", "high"):
            sets = [f"{p.path}={getattr(p, end)!r}" for p in space.parameters]
            cfg, _ = resolve_scenario(scenario, overrides=[*r.overrides, *sets])
            for ov in r.overrides:
                key, value = ov.split("=")
                section, leaf = key.split(".")
                got = getattr(getattr(cfg, section), leaf)
                assert str(getattr(got, "value", got)).lower() == value.lower()


def test_unknown_reading_is_one_line():
    with pytest.raises(ValueError, match=r"--readings: unknown reading 'nope'; allowed: as-built"):
        check_readings("as-built,nope")
    assert check_readings(None) == tuple(READINGS)
    assert check_readings("short-course, as-built,as-built") == ("short-course", "as-built")


def _summary(rows: dict[str, tuple[list, list]]) -> dict:
    return {
        "paired": [
            {"metric": m, "method_a": "dpaf-sa", "method_b": "hungarian-dp",
             **paired_comparison(a, b)}
            for m, (a, b) in rows.items()
        ]
    }  # fmt: skip


def test_claims_at_a_configuration_follow_the_paired_tests():
    """Oracle: hand-made trials whose paired differences are known.

    F_RMSE: DPAF-SA 40 % lower in every trial (reproduces); D_Min identical (does not:
    no difference); obstacle-free T_Conv: DPAF-SA faster by 20 % in every trial, which the
    convergence claim counts as a positive reduction (HD - DPAF-SA) / HD (reproduces).
    """
    rng = np.random.default_rng(0)
    hd_f = list(1.5 + 0.1 * rng.standard_normal(10))
    hd_d = list(2.0 + 0.1 * rng.standard_normal(10))
    hd_t = list(22.0 + rng.standard_normal(10))
    obst = _summary({"f_rmse_m": ([0.6 * x for x in hd_f], hd_f), "d_min_m": (hd_d, hd_d)})
    open_ = _summary({"t_conv_s": ([0.8 * x for x in hd_t], hd_t)})
    claims = {c.id: c for c in claims_at(PAPER, obst, open_)}
    assert set(claims) == {"f_rmse", "d_min", "convergence"}
    assert claims["f_rmse"].verdict == "reproduces"
    assert claims["f_rmse"].ours_pct == pytest.approx(-40.0)
    assert claims["d_min"].verdict == "does not reproduce"
    assert claims["convergence"].verdict == "reproduces"
    assert claims["convergence"].ours_pct == pytest.approx(20.0)
    lo, hi = claims["convergence"].ci_pct
    assert 0 < lo < 20.0 < hi
    # the other way round: DPAF-SA slower -> the reduction is negative, opposite sign
    open_slow = _summary({"t_conv_s": ([1.2 * x for x in hd_t], hd_t)})
    slow = {c.id: c for c in claims_at(PAPER, obst, open_slow)}["convergence"]
    assert slow.verdict == "does not reproduce" and slow.ours_pct == pytest.approx(-20.0)


def test_readings_study_options_need_the_flag():
    with pytest.raises(ReproduceError, match="--readings-evals needs --readings-study"):
        reproduce("unused", quick=True, readings_evals=3, progress=False)
    with pytest.raises(ReproduceError, match="--readings: unknown reading"):
        reproduce("unused", quick=True, readings_study=True, readings="x", progress=False)
    with pytest.raises(ReproduceError, match="--readings-trials must be an integer >= 2"):
        reproduce("unused", quick=True, readings_study=True, readings_trials=1, progress=False)


def _trials(folder, method, metric):
    with open(folder / "trials.csv", encoding="utf-8", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["method"] == method]
    return [float(r[metric]) if r[metric] != "" else None for r in rows]


def test_quick_reproduce_with_the_readings_study_writes_its_section(tmp_path):
    out = tmp_path / "r"
    res = reproduce(out, quick=True, trials=2, workers=1, progress=False, readings_study=True,
                    readings="all-pinned")  # fmt: skip
    md = res.md_path.read_text(encoding="utf-8")
    assert "## Which reading reproduces the paper" in md
    assert "These configurations were fitted to the paper's numbers." in md
    assert "Below the goal's budget" in md  # quick: 2 evaluations x 2 trials
    assert (out / "readings" / "landscape.png").stat().st_size > 0
    doc = json.loads((out / "reproduce.json").read_text())["readings_study"]
    assert [r["name"] for r in doc["readings"]] == ["all-pinned"]
    assert doc["evals"] == 2 and doc["trials"] == 2
    for r in doc["readings"]:
        folder = out / "readings" / r["name"]
        best = json.loads((folder / "search" / "best.json").read_text())
        assert best["n_evals"] == 2 and r["fit_dpaf_sa"]["distance"] == best["distance"]
        # the reverse fit: the same evaluations, ranked on Hungarian-DP's targets alone
        text = (folder / "search" / "evaluations.csv").read_text(encoding="utf-8")
        rows = list(csv.DictReader(text.splitlines()))
        assert r["fit_hungarian_dp"]["eval"] in {int(x["eval"]) for x in rows}
        assert r["fit_hungarian_dp"]["n_evals"] == 2
        assert set(r["fit_hungarian_dp"]["targets"]) == {
            k for k in r["fit_dpaf_sa"]["targets"] if "hungarian-dp" in k
        }
        # the claims at the fit recomputed from the at-fit trial files (oracle: the stats)
        at = folder / "at-fit" / "paper-obstacles"
        f = paired_comparison(_trials(at, "dpaf-sa", "f_rmse_m"),
                              _trials(at, "hungarian-dp", "f_rmse_m"))  # fmt: skip
        claim = next(c for c in r["claims_at_fit"] if c["id"] == "f_rmse")
        assert claim["ours_pct"] == f["rel_diff_pct"]
        assert (folder / "at-fit" / "paper-open-milp" / "trials.csv").exists()
    assert "| all-pinned |" in md and "**all-pinned**" in md


@pytest.mark.slow  # ~60 s: four quick calibrations twice (opt-in: -m slow)
def test_readings_side_by_side_equal_readings_one_after_another(tmp_path):
    """Determinism: two local workers (one reading each) give the serial run's files."""
    from dpafsa.experiments.executors import ProcessExecutor, SerialExecutor
    from dpafsa.experiments.reproduce.readings import run_readings

    names = ("as-built", "literal-eq8")
    docs = {}
    for label, ex in (("serial", SerialExecutor()), ("pool", ProcessExecutor(2))):
        with ex:
            outcomes, _, _ = run_readings(tmp_path / label, names, evals=2, trials=2, seed=1,
                                          quick=True, executor=ex, log=lambda _: None)  # fmt: skip
        docs[label] = [o.to_dict() for o in outcomes]
        for n in names:
            docs[label].append(
                (tmp_path / label / "readings" / n / "search" / "evaluations.csv").read_text()
            )
    assert docs["serial"] == docs["pool"]


def test_the_settling_reading_fits_and_checks_the_settling_time():
    """``settling-time``: the paper's T_Conv values go to t_settle_s, everywhere."""
    r = READINGS["settling-time"]
    assert r.time_metric == "t_settle_s"
    t = fit_targets(PAPER, "dpaf-sa", None, r.time_metric).targets
    assert [x.metric for x in t] == ["t_settle_s", "f_rmse_m", "d_min_m", "t_settle_s"]
    assert [x.value for x in t] == [
        PAPER["obstacle_free"]["t_conv_s"]["dpaf-sa"],
        *(PAPER["monte_carlo"]["table5"]["dpaf-sa"][k]["mean"]
          for k in ("f_rmse_m", "d_min_m", "t_conv_s")),
    ]  # fmt: skip
    hd = [20.0 + 0.5 * k for k in range(8)]
    fast = _summary({"t_conv_s": (hd, hd), "t_settle_s": ([0.5 * x for x in hd], hd)})
    obst = _summary({"f_rmse_m": (hd, hd), "d_min_m": (hd, hd)})
    conv = {c.id: c for c in claims_at(PAPER, obst, fast, r.time_metric)}["convergence"]
    assert conv.verdict == "reproduces" and conv.ours_pct == pytest.approx(50.0)
    first = {c.id: c for c in claims_at(PAPER, obst, fast)}["convergence"]
    assert first.verdict == "does not reproduce"  # identical first-entry times


def test_a_claim_reproduces_in_size_only_when_the_papers_percentage_is_in_our_interval():
    from dpafsa.experiments.readings import size_reproduces

    rng = np.random.default_rng(1)
    hd = list(1.5 + 0.05 * rng.standard_normal(12))
    d = list(2.0 + 0.05 * rng.standard_normal(12))
    for factor, sign, size in ((0.54, True, True), (0.95, True, False), (1.3, False, False)):
        obst = _summary({"f_rmse_m": ([factor * x for x in hd], hd), "d_min_m": (d, d)})
        c = {c.id: c for c in claims_at(PAPER, obst, obst)}["f_rmse"]
        assert (c.verdict == "reproduces") is sign
        assert size_reproduces(c) is size, (factor, c.ci_pct)
