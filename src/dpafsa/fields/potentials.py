"""Repulsive potentials of the DPAF-SA paper: classic APF (Eq. 6) and cotangent field (Eq. 7).

A field maps a scalar separation ``rho`` [m] to a potential ``U(rho)`` and its
derivative ``dU/drho``.  The separation is the centre-to-centre distance for a
UAV pair and the signed distance to the obstacle surface for a UAV-obstacle
pair (``pair="uav"`` or ``pair="obstacle"``); each pair type has its own
influence distance (Sec. 3.2 of the paper, MODEL.md sec. 7).  All methods are
vectorised: ``rho`` may be a scalar or an array of any shape and the result has
the same shape (a NumPy scalar for scalar input).

Both fields clamp ``rho`` from below so that potentials and forces stay finite
and maximal at and inside contact (the paper's fields diverge there); the
clamps are documented on each class.  Equation numbers refer to
``docs/MODEL.md``.
"""

from __future__ import annotations

import inspect
import math
import numbers
from dataclasses import dataclass, fields, is_dataclass
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from dpafsa.fields import kernels

PAIRS: tuple[str, ...] = ("uav", "obstacle")
"""Pair types a field distinguishes."""


def check_pair(pair: str) -> str:
    """Return ``pair`` if it is ``"uav"`` or ``"obstacle"``, else raise ``ValueError``."""
    if not isinstance(pair, str) or pair not in PAIRS:
        raise ValueError(f"pair: expected one of {list(PAIRS)}, got {pair!r}")
    return pair


