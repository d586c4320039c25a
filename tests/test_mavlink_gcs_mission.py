"""The GCS-driven setpoint source (flightstack/setpoints/ground_station.py) against a kinematic stand-in vehicle.

The stand-in follows each setpoint at up to 3 m/s and cannot go below the ground; it is armed/disarmed the way the
runtime does it (want_armed False -> disarm). No MAVLink here: that is tested through real sockets elsewhere.
"""

from __future__ import annotations

import math

import pytest

from flightstack.mavlink.common import custom_mode, mode_from_custom_mode, mode_from_px4
from flightstack.setpoints.ground_station import (
    HOLD,
    LAND,
    MISSION,
    OFFBOARD,
    TAKEOFF,
    GcsMission,
    MissionItem,
    OffboardTarget,
)

DT = 1.0 / 120.0  # the position loop's period (paper, section IV)


class Vehicle:
    """Kinematic stand-in for the FlightStack's VehicleView."""

    def __init__(self):
        self.position_m = (0.0, 0.0, 0.0)
        self.velocity_mps = (0.0, 0.0, 0.0)
        self.yaw_rad = 0.0
        self.ready = True
        self.armed = False
        self.max_speed = 3.0

    def follow(self, sp, dt):
        if not self.armed:
            self.velocity_mps = (0.0, 0.0, 0.0)
            return
        d = [b - a for a, b in zip(self.position_m, sp.position_m)]
        n = math.sqrt(sum(c * c for c in d))
        k = min(1.0, self.max_speed * dt / n) if n > 0 else 0.0
        new = [a + c * k for a, c in zip(self.position_m, d)]
        new[2] = max(0.0, new[2])
        self.velocity_mps = tuple((b - a) / dt for a, b in zip(self.position_m, new))
        self.position_m = tuple(new)
        self.yaw_rad = sp.yaw_rad


class Run:
    def __init__(self, **kw):
        self.m = GcsMission(**kw)
        self.v = Vehicle()
        self.t = 0.0
        self.sp = None

    def step(self, n=1, each=None):
        for _ in range(n):
            self.t += DT
            if each is not None:
                each(self)
            self.sp = self.m.update(self.t, self.v)
            if self.m.want_armed is False and self.v.armed:  # what the runtime's position tick does
                self.v.armed = False
            self.v.follow(self.sp, DT)

    def seconds(self, s, each=None):
        self.step(round(s / DT), each)

    def arm(self):
        ok, reason = self.m.can_arm(self.t)
        assert ok, reason
        self.v.armed = True
        self.step()


def test_px4_custom_mode_encoding_round_trips():
    """PX4's custom_mode: main mode in byte 2, sub mode in byte 3 (px4_custom_mode.h), what MAVSDK decodes.
    AUTO.LOITER = main 4, sub 3 -> 0x03040000; OFFBOARD = main 6 -> 0x00060000."""
    assert custom_mode(HOLD) == 0x03040000
    assert custom_mode(OFFBOARD) == 0x00060000
    assert custom_mode(LAND) == 0x06040000
    for mode in (HOLD, OFFBOARD, TAKEOFF, LAND, MISSION):
        assert mode_from_custom_mode(custom_mode(mode)) == mode
    assert mode_from_px4(3, 0) == HOLD  # POSCTL: no sticks, so hold
    assert mode_from_px4(1, 0) is None  # MANUAL is not offered


def test_takeoff_needs_arming_then_climbs_holds_lands_and_asks_to_disarm():
    """GIVEN a disarmed vehicle WHEN takeoff is asked THEN refused; armed THEN it climbs to 1 m (TAKEOFF), holds
    (IN_AIR); WHEN land THEN it descends (LANDING), and after touchdown want_armed is False for the runtime."""
    r = Run()
    ok, reason = r.m.takeoff(1.0, r.t, r.v)
    assert not ok and "disarmed" in reason
    r.arm()
    assert r.m.landed_state == "on_ground"
    assert r.sp.position_m[2] < 0.0  # idle: the setpoint is pushed just below the ground
    assert r.m.takeoff(None, r.t, r.v) == (True, "")  # None: the default altitude (1.0 m)
    assert r.m.landed_state == "takeoff" and r.m.phase == "takeoff"
    r.seconds(4.0)
    assert r.m.mode == HOLD and r.m.airborne and r.m.landed_state == "in_air"
    assert abs(r.v.position_m[2] - 1.0) < 0.1
    ok, reason = r.m.can_disarm()
    assert not ok and "in the air" in reason
    assert r.m.set_mode(LAND, r.t, r.v) == (True, "")
    r.step()
    assert r.m.landed_state == "landing" and r.m.phase == "land"
    r.seconds(5.0)
    assert not r.v.armed and r.v.position_m[2] == 0.0
    assert r.m.mode == HOLD and r.m.want_armed is None  # back to "no opinion" once disarmed
    assert any("landed" in text for text in r.m.messages)


