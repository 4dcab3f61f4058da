"""Vehicle dynamics of the HIL simulator: what an autopilot's velocity loop does.

``PointMassDynamics`` (default) tracks a velocity setpoint through a
first-order lag with time constant ``vel_tau_s`` and the scenario's
acceleration and speed limits -- the double integrator of Eq. 1 behind an
autopilot velocity loop.  ``QuadrotorDynamics`` runs RotorPy's ``Multirotor``
(rigid body, rotor dynamics, drag; optional extra ``dpafsa[quadrotor]``)
with its world-velocity controller.

Both work on ENU arrays: p, v (N, 3).  ``thrust`` (N,) False means motors off
(disarmed or failed): the vehicle falls or rests on the ground.
"""

from __future__ import annotations

import numpy as np

G_MPS2 = 9.80665
DYNAMICS = ("point-mass", "quadrotor")


def _clip_norm(x: np.ndarray, limit: float) -> np.ndarray:
    """Scale rows of ``x`` (..., 3) whose norm exceeds ``limit`` back onto it."""
    n = np.sqrt(np.einsum("...i,...i->...", x, x))
    if not (n > limit).any():
        return x
    scale = np.minimum(1.0, limit / np.maximum(n, 1e-300))
    return x * scale[..., None]


def attitude_from_accel(a_enu: np.ndarray, yaw_ned_rad: np.ndarray) -> np.ndarray:
    """Roll and pitch (NED, rad) that point a multirotor's thrust along ``a + g``.

    a_enu : (N, 3) acceleration [m/s^2]; yaw_ned_rad : (N,).  Returns (N, 2).
    """
    f_up = a_enu + np.array([0.0, 0.0, G_MPS2])
    f_up[:, 2] = np.maximum(f_up[:, 2], 0.1)  # never flip over in the kinematic model
    # body z (down) expressed in NED = -f/|f|
    z_ned = -np.stack([f_up[:, 1], f_up[:, 0], -f_up[:, 2]], axis=1)
    z_ned /= np.linalg.norm(z_ned, axis=1, keepdims=True)
    c, s = np.cos(yaw_ned_rad), np.sin(yaw_ned_rad)
    xp = c * z_ned[:, 0] + s * z_ned[:, 1]
    yp = -s * z_ned[:, 0] + c * z_ned[:, 1]
    roll = -np.arcsin(np.clip(yp, -1.0, 1.0))
    pitch = np.arctan2(xp, z_ned[:, 2])
    return np.stack([roll, pitch], axis=1)


