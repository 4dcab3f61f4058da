"""Sensing and communication between the true state and the controller (not in the paper).

The paper's controller sees the exact, current state of every vehicle; real
vehicles see their own and their neighbours' states through noisy, delayed
estimates (issue 7).  This core package (numpy and numba only) models that:

- :class:`SensingParams` -- white position/velocity noise, a Gauss-Markov
  (GPS-like) position bias, a measurement rate with zero-order hold, and the
  latency and loss of neighbour states; the defaults give the exact state;
- :func:`draw_sensing` -- every random number of a run, drawn up front per
  vehicle from the run's generator (deterministic, executor-independent);
- :func:`new_state` and the compiled per-step functions
  :func:`measure_state` and :func:`exchange_states` (see
  :mod:`dpafsa.sensing.kernels` for the call order in a compiled loop);
- :class:`Sensor` -- the same as one Python object, for plain loops and tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dpafsa.sensing.draws import SensingDraws, draw_sensing, measurement_steps
from dpafsa.sensing.kernels import exchange_states, is_lost, measure_state
from dpafsa.sensing.params import MAX_EXCHANGE_VEHICLES, SensingParams, n_measurements

__all__ = [
    "MAX_EXCHANGE_VEHICLES",
    "SensedState",
    "Sensor",
    "SensingDraws",
    "SensingParams",
    "SensingState",
    "draw_sensing",
    "exchange_states",
    "is_lost",
    "measure_state",
    "measurement_steps",
    "n_measurements",
    "new_state",
]


@dataclass(frozen=True)
class SensingState:
    """The mutable buffers of the per-step functions (arrays, written in place).

    cursor : (1,) int64 next measurement; held : (N, 6) measured state;
    ring : (L + 1, N, 6) and ring_m : (L + 1,) int64 broadcasts in flight;
    last_rx : (N, N, 6) last-received neighbour states ((0, 0, 6) without
    latency and loss); rx_step : (N, N) int64 control step at which each was
    measured ((0, 0) without compensation: not tracked); marks : (2,) int64
    (first broadcast seen, last step done).
    """

    cursor: np.ndarray
    held: np.ndarray
    ring: np.ndarray
    ring_m: np.ndarray
    last_rx: np.ndarray
    rx_step: np.ndarray
    marks: np.ndarray


def new_state(draws: SensingDraws) -> SensingState:
    """Fresh buffers for one run of ``draws`` (the neighbour buffer only if it exchanges)."""
    n = draws.n_vehicles
    slots = draws.latency_steps + 1 if draws.exchange else 1
    nn = n if draws.exchange else 0
    nc = n if draws.compensate else 0
    return SensingState(
        cursor=np.zeros(1, dtype=np.int64),
        held=np.zeros((n, 6)),
        ring=np.zeros((slots, nn, 6)),
        ring_m=np.full(slots, -1, dtype=np.int64),
        last_rx=np.zeros((nn, nn, 6)),
        rx_step=np.zeros((nc, nc), dtype=np.int64),
        marks=np.array([0, -1], dtype=np.int64),
    )


@dataclass(frozen=True)
class SensedState:
    """What the controller sees at one step (copies).

    p, v : (N, 3) measured own positions [m] / velocities [m/s];
    neighbours : (N, N, 6) ``[i, j]`` = sender j's (p, v) as last received by
        receiver i, or None without latency and loss (then it is ``(p[j], v[j])``);
        with ``neighbour_compensation = "extrapolate"`` the position is the
        constant-velocity prediction ``p + v * age_steps[i, j] * dt``;
    measured : index of the measurement taken at this step, -1 if held;
    age_steps : (N, N) int64 age of ``neighbours[i, j]`` in control steps at
        i's own measurement instant (0 on the diagonal), or None (tracked only
        with ``extrapolate``).
    """

    p: np.ndarray
    v: np.ndarray
    neighbours: np.ndarray | None
    measured: int
    age_steps: np.ndarray | None = None


class Sensor:
    """One run's sensing as an object: ``sensor.step(k, p, v) -> SensedState``.

    Calls :func:`measure_state` and :func:`exchange_states` on its own
    :class:`SensingState`; every step must be called, in order k = 0, 1, 2, ...
    (the broadcasts in flight are kept per step).
    """

    def __init__(
        self,
        params: SensingParams,
        rng: np.random.Generator,
        *,
        n_vehicles: int,
        dt_s: float,
        n_steps: int,
    ) -> None:
        self.params = params
        self.dt_s = float(dt_s)
        self.draws = draw_sensing(params, rng, n_vehicles=n_vehicles, dt_s=dt_s, n_steps=n_steps)
        self.state = new_state(self.draws)
        self._k = -1

    def step(self, k: int, p: np.ndarray, v: np.ndarray) -> SensedState:
        """The measured state at control step ``k`` (true ``p``, ``v`` (N, 3) at that step)."""
        if k != self._k + 1:
            raise ValueError(f"k: steps must come one by one from 0, got {k} after {self._k}")
        self._k = k
        d, s = self.draws, self.state
        p = np.ascontiguousarray(p, dtype=np.float64)
        v = np.ascontiguousarray(v, dtype=np.float64)
        m = measure_state(k, p, v, d.meas_steps, d.errors, s.cursor, s.held)
        nb = age = None
        if d.exchange:
            exchange_states(
                k,
                m,
                s.held,
                s.ring,
                s.ring_m,
                s.last_rx,
                s.rx_step,
                s.marks,
                d.latency_steps,
                d.loss_p,
                d.loss_seeds,
            )
            nb = s.last_rx.copy()
            if d.compensate:  # the compiled step does the same inside position_terms
                age = np.diag(s.rx_step)[:, None] - s.rx_step
                nb[..., :3] = nb[..., :3] + nb[..., 3:] * (age * self.dt_s)[..., None]
        return SensedState(s.held[:, :3].copy(), s.held[:, 3:].copy(), nb, int(m), age)
