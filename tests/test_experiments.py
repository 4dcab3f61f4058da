"""dpafsa compare / sweep: paired design, reproducibility, executors, resume, refusals.

Tiny runs: paper-open shortened to 8 s at dt = 0.05 s (a trial takes ~0.05 s).
One uninterrupted serial run through the CLI is the reference every other
run is compared with.
"""

from __future__ import annotations

import csv
import hashlib
import json
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from dpafsa.cli_experiments import compare, sweep
from dpafsa.experiments.executors import (
    ExecutorError,
    ProcessExecutor,
    SerialExecutor,
    TaskError,
    make_executor,
)
from dpafsa.experiments.montecarlo import FigureJob, draw_figures, run_compare
from dpafsa.experiments.results_folder import ExperimentError
from dpafsa.experiments.sweep import parse_grid, run_sweep
from dpafsa.experiments.trials import NONDETERMINISTIC_METRICS, deterministic_view
from dpafsa.metrics import SUMMARY_KEYS

SCENARIO = "paper-open"
# sensing noise, neighbour latency, loss and latency compensation on: executors must
# agree bit for bit with them too (tests/test_dask.py runs the same without compensation)
OVERRIDES = [
    "sim.t_end_s=8",
    "sim.dt_s=0.05",
    "sensing.position_sigma_m=0.5",
    "sensing.bias_sigma_m=0.3",
    "sensing.neighbour_latency_s=0.1",
    "sensing.neighbour_loss=0.1",
    "sensing.neighbour_compensation=extrapolate",
]
METHODS = ["dpaf-sa", "hungarian-dp", "static"]
TRIALS = 4
SET_ARGS = [a for o in OVERRIDES for a in ("--set", o)]


def _app() -> typer.Typer:
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.command("compare")(compare)
    app.command("sweep")(sweep)
    return app


def _invoke(*args: str):
    return CliRunner().invoke(_app(), list(args))


def _compare_args(out: Path, *extra: str) -> list[str]:
    return [
        "compare",
        SCENARIO,
        "--methods",
        ",".join(METHODS),
        "--trials",
        str(TRIALS),
        *SET_ARGS,
        "--out",
        str(out),
        *extra,
    ]


def _trial_files(folder: Path) -> dict[str, Path]:
    return {
        p.relative_to(folder).as_posix(): p for p in sorted(folder.glob("trials/*/trial-*.json"))
    }


