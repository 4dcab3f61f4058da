"""The public Python API: light import, override forms, one error type, CLI equality, tables."""

from __future__ import annotations

import csv
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dpafsa
from dpafsa import api
from dpafsa.scenario import load_scenario as internal_load

HEAVY = ["matplotlib", "plotly", "pymavlink", "dask", "distributed", "typer", "rich", "pandas"]


def _modules_after(code: str) -> set[str]:
    probe = f"import sys\n{code}\nprint(','.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return set(out.stdout.strip().split(","))


def test_import_is_light_and_the_api_loads_on_first_use():
    bare = _modules_after("import dpafsa")
    assert not {"dpafsa.api", "pydantic", "yaml", "numba", *HEAVY} & bare
    used = _modules_after("import dpafsa\ndpafsa.run")
    assert "dpafsa.api" in used
    assert not set(HEAVY) & used, set(HEAVY) & used


def test_all_lists_exactly_the_api():
    assert set(dpafsa.__all__) == {"__version__", *api.__all__}
    for name in api.__all__:
        assert getattr(dpafsa, name) is getattr(api, name)
        assert name in dir(dpafsa)
    with pytest.raises(AttributeError):
        dpafsa.not_a_name  # noqa: B018


def _dump(cfg) -> dict:
    return cfg.model_dump(mode="json")


def test_override_forms_are_equivalent_to_the_cli_strings():
    cli = internal_load(
        "paper-obstacles",
        overrides=["sim.t_end_s=30", "control.k_u1=0.4", "run.method=hungarian-dp", "run.seed=5"],
    )
    forms = [
        api.load_scenario(
            "paper-obstacles", "sim.t_end_s=30", "control.k_u1=0.4", method="hungarian-dp", seed=5
        ),
        api.load_scenario(
            "paper-obstacles",
            {"sim.t_end_s": 30, "control.k_u1": np.float64(0.4), "run.method": "hungarian-dp"},
            seed=np.int64(5),
        ),
        api.load_scenario(
            "paper-obstacles",
            sim={"t_end_s": 30},
            control={"k_u1": 0.4},
            run={"seed": 5},
            method="hungarian-dp",
        ),
    ]
    for cfg in forms:
        assert _dump(cfg) == _dump(cli)
    # a config or a mapping as the source, overridden again
    base = api.load_scenario("paper-obstacles")
    assert api.load_scenario(base) is base
    again = api.load_scenario(
        base, sim={"t_end_s": 30}, control={"k_u1": 0.4}, seed=5, method="hungarian-dp"
    )
    assert _dump(again) == _dump(cli)
    mapping = api.load_scenario(
        _dump(base), "sim.t_end_s=30", control={"k_u1": 0.4}, seed=5, method="hungarian-dp"
    )
    assert _dump(mapping) == _dump(cli)
    # a list value is one value, not flattened
    starts = [[0.0, 0.0, 10.0], [30.0, 0.0, 10.0]]
    two = api.load_scenario(
        "paper-open", vehicles={"initial_positions_m": starts}, formation={"shape": "line"}
    )
    assert two.vehicles.initial_positions_m == starts


@pytest.mark.parametrize(
    ("args", "kwargs", "path"),
    [
        ((), {"sim": {"t_end": 3}}, "sim.t_end"),
        ((), {"control": {"k_u1": -1}}, "control.k_u1"),
        ((), {"sim": {"dt_s": float("nan")}}, "sim.dt_s"),
        (("sim.t_end_s=abc",), {}, "sim.t_end_s"),
        (({"obstacles.spheres[0].radius_m": -2},), {}, "obstacles.spheres[0].radius_m"),
        ((), {"method": "no-such-method"}, "run.method"),
        ((), {"seed": -1}, "run.seed"),
        ((), {"nonsense": 1}, "nonsense"),
        ((42,), {}, "override 42"),
    ],
)
def test_a_bad_override_raises_scenario_error_with_the_field_path(args, kwargs, path):
    with pytest.raises(api.ScenarioError) as info:
        api.load_scenario("paper-obstacles", *args, **kwargs)
    assert info.value.path == path
    assert "\n" not in str(info.value) and f": {path}: " in str(info.value)


