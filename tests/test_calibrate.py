"""``dpafsa calibrate``: distance, oracle fit, resume, determinism across executors, bad files."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dpafsa.experiments.calibration.fit import UNDEFINED_PENALTY, TargetFit, distance
from dpafsa.experiments.calibration.search import run_calibration
from dpafsa.experiments.executors import ProcessExecutor
from dpafsa.experiments.montecarlo import run_compare
from dpafsa.experiments.results_folder import ExperimentError
from dpafsa.experiments.trials import TrialTask, deterministic_view, run_trial
from dpafsa.scenario import ScenarioError, load_scenario
from dpafsa.scenario.calibration import Target

SCENARIO = "paper-open"
SHORT = ["sim.t_end_s=40"]  # paper-open converges in ~30 s at these gains; trials take ~0.1 s
SPACE = """parameters:
  - {path: control.k_u1, low: 0.2, high: 3.0, scale: log}
"""
TARGETS = """targets:
  - {metric: t_conv_s, method: dpaf-sa, value: 30.0, tolerance: 1.0}
  - {metric: f_rmse_m, method: dpaf-sa, value: 0.3, tolerance: 0.1, weight: 0.5}
"""


def _write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture
def files(tmp_path):
    return _write(tmp_path, "space.yaml", SPACE), _write(tmp_path, "targets.yaml", TARGETS)


def _calibrate(out, files, **kw):
    space, targets = files
    kw.setdefault("evals", 5)
    kw.setdefault("trials", 2)
    return run_calibration(
        SCENARIO, space=space, targets=targets, out=out, overrides=SHORT, figures=False, **kw
    )


# ----------------------------------------------------------------------------- distance
def _t(value=10.0, tol=2.0, weight=1.0):
    return Target(metric="t_conv_s", method="dpaf-sa", value=value, tolerance=tol, weight=weight)


def test_distance_is_the_weighted_rms_of_z_with_a_stated_penalty():
    a = TargetFit(_t(10.0, 2.0, 1.0), 13.0, 0, 4)  # z = 1.5
    b = TargetFit(_t(1.0, 0.5, 3.0), 0.0, 0, 4)  # z = -2
    assert a.z == 1.5 and b.z == -2.0
    assert distance([a, b]) == pytest.approx(math.sqrt((1 * 2.25 + 3 * 4.0) / 4))
    assert distance([a]) == pytest.approx(1.5)
    # undefined in every trial: P tolerances off, never 0
    none = TargetFit(_t(), None, 4, 4)
    assert none.z is None and distance([none]) == UNDEFINED_PENALTY
    # one trial of four undefined: the penalty enters with weight 1/4
    part = TargetFit(_t(10.0, 2.0), 10.0, 1, 4)
    assert part.z == 0.0 and not part.within
    assert distance([part]) == pytest.approx(math.sqrt(0.25 * UNDEFINED_PENALTY**2))
    # a time metric censored at t_end: no extra penalty, the censored mean is the statistic
    cens = TargetFit(_t(10.0, 2.0), 16.0, 1, 4, censored_at_s=40.0)
    assert distance([cens]) == pytest.approx(3.0) and not cens.within
    # zero-weight targets do not count, but the total weight must be positive
    assert distance([a, TargetFit(_t(weight=0.0), None, 4, 4)]) == pytest.approx(1.5)
    with pytest.raises(ValueError, match="total weight"):
        distance([TargetFit(_t(weight=0.0), 1.0, 0, 4)])


# ----------------------------------------------------------------------------- oracle
def test_recovers_the_gain_that_produced_the_target(tmp_path):
    """Targets measured at k_u1 = 0.6 (same trials, same seed): the fit must find them again.

    T_Conv falls monotonically with k_u1 here (asserted over the evaluations;
    runs that do not converge are censored at t_end), so a configuration
    within tolerance of T_Conv(0.6) has k_u1 near 0.6.
    """
    k_true = 0.6
    ref = run_compare(
        SCENARIO,
        out=tmp_path / "ref",
        methods="dpaf-sa",
        trials=2,
        seed=0,
        overrides=[*SHORT, f"control.k_u1={k_true}"],
        figures=False,
    )
    t_ref = ref.summary["per_method"]["dpaf-sa"]["stats"]["t_conv_s"]["mean"]
    space = _write(tmp_path, "space.yaml", SPACE.replace("0.2", "0.3").replace("3.0", "1.5"))
    targets = _write(
        tmp_path,
        "targets.yaml",
        f"targets:\n  - {{metric: t_conv_s, method: dpaf-sa, value: {t_ref!r}, tolerance: 1.0}}\n",
    )
    res = _calibrate(tmp_path / "cal", (space, targets), evals=16, startup=4, seed=0)
    assert res.best.distance <= 1.0 and res.status == "within_tolerance"
    assert res.best.params["control.k_u1"] == pytest.approx(k_true, rel=0.15)
    by_k = sorted(res.evaluations, key=lambda e: e.params["control.k_u1"])
    t_by_k = [e.fits[0].measured for e in by_k]
    assert all(a >= b for a, b in zip(t_by_k, t_by_k[1:], strict=False))  # monotone
    rho = {(r["quantity"], r["parameter"]): r["spearman_rho"] for r in res.sensitivity}
    assert rho[("dpaf-sa:t_conv_s:mean", "control.k_u1")] < -0.95
    # the resolved best scenario runs as it is, carries the best gain and reproduces the
    # best evaluation's trial 0 bit for bit
    cfg = load_scenario(res.out / "best_scenario.yaml")
    assert cfg.control.k_u1 == res.best.params["control.k_u1"]
    text = (res.out / "best_scenario.yaml").read_text()
    rerun = run_trial(TrialTask(text, "dpaf-sa", 0, 0))
    stored = json.loads((res.best.folder / "trials" / "dpaf-sa" / "trial-0000.json").read_text())
    assert deterministic_view(rerun) == deterministic_view(stored)
    best = json.loads((res.out / "best.json").read_text())
    assert best["eval"] == res.best.number and best["status"] == "within_tolerance"
    assert best["targets"][0]["measured"] == pytest.approx(t_ref, abs=0.5)


# ----------------------------------------------------------------------------- resume
class _Interrupt:
    """A progress callback that interrupts the run once ``at`` trials are done."""

    def __init__(self, at: int) -> None:
        self.at = at

    def __call__(self, done: int, total: int) -> None:
        if done >= self.at:
            raise KeyboardInterrupt


def _mtimes(folder: Path) -> dict:
    return {p: p.stat().st_mtime_ns for p in sorted(folder.rglob("trial-*.json"))}


def test_resume_after_interruption_and_two_workers_are_bit_identical(tmp_path, files):
    ref = _calibrate(tmp_path / "ref", files, seed=3)
    ref_csv = (ref.out / "evaluations.csv").read_text()
    assert ref.ran == 5 and ref.reused == 0 and len(ref.evaluations) == 5

    # interrupt in the middle of evaluation 3 (1 method x 2 trials per evaluation), resume on
    # two worker processes: the same configurations and results as the uninterrupted run
    out = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        _calibrate(out, files, seed=3, progress=_Interrupt(3 * 2 + 1))
    assert not (out / "evaluations.csv").exists()
    assert len(list((out / "evals" / "0003" / "trials" / "dpaf-sa").glob("trial-*.json"))) == 1
    before = {p: t for p, t in _mtimes(out).items() if "0003" not in str(p)}
    with ProcessExecutor(2) as ex:
        res = _calibrate(out, files, seed=3, executor=ex)
    assert res.reused == 3 and res.ran == 2
    assert (out / "evaluations.csv").read_text() == ref_csv
    assert {p: t for p, t in _mtimes(out).items() if p in before} == before

    # more evaluations extend the study; the first five are kept, not re-run
    more = _calibrate(out, files, seed=3, evals=6)
    assert more.reused == 5 and more.ran == 1
    lines = (out / "evaluations.csv").read_text().splitlines()
    assert lines[:6] == ref_csv.splitlines() and len(lines) == 7
    for name in ("best.json", "sensitivity.csv", "sensitivity.json", "best_scenario.yaml"):
        assert (out / name).is_file()

    # a folder of another calibration is refused with one line
    other = _write(tmp_path, "other.yaml", TARGETS.replace("30.0", "25.0"))
    with pytest.raises(ExperimentError, match="targets differ"):
        _calibrate(out, (files[0], other), seed=3)
    with pytest.raises(ExperimentError, match="seed"):
        _calibrate(out, files, seed=4)


def test_landscape_figure(tmp_path, files):
    space, targets = files
    res = run_calibration(
        SCENARIO,
        space=space,
        targets=targets,
        out=tmp_path / "f",
        overrides=SHORT,
        evals=3,
        trials=1,
    )
    png = res.out / "figures" / "landscape.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ----------------------------------------------------------------------------- bad files
def _app():
    from dpafsa.cli import app

    return app


BAD_SPACE = {
    "unknown path": ("- {path: control.k_u9, low: 0.1, high: 1}", "parameters[0].path"),
    "low >= high": ("- {path: control.k_u1, low: 2, high: 1}", "parameters[0].high"),
    "log low <= 0": ("- {path: control.k_u1, low: 0, high: 1, scale: log}", "parameters[0].low"),
    "bad scale": ("- {path: control.k_u1, low: 0.1, high: 1, scale: ln}", "parameters[0].scale"),
    "int not integer": ("- {path: control.k_u1, low: 0.5, high: 2, int: true}", "low"),
    "run key": ("- {path: run.seed, low: 0, high: 9}", "set by calibrate"),
    "outside schema": ("- {path: control.k_u1, low: -1, high: 1}", "not valid in the scenario"),
    "repeated path": (
        "- {path: control.k_u1, low: 0.1, high: 1}\n  - {path: control.k_u1, low: 0.1, high: 1}",
        "more than once",
    ),
}
BAD_TARGETS = {
    "unknown metric": ("{metric: t_conv, method: dpaf-sa, value: 1, tolerance: 1}", "metric"),
    "unknown method": ("{metric: t_conv_s, method: dpaf, value: 1, tolerance: 1}", "method"),
    "negative tolerance": (
        "{metric: t_conv_s, method: dpaf-sa, value: 1, tolerance: -1}",
        "targets[0].tolerance",
    ),
    "negative weight": (
        "{metric: t_conv_s, method: dpaf-sa, value: 1, tolerance: 1, weight: -1}",
        "targets[0].weight",
    ),
    "unknown key": (
        "{metric: t_conv_s, method: dpaf-sa, value: 1, tolerance: 1, colour: red}",
        "unknown key",
    ),
    "bad statistic": (
        "{metric: t_conv_s, method: dpaf-sa, value: 1, tolerance: 1, statistic: mode}",
        "statistic",
    ),
}


def _check_one_line_error(res, out: Path, needle: str) -> None:
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    assert needle in lines[0] and "Traceback" not in res.output
    assert not out.exists()


@pytest.mark.parametrize("case", sorted(BAD_SPACE))
def test_bad_space_file_is_one_line(tmp_path, files, case):
    text, needle = BAD_SPACE[case]
    space = _write(tmp_path, "bad.yaml", f"parameters:\n  {text}\n")
    out = tmp_path / "out"
    args = ["calibrate", SCENARIO, "--space", str(space), "--targets", str(files[1])]
    res = CliRunner().invoke(_app(), [*args, "--out", str(out), "--evals", "1", "--trials", "1"])
    _check_one_line_error(res, out, needle)
    assert str(space) in res.output


@pytest.mark.parametrize("case", sorted(BAD_TARGETS))
def test_bad_targets_file_is_one_line(tmp_path, files, case):
    text, needle = BAD_TARGETS[case]
    targets = _write(tmp_path, "bad.yaml", f"targets:\n  - {text}\n")
    out = tmp_path / "out"
    args = ["calibrate", SCENARIO, "--space", str(files[0]), "--targets", str(targets)]
    res = CliRunner().invoke(_app(), [*args, "--out", str(out), "--evals", "1", "--trials", "1"])
    _check_one_line_error(res, out, needle)


@pytest.mark.parametrize(
    "text,needle",
    [
        ("parameters:\n  - {path: control.k_u1, low: 0.1\n", "YAML syntax error"),
        ("", "expected a mapping, got an empty file"),
        ("parameters: []\n", "parameters"),
        ("parameters:\n  - {path: control.k_u1, low: 1, low: 2, high: 3}\n", "duplicate key"),
    ],
)
def test_malformed_yaml_is_one_line(tmp_path, files, text, needle):
    space = _write(tmp_path, "bad.yaml", text)
    with pytest.raises(ScenarioError, match=needle) as info:
        _calibrate(tmp_path / "out", (space, files[1]))
    assert "\n" not in str(info.value) and not (tmp_path / "out").exists()


def test_cli_end_to_end_error_has_no_traceback(tmp_path, files):
    space = _write(tmp_path, "bad.yaml", "parameters:\n  - {path: nope.k, low: 0, high: 1}\n")
    r = subprocess.run(
        [sys.executable, "-m", "dpafsa.cli", "calibrate", SCENARIO, "--space", str(space),
         "--targets", str(files[1]), "--out", str(tmp_path / "o")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "parameters[0].path" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "o").exists()


def test_calibrate_module_imports_optuna_and_matplotlib_only_when_used():
    code = (
        "import sys\nimport dpafsa.experiments.calibration.search, dpafsa.cli_calibrate\n"
        "print(','.join(m for m in ('optuna', 'matplotlib') if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == ""


def test_invalid_combination_stops_with_one_line_and_is_not_retried(tmp_path, files):
    # each end is valid with the other value at its scenario default; t_end <= dt is not
    space = _write(
        tmp_path,
        "space.yaml",
        "parameters:\n  - {path: sim.dt_s, low: 0.3, high: 0.5}\n"
        "  - {path: sim.t_end_s, low: 0.31, high: 0.49}\n",
    )
    out = tmp_path / "out"
    numbers = []
    for _ in range(4):
        try:
            res = _calibrate(out, (space, files[1]), evals=4, trials=1, seed=1)
            break
        except ExperimentError as exc:
            assert "\n" not in str(exc) and "is not a valid scenario" in str(exc)
            numbers.append(int(str(exc).split()[1].rstrip(":")))
    assert numbers and numbers == sorted(set(numbers))  # a failed configuration is not retried
    for e in res.evaluations:
        assert e.params["sim.t_end_s"] > e.params["sim.dt_s"]
    assert len(res.evaluations) == 4


# ----------------------------------------------------------------------------- several scenarios
def test_targets_on_two_scenarios_run_one_paired_compare_each(tmp_path):
    """A target with ``scenario:`` is measured on that scenario, with the same overrides.

    Oracle: each scenario's statistic equals a standalone ``run_compare`` of that
    scenario at the evaluation's parameters (same seed, same trials); the distance
    combines both; the folders, base files and best scenarios exist per scenario.
    """
    other = load_scenario("paper-obstacles")
    assert other.name != SCENARIO
    space = _write(tmp_path, "space.yaml", SPACE)
    targets = _write(
        tmp_path,
        "targets.yaml",
        "targets:\n"
        "  - {metric: t_conv_s, method: dpaf-sa, value: 30.0, tolerance: 1.0}\n"
        "  - {metric: d_min_m, method: static, value: 3.0, tolerance: 0.5, "
        "scenario: paper-obstacles}\n",
    )
    res = run_calibration(
        SCENARIO, space=space, targets=targets, out=tmp_path / "cal", evals=2, trials=1,
        startup=1, seed=0, overrides=["sim.t_end_s=20"], figures=False,
    )  # fmt: skip
    assert [f.target.label for f in res.best.fits] == [
        "dpaf-sa:t_conv_s:mean",
        "paper-obstacles/static:d_min_m:mean",
    ]
    ev = res.evaluations[1]
    k = ev.params["control.k_u1"]
    for name, method, metric, fit in (
        (SCENARIO, "dpaf-sa", "t_conv_s", ev.fits[0]),
        ("paper-obstacles", "static", "d_min_m", ev.fits[1]),
    ):
        assert (ev.folder / name / "trials.csv").exists()
        ref = run_compare(
            name, out=tmp_path / f"ref-{name}", methods=method, trials=1, seed=0,
            overrides=["sim.t_end_s=20", f"control.k_u1={k!r}"], figures=False,
        )  # fmt: skip
        stat = ref.summary["per_method"][method]["stats"][metric]["mean"]
        expected = 20.0 if stat is None and metric == "t_conv_s" else stat  # censored at t_end
        assert fit.measured == expected
    manifest = json.loads((tmp_path / "cal" / "manifest.json").read_text())
    assert [s["scenario"] for s in manifest["scenarios"]] == ["paper-obstacles"]
    assert manifest["scenarios"][0]["methods"] == ["static"]
    for f in ("scenario.yaml", "scenario.paper-obstacles.yaml", "best_scenario.yaml",
              "best_scenario.paper-obstacles.yaml"):  # fmt: skip
        assert (tmp_path / "cal" / f).exists(), f
    best = load_scenario(tmp_path / "cal" / "best_scenario.paper-obstacles.yaml")
    assert best.control.k_u1 == res.best.params["control.k_u1"]
    assert best.name == "paper-obstacles"


TWO_TARGETS = """targets:
  - {metric: t_conv_s, method: dpaf-sa, value: 30.0, tolerance: 1.0}
  - {metric: t_conv_s, method: static, value: 25.0, tolerance: 1.0, weight: 0}