def _views(folder: Path) -> dict[str, dict]:
    return {
        k: deterministic_view(json.loads(p.read_text())) for k, p in _trial_files(folder).items()
    }


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted compare, run serially through the CLI (figures on)."""
    out = tmp_path_factory.mktemp("ref") / "cmp"
    res = _invoke(*_compare_args(out, "--workers", "1"))
    assert res.exit_code == 0, res.output
    assert "paired differences dpaf-sa - other" in res.output
    return out


@pytest.fixture(scope="module")
def pool():
    """Two local worker processes, shared by the tests of this module (spawning costs seconds)."""
    with ProcessExecutor(2) as ex:
        yield ex


# ----------------------------------------------------------------------------- layout
def test_folder_layout_and_derived_files(reference):
    manifest = json.loads((reference / "manifest.json").read_text())
    assert manifest["schema"] == "dpafsa.compare/1" and manifest["kind"] == "compare"
    assert manifest["scenario"] == SCENARIO and manifest["methods"] == METHODS
    assert manifest["trials"] == TRIALS and manifest["seed"] == 0 and manifest["field"] is None
    text = (reference / "scenario.yaml").read_text()
    assert hashlib.sha256(text.encode()).hexdigest() == manifest["scenario_sha256"]
    files = _trial_files(reference)
    assert sorted(files) == sorted(
        f"trials/{m}/trial-{k:04d}.json" for m in METHODS for k in range(TRIALS)
    )
    rec = json.loads(files["trials/static/trial-0002.json"].read_text())
    assert rec["schema"] == "dpafsa.trial/1" and rec["method"] == "static" and rec["trial"] == 2
    assert rec["code"] == manifest["code"] and len(manifest["code"]["source_sha256"]) == 64
    curve = rec["error_curve"]
    assert len(curve["t_s"]) == len(curve["E_m"]) == 17 and curve["t_s"][1] == pytest.approx(0.5)
    assert set(SUMMARY_KEYS) <= set(rec["metrics"]) and "timing" in rec

    with open(reference / "trials.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(METHODS) * TRIALS
    assert {(r["method"], int(r["trial"])) for r in rows} == {
        (m, k) for m in METHODS for k in range(TRIALS)
    }
    assert rows[0]["d_min_m"] == repr(
        json.loads(files["trials/dpaf-sa/trial-0000.json"].read_text())["metrics"]["d_min_m"]
    )
    with open(reference / "summary.csv", newline="") as fh:
        srows = list(csv.DictReader(fh))
    assert len(srows) == len(METHODS) * len(SUMMARY_KEYS)
    summary = json.loads((reference / "summary.json").read_text())
    st = summary["per_method"]["static"]["stats"]["d_min_m"]
    assert st["n"] == TRIALS and st["ci95_low"] < st["mean"] < st["ci95_high"]
    pairs = {(p["method_a"], p["method_b"]) for p in summary["paired"]}
    assert pairs == {("dpaf-sa", "hungarian-dp"), ("dpaf-sa", "static"), ("hungarian-dp", "static")}
    assert len(summary["paired"]) == 3 * len(SUMMARY_KEYS)
    assert len(summary["error_curves"]["dpaf-sa"]["mean_E_m"]) == 17
    for name in ("boxplots.png", "error_overlay.png"):
        assert (reference / "figures" / name).read_bytes().startswith(b"\x89PNG")
    assert not [p for p in reference.rglob(".*")], "temporary files left behind"


# ----------------------------------------------------------------------------- paired design
def test_paired_design_same_seed_and_start_for_every_method(reference):
    starts = {}
    for k in range(TRIALS):
        recs = [
            json.loads((reference / "trials" / m / f"trial-{k:04d}.json").read_text())
            for m in METHODS
        ]
        for rec in recs:
            assert rec["seed_sequence"] == {"entropy": 0, "spawn_key": [k]}
            assert rec["seed"] == 0 and rec["trial"] == k
        assert all(rec["initial_positions_m"] == recs[0]["initial_positions_m"] for rec in recs)
        starts[k] = recs[0]["initial_positions_m"]
    # the randomisation is active: different trials start from different positions
    assert len({json.dumps(s) for s in starts.values()}) == TRIALS


def test_trial_reruns_alone_with_dpafsa_run(reference, tmp_path):
    """Trial k of compare == ``dpafsa run ... --method M --trial k`` (and run_config)."""
    from dpafsa.cli import app
    from dpafsa.experiments.runner import run_config
    from dpafsa.scenario import load_scenario

    k, method = 2, "dpaf-sa"
    rec = json.loads((reference / "trials" / method / f"trial-{k:04d}.json").read_text())
    want = deterministic_view(rec)
    extra = ("schema", "seed_sequence", "code", "initial_positions_m", "error_curve")
    doc_keys = [key for key in want if key not in extra]

    cfg = load_scenario(SCENARIO, overrides=[*OVERRIDES, f"run.method={method}", f"run.trial={k}"])
    doc = deterministic_view(run_config(cfg).metrics_document())
    assert {key: want[key] for key in doc_keys} == doc

    out = tmp_path / "run"
    args = ["run", str(reference / "scenario.yaml"), "--method", method, "--trial", str(k)]
    res = CliRunner().invoke(app, [*args, "--out", str(out), "--no-figures"])
    assert res.exit_code == 0, res.output
    metrics = deterministic_view(json.loads((out / "metrics.json").read_text()))
    assert {key: metrics[key] for key in doc_keys} == {key: want[key] for key in doc_keys}


# ----------------------------------------------------------------------------- executors
def _compare_on(executor, out: Path):
    """The reference's experiment (without figures) on ``executor``."""
    return run_compare(
        SCENARIO,
        out=out,
        methods=METHODS,
        trials=TRIALS,
        overrides=OVERRIDES,
        executor=executor,
        figures=False,
    )


