"""Controller accelerations -> velocity setpoints: pure numerics, no sockets, no clock.

The autopilots take velocity setpoints (SET_POSITION_TARGET_LOCAL_NED,
type_mask 3527); the controller gives accelerations ``u`` (Eq. 8).
:class:`SetpointShaper` turns one into the other; :func:`guard_setpoints`
makes sure nothing non-finite or faster than v_max is ever sent.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: a clipped setpoint lands this fraction inside v_max (the autopilot's own check is <=)
CLIP_MARGIN = 1e-9


def lead_time_s(interval_s: float, vel_tau_s: float) -> float:
    """Setpoint lead ``T`` in ``v_sp = v + u T`` for a setpoint held ``interval_s``.

    With an ideal velocity loop (``vel_tau_s = 0``) ``T = interval``: the
    vehicle gains ``u * interval`` before the next setpoint.  With a
    first-order loop of time constant tau it only covers ``1 - exp(-dt/tau)``
    of the step, so the lead is stretched by that factor.
    """
    if vel_tau_s > 0:
        return interval_s / (1.0 - math.exp(-interval_s / vel_tau_s))
    return interval_s


def guard_setpoints(
    v_enu: np.ndarray, v_max_mps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Make velocity setpoints safe to send.

    Parameters
    ----------
    v_enu : (K, 3) velocity setpoints [m/s].
    v_max_mps : speed limit [m/s].

    Returns
    -------
    (v, nonfinite, clipped): (K, 3) setpoints where a row with a NaN/inf is
    zero (hold: never send NaN) and a row faster than v_max is scaled to
    ``v_max * (1 - CLIP_MARGIN)``; (K,) bool masks of the rows so changed.
    """
    v = np.array(v_enu, dtype=np.float64, copy=True).reshape(-1, 3)
    nonfinite = ~np.isfinite(v).all(axis=1)
    v[nonfinite] = 0.0
    speed = np.sqrt(np.einsum("ij,ij->i", v, v))
    clipped = speed > v_max_mps
    if clipped.any():
        v[clipped] *= (v_max_mps / speed[clipped] * (1 - CLIP_MARGIN))[:, None]
    return v, nonfinite, clipped


@njit(cache=True)
def integrate_reference(
    ref: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    alive: np.ndarray,
    held_s: float,
    pull: float,
    max_dev_mps: float,
    v_max_mps: float,
) -> None:
    """One step of the ``integrated`` velocity reference, in place (see
    :meth:`SetpointShaper.velocity_setpoints`).

    ref : (N, 3) reference [m/s]; a row of a vehicle not alive or not finite
    restarts from v.  ``ref += u held_s``, then ``ref += pull (v - ref)``; a row
    further than ``max_dev_mps`` from v is brought onto that distance, then a
    row faster than ``v_max_mps`` is scaled onto it.  v, u : (N, 3) [m/s],
    [m/s^2]; alive : (N,) bool; pull : ``1 - exp(-held_s / ref_tau_s)``.
    """
    r = np.empty(3)
    for i in range(ref.shape[0]):
        finite = np.isfinite(ref[i, 0]) and np.isfinite(ref[i, 1]) and np.isfinite(ref[i, 2])
        fresh = not (alive[i] and finite)
        for j in range(3):
            x = v[i, j] if fresh else ref[i, j]
            x = x + u[i, j] * held_s
            r[j] = x + pull * (v[i, j] - x)
        d0, d1, d2 = r[0] - v[i, 0], r[1] - v[i, 1], r[2] - v[i, 2]
        dev = np.sqrt((d0 * d0 + d1 * d1) + d2 * d2)
        if dev > max_dev_mps:
            s = max_dev_mps / max(dev, 1e-12)
            r[0], r[1], r[2] = v[i, 0] + d0 * s, v[i, 1] + d1 * s, v[i, 2] + d2 * s
        sp = np.sqrt((r[0] * r[0] + r[1] * r[1]) + r[2] * r[2])
        if sp > v_max_mps:
            s = v_max_mps / max(sp, 1e-12)
            r[0], r[1], r[2] = r[0] * s, r[1] * s, r[2] * s
        for j in range(3):
            ref[i, j] = r[j]


class SetpointShaper:
    """Velocity setpoints from the controller's accelerations (see :meth:`velocity_setpoints`).

    Parameters
    ----------
    mode : ``integrated`` (default) or ``measured``.
    v_max_mps : speed limit [m/s].
    vel_tau_s : assumed autopilot velocity-loop time constant [s] (``measured`` lead).
    ref_tau_s : pull of the integrated reference towards the measurement [s].
    ref_max_dev_mps : how far the reference may leave the measured velocity [m/s].
    """

    def __init__(
        self,
        *,
        mode: str = "integrated",
        v_max_mps: float,
        vel_tau_s: float = 0.0,
        ref_tau_s: float = 5.0,
        ref_max_dev_mps: float = 2.0,
    ) -> None:
        if mode not in ("integrated", "measured"):
            raise ValueError(f"--setpoint must be integrated or measured, got {mode!r}")
        self.mode = mode
        self.v_max = float(v_max_mps)
        self.vel_tau_s = float(vel_tau_s)
        self.ref_tau_s = float(ref_tau_s)
        self.ref_max_dev_mps = float(ref_max_dev_mps)
        self.v_ref: np.ndarray | None = None

    def velocity_setpoints(
        self, v: np.ndarray, u: np.ndarray, held_s: float, alive: np.ndarray
    ) -> np.ndarray:
        """Turn the controller's accelerations u (N, 3) into velocity setpoints (N, 3) ENU.

        ``measured``: ``v_sp = v_meas + u * T_lead`` -- each setpoint is a small step
        from the latest measured velocity.  ``integrated`` (default): a velocity
        reference integrates u (``v_ref += u * dt``) and is pulled slowly (time
        constant ``ref_tau_s``) towards the measured velocity, and never further
        from it than ``ref_max_dev_mps``.  The first form loses most of u when the
        measurement is older than the step (telemetry period, latency, the
        autopilot's lag all eat into ``u * dt``); the second keeps the average
        acceleration equal to u whatever the lag, like the double integrator of Eq. 1.
        The pull is slow on purpose: an autopilot whose velocity loop lags by delta
        (drag against a P loop) biases the swarm by about ``delta / (ref_tau_s * k_u1)``
        per vehicle, which the chain topology (Eq. 9) accumulates.

        v : (N, 3) measured velocities [m/s]; u : (N, 3) [m/s^2]; held_s : how long
        the previous setpoint was held [s]; alive : (N,) bool.
        """
        if self.mode == "measured":
            return v + u * lead_time_s(held_s, self.vel_tau_s)
        if self.v_ref is None:
            self.v_ref = np.array(v, dtype=np.float64, order="C")
        pull = 1.0 - math.exp(-held_s / self.ref_tau_s)
        integrate_reference(
            self.v_ref,
            np.ascontiguousarray(v, dtype=np.float64),
            np.ascontiguousarray(u, dtype=np.float64),
            np.ascontiguousarray(alive, dtype=np.bool_),
            float(held_s),
            pull,
            self.ref_max_dev_mps,
            self.v_max,
        )
        return self.v_ref.copy()
