"""Every conversion between the stack's frames and MAVLink's, in one module: the stack converts at its boundaries
only (here for MAVLink, `flightstack.io.mocap_format` for the mocap wire), never inside the flight code.

The stack: world NWU (x north, y west, z up), body FLU (x forward, y left, z up), ZYX Euler angles of (2),
quaternions (w, x, y, z) body -> world. MAVLink: world NED, body FRD. Both pairs differ by the same rotation C,
180 deg about x: C = diag(1, -1, -1). Hence

    v_ned = C v_nwu = (x, -y, -z)              (positions, velocities, accelerations, world-frame vectors)
    w_frd = C w_flu = (p, -q, -r)              (body rates, body vectors)
    R_ned<-frd = C R_nwu<-flu C^T  =>  q_ned = (w, x, -y, -z)
    (roll, pitch, yaw)_ned = (roll, -pitch, -yaw)

C is its own inverse, so every function here is its own inverse as well (the `*_to_stack` names exist for the
reader). The exact signed permutations round-trip bit for bit. Geodetic conversions (a fixed local origin for
GLOBAL_POSITION_INT and for mission items in global frames) use a flat-earth tangent plane: exact enough within a
few kilometres of the origin, which is all an indoor vehicle needs.
"""

from __future__ import annotations

import math

from flightstack.rotation import wrap_pi

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

#: WGS-84 equatorial radius (m), the flat-earth scale of the local tangent plane.
EARTH_RADIUS_M = 6378137.0


# ------------------------------------------------------------------------------------------------ vectors


def ned_from_nwu(v: Vec3) -> Vec3:
    """World NWU vector (m, m/s, m/s^2) -> world NED."""
    return (v[0], -v[1], -v[2])


def nwu_from_ned(v: Vec3) -> Vec3:
    """World NED vector -> world NWU (the same map: C is an involution)."""
    return (v[0], -v[1], -v[2])


def frd_from_flu(v: Vec3) -> Vec3:
    """Body FLU vector (e.g. body rates p, q, r in rad/s) -> body FRD."""
    return (v[0], -v[1], -v[2])


def flu_from_frd(v: Vec3) -> Vec3:
    """Body FRD vector -> body FLU."""
    return (v[0], -v[1], -v[2])


# ----------------------------------------------------------------------------------------------- attitude


def yaw_ned_from_nwu(yaw_rad: float) -> float:
    """Heading about z-up (NWU, counter-clockwise from north) -> about z-down (NED, clockwise), in [-pi, pi)."""
    return wrap_pi(-yaw_rad)


def yaw_nwu_from_ned(yaw_rad: float) -> float:
    """Heading about z-down (NED) -> about z-up (NWU), in [-pi, pi)."""
    return wrap_pi(-yaw_rad)


def euler_ned_from_nwu(euler_rad: Vec3) -> Vec3:
    """ZYX (roll, pitch, yaw) of FLU in NWU -> ZYX (roll, pitch, yaw) of FRD in NED (rad)."""
    return (euler_rad[0], -euler_rad[1], wrap_pi(-euler_rad[2]))


def euler_nwu_from_ned(euler_rad: Vec3) -> Vec3:
    """ZYX (roll, pitch, yaw) of FRD in NED -> ZYX (roll, pitch, yaw) of FLU in NWU (rad)."""
    return (euler_rad[0], -euler_rad[1], wrap_pi(-euler_rad[2]))


def quat_ned_from_nwu(q: Quat) -> Quat:
    """Quaternion (w, x, y, z) FLU -> NWU to FRD -> NED: the vector part transforms like a vector under C."""
    return (q[0], q[1], -q[2], -q[3])


def quat_nwu_from_ned(q: Quat) -> Quat:
    """Quaternion (w, x, y, z) FRD -> NED to FLU -> NWU."""
    return (q[0], q[1], -q[2], -q[3])


def heading_cdeg(yaw_nwu_rad: float) -> int:
    """Compass heading in centidegrees [0, 36000) (GLOBAL_POSITION_INT.hdg) from the stack's NWU yaw."""
    deg = math.degrees(-yaw_nwu_rad) % 360.0
    c = round(deg * 100.0)
    return 0 if c >= 36000 else c


def heading_deg(yaw_nwu_rad: float) -> int:
    """Compass heading in whole degrees [0, 360) (VFR_HUD.heading) from the stack's NWU yaw."""
    d = round(math.degrees(-yaw_nwu_rad) % 360.0)
    return 0 if d >= 360 else d


# ---------------------------------------------------------------------------------------- controller axes


def position_axes_ned(values: Vec3) -> Vec3:
    """Per-axis quantities of the position loop (x, y, z of NWU: eps, s, s_int, s_dot, u) -> NED axes.

    eps = x_d - x is a difference of NWU coordinates, so each of s = eps_dot + a p(eps) (4), its integral, its
    derivative and the virtual control u (6) flips sign with the axis (p is odd)."""
    return (values[0], -values[1], -values[2])


def attitude_axes_frd(values: Vec3) -> Vec3:
    """Per-axis quantities of the attitude loop (roll, pitch, yaw of FLU/NWU) -> FRD/NED (roll, -pitch, -yaw)."""
    return (values[0], -values[1], -values[2])


# ---------------------------------------------------------------------------------------- setpoint frames


def ned_from_body_yaw(v_frd_h: Vec3, yaw_ned_rad: float) -> Vec3:
    """A vector in the yaw-aligned body frame of MAV_FRAME_BODY_NED / BODY_OFFSET_NED (x forward, y right,
    z down, levelled) -> world NED."""
    c, s = math.cos(yaw_ned_rad), math.sin(yaw_ned_rad)
    x, y, z = v_frd_h
    return (c * x - s * y, s * x + c * y, z)


# --------------------------------------------------------------------------------------------- geodetic


def global_from_local(position_nwu_m: Vec3, origin_lat_deg: float, origin_lon_deg: float,
                      origin_alt_m: float) -> tuple[float, float, float]:
    """Stack position (NWU, m, origin at home) -> (lat deg, lon deg, alt m AMSL) on the local tangent plane."""
    north, west, up = position_nwu_m
    lat = origin_lat_deg + math.degrees(north / EARTH_RADIUS_M)
    lon = origin_lon_deg + math.degrees(-west / (EARTH_RADIUS_M * math.cos(math.radians(origin_lat_deg))))
    return lat, lon, origin_alt_m + up


def local_from_global(lat_deg: float, lon_deg: float, alt_m: float, origin_lat_deg: float,
                      origin_lon_deg: float, origin_alt_m: float) -> Vec3:
    """(lat deg, lon deg, alt m AMSL) -> stack position (NWU, m, origin at home); inverse of global_from_local."""
    north = math.radians(lat_deg - origin_lat_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - origin_lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(origin_lat_deg))
    return (north, -east, alt_m - origin_alt_m)