def test_two_worker_processes_bit_identical_to_one(reference, tmp_path, pool):
    res = _compare_on(pool, tmp_path / "cmp")
    assert res.ran == len(METHODS) * TRIALS and res.reused == 0
    assert _views(tmp_path / "cmp") == _views(reference)
    # derived statistics of every deterministic metric agree too
    a = json.loads((tmp_path / "cmp" / "summary.json").read_text())
    b = json.loads((reference / "summary.json").read_text())
    for m in METHODS:
        for key in SUMMARY_KEYS:
            if key not in NONDETERMINISTIC_METRICS:
                assert a["per_method"][m]["stats"][key] == b["per_method"][m]["stats"][key]


def test_figures_drawn_by_worker_processes_equal_those_drawn_here(tmp_path, pool):
    pytest.importorskip("matplotlib")
    values = {"a": {k: [0.1 * i for i in range(5)] for k in SUMMARY_KEYS}}
    curves = {"a": {"t_s": [0.0, 0.5, 1.0], "mean_E_m": [1.0, 0.5, None], "n": 5}}

    def jobs(folder):
        return [
            FigureJob(folder / "figures" / "boxplots.png", "boxplots", values, "t", 0.2),
            FigureJob(folder / "figures" / "error_overlay.png", "error_overlay", curves, "t", 0.2),
        ]

    stale = tmp_path / "pool" / "figures" / ".boxplots.partial.png"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"left by a killed run")
    draw_figures(jobs(tmp_path / "pool"), pool)
    draw_figures(jobs(tmp_path / "here"), None)
    for name in ("boxplots.png", "error_overlay.png"):
        here = (tmp_path / "here" / "figures" / name).read_bytes()
        assert here[:8] == b"\x89PNG\r\n\x1a\n"
        assert (tmp_path / "pool" / "figures" / name).read_bytes() == here
    assert sorted(p.name for p in (tmp_path / "pool" / "figures").iterdir()) == [
        "boxplots.png",
        "error_overlay.png",
    ]


@pytest.mark.parametrize("start_method", ["forkserver", "spawn"])
def test_pool_started_early_bit_identical_to_serial(reference, tmp_path, start_method):
    """``start()`` first, as the CLI does (the workers load while this process sets up)."""
    if start_method not in multiprocessing.get_all_start_methods():
        pytest.skip(f"no {start_method} on this platform")
    with ProcessExecutor(2, start_method=start_method) as ex:
        ex.start()
        ex.start()  # a second call starts nothing more
        res = _compare_on(ex, tmp_path / "cmp")
    assert res.ran == len(METHODS) * TRIALS
    assert _views(tmp_path / "cmp") == _views(reference)


def _environ_value(name: str) -> str | None:
    return os.environ.get(name)


def test_workers_run_in_the_environment_of_the_creating_process(monkeypatch):
    """Forkserver workers get this process's environment at pool creation, not the server's."""
    with ProcessExecutor(1) as first:
        first.start()  # the forkserver runs (with the environment of its start)
        assert dict(first.map_unordered(_environ_value, [(0, "DPAFSA_TEST_POOL")])) == {0: None}
    monkeypatch.setenv("DPAFSA_TEST_POOL", "set after the forkserver started")
    with ProcessExecutor(2) as ex:
        got = dict(ex.map_unordered(_environ_value, [(0, "DPAFSA_TEST_POOL")]))
    assert got == {0: "set after the forkserver started"}


def _first_global_draw(_) -> tuple[int, float]:
    import numpy as np

    time.sleep(0.2)  # keep this worker busy so that the other one takes the next task
    return os.getpid(), float(np.random.random())  # noqa: NPY002 - the global state is checked


def test_forked_workers_do_not_share_the_global_random_state():
    with ProcessExecutor(2) as ex:
        draws = [r for _, r in ex.map_unordered(_first_global_draw, [(i, i) for i in range(2)])]
    if len({pid for pid, _ in draws}) == 2:  # one draw per worker (almost always)
        assert draws[0][1] != draws[1][1]


