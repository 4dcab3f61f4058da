"""Parameters of the sensing and communication model (not in the paper; issue 7, item 1)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["COMPENSATIONS", "MAX_EXCHANGE_VEHICLES", "MAX_DRAW_BYTES", "SensingParams"]

#: Values of ``SensingParams.neighbour_compensation``.
COMPENSATIONS = ("none", "extrapolate")

#: Neighbour latency / loss keep an (N, N, 6) "last received" buffer and touch
#: every (receiver, sender) pair per broadcast; beyond this it costs more than the step.
MAX_EXCHANGE_VEHICLES = 500
#: Upper bound on the pre-drawn noise of one run (measurements x vehicles x 6 float64;
#: drawing it needs about three times as much for a moment).
MAX_DRAW_BYTES = 1 << 29


def _number(name: str, value, *, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return value


@dataclass(frozen=True)
class SensingParams:
    """What the controller sees instead of the true state (all defaults: the exact state).

    The measured state of vehicle i at a measurement instant t_m is

        p_meas = p(t_m) + S (b_i(t_m) + position_sigma_m w_p)
        v_meas = v(t_m) + S velocity_sigma_mps w_v

    with w white standard normal (3,) vectors, ``S = diag(1, 1, vertical_scale)``
    and ``b_i`` a first-order Gauss-Markov (exponentially correlated) bias of
    stationary std ``bias_sigma_m`` per axis and time constant ``bias_tau_s``,
    started from its stationary distribution (a GPS-like slowly wandering
    offset; ``b(t+h) = e^{-h/tau} b(t) + bias_sigma_m sqrt(1 - e^{-2h/tau}) w_b``).
    Measurements come at ``measurement_rate_hz`` (None: every control step)
    and are held (zero-order hold, no prediction in between) until the next.

    For the consensus terms (Eq. 8) every vehicle broadcasts its measured
    state at each measurement; receiver i gets sender j's broadcast
    ``neighbour_latency_s`` later (rounded up to whole control steps), or
    never, with probability ``neighbour_loss`` independently per
    (receiver, sender, broadcast), and uses the last state it received
    from each neighbour.  Its own state it sees without delay.

    Correspondence with the HIL simulator (``dpafsa hil sim``,
    :class:`dpafsa.hil.autopilot.config.SimConfig`), so SIL and HIL runs with the
    same numbers compare like with like:

    =========================  ====================================================
    SIL (this class)           HIL vehicle simulator
    =========================  ====================================================
    ``position_sigma_m``       ``lpn_sigma_m`` (white noise on LOCAL_POSITION_NED,
                               which the companion flies on; same std each axis);
                               ``gps_sigma_m`` is the same on GPS_RAW_INT
    ``vertical_scale``         1 for LOCAL_POSITION_NED; GPS_RAW_INT uses 1.5
    ``velocity_sigma_mps``     none (HIL velocities are exact): use 0
    ``bias_sigma_m/_tau_s``    none (HIL noise is white): use 0
    ``measurement_rate_hz``    LOCAL_POSITION_NED stream rate (30 Hz by default)
    ``neighbour_latency_s``    ``--latency-ms`` / 1000 (HIL: on the companion link,
                               so the companion also sees each vehicle's own state late)
    ``neighbour_loss``         ``--loss`` (HIL: per datagram on a link, i.e. shared
                               by all "receivers" of the one companion; SIL: per pair)
    ``neighbour_compensation`` none (the HIL companion always extrapolates every
                               vehicle's latest telemetry to its control tick with
                               the telemetry timestamp, ``Companion._state_enu``,
                               i.e. it behaves as ``extrapolate`` whatever is set)
    =========================  ====================================================

    Parameters
    ----------
    position_sigma_m : white position noise std per horizontal axis [m], >= 0.
    velocity_sigma_mps : white velocity noise std per horizontal axis [m/s], >= 0.
    vertical_scale : z std / horizontal std of every noise term (also the bias), >= 0.
    bias_sigma_m : stationary std of the position bias per horizontal axis [m], >= 0.
    bias_tau_s : time constant of the bias [s], > 0; our default 100 s (GPS
        position errors wander over minutes; longer than the paper's runs,
        so within a run the bias is mostly an offset per vehicle).
    measurement_rate_hz : measurements per second, > 0 and at most the control
        rate 1 / dt; None: one per control step.
    neighbour_latency_s : delay of a neighbour's broadcast [s], >= 0.
    neighbour_loss : probability a broadcast is lost for one receiver, in [0, 1).
    neighbour_compensation : ``"none"`` (default: received states used as they
        are, the issue 7 model) or ``"extrapolate"`` (constant-velocity
        prediction by the age, above).  Acts only with latency or loss.
    """

    position_sigma_m: float = 0.0
    velocity_sigma_mps: float = 0.0
    vertical_scale: float = 1.0
    bias_sigma_m: float = 0.0
    bias_tau_s: float = 100.0
    measurement_rate_hz: float | None = None
    neighbour_latency_s: float = 0.0
    neighbour_loss: float = 0.0
    neighbour_compensation: str = "none"

    def __post_init__(self) -> None:
        for name in (
            "position_sigma_m",
            "velocity_sigma_mps",
            "vertical_scale",
            "bias_sigma_m",
            "neighbour_latency_s",
        ):
            v = _number(name, getattr(self, name))
            if v < 0:
                raise ValueError(f"{name}: must be >= 0, got {v!r}")
            object.__setattr__(self, name, v)
        tau = _number("bias_tau_s", self.bias_tau_s)
        if tau <= 0:
            raise ValueError(f"bias_tau_s: must be > 0, got {tau!r}")
        object.__setattr__(self, "bias_tau_s", tau)
        rate = _number("measurement_rate_hz", self.measurement_rate_hz, allow_none=True)
        if rate is not None and rate <= 0:
            raise ValueError(
                f"measurement_rate_hz: must be > 0 (null = every control step), got {rate!r}"
            )
        object.__setattr__(self, "measurement_rate_hz", rate)
        loss = _number("neighbour_loss", self.neighbour_loss)
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"neighbour_loss: must be a probability in [0, 1), got {loss!r}")
        object.__setattr__(self, "neighbour_loss", loss)
        if self.neighbour_compensation not in COMPENSATIONS:
            allowed = ", ".join(COMPENSATIONS)
            raise ValueError(
                f"neighbour_compensation: must be one of {allowed}, "
                f"got {self.neighbour_compensation!r}"
            )

    @property
    def exact(self) -> bool:
        """True when the controller sees the exact, current state (the paper's model)."""
        return (
            self.position_sigma_m == 0.0
            and self.velocity_sigma_mps == 0.0
            and self.bias_sigma_m == 0.0
            and self.measurement_rate_hz is None
            and not self.exchanges
        )

    @property
    def exchanges(self) -> bool:
        """True when neighbours' states arrive late or not at all (the (N, N, 6) buffer is used)."""
        return self.neighbour_latency_s > 0.0 or self.neighbour_loss > 0.0

    @property
    def compensates(self) -> bool:
        """True when received neighbour states are extrapolated by their age (and exchanged)."""
        return self.exchanges and self.neighbour_compensation == "extrapolate"

    def latency_steps(self, dt_s: float) -> int:
        """``neighbour_latency_s`` in whole control steps, rounded up (never early)."""
        return int(math.ceil(self.neighbour_latency_s / dt_s - 1e-9))

    def check_run(self, *, n_vehicles: int, dt_s: float, t_end_s: float) -> None:
        """Raise ValueError (naming the field) if these parameters cannot serve this run."""
        if self.measurement_rate_hz is not None and self.measurement_rate_hz * dt_s > 1 + 1e-9:
            raise ValueError(
                f"measurement_rate_hz: {self.measurement_rate_hz:g} Hz is above the control "
                f"rate 1/sim.dt_s = {1 / dt_s:g} Hz; allowed: (0, {1 / dt_s:g}] or null"
            )
        if self.exchanges and n_vehicles > MAX_EXCHANGE_VEHICLES:
            key = "neighbour_latency_s" if self.neighbour_latency_s > 0 else "neighbour_loss"
            raise ValueError(
                f"{key}: neighbour latency and loss are supported up to {MAX_EXCHANGE_VEHICLES} "
                f"vehicles (an (N, N, 6) last-received buffer), got {n_vehicles}; set "
                "neighbour_latency_s and neighbour_loss to 0"
            )
        n_meas = n_measurements(self, dt_s=dt_s, n_steps=int(round(t_end_s / dt_s)))
        size = n_meas * n_vehicles * 6 * 8
        if not self.exact and size > MAX_DRAW_BYTES:
            raise ValueError(
                f"measurement_rate_hz: the run's pre-drawn noise would take {size / 2**30:.1f} "
                f"GiB ({n_meas} measurements x {n_vehicles} vehicles); lower the rate or t_end_s"
            )


def n_measurements(params: SensingParams, *, dt_s: float, n_steps: int) -> int:
    """Number of measurement instants in control steps 0..n_steps."""
    if params.measurement_rate_hz is None:
        return n_steps + 1
    return int(math.floor(n_steps * dt_s * params.measurement_rate_hz + 1e-9)) + 1
