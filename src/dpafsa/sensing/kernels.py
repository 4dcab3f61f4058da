"""Compiled per-step sensing: measured own state and the neighbour "last received" view.

Call order at control step k (k = 0, 1, 2, ... in sequence), for a compiled loop::

    m = measure_state(k, p, v, meas_steps, errors, cursor, held)
    if exchange:
        exchange_states(k, m, held, ring, ring_m, last_rx, rx_step, marks,
                        latency_steps, loss_p, loss_seeds)

``held[:, :3]`` / ``held[:, 3:]`` are then the (N, 3) measured positions /
velocities the controller uses for its own terms and the allocation;
``last_rx[i, j]`` is sender j's (position, velocity) as receiver i last
received it (``last_rx[i, i]`` is i's own measured state), for the
consensus terms of Eq. 8, measured at control step ``rx_step[i, j]``.
Without latency and loss there is no buffer: every vehicle sees every
other's current measurement, ``held[j]``.

All buffers are created by :func:`dpafsa.sensing.new_state`; the
functions only write into them (no allocation, no Python objects).
"""

from __future__ import annotations

import numpy as np
from numba import njit

# SplitMix64 (the SA kernel's generator) as a counter-based hash: output = mix(input + gamma)
from dpafsa.numerics.splitmix import splitmix64, unit_float

__all__ = ["exchange_states", "is_lost", "measure_state"]

_SH32 = np.uint64(32)


@njit(cache=True)
def _packet_key(sender, m):
    """Hash of (sender, broadcast index), shared by every receiver of that broadcast."""
    return splitmix64((np.uint64(sender) << _SH32) | np.uint64(m))[1]


@njit(cache=True)
def _lost(seed, packet_key, loss_p):
    return unit_float(splitmix64(seed + packet_key)[1]) < loss_p


@njit(cache=True)
def is_lost(seed, sender, m, loss_p):
    """Whether broadcast ``m`` of ``sender`` is lost for the receiver whose key is ``seed``.

    A uniform in [0, 1) from the hash of (receiver key, sender, broadcast
    index) is compared with ``loss_p``: independent per (receiver, sender,
    broadcast), reproducible, and independent of the order of the calls.
    """
    if loss_p <= 0.0:
        return False
    return _lost(seed, _packet_key(sender, m), loss_p)


@njit(cache=True)
def measure_state(k, p, v, meas_steps, errors, cursor, held):
    """Take the measurement due at control step ``k`` (if any) into ``held``.

    Parameters
    ----------
    k : int, control step (calls in increasing order; a skipped measurement
        step is caught up with the latest measurement due by ``k``; a second
        call at the same k returns -1 and leaves ``held`` as it is).
    p, v : (N, 3) float64 true positions [m] and velocities [m/s] at step k.
    meas_steps : (M,) int64 measurement steps; errors : (M, N, 6) float64.
    cursor : (1,) int64, index of the next measurement (state).
    held : (N, 6) float64, the held measurement (state; output).

    Returns
    -------
    int : index m of the measurement taken at this step, or -1 (``held`` unchanged).
    """
    c = cursor[0]
    n_meas = meas_steps.shape[0]
    latest = -1
    while c < n_meas and meas_steps[c] <= k:
        latest = c
        c += 1
    if latest < 0:
        return -1
    cursor[0] = c
    n = p.shape[0]
    for i in range(n):
        for a in range(3):
            held[i, a] = p[i, a] + errors[latest, i, a]
            held[i, 3 + a] = v[i, a] + errors[latest, i, 3 + a]
    return latest


@njit(cache=True)
def exchange_states(
    k, m, held, ring, ring_m, last_rx, rx_step, marks, latency_steps, loss_p, loss_seeds
):
    """Broadcast, delay, lose and receive neighbour states at control step ``k``.

    Parameters
    ----------
    k : int, control step: call at every step k = 0, 1, 2, ... (the ring
        holds one slot per step in flight; a skipped step leaves a stale slot).
    m : int, the measurement taken at this step (``measure_state``'s return),
        or -1: nothing new to broadcast.
    held : (N, 6) float64, current measured states (broadcast when m >= 0).
    ring : (L + 1, N, 6) float64, broadcasts in flight (state); L = latency_steps.
    ring_m : (L + 1,) int64, measurement index of each ring slot, -1 = none (state).
    last_rx : (N, N, 6) float64, ``last_rx[i, j]`` = sender j's state as last
        received by i (state; output); the diagonal is each vehicle's own ``held``.
    rx_step : (N, N) int64, the control step at which ``last_rx[i, j]`` was
        measured (the broadcast's timestamp; state; output); the diagonal is the
        step of the own held measurement.  ``rx_step[i, i] - rx_step[i, j]`` is
        the age of j's state at i's own measurement instant, exact to the step.
        A (0, 0) array: nothing tracked (no compensation, no extra cost).
    marks : (2,) int64 (state): ``marks[0]`` is 0 until the first broadcast,
        from which every receiver starts (a pre-flight exchange, so nobody
        holds garbage); ``marks[1]`` the last step done (-1 initially): a second
        call at the same step (a loop that leaves for an allocation and comes
        back at k) changes nothing.
    latency_steps : int >= 0; loss_p : float in [0, 1); loss_seeds : (N,) uint64.
    """
    if k <= marks[1]:
        return
    marks[1] = k
    n = held.shape[0]
    slots = ring.shape[0]
    s = k % slots
    ring_m[s] = m
    # every vehicle measures at the same steps: the diagonal holds one common step
    track = rx_step.shape[0] > 0
    own = rx_step[0, 0] if track else 0
    if m >= 0:
        own = k
        for j in range(n):
            for a in range(6):
                ring[s, j, a] = held[j, a]
        if marks[0] == 0:
            marks[0] = 1
            for i in range(n):
                for j in range(n):
                    for a in range(6):
                        last_rx[i, j, a] = held[j, a]
                if track:
                    for j in range(n):
                        rx_step[i, j] = k
    if k >= latency_steps:
        r = (k - latency_steps) % slots
        mr = ring_m[r]
        sent = k - latency_steps  # slot r was written (measured) at that step
        if mr >= 0 and loss_p <= 0.0:
            for i in range(n):
                for j in range(n):  # separate loops: each stays a contiguous copy
                    for a in range(6):
                        last_rx[i, j, a] = ring[r, j, a]
                if track:
                    for j in range(n):
                        rx_step[i, j] = sent
        elif mr >= 0:
            keys = np.empty(n, dtype=np.uint64)
            for j in range(n):
                keys[j] = _packet_key(j, mr)
            for i in range(n):
                seed = loss_seeds[i]
                for j in range(n):
                    if j != i and not _lost(seed, keys[j], loss_p):
                        if track:
                            rx_step[i, j] = sent
                        for a in range(6):
                            last_rx[i, j, a] = ring[r, j, a]
    for i in range(n):
        if track:
            rx_step[i, i] = own
        for a in range(6):
            last_rx[i, i, a] = held[i, a]