def test_make_executor_options():
    assert isinstance(make_executor(workers=1), SerialExecutor)
    ex = make_executor(workers=2)
    assert isinstance(ex, ProcessExecutor) and ex.workers == 2
    ex.close()
    with pytest.raises(ExecutorError, match="--workers and --scheduler"):
        make_executor(workers=2, scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(ExecutorError, match="--workers"):
        make_executor(workers=0)
    with pytest.raises(ExecutorError, match="tcp://HOST:PORT"):
        make_executor(scheduler="127.0.0.1")


def _boom(x: int) -> int:
    if x == 3:
        raise ValueError("bad\ninput")
    return x * x


@pytest.mark.parametrize("kind", ["serial", "processes"])
def test_executor_yields_ids_and_reports_failures(kind, pool):
    ex = SerialExecutor() if kind == "serial" else pool
    got = dict(ex.map_unordered(_boom, ((f"t{i}", i) for i in (0, 1, 2, 4, 5))))
    assert got == {"t0": 0, "t1": 1, "t2": 4, "t4": 16, "t5": 25}
    with pytest.raises(TaskError, match=r"task t3: ValueError: bad input"):
        list(ex.map_unordered(_boom, ((f"t{i}", i) for i in range(6))))
    # the pool is still usable after a failed task
    assert dict(ex.map_unordered(_boom, [("a", 2)])) == {"a": 4}


class _OtherInstallExecutor(SerialExecutor):
    """Pretends the trials ran on a worker with another numpy (a mismatched Dask worker)."""

    def map_unordered(self, fn, tasks):
        for task_id, recs in super().map_unordered(fn, tasks):  # a chunk of trial records
            other = [{**r, "code": {**r["code"], "numpy": "0.0", "sha256": "x"}} for r in recs]
            yield task_id, other


def test_trials_from_other_code_are_refused(reference, tmp_path):
    out = tmp_path / "cmp"
    with pytest.raises(TaskError, match=r"other numerical code than this machine \(numpy 0\.0 vs"):
        run_compare(
            SCENARIO,
            out=out,
            methods=["static"],
            trials=1,
            overrides=OVERRIDES,
            executor=_OtherInstallExecutor(),
        )
    assert not _trial_files(out)

    other = tmp_path / "other"
    shutil.copytree(reference, other)
    manifest = json.loads((other / "manifest.json").read_text())
    manifest["code"]["source_sha256"] = "0" * 64
    (other / "manifest.json").write_text(json.dumps(manifest))
    res = _invoke(*_compare_args(other))
    assert res.exit_code == 2 and "(dpafsa code or library versions differ)" in res.output


def test_experiments_import_stays_light():
    code = (
        "import sys\nimport dpafsa.experiments.montecarlo, dpafsa.experiments.sweep\n"
        "import dpafsa.experiments.executors, dpafsa.experiments.stats\n"
        "print(','.join(m for m in ('dask', 'distributed', 'matplotlib', 'scipy.stats')"
        " if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


# ----------------------------------------------------------------------------- resume
_KILLED_RUN = """
import sys
from dpafsa.experiments.montecarlo import run_compare
run_compare({scenario!r}, out=sys.argv[1], methods={methods!r}, trials={trials},
            overrides={overrides!r}, figures=False)
"""


def test_resume_after_killed_run(reference, tmp_path):
    out = tmp_path / "cmp"
    code = _KILLED_RUN.format(
        scenario=SCENARIO, methods=METHODS, trials=TRIALS, overrides=OVERRIDES
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(out)])
    try:
        deadline = time.monotonic() + 60
        while len(_trial_files(out)) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.005)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    before = _trial_files(out)
    total = len(METHODS) * TRIALS
    assert 2 <= len(before) < total, "the run was not interrupted mid-way"
    assert not (out / "summary.json").exists()
    for p in before.values():
        json.loads(p.read_text())  # every file on disk is complete
    stat = {k: (p.stat().st_ino, p.stat().st_mtime_ns) for k, p in before.items()}
    stale = out / "trials" / "static" / ".trial-0003.json.abcd1234"
    stale.write_text('{"half": ')  # what a kill during write_json leaves behind

    res = run_compare(
        SCENARIO, out=out, methods=METHODS, trials=TRIALS, overrides=OVERRIDES, figures=False
    )
    assert res.reused == len(before) and res.ran == total - len(before)
    after = _trial_files(out)
    assert {
        k: (p.stat().st_ino, p.stat().st_mtime_ns) for k, p in after.items() if k in stat
    } == stat
    assert not stale.exists()
    assert _views(out) == _views(reference)
    assert (out / "summary.json").exists()

    again = run_compare(
        SCENARIO, out=out, methods=METHODS, trials=TRIALS, overrides=OVERRIDES, figures=False
    )
    assert again.ran == 0 and again.reused == total


