"""swarm-10k smoke test (a few steps of 10,000 vehicles) and summary-only run folders."""

import json

import numpy as np

from dpafsa.experiments.runner import run_config
from dpafsa.scenario import load_scenario


def test_swarm_10k_a_few_steps():
    cfg = load_scenario("swarm-10k", overrides=["sim.t_end_s=0.1"])
    out = run_config(cfg)
    tr = out.result.trajectory
    assert tr.p.shape[1] == 10_000 and out.result.alloc_status == {"ok": 1}
    s = tr.slot_of[0]
    assert np.unique(s).size == 10_000 and s.min() >= 0  # one exact assignment, a permutation
    assert out.metrics.collisions == 0
    # three slot sets stacked: grid, rings, grid
    assert tr.slots.shape == (30_000, 3)


def test_run_summary_only(tmp_path, cli_in_process):
    dest = tmp_path / "r"
    proc = cli_in_process("run", "paper-open", "--set", "sim.t_end_s=2", "--summary-only",
                          "--out", dest)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in dest.iterdir()) == ["metrics.json", "scenario.yaml"]
    assert json.loads((dest / "metrics.json").read_text())["metrics"]["n_uav"] == 8