"""


def test_two_objectives_search_both_and_rank_each_method(tmp_path):
    """objectives: one distance per method told to Optuna; ranked_by_method = brute-force argmin."""
    import optuna

    from dpafsa.experiments.calibration.fit import method_fits, ranked_by_method

    files = (_write(tmp_path, "s.yaml", SPACE), _write(tmp_path, "t.yaml", TWO_TARGETS))
    runs = [
        _calibrate(tmp_path / name, files, evals=4, startup=2, objectives=("dpaf-sa", "static"))
        for name in ("a", "b")
    ]
    a, b = runs
    assert [e.params for e in a.evaluations] == [e.params for e in b.evaluations]
    study = optuna.load_study(
        study_name="calibrate",
        storage=optuna.storages.JournalStorage(
            optuna.storages.journal.JournalFileBackend(str(tmp_path / "a" / "study.journal"))
        ),
    )
    told = {t.number: t.values for t in study.trials}
    for ev in a.evaluations:
        d_sa = distance(method_fits(ev.fits, "dpaf-sa"))
        d_st = distance(method_fits(ev.fits, "static"))
        assert told[ev.number] == [d_sa, d_st]
        assert ev.distance == d_sa  # the static target has weight 0: it does not count here
    rev = ranked_by_method(a, "static")
    by_hand = min(a.evaluations, key=lambda e: (distance(method_fits(e.fits, "static")), e.number))
    assert rev.best.number == by_hand.number
    assert {f.target.method for f in rev.best.fits} == {"static"}
    assert all(f.target.weight == 1.0 for f in rev.best.fits)
    with pytest.raises(ExperimentError, match="objectives: 'milp' is not a method"):
        _calibrate(tmp_path / "c", files, evals=1, objectives=("milp",))