def test_run_rejects_a_bad_override_before_flying(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("simulated despite a bad override")

    monkeypatch.setattr("dpafsa.api._run.run_config", boom)
    with pytest.raises(api.ScenarioError) as info:
        api.run("paper-open", sim={"dt_s": 0})
    assert info.value.path == "sim.dt_s"


def _deterministic(doc: dict) -> dict:
    doc = json.loads(json.dumps(doc))
    doc.pop("timing", None)
    doc.pop("schema", None)
    for key in ("alloc_ms_median", "alloc_ms_p99"):
        doc["metrics"].pop(key)
    return doc


def test_api_run_equals_the_cli_run_folder_bit_for_bit(tmp_path):
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "dpafsa.cli", "run", "paper-obstacles", "--seed", "2",
           "--trial", "1", "--method", "hungarian-dp", "--set", "sim.t_end_s=4", "--out",
           str(out), "--no-figures"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr

    res = dpafsa.run("paper-obstacles", seed=2, trial=1, method="hungarian-dp", sim={"t_end_s": 4})
    cli_doc = json.loads((out / "metrics.json").read_text())
    assert cli_doc["schema"] == "dpafsa.run/1"
    assert _deterministic(res.metrics_document()) == _deterministic(cli_doc)
    assert (
        _deterministic(res.metrics_document())["metrics"]
        == _deterministic({"metrics": res.metrics.to_dict()})["metrics"]
    )
    with np.load(out / "trajectory.npz") as z:
        assert sorted(z.files) == sorted(res.trajectory.arrays())
        for key in z.files:
            a, b = z[key], getattr(res.trajectory, key)
            assert a.dtype == b.dtype and a.shape == b.shape, key
            np.testing.assert_array_equal(a, b, err_msg=key)
    assert (out / "scenario.yaml").read_text() == res.scenario_yaml()

    # RunResult.save writes the same folder; RunTrajectory.load reads it back exactly
    saved = res.save(tmp_path / "api", figures=False)
    assert _deterministic(json.loads((saved / "metrics.json").read_text())) == _deterministic(
        cli_doc
    )
    back = dpafsa.RunTrajectory.load(saved)
    for key, arr in res.trajectory.arrays().items():
        np.testing.assert_array_equal(getattr(back, key), arr, err_msg=key)


def test_trajectory_helpers_against_a_direct_computation():
    res = dpafsa.run("paper-open", method="hungarian-dp", sim={"t_end_s": 45})
    tr = res.trajectory
    assert isinstance(tr, dpafsa.Trajectory)
    t_n, n = tr.n_samples, tr.n_vehicles
    desired = tr.leader_p[:, None, :] + tr.slots[tr.slot_of]
    vec = tr.p - desired
    np.testing.assert_allclose(tr.slot_errors(), vec, rtol=0, atol=1e-12)
    e, big_e = tr.errors()
    np.testing.assert_allclose(e, np.sqrt((vec**2).sum(axis=2)), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(big_e, np.sqrt((e**2).mean(axis=1)), rtol=1e-12)
    # T_Conv is the first sample with E <= eps
    eps = res.metrics.eps_m
    below = np.flatnonzero(big_e <= eps)
    assert below.size and res.metrics.t_conv_s == tr.t[below[0]]

    pd = pytest.importorskip("pandas")
    df = tr.to_dataframe()
    assert isinstance(df, pd.DataFrame) and len(df) == t_n * n
    np.testing.assert_array_equal(df["x_m"].to_numpy().reshape(t_n, n), tr.p[:, :, 0])
    np.testing.assert_array_equal(df["uz_mps2"].to_numpy().reshape(t_n, n), tr.u[:, :, 2])
    np.testing.assert_array_equal(df["slot"].to_numpy().reshape(t_n, n), tr.slot_of)
    np.testing.assert_allclose(df["e_m"].to_numpy().reshape(t_n, n), e, rtol=1e-12)


def _csv_rows(path: Path) -> list[dict]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def _as_csv(v) -> str:
    return "" if v is None else (repr(v) if isinstance(v, float) else str(v))


def test_compare_tables_equal_the_folder_resume_and_rerun_alone(tmp_path):
    kw = dict(methods="static,hungarian-dp", trials=2, seed=4, workers=1, figures=False)
    comp = dpafsa.compare("paper-open", sim={"t_end_s": 4}, out=tmp_path / "c", **kw)
    assert (comp.ran, comp.reused) == (4, 0) and comp.methods == ["static", "hungarian-dp"]
    rows = _csv_rows(tmp_path / "c" / "trials.csv")
    assert [{k: _as_csv(v) for k, v in r.items()} for r in comp.trial_records] == rows
    summary = _csv_rows(tmp_path / "c" / "summary.csv")
    assert [{k: _as_csv(v) for k, v in r.items()} for r in comp.summary_records] == summary
    assert len(comp.paired_records) == len(_csv_rows(tmp_path / "c" / "paired.csv"))
    if importlib.util.find_spec("pandas") is not None:
        frame = comp.frame("trial")
        assert list(frame.columns) == list(rows[0]) and len(frame) == 4
        assert len(comp.frame("paired")) == len(comp.paired_records)
    with pytest.raises(ValueError, match="allowed: trial, summary, paired"):
        comp.frame("nope")

    again = dpafsa.compare("paper-open", "sim.t_end_s=4", out=tmp_path / "c", **kw)
    assert (again.ran, again.reused) == (0, 4)
    assert again.trial_records == comp.trial_records

    # trial k of a method, rerun alone with run(trial=k), gives the same metrics
    alone = dpafsa.run("paper-open", method="hungarian-dp", seed=4, trial=1, sim={"t_end_s": 4})
    values = comp.values("hungarian-dp", "d_min_m")
    assert values.shape == (2,) and values[1] == alone.metrics.d_min_m

    # without out: a temporary folder, the same numbers
    temp = dpafsa.compare("paper-open", sim={"t_end_s": 4}, **kw)
    assert temp.out is None
    strip = [{k: v for k, v in r.items() if not k.startswith(("wall", "alloc_ms"))}
             for r in temp.trial_records]  # fmt: skip
    assert strip == [
        {k: v for k, v in r.items() if not k.startswith(("wall", "alloc_ms"))}
        for r in comp.trial_records
    ]
    with pytest.raises(api.ExperimentError):
        dpafsa.compare("paper-open", methods="static,nope", trials=1, workers=1)


def test_sweep_tables_and_grid_array(tmp_path):
    grid = {"control.k_u1": [0.3, 0.5], "randomisation.initial_position_sigma_m": [1, 2, 4]}
    sw = dpafsa.sweep(
        "paper-open",
        sim={"t_end_s": 3},
        grid=grid,
        methods="static",
        trials=1,
        workers=1,
        out=tmp_path / "s",
        figures=False,
    )
    assert sw.grid == {"control.k_u1": ["0.3", "0.5"],
                       "randomisation.initial_position_sigma_m": ["1", "2", "4"]}  # fmt: skip
    assert len(sw.points) == 6 and len(sw.trial_records) == 6 and sw.ran == 6
    table = sw.table("d_min_m", "static")
    assert table.shape == (2, 3)
    for rec in sw.trial_records:
        i, j = (
            ["0.3", "0.5"].index(rec["control.k_u1"]),
            ["1", "2", "4"].index(rec["randomisation.initial_position_sigma_m"]),
        )
        assert table[i, j] == rec["d_min_m"]  # one trial: the mean is the trial's value
    rows = _csv_rows(tmp_path / "s" / "sweep.csv")
    assert [{k: _as_csv(v) for k, v in r.items()} for r in sw.summary_records] == rows
    # the CLI's --grid strings give the same grid
    cli = dpafsa.sweep(
        "paper-open", "sim.t_end_s=3", grid=["control.k_u1=0.3,0.5",
        "randomisation.initial_position_sigma_m=1,2,4"], methods="static", trials=1,
        workers=1, out=tmp_path / "s", figures=False,
    )  # fmt: skip
    assert cli.reused == 6 and cli.ran == 0
    with pytest.raises(api.ExperimentError):
        dpafsa.sweep("paper-open", grid={"run.seed": [1, 2]}, methods="static", trials=1)


def test_plot_functions_take_results(tmp_path):
    a = dpafsa.run("paper-open", method="static", sim={"t_end_s": 3})
    b = dpafsa.run("paper-open", method="hungarian-dp", sim={"t_end_s": 3})
    paths = dpafsa.plot_run(a, tmp_path / "fig")
    assert [p.name for p in paths] == ["trajectories_3d.png", "formation_error.png",
                                       "axis_errors.png"]  # fmt: skip
    assert all(p.stat().st_size > 1000 for p in paths)
    overlay = dpafsa.plot_error_overlay({"static": a, "hungarian-dp": b.trajectory},
                                        tmp_path / "overlay.png")  # fmt: skip
    assert overlay.stat().st_size > 1000
    comp = dpafsa.compare("paper-open", sim={"t_end_s": 3}, methods="static", trials=2,
                          workers=1)  # fmt: skip
    assert dpafsa.plot_boxplots(comp, tmp_path / "box.png").stat().st_size > 1000


@pytest.mark.parametrize(
    "args",
    [
        ["run", "paper-obstacles"],
        ["compare", "paper-open", "--trials", "1", "--workers", "1"],
        ["sweep", "paper-open", "--grid", "sim.dt_s=0.1", "--trials", "1", "--workers", "1"],
        ["reproduce", "--quick"],
    ],
)
def test_out_under_a_file_fails_before_any_work(tmp_path, monkeypatch, args):
    """Regression: `--out` whose parent is a file flew the whole run, then a traceback (exit 1)."""
    from typer.testing import CliRunner

    import dpafsa.cli

    def boom(*a, **k):
        raise AssertionError("work started despite an unusable --out")

    monkeypatch.setattr("dpafsa.api._run.run_config", boom)
    monkeypatch.setattr("dpafsa.api._experiments.run_compare", boom)
    monkeypatch.setattr("dpafsa.api._experiments.run_sweep", boom)
    monkeypatch.setattr("dpafsa.experiments.reproduce.reproduce", boom)
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    for out in (blocker / "run", blocker):
        r = CliRunner().invoke(dpafsa.cli.app, [*args, "--out", str(out)])
        assert r.exit_code == 2, (r.output, r.exception)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: --out: "), r.stderr
        assert "is a file, not a folder" in lines[0]


def test_pandas_is_optional(monkeypatch):
    res = dpafsa.run("paper-open", method="static", sim={"t_end_s": 1})
    comp = dpafsa.compare("paper-open", sim={"t_end_s": 1}, methods="static", trials=1, workers=1)
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas now raises ImportError
    with pytest.raises(ImportError, match="pandas"):
        res.trajectory.to_dataframe()
    with pytest.raises(ImportError, match="plain records"):
        comp.frame("trial")
    assert comp.trial_records and res.trajectory.arrays()["p"].shape[1] == 8
