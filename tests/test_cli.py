"""The CLI end to end: run folders, reproduction from scenario.yaml, one-line errors.

``dpafsa`` runs as a new process where that is the point (a run reproduced in another
process, a killed run); elsewhere the console entry point runs in this process
(``cli_in_process``, tests/conftest.py), saving a new interpreter's imports per call.
"""

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

SHORT = ["--set", "sim.t_end_s=4"]


def dpafsa(*args, cwd=None, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "dpafsa.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
    )


def test_run_writes_a_complete_folder_and_reproduces_bit_for_bit(tmp_path, cli_in_process):
    out = tmp_path / "run1"
    r = cli_in_process(
        "run", "paper-obstacles", "--method", "dpaf-sa", "--seed", "3", "--out", str(out), *SHORT
    )
    assert r.returncode == 0, r.stderr
    assert "F_RMSE" in r.stdout and "D_Min" in r.stdout
    for name in ("scenario.yaml", "metrics.json", "trajectory.npz"):
        assert (out / name).is_file()
    pngs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert pngs == ["axis_errors.png", "formation_error.png", "trajectories_3d.png"]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["method"] == "dpaf-sa" and doc["seed"] == 3 and doc["version"]
    for key in ("f_rmse_m", "d_min_m", "t_conv_s", "collisions", "switches"):
        assert key in doc["metrics"]
    z = np.load(out / "trajectory.npz")
    t = z["t"]
    assert z["p"].shape == (len(t), 8, 3) and z["slot_of"].shape == (len(t), 8)
    assert z["leader_p"].shape == (len(t), 3) and z["slots"].shape == (8, 3)

    # the resolved scenario alone reproduces the run bit for bit, in another process
    out2 = tmp_path / "run2"
    r2 = dpafsa("run", str(out / "scenario.yaml"), "--out", str(out2), "--no-figures")
    assert r2.returncode == 0, r2.stderr
    z2 = np.load(out2 / "trajectory.npz")
    for key in z.files:
        np.testing.assert_array_equal(z[key], z2[key], err_msg=key)
    doc2 = json.loads((out2 / "metrics.json").read_text())
    doc.pop("timing"), doc2.pop("timing")
    doc["metrics"].pop("alloc_ms_median"), doc["metrics"].pop("alloc_ms_p99")
    doc2["metrics"].pop("alloc_ms_median"), doc2["metrics"].pop("alloc_ms_p99")
    assert doc == doc2


def test_trial_rerun_alone_matches(tmp_path, cli_in_process):
    a = dpafsa(
        "run", "paper-open", "--trial", "2", "--out", str(tmp_path / "a"), "--no-figures", *SHORT
    )
    b = cli_in_process(  # the same trial again, here: bit-identical across processes too
        "run", "paper-open", "--trial", "2", "--out", str(tmp_path / "b"), "--no-figures", *SHORT
    )
    c = cli_in_process(
        "run", "paper-open", "--trial", "3", "--out", str(tmp_path / "c"), "--no-figures", *SHORT
    )
    assert a.returncode == b.returncode == c.returncode == 0
    pa, pb, pc = (np.load(tmp_path / k / "trajectory.npz")["p"] for k in "abc")
    np.testing.assert_array_equal(pa, pb)
    assert not np.array_equal(pa[0], pc[0])  # another trial starts from other noisy positions


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "no-such-scenario"], "no-such-scenario"),
        (["run", "paper-open", "--method", "magic"], "run.method"),
        (["run", "paper-open", "--field", "vortex"], "run.field"),
        (["run", "paper-open", "--set", "sim.dt_s=-1"], "sim.dt_s"),
        (["run", "paper-open", "--set", "sim.nope=1"], "sim.nope"),
        (["run", "paper-open", "--set", "garbage"], "key=value"),
        (["run", "paper-open", "--set", "control.k_u1=nan"], "control.k_u1"),
        (["scenarios", "show", "nope"], "nope"),
        (["run", "paper-open", "--seed", "-1"], "--seed"),
        (["run", "paper-open", "--bogus"], "--bogus"),
        (["run"], "scenario"),
        (["compare", "paper-open", "--methods", "dpaf-sa,nope", "--out", "x"], "nope"),
        (["hil", "demo", "paper-open", "--speed", "abc"], "--speed"),
        (["hil", "sim", "paper-open", "--profile", "nope"], "--profile"),
        (["bench", "--json", "/nonexistent-dir/bench.json"], "--json: folder"),
        (["bench", "--json", "/tmp"], "is a folder"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, needle, cli_in_process, tmp_path):
    r = cli_in_process(*args, cwd=tmp_path)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert needle in lines[0] and "Traceback" not in r.stderr