class PointMassDynamics:
    """Velocity-setpoint tracking point mass (first-order lag + limits).

    Parameters
    ----------
    p0_enu : (N, 3) start positions [m].
    v_max_mps, a_max_mps2 : speed and acceleration limits (|v|, |a| norms).
    vel_tau_s : time constant of the velocity loop [s]; 0 = dead-beat
        (reach the setpoint as fast as ``a_max`` allows).
    """

    name = "point-mass"

    def __init__(
        self, p0_enu: np.ndarray, *, v_max_mps: float, a_max_mps2: float, vel_tau_s: float = 0.02
    ) -> None:
        if not (v_max_mps > 0 and a_max_mps2 > 0):
            raise ValueError("v_max_mps and a_max_mps2 must be > 0")
        if not (vel_tau_s >= 0):
            raise ValueError(f"vel_tau_s must be >= 0, got {vel_tau_s}")
        self.p = np.array(p0_enu, dtype=np.float64)
        self.v = np.zeros_like(self.p)
        self.a = np.zeros_like(self.p)
        self.v_max = float(v_max_mps)
        self.a_max = float(a_max_mps2)
        self.tau = float(vel_tau_s)
        n = len(self.p)
        self.yaw_ned = np.zeros(n)
        self.att = np.zeros((n, 3))  # roll, pitch, yaw (NED, rad)
        self.rates = np.zeros((n, 3))
        self.t = 0.0
        self._att_t = 0.0

    def step(self, v_cmd_enu: np.ndarray, thrust: np.ndarray, h_s: float) -> None:
        """Advance by ``h_s`` seconds towards the velocity setpoints (N, 3) ENU."""
        v_cmd = v_cmd_enu
        if not np.isfinite(v_cmd).all():
            v_cmd = np.where(np.isfinite(v_cmd), v_cmd, 0.0)
        v_cmd = _clip_norm(v_cmd, self.v_max)
        v = self.v
        if self.tau > 0:
            v_goal = v_cmd + (v - v_cmd) * np.exp(-h_s / self.tau)
        else:
            v_goal = v_cmd
        a = _clip_norm((v_goal - v) * (1.0 / h_s), self.a_max)
        off = ~thrust
        any_off = off.any()
        if any_off:  # motors off: ballistic with a little drag
            a[off] = -0.1 * v[off]
            a[off, 2] -= G_MPS2
        v_new = v + a * h_s
        if any_off:
            v_new[~off] = _clip_norm(v_new[~off], self.v_max)
        else:
            v_new = _clip_norm(v_new, self.v_max)
        p_new = self.p + (0.5 * h_s) * (v + v_new)
        ground = p_new[:, 2] <= 0.0
        if ground.any():
            p_new[ground, 2] = 0.0
            v_new[ground, 2] = np.maximum(v_new[ground, 2], 0.0)
            still = ground & (off | (v_cmd[:, 2] <= 0.0))
            v_new[still] = 0.0
            p_new[still, :2] = self.p[still, :2]  # landed: no sliding
        self.a = (v_new - v) * (1.0 / h_s)
        self.v, self.p = v_new, p_new
        self.t += h_s

    def attitude(self) -> tuple[np.ndarray, np.ndarray]:
        """(roll, pitch, yaw) NED [rad] (N, 3) and body rates [rad/s] (N, 3), now.

        The kinematic model tilts the thrust along ``a + g``; rates are the
        finite difference since the previous call.
        """
        att = np.column_stack([attitude_from_accel(self.a, self.yaw_ned), self.yaw_ned])
        dt = self.t - self._att_t
        if dt > 0:
            self.rates = (att - self.att) / dt
        self.att, self._att_t = att, self.t
        return self.att, self.rates

    def on_ground(self) -> np.ndarray:
        return self.p[:, 2] <= 0.02


