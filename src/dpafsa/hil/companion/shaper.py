"""Controller accelerations -> velocity setpoints: pure numpy, no sockets, no clock.

The autopilots take velocity setpoints (SET_POSITION_TARGET_LOCAL_NED,
type_mask 3527); the controller gives accelerations ``u`` (Eq. 8).
:class:`SetpointShaper` turns one into the other; :func:`guard_setpoints`
makes sure nothing non-finite or faster than v_max is ever sent.
"""

from __future__ import annotations

import math

import numpy as np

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


def _row_norms(x: np.ndarray) -> np.ndarray:
    """Euclidean norms of the rows of x (K, 3) as (K, 1): ``np.linalg.norm(x, axis=1,
    keepdims=True)``, the same sums, without its argument handling."""
    return np.sqrt(np.add.reduce(x * x, axis=1, keepdims=True))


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
            self.v_ref = v.copy()
        ref = self.v_ref
        fresh = ~(alive & np.isfinite(ref).all(axis=1))
        if fresh.any():
            ref[fresh] = v[fresh]
        ref += u * held_s
        ref += (1.0 - math.exp(-held_s / self.ref_tau_s)) * (v - ref)
        dev = ref - v
        n = _row_norms(dev)
        lim = self.ref_max_dev_mps
        over = n > lim
        if over.any():  # (np.where with no row over is ref itself)
            ref[:] = np.where(over, v + dev * (lim / np.maximum(n, 1e-12)), ref)
        sp = _row_norms(ref)
        over = sp > self.v_max
        if over.any():
            ref[:] = np.where(over, ref * (self.v_max / np.maximum(sp, 1e-12)), ref)
        return ref.copy()