def test_bad_scenario_file(tmp_path, cli_in_process):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "name: x\nformation: {shape: line}\n"
        "vehicles:\n  initial_positions_m: [[0, 0, 0], [0, 0, 0.1]]\n"
    )
    r = cli_in_process("run", str(bad), cwd=tmp_path)
    assert r.returncode == 2
    assert "vehicles.initial_positions_m" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_refuses_a_foreign_folder(tmp_path, cli_in_process):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    r = cli_in_process("run", "paper-open", "--out", str(foreign), *SHORT)
    assert r.returncode == 2 and "not a dpafsa run folder" in r.stderr
    assert (foreign / "thesis.tex").read_text() == "precious"


def _wait_for(stream, needle: bytes, timeout_s: float) -> bytes:
    """Bytes read from ``stream`` until ``needle`` appears (or EOF / the time limit)."""
    seen = bytearray()
    done = threading.Event()

    def read():
        while needle not in seen:
            chunk = os.read(stream.fileno(), 4096)
            if not chunk:
                break
            seen.extend(chunk)
        done.set()

    threading.Thread(target=read, daemon=True).start()
    done.wait(timeout_s)
    return bytes(seen)


def test_interrupted_run_leaves_no_complete_looking_folder(tmp_path):
    out = tmp_path / "killed"
    # stderr is a pipe: TTY_COMPATIBLE/TTY_INTERACTIVE make rich draw the run's progress
    # bar there, which it does only once the simulation reports steps (after ~1 s)
    env = {**os.environ, "TTY_COMPATIBLE": "1", "TTY_INTERACTIVE": "1", "COLUMNS": "120"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "dpafsa.cli", "run", "paper-obstacles", "--out", str(out)]
        # every SA event annealed (no certified skip): ~40 s of simulation, surely killed mid-run
        + ["--set", "sim.t_end_s=3000", "--set", "allocation.sa.certify=false"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    try:
        seen = _wait_for(proc.stderr, b"paper-obstacles / dpaf-sa", timeout_s=240)
        assert b"paper-obstacles / dpaf-sa" in seen, seen[-500:]  # the run had started
        assert proc.poll() is None  # and had not finished
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    assert not out.exists() or not (out / "metrics.json").exists()


def test_scenarios_list_and_show(cli_in_process):
    r = cli_in_process("scenarios")
    assert r.returncode == 0
    for name in ("paper-open", "paper-obstacles", "apf-trap"):
        assert name in r.stdout
    r = cli_in_process("scenarios", "show", "paper-obstacles")
    assert r.returncode == 0 and "not in the paper" in r.stdout and "obstacles:" in r.stdout


def test_console_script_is_installed():
    exe = Path(sys.executable).with_name("dpafsa")
    assert exe.exists() and os.access(exe, os.X_OK)


def test_failure_while_writing_leaves_nothing(tmp_path, monkeypatch):
    """A run folder appears whole or not at all (staged, then renamed)."""
    import dpafsa.viz.figures as figures
    from dpafsa.experiments.run_folder import write_run_folder
    from dpafsa.experiments.runner import resolved_yaml, run_config
    from dpafsa.scenario import load_scenario

    cfg = load_scenario("paper-open", overrides=["sim.t_end_s=1"])
    outcome = run_config(cfg)

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(figures, "save_run_figures", boom)
    with pytest.raises(RuntimeError):
        write_run_folder(
            tmp_path / "run",
            scenario_yaml=resolved_yaml(cfg),
            trajectory=outcome.result.trajectory,
            metrics=outcome.metrics_document(),
        )
    assert list(tmp_path.iterdir()) == []


def test_bench_sa_row_and_host_record():
    from dpafsa.bench.record import host_info
    from dpafsa.bench.runs import bench_sa_reallocation

    row = bench_sa_reallocation(n_calls=25)
    assert row["name"] == "sa_reallocation_n8" and row["unit"] == "ms" and row["calls"] == 25
    assert 0 < row["median"] <= row["p99"]
    assert row["optimal_fraction"] == 1.0  # every call found the Hungarian optimum
    host = host_info()
    assert {"dpafsa", "python", "numpy", "scipy", "numba", "cpu", "cpus", "date_utc"} <= set(host)
