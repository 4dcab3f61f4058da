"""NED <-> ENU and geodetic conversions at the MAVLink boundary (dpafsa.hil.frames)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dpafsa.hil.frames import (
    DEFAULT_HOME,
    GeoPoint,
    enu_to_geodetic,
    enu_to_ned,
    geodetic_to_enu,
    ned_to_enu,
    wrap_pi,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)

finite = st.floats(-1e4, 1e4, allow_nan=False)


def test_enu_to_ned_known_vectors() -> None:
    # east 1, north 2, up 3  ->  north 2, east 1, down -3
    np.testing.assert_array_equal(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    # climbing at 1 m/s is vz = -1 in NED
    assert enu_to_ned(np.array([0.0, 0.0, 1.0]))[2] == -1.0


@given(arrays(np.float64, (5, 3), elements=finite))
def test_round_trip_both_ways(x: np.ndarray) -> None:
    np.testing.assert_array_equal(ned_to_enu(enu_to_ned(x)), x)
    np.testing.assert_array_equal(enu_to_ned(ned_to_enu(x)), x)


def test_batch_shapes_and_bad_shape() -> None:
    x = np.arange(24.0).reshape(2, 4, 3)
    assert enu_to_ned(x).shape == (2, 4, 3)
    with pytest.raises(ValueError, match="last axis must have length 3"):
        enu_to_ned(np.zeros((3, 2)))


def test_yaw_conventions() -> None:
    # facing north: ENU yaw pi/2, NED yaw 0; facing east: ENU 0, NED pi/2
    assert yaw_enu_to_ned(np.pi / 2) == pytest.approx(0.0)
    assert yaw_enu_to_ned(0.0) == pytest.approx(np.pi / 2)
    assert yaw_ned_to_enu(np.pi / 2) == pytest.approx(0.0)
    y = np.linspace(-3, 3, 13)
    np.testing.assert_allclose(wrap_pi(yaw_ned_to_enu(yaw_enu_to_ned(y))), y, atol=1e-12)


def test_geodetic_round_trip_and_scale() -> None:
    p = np.array([[0.0, 0.0, 0.0], [100.0, -250.0, 40.0], [-3000.0, 1500.0, 5.0]])
    lla = enu_to_geodetic(p, DEFAULT_HOME)
    np.testing.assert_allclose(geodetic_to_enu(lla, DEFAULT_HOME), p, atol=1e-6)
    # 1 m north is ~ 9e-6 degrees of latitude
    d_lat = enu_to_geodetic(np.array([0.0, 1.0, 0.0]), DEFAULT_HOME)[0] - DEFAULT_HOME.lat_deg
    assert 8.9e-6 < d_lat < 9.1e-6
    assert lla[1, 2] == pytest.approx(DEFAULT_HOME.alt_m + 40.0)


def test_geopoint_parse_and_errors() -> None:
    g = GeoPoint.parse("47.1, 8.5, 400")
    assert (g.lat_deg, g.lon_deg, g.alt_m) == (47.1, 8.5, 400.0)
    for bad, msg in (("1,2", "LAT,LON,ALT"), ("a,b,c", "numbers"), ("95,0,0", "latitude")):
        with pytest.raises(ValueError, match=msg):
            GeoPoint.parse(bad)
