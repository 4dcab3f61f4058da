"""Regenerate the golden trajectories (run by hand after an intended numerical change).

    .venv/bin/python tests/make_golden.py [NAME ...]

Each golden file is a short deterministic run; tests/test_golden.py compares a
fresh run against it with explicit tolerances.  Regenerating is a decision:
say why in the commit message.
"""

import sys
from pathlib import Path

import numpy as np

from dpafsa.experiments.runner import run_config
from dpafsa.scenario import load_scenario

GOLDEN = {
    "paper-open-dpaf-sa-6s": ("paper-open", ["run.method=dpaf-sa", "sim.t_end_s=6"]),
    # allocation.centre pinned to the centroid: this file predates the per-method
    # reading (allocation.centre: method) and still holds bit for bit under the override
    "paper-obstacles-hungarian-dp-trial3-6s": (
        "paper-obstacles",
        ["run.method=hungarian-dp", "run.trial=3", "sim.t_end_s=6", "allocation.centre=centroid"],
    ),
    # the scenario's own reading (centre: method -> hungarian-dp on the leader's slots):
    # another initial assignment in this trial (vehicles 0 and 4 swap slots)
    "paper-obstacles-hungarian-dp-leader-trial3-6s": (
        "paper-obstacles",
        ["run.method=hungarian-dp", "run.trial=3", "sim.t_end_s=6"],
    ),
    "apf-trap-dpaf-sa-20s": ("apf-trap", ["run.method=dpaf-sa", "sim.t_end_s=20"]),
}


def golden_run(name: str):
    scenario, overrides = GOLDEN[name]
    return run_config(load_scenario(scenario, overrides=overrides)).result.trajectory


if __name__ == "__main__":
    out = Path(__file__).with_name("golden")
    out.mkdir(exist_ok=True)
    names = sys.argv[1:] or list(GOLDEN)  # regenerate only the named files, or all
    for name in names:
        tr = golden_run(name)
        every = max(1, len(tr.t) // 60)  # keep the files small: ~60 samples
        np.savez_compressed(
            out / f"{name}.npz", t=tr.t[::every], p=tr.p[::every], slot_of=tr.slot_of[::every]
        )
        print("wrote", out / f"{name}.npz")