def test_offboard_needs_a_stream_follows_it_per_axis_and_fails_safe():
    """GIVEN no setpoints WHEN OFFBOARD is asked THEN refused (PX4 semantics). GIVEN a stream of x-position and
    z-velocity setpoints THEN x goes to its target at <= the offboard speed and z climbs at the commanded rate;
    WHEN the stream stops THEN hold after offboard_timeout_s, then land after offboard_loss_land_s."""
    r = Run(offboard_timeout_s=0.5, offboard_loss_land_s=2.0, offboard_max_speed_mps=1.0)
    ok, reason = r.m.set_mode(OFFBOARD, r.t, r.v)
    assert not ok and "no setpoint" in reason
    r.arm()
    r.m.takeoff(1.0, r.t, r.v)
    r.seconds(4.0)
    target = OffboardTarget(position_m=(2.0, None, None), velocity_mps=(None, None, 0.2))

    def stream(run):
        run.m.offboard_setpoint(run.t, target)

    r.step(each=stream)
    assert r.m.set_mode(OFFBOARD, r.t, r.v) == (True, "")
    speeds = []
    for _ in range(int(1.0 / DT)):
        before = r.sp.position_m
        r.step(each=stream)
        speeds.append(math.hypot(r.sp.position_m[0] - before[0], r.sp.position_m[1] - before[1]) / DT)
        assert math.hypot(*r.sp.velocity_mps[:2]) <= 1.0 + 1e-9  # the feed-forward agrees
    assert max(speeds) <= 1.0 + 1e-6  # the target is approached at offboard_max_speed_mps
    assert max(speeds) > 0.9
    r.seconds(2.0, stream)
    assert abs(r.v.position_m[0] - 2.0) < 0.02  # x reached its position target
    assert abs(r.v.position_m[1]) < 1e-9  # y not commanded: held
    assert math.isclose(r.sp.velocity_mps[2], 0.2)  # z: the commanded velocity (feed-forward and integrated)
    z_before = r.v.position_m[2]
    r.seconds(1.0, stream)
    assert math.isclose(r.v.position_m[2] - z_before, 0.2, abs_tol=0.02)
    # the stream stops
    r.seconds(0.4)
    assert r.m.mode == OFFBOARD
    r.seconds(0.2)
    assert r.m.mode == HOLD and "offboard setpoints lost: hold" in r.m.messages
    hold = r.v.position_m
    r.seconds(1.0)
    assert math.dist(r.v.position_m, hold) < 0.05
    r.seconds(1.2)
    assert r.m.mode == LAND
    r.seconds(6.0)
    assert not r.v.armed and r.v.position_m[2] == 0.0


def test_offboard_refuses_what_it_cannot_follow():
    r = Run()
    ok, reason = r.m.offboard_setpoint(r.t, OffboardTarget(accel_mps2=(1.0, 0.0, 0.0)))
    assert not ok and "acceleration" in reason
    ok, _ = r.m.offboard_setpoint(r.t, OffboardTarget(position_m=(math.nan, 0.0, 1.0)))
    assert not ok
    assert not r.m.offboard_fresh(r.t)  # refused setpoints are not proof of life


def test_arming_in_offboard_needs_the_stream():
    """GIVEN mode OFFBOARD (entered with a stream) WHEN the stream stops before arming THEN arming is refused."""
    r = Run(offboard_timeout_s=0.5)
    r.m.offboard_setpoint(r.t, OffboardTarget(position_m=(0.0, 0.0, 1.0)))
    assert r.m.set_mode(OFFBOARD, r.t, r.v)[0]
    assert r.m.can_arm(r.t)[0]
    r.seconds(1.0)
    ok, reason = r.m.can_arm(r.t)
    assert not ok and "stream" in reason


def test_idle_on_the_ground_disarms():
    """GIVEN armed on the ground in hold WHEN nothing happens for idle_disarm_s THEN want_armed is False."""
    r = Run(idle_disarm_s=2.0)
    r.arm()
    r.seconds(1.9)
    assert r.v.armed
    r.seconds(0.2)
    assert not r.v.armed