def test_more_trials_extend_an_existing_folder(reference, tmp_path):
    out = tmp_path / "cmp"
    shutil.copytree(reference, out)
    res = run_compare(
        SCENARIO, out=out, methods=METHODS, trials=TRIALS + 1, overrides=OVERRIDES, figures=False
    )
    assert res.reused == len(METHODS) * TRIALS and res.ran == len(METHODS)
    assert json.loads((out / "manifest.json").read_text())["trials"] == TRIALS + 1


# ----------------------------------------------------------------------------- refusals
def test_foreign_corrupt_and_different_folders_are_refused(reference, tmp_path):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    res = _invoke(*_compare_args(foreign))
    assert res.exit_code == 2
    assert "not a dpafsa results folder" in res.output and "Traceback" not in res.output
    assert (foreign / "notes.txt").read_text() == "mine" and len(list(foreign.iterdir())) == 1

    other = tmp_path / "other"
    shutil.copytree(reference, other)
    res = _invoke(*_compare_args(other, "--seed", "7"))
    assert (
        res.exit_code == 2 and "holds results of a different experiment (seed differ)" in res.output
    )
    res = _invoke(*_compare_args(other, "--set", "sim.dt_s=0.1"))
    assert res.exit_code == 2 and "(scenario differ)" in res.output
    res = _invoke(
        "compare", SCENARIO, "--methods", "static", "--trials", "1", *SET_ARGS, "--out", str(other)
    )
    assert res.exit_code == 2 and "(methods differ)" in res.output

    bad = other / "trials" / "hungarian-dp" / "trial-0001.json"
    bad.write_text(bad.read_text()[:100])  # truncated
    res = _invoke(*_compare_args(other))
    assert res.exit_code == 2
    assert f"corrupt trial file {bad}; delete it to re-run that trial" in res.output
    assert len(res.output.strip().splitlines()) == 1

    sweep_dir = tmp_path / "run-folder"
    sweep_dir.mkdir()
    (sweep_dir / "manifest.json").write_text("{not json")
    res = _invoke(*_compare_args(sweep_dir))
    assert res.exit_code == 2 and "not a dpafsa results folder" in res.output


def test_bad_options_fail_with_one_line(tmp_path):
    out = tmp_path / "x"
    res = _invoke("compare", SCENARIO, "--methods", "dpaf-sa,nope", "--out", str(out))
    assert res.exit_code == 2 and "unknown method 'nope'; allowed: dpaf-sa" in res.output
    res = _invoke(*_compare_args(out, "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"))
    assert res.exit_code == 2 and "--workers and --scheduler exclude each other" in res.output
    res = _invoke("compare", SCENARIO, "--set", "sim.nope=1", "--out", str(out))
    assert res.exit_code == 2 and "sim.nope" in res.output
    assert not out.exists()
    with pytest.raises(ExperimentError, match="--grid"):
        parse_grid(["sim.dt_s"])
    with pytest.raises(ExperimentError, match="set by the sweep"):
        parse_grid(["run.seed=1,2"])