class QuadrotorDynamics:
    """RotorPy multirotors (one ``Multirotor`` per vehicle) tracking world velocity.

    The setpoint is rate-limited to ``a_max`` before it reaches RotorPy's
    velocity controller (gain ``k_v``), so accelerations respect the scenario.
    RotorPy's motor noise is disabled: it draws from NumPy's global RNG.
    """

    name = "quadrotor"

    def __init__(
        self,
        p0_enu: np.ndarray,
        *,
        v_max_mps: float,
        a_max_mps2: float,
        params: str = "hummingbird",
    ) -> None:
        try:
            from rotorpy.vehicles.multirotor import Multirotor
        except ImportError:
            raise ValueError(
                "--dynamics quadrotor needs RotorPy: pip install 'dpafsa[quadrotor]' (rotorpy)"
            ) from None
        if params != "hummingbird":
            raise ValueError(f"unknown quadrotor parameter set {params!r}; known: hummingbird")
        from rotorpy.vehicles.hummingbird_params import quad_params

        qp = dict(quad_params)
        qp["motor_noise_std"] = 0.0
        self._qp = qp
        self.v_max = float(v_max_mps)
        self.a_max = float(a_max_mps2)
        self.k_v = float(qp.get("k_v", 10.0))
        p0 = np.array(p0_enu, dtype=np.float64)
        n = len(p0)
        self._models = []
        self._states = []
        for i in range(n):
            st = {
                "x": p0[i].copy(),
                "v": np.zeros(3),
                "q": np.array([0.0, 0.0, 0.0, 1.0]),
                "w": np.zeros(3),
                "wind": np.zeros(3),
                "rotor_speeds": np.zeros(4),
            }
            m = Multirotor(
                qp, initial_state=st, control_abstraction="cmd_vel", aero=True, enable_ground=True
            )
            self._models.append(m)
            self._states.append(st)
        self.p = p0.copy()
        self.v = np.zeros_like(p0)
        self.a = np.zeros_like(p0)
        self.yaw_ned = np.zeros(n)
        self.att = np.zeros((n, 3))
        self.rates = np.zeros((n, 3))
        self._hover = float(np.sqrt(qp["mass"] * G_MPS2 / (qp["num_rotors"] * qp["k_eta"])))
        for st in self._states:  # a vehicle that starts in the air starts hovering
            if st["x"][2] > 0.05:
                st["rotor_speeds"][:] = self._hover

    def step(self, v_cmd_enu: np.ndarray, thrust: np.ndarray, h_s: float) -> None:
        from scipy.spatial.transform import Rotation

        v_cmd = _clip_norm(np.nan_to_num(v_cmd_enu, nan=0.0, posinf=0.0, neginf=0.0), self.v_max)
        v_prev = self.v.copy()
        for i, (m, st) in enumerate(zip(self._models, self._states, strict=True)):
            on_ground = st["x"][2] <= 0.001
            if not thrust[i]:
                if on_ground:
                    st["v"][:] = 0.0
                    st["w"][:] = 0.0
                    st["rotor_speeds"][:] = 0.0
                    continue
                # motors off in the air: fall
                st["v"] = st["v"] + np.array([0.0, 0.0, -G_MPS2]) * h_s
                st["x"] = st["x"] + st["v"] * h_s
                if st["x"][2] < 0:
                    st["x"][2] = 0.0
                    st["v"][:] = 0.0
                continue
            if on_ground and v_cmd[i, 2] <= 0.0:
                st["v"][:] = 0.0
                continue
            if on_ground and not st["rotor_speeds"].any():
                st["rotor_speeds"][:] = self._hover  # spin-up happens on arming
            a_req = _clip_norm(self.k_v * (v_cmd[i] - st["v"]), self.a_max)
            cmd_v = st["v"] + a_req / self.k_v
            new = m.step(st, {"cmd_v": cmd_v}, h_s)
            self._states[i] = st = new
        for i, st in enumerate(self._states):
            self.p[i] = st["x"]
            self.v[i] = st["v"]
            # body FLU in ENU -> body FRD in NED
            r_enu_flu = Rotation.from_quat(st["q"]).as_matrix()
            t = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
            r_ned_frd = t @ r_enu_flu @ np.diag([1.0, -1.0, -1.0])
            yaw, pitch, roll = Rotation.from_matrix(r_ned_frd).as_euler("ZYX")
            self.att[i] = (roll, pitch, yaw)
            w_flu = st["w"]
            self.rates[i] = (w_flu[0], -w_flu[1], -w_flu[2])
        self.yaw_ned = self.att[:, 2].copy()
        self.a = (self.v - v_prev) / h_s

    def attitude(self) -> tuple[np.ndarray, np.ndarray]:
        """(roll, pitch, yaw) NED [rad] and body rates [rad/s] from RotorPy's state."""
        return self.att, self.rates

    def on_ground(self) -> np.ndarray:
        return self.p[:, 2] <= 0.02


def make_dynamics(
    name: str, p0_enu: np.ndarray, *, v_max_mps: float, a_max_mps2: float, vel_tau_s: float = 0.02
):
    """Build the dynamics named ``point-mass`` or ``quadrotor``."""
    if name == "point-mass":
        return PointMassDynamics(
            p0_enu, v_max_mps=v_max_mps, a_max_mps2=a_max_mps2, vel_tau_s=vel_tau_s
        )
    if name == "quadrotor":
        return QuadrotorDynamics(p0_enu, v_max_mps=v_max_mps, a_max_mps2=a_max_mps2)
    raise ValueError(f"unknown dynamics {name!r}; known: {', '.join(DYNAMICS)}")


__all__ = ["DYNAMICS", "PointMassDynamics", "QuadrotorDynamics", "make_dynamics"]
