"""One run end to end: scenario config -> Problem -> simulate -> metrics (no files)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dpafsa import __version__
from dpafsa.metrics import compute_metrics_with_error
from dpafsa.metrics.consistency import slot_sets_of
from dpafsa.scenario import build_problem, dump_scenario, trial_rngs
from dpafsa.sim import Problem, SimResult, simulate


@dataclass(frozen=True)
class RunOutcome:
    """A finished run: its resolved config, problem, simulation and metrics; ``error_m`` the
    formation error E(t) (T,) [m] the metrics were taken from (None: not kept)."""

    config: object
    problem: Problem
    result: SimResult
    metrics: object
    error_m: np.ndarray | None = None

    def metrics_document(self) -> dict:
        """The ``metrics.json`` content.

        Deterministic for a given seed except the wall-clock parts: the
        ``timing`` block and ``metrics.alloc_ms_median`` / ``alloc_ms_p99``
        (see ``experiments.montecarlo.deterministic_view``).
        """
        cfg = self.config
        res = self.result
        alloc = res.alloc_times_s
        timed = alloc[~np.isnan(alloc)]  # NaN: allocated inside the compiled loop, not timed
        doc = {
            "scenario": cfg.name,
            "method": cfg.run.method,
            "field": self.problem.meta.get("field"),
            # the reference the allocation used (allocation.centre, or the preset's reading)
            "allocation_centre": self.problem.centre,
            # the weight of the dynamic virtual centre in this method's Eq. 8 and what the
            # metrics measured against (control.virtual_centre_*, metrics.reference)
            "virtual_centre_weight": self.problem.virtual_centre_weight,
            "metrics_reference": self.problem.metrics_reference,
            "seed": cfg.run.seed,
            "trial": cfg.run.trial,
            "version": __version__,
            "status": str(self.metrics.status),
            "sim_status": str(res.status),
            "sim_message": res.message,
            "metrics": self.metrics.to_dict(),
            "allocator_status_counts": res.alloc_status,
            "escape": res.escape,
            "safety_filter": res.safety,
            "milp": {k: v for k, v in res.milp.items() if k != "timing"},
            "timing": {
                "wall_time_s": res.wall_time_s,
                "n_allocations": int(len(alloc)),
                "alloc_ms_median": float(np.median(timed) * 1e3) if len(timed) else None,
                "alloc_ms_p99": float(np.percentile(timed, 99) * 1e3) if len(timed) else None,
                "milp": res.milp.get("timing", {}),
            },
        }
        return doc


def run_problem(cfg) -> tuple[Problem, np.random.Generator]:
    """The problem a config's ``run`` section flies, and the simulation's generator.

    ``run.trial`` None: the nominal scenario and a generator from ``run.seed``;
    otherwise Monte Carlo trial ``run.trial``'s randomised problem and its
    simulation generator (:func:`~dpafsa.scenario.seeding.trial_rngs`). The same
    config always gives the same problem (``dpafsa export`` rebuilds a run's
    obstacles this way).
    """
    run = cfg.run
    if run.trial is None:
        scen_rng, sim_rng = None, np.random.default_rng(np.random.SeedSequence(run.seed))
    else:
        scen_rng, sim_rng = trial_rngs(run.seed, run.trial)
    method = run.method
    if method.startswith("policy:"):  # a learnt policy flies its file's preset
        from dpafsa.policies import base_method

        method = base_method(method)
    problem = build_problem(cfg, method=method, field=run.field, rng=scen_rng)
    return problem, sim_rng


def run_config(
    cfg,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> RunOutcome:
    """Run a validated scenario config using its ``run`` section (method, field, seed, trial)."""
    if cfg.run.method.startswith("policy:"):  # a learnt policy (dpafsa.policies)
        from dpafsa.envs.policy import fly_policy
        from dpafsa.policies import load_policy, policy_path

        policy = load_policy(policy_path(cfg.run.method))
        problem, result = fly_policy(cfg, policy, seed=cfg.run.seed, trial=cfg.run.trial)
    else:
        problem, sim_rng = run_problem(cfg)
        result = simulate(problem, rng=sim_rng, progress=progress)
    metrics, error_m = compute_metrics_with_error(
        result.trajectory,
        obstacles=problem.obstacles,
        r_o_m=problem.r_o_m,
        d_min_m=problem.d_min_m,
        eps_m=problem.eps_m,
        alloc_times_s=result.alloc_times_s,
        centre=problem.centre,
        planar_centre=problem.planar_centre,
        slot_sets=slot_sets_of(problem.epochs),
    )
    return RunOutcome(cfg, problem, result, metrics, error_m)


def resolved_yaml(cfg) -> str:
    """The run's fully resolved scenario (reproduces it with ``dpafsa run``).

    With ``allocation.centre: method`` a comment line says which reference
    ``run.method``'s preset gives (metrics.json has it as ``allocation_centre``).
    """
    text = dump_scenario(cfg)
    if cfg.allocation.centre != "method":
        return text
    from dpafsa.methods import resolve_method
    from dpafsa.scenario import allocation_centre

    try:
        used = allocation_centre(cfg, resolve_method(cfg.run.method))
    except ValueError:  # an unknown method fails later, where the run is built
        return text
    head, _, body = text.partition("\n")
    return (
        f"{head}\n# allocation.centre: method -> {used} (the reading of run.method "
        f"{cfg.run.method!r}; docs/MODEL.md)\n{body}"
    )
