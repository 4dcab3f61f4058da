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

#: The methods a local worker process is warmed for (the paper's three; others load on use).
WORKER_METHODS = ("dpaf-sa", "hungarian-dp", "static")


def warm_worker(*, figures: bool = True) -> None:
    """Load what a trial of ``dpafsa compare`` needs, as a local worker would on its first trial.

    Run once in the forkserver that forks the local worker processes
    (:mod:`dpafsa.experiments.worker_preload`), so every worker starts with the
    modules imported and the kernels of a paper-obstacles trial of
    :data:`WORKER_METHODS` loaded from numba's cache, instead of each loading
    them again.  ``figures`` also imports :mod:`dpafsa.viz.figures` (matplotlib),
    which the workers use to draw a compare's figures.  It flies 0.5 s of one
    trial per method through :func:`~dpafsa.experiments.trials.run_trial` (the
    workers' own path) and writes nothing; a worker computes the same numbers
    with or without it (every trial builds its own generators from its seed).
    """
    from dpafsa.experiments.montecarlo import resolve_scenario  # the module workers unpickle
    from dpafsa.experiments.trials import TrialTask, run_trial

    _, text = resolve_scenario("paper-obstacles", overrides=["sim.t_end_s=0.5"])
    for method in WORKER_METHODS:
        run_trial(TrialTask(text, method, 0, 0))
    if figures:
        try:
            import dpafsa.viz.figures  # noqa: F401
        except ImportError:  # viz is optional: the workers then skip the figures
            pass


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
    _warm_companion()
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


def _warm_companion() -> None:
    """The HIL companion's compiled parts (what ``Mission.warm_up`` runs before a flight):
    the controller's one-step path, the state extrapolation, the setpoint shaper and the
    MAVLink framing, with the argument types the companion uses, so that a first flight
    loads them from the cache instead of compiling while its vehicles wait."""
    import numpy as np

    from dpafsa.control.controller import FormationController
    from dpafsa.hil.companion.session import extrapolate_states
    from dpafsa.hil.companion.shaper import SetpointShaper
    from dpafsa.hil.frames import ned_to_enu
    from dpafsa.hil.mavlink.batch import BatchDecoder
    from dpafsa.scenario import load_scenario
    from dpafsa.scenario.build import build_problem

    BatchDecoder().warm_up()
    n = 4
    p, v, age = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    origin = np.array([np.zeros(3) for _ in range(n)])
    extrapolate_states(ned_to_enu(np.zeros((n, 6)).reshape(n, 2, 3)), origin,
                       np.full(n, np.nan), np.zeros(n), 0.0, 1.0, 0.03, p, v, age)  # fmt: skip
    alive = np.ones(n, dtype=bool)
    SetpointShaper(mode="integrated", v_max_mps=8.0).velocity_setpoints(
        np.zeros((n, 3)), np.zeros((n, 3)), 0.02, alive
    )
    for method in ("dpaf-sa", "hungarian-dp"):
        cfg = load_scenario("paper-obstacles", overrides=[f"run.method={method}"])
        prob = build_problem(cfg)
        ctrl = FormationController(prob, rng=np.random.default_rng(0))
        q = np.array(prob.p0, dtype=np.float64)
        live = np.ones(q.shape[0], dtype=bool)
        for k in range(3):
            ctrl.step(k * prob.alloc_period_s, q, np.zeros_like(q), live)
        ctrl.recorded_leader(*prob.leader.state(0.0), q, np.zeros_like(q), live)


if __name__ == "__main__":
    print(f"dpafsa: numba kernels compiled and cached in {warm_up():.1f} s")
