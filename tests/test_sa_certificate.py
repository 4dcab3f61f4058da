"""The SA's certified skip (``annealing_kernels.warm_start_certified``, ``certify``).

Oracles: brute force over every assignment (the certificate holds only where the
warm start is the unique optimum by a clear gap, and holds wherever it is by a
wide one), the anneal itself (``certify=True`` gives the slots, cost bits and
generator state of ``certify=False``, on problems where the warm start is the
optimum, is not, or ties), and a whole flight with and without it.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dpafsa.allocation.annealing import SimulatedAnnealingAllocator
from dpafsa.allocation.annealing_kernels import CERTIFY_REL, warm_start_certified
from dpafsa.allocation.consistent import PenalisedAnnealingAllocator
from dpafsa.allocation.event_kernels import Previous, allocate_event
from dpafsa.allocation.pcg64 import export_state, import_state

_QUICK = dict(t_initial=20.0, cooling=0.8, inner_iterations=20, t_min=0.05)


def _energies(cost):
    """Every assignment of the N vehicles to distinct slots and its energy."""
    n, s = cost.shape
    for slots in itertools.permutations(range(s), n):
        yield np.array(slots, dtype=np.int64), float(sum(cost[i, slots[i]] for i in range(n)))


@st.composite
def _problems(draw, max_slots=6):
    s = draw(st.integers(2, max_slots))
    n = draw(st.integers(1, s))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["continuous", "ties", "flat", "scaled"]))
    if kind == "ties":
        cost = rng.integers(0, 3, size=(n, s)).astype(np.float64)
    elif kind == "flat":
        cost = np.full((n, s), 2.5)
    else:
        cost = rng.uniform(0.0, 10.0, size=(n, s))
        if kind == "scaled":
            cost *= 10.0 ** draw(st.integers(-6, 6))
    # warm start: the optimum (the case the certificate is for), or any permutation
    if draw(st.booleans()):
        best = min(_energies(cost), key=lambda se: se[1])[0]
        prev = best
    else:
        prev = rng.permutation(s)[:n].astype(np.int64)
    return np.ascontiguousarray(cost), prev


@settings(max_examples=200, deadline=None)
@given(_problems())
def test_certificate_against_brute_force(problem):
    cost, prev = problem
    e_prev = float(sum(cost[i, prev[i]] for i in range(len(prev))))
    others = [e for slots, e in _energies(cost) if not np.array_equal(slots, prev)]
    margin = CERTIFY_REL * float(np.abs(cost).max(axis=1).sum())
    runner_up = min(others) if others else np.inf
    certified = warm_start_certified(cost, prev)
    if certified:  # sound: prev is the unique optimum by more than the margin (less rounding)
        assert runner_up - e_prev > margin * (1 - 1e-6)
    if runner_up - e_prev > 2 * margin + 1e-12 * abs(e_prev):  # complete where the gap is wide
        assert certified


def test_ties_and_flat_costs_are_never_certified():
    cost = np.array([[1.0, 1.0, 3.0], [1.0, 1.0, 3.0]])  # slots 0 and 1 interchangeable
    assert not warm_start_certified(cost, np.array([0, 1]))
    assert not warm_start_certified(np.zeros((3, 3)), np.array([0, 1, 2]))
    near = np.array([[0.0, 1.0], [1.0, 0.0 + 2.0 - 1e-12]])  # runner-up within 1e-12 m
    assert not warm_start_certified(near, np.array([0, 1]))
    clear = np.array([[0.0, 1.0], [1.0, 0.0]])
    assert warm_start_certified(clear, np.array([0, 1]))
    assert not warm_start_certified(clear, np.array([1, 0]))  # not the optimum


def _allocators(certify):
    return [
        SimulatedAnnealingAllocator(**_QUICK, certify=certify),
        PenalisedAnnealingAllocator(price_m=0.4, **_QUICK, certify=certify),
    ]


@settings(max_examples=120, deadline=None)
@given(_problems(max_slots=9), st.integers(0, 2**64 - 1), st.integers(0, 1))
def test_certify_changes_no_answer(problem, seed, which):
    """certify=True: the slots, cost bits and generator state of every move run."""
    cost, prev = problem
    on, off = _allocators(True)[which], _allocators(False)[which]
    r_on, r_off = np.random.default_rng(seed), np.random.default_rng(seed)
    a_on = on.allocate(cost, prev.copy(), rng=r_on)
    a_off = off.allocate(cost, prev.copy(), rng=r_off)
    np.testing.assert_array_equal(a_on.slot_of, a_off.slot_of)
    assert np.float64(a_on.cost).view(np.int64) == np.float64(a_off.cost).view(np.int64)
    assert r_on.bit_generator.state == r_off.bit_generator.state
    assert not a_off.info["certified"]
    if a_on.info["certified"]:
        np.testing.assert_array_equal(a_on.slot_of, prev)
        assert (a_on.info["accepted"], a_on.info["outer_steps"], a_on.n_evals) == (-1, 0, 0)
    # the compiled event takes the same path as the Python allocator
    state = export_state(np.random.default_rng(seed))
    ev = allocate_event(cost, Previous(prev.copy(), True), state, on.kernel_spec(cost.shape[1]))
    np.testing.assert_array_equal(ev.slot_of, a_on.slot_of)
    assert ev.n_evals == a_on.n_evals
    r_k = np.random.default_rng(0)
    import_state(r_k, state)
    assert r_k.bit_generator.state == r_on.bit_generator.state


def test_a_converged_event_is_certified():
    """A formation near its slots: the warm start is certified, the moves skipped."""
    rng = np.random.default_rng(3)
    slots = rng.uniform(-10, 10, size=(8, 3))
    p = slots + rng.normal(scale=0.05, size=(8, 3))
    cost = np.linalg.norm(p[:, None, :] - slots[None, :, :], axis=2)
    res = SimulatedAnnealingAllocator().allocate(cost, np.arange(8), rng=np.random.default_rng(1))
    assert res.info["certified"] and res.n_evals == 0
    np.testing.assert_array_equal(res.slot_of, np.arange(8))


@pytest.mark.parametrize("scenario", ["paper-open", "paper-obstacles"])
def test_a_flight_is_bit_identical_with_and_without_the_certificate(scenario):
    from dpafsa.scenario import build_problem, load_scenario
    from dpafsa.sim import simulate

    flights = []
    for certify in ("true", "false"):
        over = ["run.method=dpaf-sa", "sim.t_end_s=30", f"allocation.sa.certify={certify}"]
        cfg = load_scenario(scenario, overrides=over)
        prob = build_problem(cfg, method="dpaf-sa", field=None, rng=None)
        rng = np.random.default_rng(11)
        flights.append((simulate(prob, rng=rng), rng.bit_generator.state))
    (a, state_a), (b, state_b) = flights
    for key in ("p", "v", "u", "slot_of", "alive"):
        assert getattr(a.trajectory, key).tobytes() == getattr(b.trajectory, key).tobytes(), key
    assert a.alloc_status == b.alloc_status and state_a == state_b