def _real(name: str, value: object) -> float:
    """Convert a finite real parameter to float; reject bools, strings, NaN and inf."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name}: expected a real number, got {type(value).__name__}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{name}: must be finite, got {out}")
    return out


def _greater(name: str, value: object, bound: float, bound_text: str) -> float:
    out = _real(name, value)
    if not out > bound:
        raise ValueError(f"{name}: must be > {bound_text}, got {out}")
    return out


def _scalar_out(a: np.ndarray) -> np.ndarray:
    # ``a[()]`` turns a 0-d result into a NumPy scalar and leaves n-d arrays alone.
    return a[()]


def _params_table(field: object, base: type, rows: list[tuple[float, ...]]) -> np.ndarray | None:
    """Read-only kernel parameter table, one row per pair type of :data:`PAIRS`.

    None when ``type(field)`` overrides ``potential`` or ``dpotential`` of
    ``base``, so the compiled kernels never silently replace its formulas.
    """
    cls = type(field)
    if cls.potential is not base.potential or cls.dpotential is not base.dpotential:
        return None
    table = np.array(rows, dtype=np.float64).reshape(len(PAIRS), kernels.N_PAR)
    table.setflags(write=False)
    return table


@runtime_checkable
class RepulsiveField(Protocol):
    """What :func:`dpafsa.fields.repulsive_force` needs from a potential field.

    ``potential``/``dpotential`` return U [field units] and dU/drho [field
    units / m] with the shape of ``rho``; ``cutoff(pair)`` is the distance [m]
    at and beyond which both are exactly zero; ``contact(pair)`` is the
    separation [m] at which the unclamped potential diverges (0 for Eq. 6).
    """

    name: ClassVar[str]

    def potential(self, rho: np.ndarray | float, *, pair: str) -> np.ndarray: ...

    def dpotential(self, rho: np.ndarray | float, *, pair: str) -> np.ndarray: ...

    def cutoff(self, pair: str) -> float: ...

    def contact(self, pair: str) -> float: ...


@dataclass(frozen=True)
class ClassicField:
    """Classic Khatib artificial potential field, Eq. 6 of the DPAF-SA paper.

    .. math::

        U(\\rho) = \\tfrac12 k_r (1/\\rho - 1/R)^2 \\quad 0 < \\rho \\le R, \\qquad
        U = 0 \\quad \\rho > R,

    with ``R = influence_uav_m`` for UAV pairs and ``R = influence_obs_m`` for
    obstacles.  ``dU/drho = -k_r (1/rho - 1/R) / rho^2``; both U and dU/drho
    are continuous and exactly zero at ``rho = R``.

    Clamp: ``rho`` is replaced by ``max(rho, RHO_MIN_M)`` with
    ``RHO_MIN_M = 1e-3`` m, so coincident UAVs or a UAV on/inside an obstacle
    surface (``rho <= 0``) feel the finite, maximal force of ``rho = 1e-3`` m.

    Parameters
    ----------
    k_r : float
        Gain k_r > 0 [potential units * m^2].
    influence_uav_m : float
        Influence distance R between UAV centres [m], > ``RHO_MIN_M``.
    influence_obs_m : float
        Influence distance R from an obstacle surface [m], > ``RHO_MIN_M``.
    """

    k_r: float
    influence_uav_m: float
    influence_obs_m: float

    name: ClassVar[str] = "classic"
    RHO_MIN_M: ClassVar[float] = 1e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "k_r", _greater("k_r", self.k_r, 0.0, "0"))
        for attr in ("influence_uav_m", "influence_obs_m"):
            value = _greater(attr, getattr(self, attr), self.RHO_MIN_M, f"{self.RHO_MIN_M} m")
            object.__setattr__(self, attr, value)
        rows = [
            (kernels.KIND_CLASSIC, self.k_r, 0.0, cut, cut, self.RHO_MIN_M)
            for cut in map(self.cutoff, PAIRS)
        ]
        object.__setattr__(self, "_params", _params_table(self, ClassicField, rows))

    def _kernel_params(self) -> np.ndarray | None:
        """Parameters of Eq. 6 for the compiled force kernels (:mod:`dpafsa.fields.kernels`).

        Returns
        -------
        (2, 6) float64, read-only, or None
            Rows ``"uav"``, ``"obstacle"``; columns (kind code, ``k_r``,
            contact 0, width ``R``, cutoff ``R``, lower clamp ``RHO_MIN_M``) [m].
            None for a subclass that overrides ``potential``/``dpotential``.
        """
        return self._params

    def cutoff(self, pair: str) -> float:
        """Distance R [m] at and beyond which U and dU/drho are exactly zero."""
        return self.influence_uav_m if check_pair(pair) == "uav" else self.influence_obs_m

    def contact(self, pair: str) -> float:
        """Separation [m] at which Eq. 6 diverges: 0 for both pair types."""
        check_pair(pair)
        return 0.0

    def potential(self, rho: np.ndarray | float, *, pair: str) -> np.ndarray:
        """Eq. 6 potential U(rho).

        Parameters
        ----------
        rho : float or ndarray, any shape
            Separation [m] (centre distance for UAVs, signed surface distance for obstacles).
        pair : {"uav", "obstacle"}

        Returns
        -------
        ndarray, shape of ``rho``
            U >= 0; exactly 0 for ``rho >= R``.
        """
        big_r = self.cutoff(pair)
        rho = np.asarray(rho, dtype=np.float64)
        r = np.clip(rho, self.RHO_MIN_M, big_r)
        u = 0.5 * self.k_r * (1.0 / r - 1.0 / big_r) ** 2
        return _scalar_out(np.where(rho < big_r, u, 0.0))

    def dpotential(self, rho: np.ndarray | float, *, pair: str) -> np.ndarray:
        """Derivative dU/drho of Eq. 6: ``-k_r (1/rho - 1/R) / rho^2`` (<= 0).

        Same arguments as :meth:`potential`; constant (the value at
        ``RHO_MIN_M``) for ``rho <= RHO_MIN_M``, exactly 0 for ``rho >= R``.
        """
        big_r = self.cutoff(pair)
        rho = np.asarray(rho, dtype=np.float64)
        r = np.clip(rho, self.RHO_MIN_M, big_r)
        du = -self.k_r * (1.0 / r - 1.0 / big_r) / (r * r)
        return _scalar_out(np.where(rho < big_r, du, 0.0))


@dataclass(frozen=True)
class CotangentField:
    """Improved cotangent repulsive field, Eq. 7 of the DPAF-SA paper.

    Written with a contact distance ``c`` and a band width ``w``:

    .. math::

        U(\\rho) = k \\cot\\Big(\\frac{\\pi}{2}\\,\\frac{\\rho - c}{w}\\Big)
        \\quad c < \\rho < c + w, \\qquad U = 0 \\quad \\rho \\ge c + w,

    - UAV pairs (``rho`` = centre distance): ``c = 2 r_o``,
      ``w = R_uav - r_o``, band ``2 r_o < rho <= R_uav + r_o`` (Eq. 7 as printed);
    - obstacles (``rho`` = distance to the surface): ``c = r_o``,
      ``w = R_obs - r_o``, band ``r_o < rho <= R_obs`` (MODEL.md sec. 7).

    ``dU/drho = -k (pi / (2 w)) / sin^2((pi/2)(rho - c)/w)``.  U is zero and
    continuous at the outer edge (cot(pi/2) = 0), but the paper's field has a
    force jump there: the inside limit of dU/drho is ``-k pi / (2 w)``.  By
    convention dU/drho is exactly 0 at the outer edge and beyond, so the
    force is zero at the cutoff.

    Clamp: for ``rho <= c + delta`` with ``delta = CONTACT_CLAMP_FRACTION * w``
    (``1e-3 * w``), ``rho`` is replaced by ``c + delta``; at and inside contact
    U and the force are finite, maximal
    (``|dU/drho| ~ k (2/pi) / (w * 1e-6)``) and keep pointing away.

    Parameters
    ----------
    k : float
        Gain k > 0 [potential units].
    influence_uav_m : float
        Influence distance R_uav [m] of UAV pairs, > ``r_o_m``.
    influence_obs_m : float
        Influence distance R_obs [m] of obstacles, > ``r_o_m``.
    r_o_m : float
        UAV radius r_o > 0 [m] (0.06 m in Table 2 of the paper).
    """

    k: float
    influence_uav_m: float
    influence_obs_m: float
    r_o_m: float

    name: ClassVar[str] = "cotangent"
    CONTACT_CLAMP_FRACTION: ClassVar[float] = 1e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "k", _greater("k", self.k, 0.0, "0"))
        r_o = _greater("r_o_m", self.r_o_m, 0.0, "0 m")
        object.__setattr__(self, "r_o_m", r_o)
        for attr in ("influence_uav_m", "influence_obs_m"):
            value = _greater(attr, getattr(self, attr), r_o, f"r_o_m = {r_o} m")
            object.__setattr__(self, attr, value)
        rows = [
            (kernels.KIND_COTANGENT, self.k, c, w, outer, c + self.CONTACT_CLAMP_FRACTION * w)
            for c, w, outer in map(self.band, PAIRS)
        ]
        object.__setattr__(self, "_params", _params_table(self, CotangentField, rows))

    def _kernel_params(self) -> np.ndarray | None:
        """Parameters of Eq. 7 for the compiled force kernels (:mod:`dpafsa.fields.kernels`).

        Returns
        -------
        (2, 6) float64, read-only, or None
            Rows ``"uav"``, ``"obstacle"``; columns (kind code, ``k``, contact
            c, band width w, cutoff, lower clamp ``c + CONTACT_CLAMP_FRACTION * w``) [m].
            None for a subclass that overrides ``potential``/``dpotential``.
        """
        return self._params

    def band(self, pair: str) -> tuple[float, float, float]:
        """Contact distance c, band width w and outer edge (cutoff) [m] of ``pair``.

        The outer edge is computed as ``R_uav + r_o`` / ``R_obs`` directly (not
        ``c + w``) so that it matches Eq. 7 bit for bit.
        """
        if check_pair(pair) == "uav":
            r_o, big_r = self.r_o_m, self.influence_uav_m
            return 2.0 * r_o, big_r - r_o, big_r + r_o
        return self.r_o_m, self.influence_obs_m - self.r_o_m, self.influence_obs_m

    def cutoff(self, pair: str) -> float:
        """Outer band edge [m]: ``R_uav + r_o`` for UAVs, ``R_obs`` for obstacles."""
        return self.band(pair)[2]

    def contact(self, pair: str) -> float:
        """Contact distance c [m]: ``2 r_o`` for UAVs, ``r_o`` for obstacles."""
        return self.band(pair)[0]

    def _angle(self, rho: np.ndarray, c: float, w: float, outer: float) -> np.ndarray:
        r = np.clip(rho, c + self.CONTACT_CLAMP_FRACTION * w, outer)
        return (0.5 * np.pi / w) * (r - c)

    def potential(self, rho: np.ndarray | float, *, pair: str) -> np.ndarray:
        """Eq. 7 potential U(rho) = k cot((pi/2)(rho - c)/w).

        Parameters
        ----------
        rho : float or ndarray, any shape
            Separation [m] (centre distance for UAVs, signed surface distance for obstacles).
        pair : {"uav", "obstacle"}

        Returns
        -------
        ndarray, shape of ``rho``
            U >= 0; exactly 0 at and beyond the cutoff; clamped near contact.
        """
        c, w, outer = self.band(pair)
        rho = np.asarray(rho, dtype=np.float64)
        x = self._angle(rho, c, w, outer)
        u = self.k * np.cos(x) / np.sin(x)
        return _scalar_out(np.where(rho < outer, u, 0.0))

    def dpotential(self, rho: np.ndarray | float, *, pair: str) -> np.ndarray:
        """Derivative dU/drho = -k (pi/(2w)) / sin^2((pi/2)(rho - c)/w) of Eq. 7 (< 0 in band).

        Same arguments as :meth:`potential`; constant for ``rho <= c + delta``,
        exactly 0 at and beyond the cutoff.
        """
        c, w, outer = self.band(pair)
        rho = np.asarray(rho, dtype=np.float64)
        s = np.sin(self._angle(rho, c, w, outer))
        du = -self.k * (0.5 * np.pi / w) / (s * s)
        return _scalar_out(np.where(rho < outer, du, 0.0))


_REGISTRY: dict[str, type] = {}


def register_field(name: str):
    """Class decorator: make a field class available as ``name`` in scenario files."""

    def deco(cls: type) -> type:
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise ValueError(f"field name {name!r} registered twice")
        _REGISTRY[name] = cls
        return cls

    return deco


register_field(ClassicField.name)(ClassicField)
register_field(CotangentField.name)(CotangentField)


def available_fields() -> list[str]:
    """Names accepted by :func:`make_field`, sorted."""
    return sorted(_REGISTRY)


def _field_class(name: str) -> type:
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        known = ", ".join(available_fields())
        raise ValueError(f"unknown field {name!r}; known: {known}") from None


def field_parameters(name: str) -> list[str]:
    """The constructor parameters of the registered field ``name`` (its dataclass fields,
    or its ``__init__``'s keyword parameters)."""
    cls = _field_class(name)
    if is_dataclass(cls):
        return [f.name for f in fields(cls) if f.init]
    sig = inspect.signature(cls)
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return [p.name for p in sig.parameters.values() if p.kind in kinds]


def make_field(name: str, **params: float) -> RepulsiveField:
    """Instantiate a registered field, e.g. ``make_field("cotangent", k=1.0, ...)``.

    Raises
    ------
    ValueError
        Unknown ``name`` (the message lists the known names) or invalid parameter values.
    TypeError
        Unknown or missing parameters (the message lists the accepted ones).
    """
    cls = _field_class(name)
    accepted = field_parameters(name)
    unknown = sorted(set(params) - set(accepted))
    missing = [a for a in accepted if a not in params]
    if unknown or missing:
        parts = []
        if unknown:
            parts.append(f"unknown parameter(s) {unknown}")
        if missing:
            parts.append(f"missing parameter(s) {missing}")
        raise TypeError(f"field {name!r}: {'; '.join(parts)}; accepted: {accepted}")
    return cls(**params)
