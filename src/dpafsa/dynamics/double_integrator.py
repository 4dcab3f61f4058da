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
    p+ = p + v dt + 1/2 u dt^2, v+ = v + u dt.  When v+ would exceed v_max the
    input is shortened along its own direction so that |v+| = v_max exactly
    (solving a scalar quadratic per row, vectorised); the position update then
    uses that shortened input, so (p+, v+, u) stays a consistent ZOH triple.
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
        speed2 = np.einsum("ij,ij->i", v_try, v_try)
        over = speed2 > self.v_max_mps**2 * (1.0 + 1e-12)
        if np.any(over):
            # find s in [0, 1] with |v + s u dt| = v_max (largest root); if even s=0 is
            # too fast (|v| > v_max, e.g. an initial condition), brake by projecting v.
            vo, uo = v[over], u[over] * dt_s
            a = np.einsum("ij,ij->i", uo, uo)
            b = 2.0 * np.einsum("ij,ij->i", vo, uo)
            c = np.einsum("ij,ij->i", vo, vo) - self.v_max_mps**2
            disc = b * b - 4.0 * a * c
            s = np.where(
                (disc >= 0) & (a > 0) & (c <= 0),
                (-b + np.sqrt(np.maximum(disc, 0.0))) / np.maximum(2.0 * a, 1e-300),
                0.0,
            )
            s = np.clip(s, 0.0, 1.0)
            u = u.copy()
            u[over] *= s[:, None]
            # initial over-speed rows (c > 0): clip the resulting velocity directly
            v_next = v + u * dt_s
            v_next[over] = saturate_norm(v_next[over], self.v_max_mps)
        else:
            v_next = v_try
        p_next = p + v * dt_s + 0.5 * u * dt_s * dt_s
        return p_next, v_next, u
