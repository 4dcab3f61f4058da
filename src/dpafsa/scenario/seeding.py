"""Seeding: which ``numpy.random.Generator`` drives what (STYLE.md "Randomness is passed in").

A plain run (no trial index) uses one generator, for the simulation
(stochastic allocators such as SA and the escape draw from it):

    sim_rng = default_rng(SeedSequence(seed))

Monte Carlo trial ``t`` of root seed ``s`` uses the child sequence
``SeedSequence(entropy=s, spawn_key=(t,))`` -- exactly the ``t``-th child of
``SeedSequence(s).spawn(n)`` for any n > t, so a trial can be rerun alone and
a distributed run equals a local one -- split into two independent streams:

    scenario_ss, sim_ss = SeedSequence(entropy=s, spawn_key=(t,)).spawn(2)
    scenario_rng = default_rng(scenario_ss)   # randomisation: a per-trial random obstacle
                                              # field, obstacle jitter, start noise (in order)
    sim_rng = default_rng(sim_ss)             # the run itself: allocator, escape

The two streams are separate so that changing the randomisation (e.g. its
sigma) never shifts the allocator's random numbers and vice versa.
"""

from __future__ import annotations

import numpy as np

__all__ = ["run_rng", "trial_rngs", "trial_seed_sequence"]


def _check_index(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{name}: must be an integer >= 0, got {value!r}")
    return int(value)


def trial_seed_sequence(seed: int, trial: int) -> np.random.SeedSequence:
    """``SeedSequence(entropy=seed, spawn_key=(trial,))``, the trial's root sequence."""
    return np.random.SeedSequence(
        entropy=_check_index("seed", seed), spawn_key=(_check_index("trial", trial),)
    )


def trial_rngs(seed: int, trial: int) -> tuple[np.random.Generator, np.random.Generator]:
    """``(scenario_rng, sim_rng)`` for Monte Carlo trial ``trial`` of root ``seed``.

    ``scenario_rng`` goes to ``build_problem(cfg, rng=...)`` (randomisation),
    ``sim_rng`` to ``simulate(problem, rng=...)``.  Deterministic in
    (seed, trial); different trials give independent streams.
    """
    scenario_ss, sim_ss = trial_seed_sequence(seed, trial).spawn(2)
    return np.random.default_rng(scenario_ss), np.random.default_rng(sim_ss)


def run_rng(seed: int) -> np.random.Generator:
    """Generator of a plain (non-trial) run: ``default_rng(SeedSequence(seed))``."""
    return np.random.default_rng(np.random.SeedSequence(_check_index("seed", seed)))