def test_mission_items_run_in_order_and_are_reported():
    """GIVEN takeoff, two waypoints (one with a hold), land WHEN armed in MISSION THEN each is reached in order
    and the vehicle ends on the ground, disarmed."""
    r = Run(cruise_speed_mps=1.0)
    items = [MissionItem("takeoff", altitude_m=1.0), MissionItem("waypoint", (1.0, 0.0, 1.0), hold_s=0.5),
             MissionItem("waypoint", (1.0, 1.0, None)), MissionItem("land")]
    ok, reason = r.m.set_mode(MISSION, r.t, r.v)
    assert not ok and "no mission" in reason
    r.m.set_items(items)
    assert r.m.set_mode(MISSION, r.t, r.v) == (True, "")
    r.arm()
    reached_at = {}

    def watch(run):
        for seq in run.m.reached:
            reached_at.setdefault(seq, run.v.position_m)

    r.seconds(15.0, watch)
    assert sorted(reached_at) == [0, 1, 2, 3]
    assert math.dist(reached_at[1], (1.0, 0.0, 1.0)) < 0.1
    assert math.dist(reached_at[2], (1.0, 1.0, 1.0)) < 0.1  # z None: kept the current height
    assert not r.v.armed and r.v.position_m[2] == 0.0


@pytest.mark.parametrize("first", ["waypoint", "land"])
def test_mission_from_the_ground_needs_a_takeoff_first(first):
    r = Run()
    r.m.set_items([MissionItem(first, (1.0, 0.0, 1.0))])
    r.arm()
    ok, reason = r.m.set_mode(MISSION, r.t, r.v)
    assert not ok and "takeoff" in reason


def test_the_configured_takeoff_altitude_and_speeds_are_flown_and_a_parameter_change_is_taken_live(tmp_path):
    """GIVEN mavlink.takeoff_altitude_m 1.6 and takeoff_speed_mps 0.8 in a YAML overlay WHEN a take-off with no
    altitude is flown THEN it climbs to 1.6 m at 0.8 m/s (not the built-in 1.0 m / 0.5 m/s); WHEN the configuration
    changes (a PARAM_SET's new Config) THEN apply_config takes the new land speed and tilt limit, and leaves what the
    configuration does not set."""
    from pathlib import Path

    from flightstack.config import load_config

    quad = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"
    over = tmp_path / "gcs.yaml"
    over.write_text("mavlink:\n  takeoff_altitude_m: 1.6\n  takeoff_speed_mps: 0.8\n")
    cfg = load_config([quad, over])
    r = Run()
    r.m = GcsMission.from_config(cfg)
    assert r.m.limits.max_attitude_rad == cfg.control.position.max_tilt_rad
    r.arm()
    assert r.m.takeoff(None, r.t, r.v) == (True, "")
    climb = []
    r.seconds(5.0, each=lambda run: climb.append(run.sp.velocity_mps[2] if run.sp is not None else 0.0))
    assert max(climb) == pytest.approx(0.8, abs=1e-6)  # the shaped ramp's cruise: the configured speed
    assert r.v.position_m[2] == pytest.approx(1.6, abs=0.05)
    over.write_text("mavlink:\n  land_speed_mps: 0.25\ncontrol:\n  position:\n    max_tilt_deg: 20.0\n")
    ground_idle = r.m.limits.ground_idle_depth_m
    r.m.apply_config(load_config([quad, over]))
    assert r.m.limits.land_speed_mps == 0.25 and r.m.limits.takeoff_altitude_m == 1.0  # back to the file's 1.0
    assert r.m.limits.max_attitude_rad == pytest.approx(math.radians(20.0))
    assert r.m.limits.ground_idle_depth_m == ground_idle


def test_arming_in_takeoff_with_a_default_altitude_outside_the_fence_is_refused(tmp_path):
    """GIVEN mavlink.takeoff_altitude_m 1 m above the fence's ceiling (a scripted mission may fly such a fence: the
    key only matters to the ground station) WHEN the ground station arms in TAKEOFF mode (which climbs to the
    default with no command to refuse) THEN arming is refused naming the key and the fence; a take-off command
    with an altitude inside the fence is still flown."""
    from pathlib import Path

    from flightstack.config import load_config

    quad = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"
    ceiling = load_config(quad).safety.geofence_max_m[2]
    over = tmp_path / "high.yaml"
    over.write_text(f"mavlink:\n  takeoff_altitude_m: {ceiling + 1.0}\n")
    r = Run()
    r.m = GcsMission.from_config(load_config([quad, over]))  # loads: a scripted mission would fly this fence
    assert r.m.set_mode(TAKEOFF, r.t, r.v)[0] is False  # disarmed: a take-off is refused anyway
    r.m.mode = TAKEOFF
    ok, reason = r.m.can_arm(r.t)
    assert not ok and "mavlink.takeoff_altitude_m" in reason and "outside the fence" in reason
    r.m.mode = HOLD
    r.arm()
    assert r.m.takeoff(1.0, r.t, r.v) == (True, "")
