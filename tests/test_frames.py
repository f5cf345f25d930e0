"""Frame conversions at the MAVLink boundary."""
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcs.config import Origin
from gcs.frames import (enu_to_geodetic, enu_to_ned, geodetic_to_enu, global_position_int_to_enu, ned_to_enu,
                        yaw_enu_to_ned)

ORIGIN = Origin()
finite = st.floats(-1e3, 1e3)


@given(st.tuples(finite, finite, finite))
def test_ned_and_enu_swap_axes_and_flip_z(v):
    v = np.array(v)
    enu = ned_to_enu(v)
    assert enu.tolist() == [v[1], v[0], -v[2]]
    np.testing.assert_array_equal(enu_to_ned(enu), v)


def test_yaw_north_is_ninety_degrees_in_enu():
    assert yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)
    assert yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)  # facing east
    assert yaw_enu_to_ned(math.pi) == pytest.approx(-math.pi / 2)  # facing west


@given(st.tuples(st.floats(-500, 500), st.floats(-500, 500), st.floats(-50, 100)))
def test_geodetic_round_trip_is_millimetre_exact(p):
    p = np.array(p)
    np.testing.assert_allclose(geodetic_to_enu(*enu_to_geodetic(p, ORIGIN), ORIGIN), p, atol=1e-6)


def test_global_position_int_one_metre_north_and_up():
    lat, lon, alt = enu_to_geodetic(np.array([0.0, 1.0, 2.0]), ORIGIN)
    position, velocity = global_position_int_to_enu(round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                                    100, -50, -30, ORIGIN)
    np.testing.assert_allclose(position, [0.0, 1.0, 2.0], atol=0.01)  # 1e-7 deg is about 1.1 cm
    np.testing.assert_allclose(velocity, [-0.5, 1.0, 0.3])


@given(st.floats(-89.0, 89.0), st.floats(-179.0, 179.0), st.floats(-500.0, 9000.0),
       st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-200.0, 200.0))
def test_geodetic_to_enu_matches_pymap3d(lat0, lon0, alt0, dlat, dlon, dalt):
    import pymap3d

    origin = Origin(lat_deg=lat0, lon_deg=lon0, alt_m=alt0)
    lat, lon, alt = lat0 + dlat, lon0 + dlon, alt0 + dalt
    expected = pymap3d.geodetic2enu(lat, lon, alt, lat0, lon0, alt0)
    np.testing.assert_allclose(geodetic_to_enu(lat, lon, alt, origin), expected, rtol=0, atol=1e-6)


def test_global_position_int_velocity_is_ned_centimetres_in_enu_metres():
    _, velocity = global_position_int_to_enu(473977420, 85455940, 488000, 120, -35, 7, ORIGIN)
    np.testing.assert_array_equal(velocity, ned_to_enu(np.array([120.0, -35.0, 7.0]) * 0.01))
