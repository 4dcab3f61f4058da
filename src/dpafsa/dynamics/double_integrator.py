"""Double-integrator swarm (Eq. 1 of the DPAF-SA paper, MODEL.md sec. 1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def saturate_norm(x: np.ndarray, limit: float) -> np.ndarray:
    """Scale each row of ``x`` (N, 3) so that its Euclidean norm is at most ``limit``.

    Rows already inside the ball are returned unchanged (bit for bit); the
    direction of every row is preserved.
    """
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    scale = np.minimum(1.0, limit / np.maximum(norm, 1e-300))
    return x * scale


@dataclass(frozen=True)
class DoubleIntegrator:
    """p' = v, v' = u with |u| <= a_max and |v| <= v_max (Eq. 1).

    The step is exact zero-order-hold integration of the saturated input:
    p+ = p + v dt + 1/2 u dt^2, v+ = v + u dt.  When v+ would exceed v_max it
    is scaled back onto the sphere |v| = v_max (keeping its direction, so a
    vehicle at top speed can still turn) and the applied input becomes
    u = (v+ - v)/dt; the position update uses that input, so (p+, v+, u) stays
    a consistent ZOH triple.
    """

    v_max_mps: float
    a_max_mps2: float

    def __post_init__(self) -> None:
        for name in ("v_max_mps", "a_max_mps2"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {val!r}")

    def step(
        self, p: np.ndarray, v: np.ndarray, u: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance one fixed step.

        Parameters
        ----------
        p, v, u : (N, 3) float64 positions [m], velocities [m/s], commanded inputs [m/s^2].
        dt_s : step [s].

        Returns
        -------
        p_next, v_next, u_applied : (N, 3) float64.
        """
        u = saturate_norm(u, self.a_max_mps2)
        v_try = v + u * dt_s
        v_next = saturate_norm(v_try, self.v_max_mps)
        over = np.any(v_next != v_try, axis=1)
        if np.any(over):
            # the applied input is what actually changed the velocity (|u| only shrinks
            # when |v| <= v_max, since the clipped v_next is closer to v than v_try)
            u = u.copy()
            u[over] = (v_next[over] - v[over]) / dt_s
        p_next = p + v * dt_s + 0.5 * u * dt_s * dt_s
        return p_next, v_next, u
