"""The memory estimate of a run (scenario.resources) and the one-line refusal of runs too big."""

import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dpafsa.scenario import ScenarioError, build_problem, load_scenario, prepare_run
from dpafsa.scenario.errors import FieldError
from dpafsa.scenario.resources import (
    LIMIT_ENV,
    MAX_STEPS,
    check_run_size,
    estimate_run,
    memory_limit,
    n_records,
)
from dpafsa.sim import simulate


def _parts(est):
    return {p.what.split(" ", 1)[1] if p.what[0].isdigit() else p.what: p for p in est.parts}


@settings(max_examples=200, deadline=None)
@given(steps=st.integers(1, 5000), every=st.integers(1, 300))
def test_n_records_matches_the_simulators_record_index(steps, every) -> None:
    """Brute force: the sample indices simulate() builds (arange, plus the last step)."""
    rec = np.arange(0, steps + 1, every)
    if rec[-1] != steps:
        rec = np.append(rec, steps)
    assert n_records(steps, every) == len(rec)


def test_recording_part_is_the_trajectorys_bytes_exactly() -> None:
    """Differential: the recording part equals the nbytes of the arrays simulate() fills."""
    cfg = load_scenario("paper-open", overrides=["sim.t_end_s=3", "sim.record_every=7"])
    prob, rng = prepare_run(cfg)
    traj = simulate(prob, rng=rng).trajectory
    est = estimate_run(cfg, allocator=prob.meta["allocator"])
    assert est.n_steps == prob.n_steps and est.n_records == len(traj.t)
    arrays = (traj.p, traj.v, traj.u, traj.leader_p, traj.leader_v, traj.slot_of, traj.alive)
    held = sum(a.nbytes for a in arrays) + traj.t.nbytes
    rec = next(p for p in est.parts if "recorded samples" in p.what)
    assert rec.bytes == held


def test_estimate_is_within_a_factor_of_two_of_the_traced_peak() -> None:
    """Oracle: tracemalloc's peak over a whole step-dominated run (simulate and metrics, what
    `dpafsa run` does before writing; numpy reports its buffers to tracemalloc) is within
    [1/2, 2] x the estimate; the kernels are compiled first."""
    from dpafsa import api

    cfg = load_scenario("paper-open", overrides=["sim.t_end_s=400", "sim.record_every=1"])
    api.run("paper-open", method="hungarian-dp", sim={"t_end_s": 1})
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        api.run(cfg, method="hungarian-dp")
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    est = estimate_run(cfg, allocator="hungarian").total_bytes
    assert est > 10 * 2**20  # the steps and the recording dominate, not the fixed part
    assert 0.5 <= peak / est <= 2.0, (peak, est)


def test_dense_cost_part_follows_the_allocators_points_path() -> None:
    """The (N, S) matrix is counted for allocators without allocate_points, and for those
    with it only at or below AllocationMemory.POINTS_MIN_ENTRIES entries."""
    from dpafsa.control.allocation_step import AllocationMemory

    cfg = load_scenario("large-swarm", overrides=["sim.t_end_s=1"])
    n, s = cfg.n_vehicles, cfg.n_slots
    assert n * s <= AllocationMemory.POINTS_MIN_ENTRIES  # 1000 x 1000: still dense
    for alloc in ("sa", "exact-sparse"):
        dense = [p for p in estimate_run(cfg, allocator=alloc).parts if "cost" in p.what]
        assert dense and dense[0].bytes == 2 * 8 * n * s
    big = load_scenario("large-swarm", overrides=["sim.t_end_s=1", "vehicles.initial_grid.n=1100"])
    sparse = estimate_run(big, allocator="exact-sparse")
    assert not [p for p in sparse.parts if "cost" in p.what]
    assert [p for p in estimate_run(big, allocator="sa").parts if "cost" in p.what]


def test_build_problem_checks_the_method_it_builds(monkeypatch) -> None:
    """Every entry point builds through build_problem: a method override there (compare,
    sweep, the executors) is checked too, not only the file's run.method."""
    over = ["sim.t_end_s=1", "vehicles.initial_grid.n=1100", "run.method=sparse-dp"]
    cfg = load_scenario("large-swarm", overrides=over)
    sparse = estimate_run(cfg, allocator="exact-sparse").total_bytes
    dense = estimate_run(cfg, allocator="sa").total_bytes
    monkeypatch.setenv(LIMIT_ENV, str((sparse + dense) / 2 / 2**30))
    build_problem(cfg, method="sparse-dp")
    with pytest.raises(ScenarioError) as exc:
        build_problem(cfg, method="dpaf-sa")
    assert exc.value.path == "vehicles.initial_grid.n"
    assert f"of {LIMIT_ENV}" in str(exc.value) and "sparse-dp" in str(exc.value)


def test_memory_limit_reads_env_then_meminfo(tmp_path) -> None:
    info = tmp_path / "meminfo"
    info.write_text("MemTotal: 100 kB\nMemAvailable:    2048 kB\n")
    assert memory_limit({}, str(info)) == (2048 * 1024, "available memory")
    assert memory_limit({LIMIT_ENV: "1.5"}, str(info)) == (1.5 * 2**30, LIMIT_ENV)
    for bad in ("0", "-1", "abc", "inf", "nan"):
        with pytest.raises(FieldError, match=LIMIT_ENV):
            memory_limit({LIMIT_ENV: bad}, str(info))
    bytes_, what = memory_limit({}, str(tmp_path / "absent"))  # falls back to os.sysconf
    assert bytes_ > 0 and what == "available memory"


def test_the_step_count_is_capped_before_any_memory_question(monkeypatch) -> None:
    monkeypatch.setenv(LIMIT_ENV, "1e12")  # no memory limit to speak of
    with pytest.raises(ScenarioError, match=f"allowed: at most {MAX_STEPS}") as exc:
        load_scenario("paper-open", overrides=["sim.dt_s=1e-12"])
    assert exc.value.path == "sim.dt_s"


def test_check_names_the_largest_parts_field() -> None:
    cfg = load_scenario("paper-open", overrides=["sim.t_end_s=1e5"])
    est = estimate_run(cfg, allocator="sa")
    with pytest.raises(FieldError) as exc:
        check_run_size(est, est.total_bytes - 1, "test limit")
    assert exc.value.path == "sim.t_end_s" and "test limit" in exc.value.message
    check_run_size(est, est.total_bytes, "test limit")  # at the limit: allowed


@pytest.mark.parametrize(
    ("scenario", "override", "field", "needle"),
    [
        ("paper-open", "sim.t_end_s=1e9", "sim.t_end_s", "allowed: at most"),
        ("paper-open", "sim.dt_s=1e-9", "sim.dt_s", "allowed: at most"),
        ("paper-open", "sim.t_end_s=1e7", "sim.t_end_s", "of available memory"),
        ("large-swarm", "vehicles.initial_grid.n=5000000", "vehicles.initial_grid.n", "the limit"),
    ],
)
def test_cli_refuses_runs_that_cannot_fit_in_one_line(
    tmp_path, scenario, override, field, needle, cli_in_process
):
    """The issue's commands: one line naming the field and the limit, exit 2, no folder."""
    out = tmp_path / "run"
    r = cli_in_process("run", scenario, "--set", override, "--out", out, cwd=tmp_path)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"{scenario}: {field}: " in lines[0] and needle in lines[0], lines[0]
    assert not out.exists() and not (tmp_path / "runs").exists()
