"""Compile (and cache) every numba kernel once: ``python -m dpafsa.experiments.warmup``.

``make install`` runs it, so the first simulation after an install, a test run
or a worker process loads compiled code from numba's cache instead of
compiling for about a minute.  It flies a few tiny problems that reach every
kernel signature: the compiled step with and without the escape and the
safety filter, the cell list above 64 vehicles, the separation metrics and the
SA allocator.  Nothing is written except numba's cache files.
"""

from __future__ import annotations

import time


def warm_up() -> float:
    """Run the tiny problems; return the wall time [s]."""
    from dpafsa.experiments.runner import run_config
    from dpafsa.scenario import load_scenario

    t0 = time.perf_counter()
    safe = "safety.filter=decentralized"
    runs = [
        ("paper-obstacles", ["run.method=dpaf-sa", "sim.t_end_s=0.5"]),
        ("apf-trap", ["run.method=dpaf-sa", "sim.t_end_s=0.5"]),
        ("paper-obstacles", ["run.method=static", "sim.t_end_s=0.3", safe]),
        (
            "large-swarm",
            ["run.method=hungarian-dp", "sim.t_end_s=0.1", "vehicles.initial_grid.n=80", safe],
        ),
    ]
    for scenario, overrides in runs:
        run_config(load_scenario(scenario, overrides=overrides))
    _warm_envs()
    return time.perf_counter() - t0


def _warm_envs() -> None:
    """The learning environments' multi-world step (its own kernels), if the extra is installed."""
    import importlib.util

    if importlib.util.find_spec("gymnasium") is None:
        return
    import numpy as np

    from dpafsa.envs import WorldBatch
    from dpafsa.scenario import load_scenario

    for method in ("dpaf-sa", "static"):
        cfg = load_scenario(
            "paper-obstacles", overrides=[f"run.method={method}", "sim.t_end_s=0.2"]
        )
        batch = WorldBatch(cfg, n_worlds=2)
        batch.reset(np.arange(2), np.arange(2))
        batch.step(np.zeros((2, batch.n_vehicles, 3)))


if __name__ == "__main__":
    print(f"dpafsa: numba kernels compiled and cached in {warm_up():.1f} s")