# ----------------------------------------------------------------------------- sweep
def test_sweep_two_by_two_grid_and_resume(tmp_path):
    out = tmp_path / "sweep"
    args = [
        "sweep",
        SCENARIO,
        "--grid",
        "sim.t_end_s=4,6",
        "--grid",
        "vehicles.radius_m=0.06,0.1",
        "--methods",
        "hungarian-dp,static",
        "--trials",
        "2",
        "--set",
        "sim.dt_s=0.05",
        "--workers",
        "1",
        "--no-figures",
        "--out",
        str(out),
    ]
    res = _invoke(*args)
    assert res.exit_code == 0, res.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["kind"] == "sweep"
    assert manifest["grid"] == {"sim.t_end_s": ["4", "6"], "vehicles.radius_m": ["0.06", "0.1"]}
    folders = [p["folder"] for p in manifest["points"]]
    assert folders == [
        "points/0000-t_end_s-4_radius_m-0.06",
        "points/0001-t_end_s-4_radius_m-0.1",
        "points/0002-t_end_s-6_radius_m-0.06",
        "points/0003-t_end_s-6_radius_m-0.1",
    ]
    for point in manifest["points"]:
        folder = out / point["folder"]
        pm = json.loads((folder / "manifest.json").read_text())
        assert pm["kind"] == "compare" and pm["point"]["overrides"] == point["overrides"]
        rec = json.loads((folder / "trials" / "static" / "trial-0001.json").read_text())
        assert rec["error_curve"]["t_s"][-1] == pytest.approx(
            float(point["overrides"]["sim.t_end_s"])
        )
        assert rec["metrics"]["r_o_m"] == pytest.approx(
            float(point["overrides"]["vehicles.radius_m"])
        )
        assert (folder / "summary.json").exists()
    # same trial seed at every point: the 2 radii share start positions within one t_end
    p0 = [
        json.loads((out / f / "trials" / "static" / "trial-0000.json").read_text())[
            "initial_positions_m"
        ]
        for f in folders
    ]
    assert p0[0] == p0[2]
    with open(out / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * 2 * len(SUMMARY_KEYS)
    assert {(r["sim.t_end_s"], r["vehicles.radius_m"]) for r in rows} == {
        ("4", "0.06"),
        ("4", "0.1"),
        ("6", "0.06"),
        ("6", "0.1"),
    }
    res = run_sweep(
        SCENARIO,
        out=out,
        grid=["sim.t_end_s=4,6", "vehicles.radius_m=0.06,0.1"],
        methods="hungarian-dp,static",
        trials=2,
        overrides=["sim.dt_s=0.05"],
        figures=False,
    )
    assert res.ran == 0 and res.reused == 16
    res = _invoke(*[a if a != "sim.t_end_s=4,6" else "sim.t_end_s=4,7" for a in args])
    assert res.exit_code == 2 and "(grid differ)" in res.output


def test_chunk_size():
    from dpafsa.experiments.montecarlo import chunk_size

    assert chunk_size(90, 1) == 1  # this process: trial by trial
    assert chunk_size(90, 2) == 11  # ~4 chunks per worker
    assert chunk_size(10_000, 8) == 16  # capped
    assert chunk_size(3, 4) == 1


@pytest.mark.parametrize("scenario", ["paper-obstacles", "paper-obstacles-noisy", "apf-trap"])
@pytest.mark.parametrize("method", ["dpaf-sa", "hungarian-dp", "milp"])
def test_trial_config_equals_the_full_validation(scenario, method):
    """The cached per-method config with run.seed/trial set = validating the text each time."""
    from dpafsa.experiments.montecarlo import resolve_scenario
    from dpafsa.experiments.trials import _scenario_data, trial_config
    from dpafsa.scenario import validate_scenario

    _, text = resolve_scenario(scenario, seed=5)
    for seed, trial in ((5, 0), (5, 7), (123, 29)):
        full = validate_scenario(
            _scenario_data(text),
            source="scenario.yaml",
            overrides=[f"run.method={method}", f"run.seed={seed}", f"run.trial={trial}"],
        )
        fast = trial_config(text, method=method, seed=seed, trial=trial)
        assert fast == full
        assert fast.model_dump(mode="json") == full.model_dump(mode="json")
