"""Frame conversions at the MAVLink boundary.

The core works in a local ENU frame (x east, y north, z up); MAVLink's
``LOCAL_POSITION_NED`` and ``SET_POSITION_TARGET_LOCAL_NED`` use NED
(x north, y east, z down).  Both conversions are the same axis permutation
with a sign flip on z, so each is its own inverse.  Geodetic conversions use a
local tangent plane around a home point (WGS-84 radii of curvature), accurate
to millimetres over the few-kilometre extent of a formation flight.

Nothing here imports pymavlink: these are plain numpy functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_WGS84_A_M = 6378137.0
_WGS84_E2 = 6.69437999014e-3


def enu_to_ned(x_enu: np.ndarray) -> np.ndarray:
    """Convert vectors from ENU to NED.

    Parameters
    ----------
    x_enu : (..., 3) array, east/north/up components (positions [m],
        velocities [m/s] or accelerations [m/s^2]).

    Returns
    -------
    (..., 3) float64 array with north/east/down components.
    """
    x = np.asarray(x_enu, dtype=np.float64)
    if x.shape[-1:] != (3,):
        raise ValueError(f"enu_to_ned: last axis must have length 3, got shape {x.shape}")
    out = np.empty_like(x)
    out[..., 0] = x[..., 1]
    out[..., 1] = x[..., 0]
    out[..., 2] = -x[..., 2]
    return out


def ned_to_enu(x_ned: np.ndarray) -> np.ndarray:
    """Convert vectors from NED to ENU (the inverse of :func:`enu_to_ned`).

    Parameters
    ----------
    x_ned : (..., 3) array, north/east/down components.

    Returns
    -------
    (..., 3) float64 array with east/north/up components.
    """
    x = np.asarray(x_ned, dtype=np.float64)
    if x.shape[-1:] != (3,):
        raise ValueError(f"ned_to_enu: last axis must have length 3, got shape {x.shape}")
    out = np.empty_like(x)
    out[..., 0] = x[..., 1]
    out[..., 1] = x[..., 0]
    out[..., 2] = -x[..., 2]
    return out


def wrap_pi(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def yaw_enu_to_ned(yaw_enu_rad: np.ndarray | float) -> np.ndarray | float:
    """ENU yaw (from east, counter-clockwise) to NED yaw (from north, clockwise)."""
    return wrap_pi(np.pi / 2.0 - np.asarray(yaw_enu_rad))


def yaw_ned_to_enu(yaw_ned_rad: np.ndarray | float) -> np.ndarray | float:
    """NED yaw (from north, clockwise) to ENU yaw (from east, counter-clockwise)."""
    return wrap_pi(np.pi / 2.0 - np.asarray(yaw_ned_rad))


@dataclass(frozen=True)
class GeoPoint:
    """A geodetic point: latitude, longitude [deg], altitude above mean sea level [m]."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lat_deg) and -90.0 < self.lat_deg < 90.0):
            raise ValueError(f"home latitude must be in (-90, 90) deg, got {self.lat_deg}")
        if not (np.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"home longitude must be in [-180, 180] deg, got {self.lon_deg}")
        if not np.isfinite(self.alt_m):
            raise ValueError(f"home altitude must be finite, got {self.alt_m}")

    @classmethod
    def parse(cls, text: str) -> GeoPoint:
        """Parse ``"LAT,LON,ALT"`` (degrees, degrees, metres AMSL)."""
        parts = [s.strip() for s in str(text).split(",")]
        if len(parts) != 3:
            raise ValueError(f"home must be 'LAT,LON,ALT' (deg, deg, m), got {text!r}")
        try:
            lat, lon, alt = (float(s) for s in parts)
        except ValueError:
            raise ValueError(f"home must be 'LAT,LON,ALT' with numbers, got {text!r}") from None
        return cls(lat, lon, alt)

    def _radii_m(self) -> tuple[float, float]:
        s = np.sin(np.radians(self.lat_deg))
        d = 1.0 - _WGS84_E2 * s * s
        r_north = _WGS84_A_M * (1.0 - _WGS84_E2) / d**1.5  # meridian radius
        r_east = _WGS84_A_M / np.sqrt(d) * np.cos(np.radians(self.lat_deg))
        return float(r_north), float(r_east)


#: Default home: the PX4 SITL default location (Zurich, Irchel park).
DEFAULT_HOME = GeoPoint(47.397742, 8.545594, 488.0)


def enu_to_geodetic(p_enu: np.ndarray, home: GeoPoint) -> np.ndarray:
    """Local ENU positions [m] around ``home`` to (lat_deg, lon_deg, alt_m).

    p_enu : (..., 3) -> (..., 3) float64.
    """
    p = np.asarray(p_enu, dtype=np.float64)
    r_n, r_e = home._radii_m()
    out = np.empty_like(p)
    out[..., 0] = home.lat_deg + np.degrees(p[..., 1] / r_n)
    out[..., 1] = home.lon_deg + np.degrees(p[..., 0] / r_e)
    out[..., 2] = home.alt_m + p[..., 2]
    return out


def geodetic_to_enu(lla: np.ndarray, home: GeoPoint) -> np.ndarray:
    """(lat_deg, lon_deg, alt_m) to local ENU [m] around ``home`` (inverse of enu_to_geodetic)."""
    g = np.asarray(lla, dtype=np.float64)
    r_n, r_e = home._radii_m()
    out = np.empty_like(g)
    out[..., 0] = np.radians(g[..., 1] - home.lon_deg) * r_e
    out[..., 1] = np.radians(g[..., 0] - home.lat_deg) * r_n
    out[..., 2] = g[..., 2] - home.alt_m
    return out
