"""NED/FRD <-> NWU/FLU conversions at the MAVLink boundary (flightstack/mavlink/frames.py)."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from flightstack.mavlink import frames
from flightstack.rotation import euler_to_quat, quat_rotate, quat_to_euler

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
angle = st.floats(min_value=-3.1, max_value=3.1)
vec = st.tuples(finite, finite, finite)


def test_known_directions():
    """GIVEN 1 m north, 1 m west, 1 m up in the stack's NWU frame (x north, y west, z up)
    THEN MAVLink's NED says north +1, east -1, down -1."""
    assert frames.ned_from_nwu((1.0, 0.0, 0.0)) == (1.0, 0.0, 0.0)
    assert frames.ned_from_nwu((0.0, 1.0, 0.0)) == (0.0, -1.0, 0.0)
    assert frames.ned_from_nwu((0.0, 0.0, 1.0)) == (0.0, 0.0, -1.0)
    # body rates about x (roll) are the same in FLU and FRD; about y and z they flip with the axes
    assert frames.frd_from_flu((0.1, 0.2, 0.3)) == (0.1, -0.2, -0.3)


@given(vec)
def test_vector_maps_are_exact_involutions(v):
    """GIVEN any vector WHEN converted there and back THEN it is bit-identical (signed permutations)."""
    assert frames.nwu_from_ned(frames.ned_from_nwu(v)) == v
    assert frames.flu_from_frd(frames.frd_from_flu(v)) == v


def test_yaw_and_heading():
    """GIVEN the vehicle turned 90 deg to the left (counter-clockwise, NWU yaw +pi/2) it faces west
    THEN its NED yaw is -pi/2 and its compass heading 270 deg."""
    assert math.isclose(frames.yaw_ned_from_nwu(math.pi / 2), -math.pi / 2)
    assert frames.heading_deg(math.pi / 2) == 270
    assert frames.heading_cdeg(math.pi / 2) == 27000
    assert frames.heading_cdeg(-math.pi / 2) == 9000  # facing east
    assert frames.heading_cdeg(1e-9) == 0  # never 36000


@given(angle, st.floats(min_value=-1.4, max_value=1.4), angle, vec)
def test_quaternion_and_euler_agree_with_rotating_vectors(roll, pitch, yaw, v_body):
    """GIVEN an attitude in the stack's frames WHEN converted to NED/FRD THEN
    (a) the NED quaternion rotates the FRD image of a body vector to the NED image of the world vector, and
    (b) the converted Euler angles are the ZYX angles of the converted quaternion."""
    q = euler_to_quat(roll, pitch, yaw)
    q_ned = frames.quat_ned_from_nwu(q)
    world_nwu = quat_rotate(q, v_body)
    world_ned = quat_rotate(q_ned, frames.frd_from_flu(v_body))
    expected = frames.ned_from_nwu(world_nwu)
    assert all(math.isclose(a, b, abs_tol=1e-9 * (1 + abs(b))) for a, b in zip(world_ned, expected))
    e_ned = frames.euler_ned_from_nwu((roll, pitch, yaw))
    e_q = quat_to_euler(q_ned)
    assert all(math.isclose(math.remainder(a - b, 2 * math.pi), 0.0, abs_tol=1e-9) for a, b in zip(e_ned, e_q))


@given(st.floats(min_value=-500, max_value=500), st.floats(min_value=-500, max_value=500),
       st.floats(min_value=-10, max_value=50))
def test_global_round_trip_near_home(north, west, up):
    """GIVEN a point within 500 m of home WHEN converted to lat/lon/alt and back THEN it is the same to 1 mm;
    north increases the latitude and west decreases the longitude (east is +lon)."""
    home = (47.397742, 8.545594, 488.0)
    lat, lon, alt = frames.global_from_local((north, west, up), *home)
    back = frames.local_from_global(lat, lon, alt, *home)
    assert all(math.isclose(a, b, abs_tol=1e-3) for a, b in zip(back, (north, west, up)))
    if north > 1.0:
        assert lat > home[0]
    if west > 1.0:
        assert lon < home[1]


def test_one_metre_north_is_the_expected_latitude_step():
    """GIVEN 1 m north of home THEN the latitude grows by 1/R rad (WGS-84 equatorial radius, flat earth)."""
    lat, _, _ = frames.global_from_local((1.0, 0.0, 0.0), 47.0, 8.0, 0.0)
    assert math.isclose(lat - 47.0, math.degrees(1.0 / 6378137.0), rel_tol=1e-9)


def test_body_yaw_frame_offsets():
    """GIVEN the vehicle facing east (NED yaw +pi/2) WHEN a BODY_NED offset says 1 m forward, 1 m right
    THEN in NED that is 1 m east and 1 m south."""
    n, e, d = frames.ned_from_body_yaw((1.0, 1.0, 0.5), math.pi / 2)
    assert math.isclose(n, -1.0, abs_tol=1e-12) and math.isclose(e, 1.0) and d == 0.5


def test_controller_axes_flip_like_vectors():
    """GIVEN sliding variables of the position loop (x, y, z of NWU) and of the attitude loop (roll, pitch, yaw)
    THEN in MAVLink axes y/z (pitch/yaw) change sign: eps = x_d - x flips with the axis, p of (4a) is odd."""
    assert frames.position_axes_ned((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)
    assert frames.attitude_axes_frd((0.1, 0.2, 0.3)) == (0.1, -0.2, -0.3)
