"""Allocation inside the compiled loop (control/pipeline.allocate) against the Python path.

A built-in allocator (static, hungarian, sa, consistent, sa-penalised) runs its
allocation events inside ``pipeline.advance``; the same allocator behind a
wrapper without its compiled event (``kernel_spec``) runs them in Python
(``AllocationMemory._allocate``).  Oracle: the two fly the same trajectory bit
for bit, count the same allocator statuses and leave the run's Generator in the
same state (the SA seeds are drawn from one stream either way).
"""

from __future__ import annotations

import importlib
from dataclasses import replace

import numpy as np
import pytest

from dpafsa.scenario import build_problem, load_scenario
from dpafsa.sim import simulate

simulate_module = importlib.import_module("dpafsa.sim.simulate")  # the module, not the function


class _PythonSide:
    """The same allocator without its compiled event: every allocation runs in Python."""

    def __init__(self, inner) -> None:
        self._inner = inner

    def allocate(self, cost, previous, *, rng, context=None):
        return self._inner.allocate(cost, previous, rng=rng, context=context)

    def __getattr__(self, name):
        if name == "kernel_spec":
            raise AttributeError(name)
        return getattr(self._inner, name)


CASES = {
    "static": ("paper-obstacles", ["run.method=static", "sim.t_end_s=20"]),
    "hungarian-dp": ("paper-obstacles", ["run.method=hungarian-dp", "sim.t_end_s=20"]),
    "dpaf-sa": ("paper-open", ["run.method=dpaf-sa", "sim.t_end_s=8"]),
    "consistent-dp": ("apf-trap", ["run.method=consistent-dp", "sim.t_end_s=20"]),
    "dpaf-sa-penalised": ("paper-open", ["run.method=dpaf-sa-penalised", "sim.t_end_s=8"]),
    "failures": (
        "paper-open",
        [
            "run.method=dpaf-sa",
            "sim.t_end_s=8",
            "faults.vehicle_failures=[{vehicle: 2, t_s: 3.0}, {vehicle: 5, t_s: 6.01}]",
        ],
    ),  # fmt: skip
    "noisy": ("paper-obstacles-noisy", ["run.method=dpaf-sa", "sim.t_end_s=6"]),
}


def _count_calls(monkeypatch):
    calls = []
    real = simulate_module._ADVANCE

    def counting(*args):
        out = real(*args)
        calls.append(out[2])
        return out

    monkeypatch.setattr(simulate_module, "_ADVANCE", counting)
    return calls


@pytest.mark.parametrize("name", sorted(CASES))
def test_allocation_in_the_loop_equals_the_python_path(name, monkeypatch):
    scenario, over = CASES[name]
    cfg = load_scenario(scenario, overrides=over)
    prob = build_problem(cfg, method=cfg.run.method, field=None, rng=None)
    calls = _count_calls(monkeypatch)
    rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
    a = simulate(prob, rng=rng_a)
    in_kernel_calls = len(calls)
    b = simulate(replace(prob, allocator=_PythonSide(prob.allocator)), rng=rng_b)
    ta, tb = a.trajectory, b.trajectory
    for key in ("p", "v", "u", "slot_of", "alive"):
        np.testing.assert_array_equal(getattr(ta, key), getattr(tb, key), err_msg=key)
    assert a.alloc_status == b.alloc_status and a.escape == b.escape
    assert rng_a.bit_generator.state == rng_b.bit_generator.state
    # the in-kernel events are counted but not timed; the Python ones are timed
    assert len(a.alloc_times_s) == len(b.alloc_times_s) == sum(a.alloc_status.values())
    assert np.isnan(a.alloc_times_s).all() and np.isfinite(b.alloc_times_s).all()
    # one kernel call for the whole run, plus one per escape proposal (Python draws)
    assert calls[:in_kernel_calls].count(simulate_module.pipeline.EV_ALLOC) == 0
    n_draws = calls[:in_kernel_calls].count(simulate_module.pipeline.EV_DRAWS)
    assert in_kernel_calls == 1 + n_draws
    assert len(calls) - in_kernel_calls > sum(b.alloc_status.values())  # Python: one per event


def test_progress_pauses_the_loop_without_changing_the_flight():
    cfg = load_scenario("paper-obstacles", overrides=["run.method=hungarian-dp", "sim.t_end_s=10"])
    prob = build_problem(cfg, method="hungarian-dp", field=None, rng=None)
    seen = []
    a = simulate(prob, rng=np.random.default_rng(0), progress=lambda k, n: seen.append((k, n)))
    b = simulate(prob, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(a.trajectory.p, b.trajectory.p)
    ks = [k for k, _ in seen]
    assert ks == sorted(ks) and ks[-1] == prob.n_steps
    assert len(ks) >= simulate_module.PROGRESS_CHUNKS  # shown while the kernel flies
