"""The scripts in examples/ run (on reduced sizes: --quick) and produce what they promise.

Running an example only proves it does not crash; the API they use is tested
with oracles in tests/test_api.py.  Each script's ``main(argv)`` runs in this
process (a new interpreter would only add ~2 s of imports per example; the
in-process run is the same code path as ``python examples/NAME.py``).
"""

from __future__ import annotations

import json
from pathlib import Path

from example_scripts import load_example


def _run(name: str, out: Path, capsys) -> str:
    load_example(name).main(["--quick", "--out", str(out)])
    return capsys.readouterr().out


def test_single_run(tmp_path, capsys):
    out = tmp_path / "single"
    text = _run("single_run.py", out, capsys)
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


def test_custom_allocator_is_compared_with_the_paper_methods(tmp_path, capsys):
    from dpafsa import methods
    from dpafsa.allocation import registry

    out = tmp_path / "custom"
    try:  # the script registers an allocator and a method in this process: undone below
        text = _run("custom_allocator.py", out, capsys)
    finally:
        registry._REGISTRY.pop("hysteresis-hungarian", None)
        methods.METHODS.pop("hysteresis-dp", None)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["methods"] == ["hysteresis-dp", "hungarian-dp", "dpaf-sa"]
    for m in manifest["methods"]:
        assert len(list((out / "trials" / m).glob("trial-*.json"))) == 2
    assert (out / "my_boxplots.png").stat().st_size > 1000
    assert "6 run now, 0 reused" in text


def test_sweep_heatmap(tmp_path, capsys):
    out = tmp_path / "sweep"
    text = _run("sweep_heatmap.py", out, capsys)
    assert (out / "heatmap_t_conv.png").stat().st_size > 1000
    assert len(list((out / "points").iterdir())) == 4
    assert "mean T_Conv [s]" in text


def test_plot_mcap_reads_the_file_alone(tmp_path, cli_in_process):
    """examples/plot_mcap.py: /tf positions read back from run.mcap equal trajectory.npz."""
    import numpy as np

    plot_mcap = load_example("plot_mcap.py")

    run = cli_in_process("run", "paper-open", "--set", "sim.t_end_s=4", "--no-figures",
                         "--mcap", "--out", tmp_path / "r")  # fmt: skip
    assert run.returncode == 0, run.stderr
    got = plot_mcap.read_mcap(tmp_path / "r" / "run.mcap")
    traj = np.load(tmp_path / "r" / "trajectory.npz")
    assert np.allclose(got["t"], traj["t"], rtol=0, atol=1e-9)  # log times are whole ns
    assert np.array_equal(got["paths"]["uav0"], traj["p"][:, 0])
    assert np.array_equal(got["paths"]["leader"], traj["leader_p"])
    plot_mcap.main([str(tmp_path / "r" / "run.mcap"), "--out", str(tmp_path / "f.png")])
    assert (tmp_path / "f.png").stat().st_size > 1000
