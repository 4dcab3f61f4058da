"""All random numbers of a run's sensing, drawn up front from the run's generator."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dpafsa.sensing.params import SensingParams, n_measurements

__all__ = ["SensingDraws", "draw_sensing", "measurement_steps"]


@dataclass(frozen=True)
class SensingDraws:
    """The pre-drawn sensing of one run (read-only arrays; see :func:`draw_sensing`).

    meas_steps : (M,) int64, strictly increasing control-step indices of the measurements.
    errors : (M, N, 6) float64, measurement error [m, m/s] (position xyz, velocity xyz)
        of each vehicle at each measurement; bias included.
    loss_seeds : (N,) uint64, per receiver, keys of the counter-based loss draws.
    latency_steps : neighbour latency in control steps.
    loss_p : neighbour_loss.
    exchange : True if latency or loss is on (the neighbour buffer is needed).
    compensate : True if received neighbour states are extrapolated by their age
        (``neighbour_compensation = "extrapolate"`` and ``exchange``).
    """

    meas_steps: np.ndarray
    errors: np.ndarray
    loss_seeds: np.ndarray
    latency_steps: int
    loss_p: float
    exchange: bool
    compensate: bool = False

    @property
    def n_vehicles(self) -> int:
        return int(self.errors.shape[1])


def measurement_steps(params: SensingParams, *, dt_s: float, n_steps: int) -> np.ndarray:
    """(M,) int64 control steps k in 0..n_steps at which a measurement is taken.

    Measurement m belongs to time m / rate; it is taken at the first control
    step at or after that time (k = ceil(m / (rate dt))).  Without a rate, every step.
    """
    m = n_measurements(params, dt_s=dt_s, n_steps=n_steps)
    if params.measurement_rate_hz is None:
        return np.arange(m, dtype=np.int64)
    per_step = params.measurement_rate_hz * dt_s
    k = np.ceil(np.arange(m, dtype=np.float64) / per_step - 1e-9).astype(np.int64)
    k = np.maximum(k, 0)
    if k.size > 1 and np.any(np.diff(k) <= 0):
        raise ValueError(
            "measurement_rate_hz: more than one measurement per control step; "
            f"allowed: up to 1/sim.dt_s = {1 / dt_s:g} Hz"
        )
    return k[k <= n_steps]


def draw_sensing(
    params: SensingParams,
    rng: np.random.Generator,
    *,
    n_vehicles: int,
    dt_s: float,
    n_steps: int,
) -> SensingDraws:
    """Draw every random number of a run's sensing, per vehicle, from ``rng``.

    Vehicle i draws from its own generator ``rng.spawn(n_vehicles)[i]`` (spawning
    does not advance ``rng``'s own stream, so the allocator's draws from it are
    the same with sensing on or off), in this order: one uint64 loss key,
    the initial bias (3,), white noise (M, 6), bias innovations (M, 3).  The
    same numbers are drawn whatever the sigmas, so runs that differ only in
    a noise level share their random numbers (common random numbers for
    paired comparisons), and vehicle i's noise does not depend on N.

    Parameters
    ----------
    params : the sensing model.
    rng : the run's (trial's) generator.
    n_vehicles : N >= 1.
    dt_s : control step [s] > 0.
    n_steps : control steps of the run (``Problem.n_steps``); measurements
        cover steps 0..n_steps.

    Returns
    -------
    SensingDraws

    Raises
    ------
    ValueError : ``params.check_run`` fails (rate above the control rate, too
        many vehicles for neighbour latency/loss, too much memory).
    """
    if not isinstance(params, SensingParams):
        raise TypeError(f"params: expected SensingParams, got {type(params).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng: expected numpy.random.Generator, got {type(rng).__name__}")
    n = int(n_vehicles)
    if n < 1:
        raise ValueError(f"n_vehicles: must be >= 1, got {n_vehicles}")
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s: must be finite and > 0, got {dt_s}")
    params.check_run(n_vehicles=n, dt_s=dt_s, t_end_s=n_steps * dt_s)
    steps = measurement_steps(params, dt_s=dt_s, n_steps=n_steps)
    m = steps.shape[0]
    t_m = steps * dt_s
    # Gauss-Markov bias: phi over each (possibly uneven) interval between measurements
    phi = np.exp(-np.diff(t_m) / params.bias_tau_s)
    innov_scale = np.sqrt(np.maximum(0.0, 1.0 - phi * phi))
    scale = np.array([1.0, 1.0, params.vertical_scale])

    seeds = np.empty(n, dtype=np.uint64)
    bias = np.empty((m, n, 3))
    white = np.empty((m, n, 6))
    innov = np.empty((m, n, 3))
    for i, g in enumerate(rng.spawn(n)):
        seeds[i] = g.integers(0, 2**64, dtype=np.uint64)
        bias[0, i] = g.standard_normal(3)
        white[:, i] = g.standard_normal((m, 6))
        innov[:, i] = g.standard_normal((m, 3))
    for k in range(1, m):
        bias[k] = phi[k - 1] * bias[k - 1] + innov_scale[k - 1] * innov[k]
    errors = np.empty((m, n, 6), dtype=np.float64)
    errors[..., :3] = (
        params.bias_sigma_m * bias + params.position_sigma_m * white[..., :3]
    ) * scale
    errors[..., 3:] = params.velocity_sigma_mps * white[..., 3:] * scale
    for a in (steps, errors, seeds):
        a.setflags(write=False)
    return SensingDraws(
        meas_steps=steps,
        errors=errors,
        loss_seeds=seeds,
        latency_steps=params.latency_steps(dt_s),
        loss_p=params.neighbour_loss,
        exchange=params.exchanges,
        compensate=params.compensates,
    )
