"""The scripts in examples/ run (on reduced sizes: --quick) and produce what they promise.

Running an example only proves it does not crash; the API they use is tested
with oracles in tests/test_api.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _run(name: str, out: Path) -> str:
    r = subprocess.run(
        [sys.executable, str(EXAMPLES / name), "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=out.parent,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def test_single_run(tmp_path):
    out = tmp_path / "single"
    text = _run("single_run.py", out)
    for name in ("scenario.yaml", "metrics.json", "trajectory.npz", "altitude.png"):
        assert (out / name).is_file(), name
    assert sorted(p.name for p in (out / "figures").glob("*.png")) == [
        "axis_errors.png",
        "formation_error.png",
        "trajectories_3d.png",
    ]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["method"] == "dpaf-sa" and doc["metrics"]["n_samples"] == 501  # 10 s at 0.02 s
    assert f"d_min_m      {doc['metrics']['d_min_m']}" in text


def test_custom_allocator_is_compared_with_the_paper_methods(tmp_path):
    out = tmp_path / "custom"
    text = _run("custom_allocator.py", out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["methods"] == ["hysteresis-dp", "hungarian-dp", "dpaf-sa"]
    for m in manifest["methods"]:
        assert len(list((out / "trials" / m).glob("trial-*.json"))) == 2
    assert (out / "my_boxplots.png").stat().st_size > 1000
    assert "6 run now, 0 reused" in text


def test_sweep_heatmap(tmp_path):
    out = tmp_path / "sweep"
    text = _run("sweep_heatmap.py", out)
    assert (out / "heatmap_t_conv.png").stat().st_size > 1000
    assert len(list((out / "points").iterdir())) == 4
    assert "mean T_Conv [s]" in text


def test_plot_mcap_reads_the_file_alone(tmp_path):
    """examples/plot_mcap.py: /tf positions read back from run.mcap equal trajectory.npz."""
    sys.path.insert(0, str(EXAMPLES))
    try:
        import plot_mcap
    finally:
        sys.path.remove(str(EXAMPLES))
    import numpy as np

    run = subprocess.run(
        [sys.executable, "-m", "dpafsa.cli", "run", "paper-open", "--set", "sim.t_end_s=4",
         "--no-figures", "--mcap", "--out", str(tmp_path / "r")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    got = plot_mcap.read_mcap(tmp_path / "r" / "run.mcap")
    traj = np.load(tmp_path / "r" / "trajectory.npz")
    assert np.allclose(got["t"], traj["t"], rtol=0, atol=1e-9)  # log times are whole ns
    assert np.array_equal(got["paths"]["uav0"], traj["p"][:, 0])
    assert np.array_equal(got["paths"]["leader"], traj["leader_p"])
    plot_mcap.main([str(tmp_path / "r" / "run.mcap"), "--out", str(tmp_path / "f.png")])
    assert (tmp_path / "f.png").stat().st_size > 1000
