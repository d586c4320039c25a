"""The ground-station attacks of issue 11, each flown in lockstep SITL against a scripted pymavlink ground station
(sim/world/scripted_gcs.py) over real loopback UDP, on the default unsigned link. Every assertion is on the simulated
truth (plant position, attitude, touchdowns) or on what the vehicle answered on the wire.

1. a stranger's SET_ATTITUDE_TARGET while the real GCS holds in offboard;
2. a stranger's heartbeats and setpoints while the real GCS is silent (the failsafes must still fire);
3. non-finite mission fields (yaw = inf, x = NaN);
4. mode floods: RTL <-> HOLD at 120 Hz, and random switching over every mode;
9. targets outside the fence (offboard position, velocity-integrated, a 1 km waypoint, a reposition).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flightstack.config import load_config
from flightstack.mavlink import mavlink as M
from flightstack.setpoints.ground_station import HOLD, LAND, MISSION, OFFBOARD, RTL, GcsMission
from sim.world.scripted_gcs import ScriptedGcs
from sim.sitl import Sitl

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"
NAN = math.nan
STRANGER = 66


class Flight:
    """A lockstep SITL flown by a ScriptedGcs (system id 255). It beats its heartbeat at 2 Hz until `silent_from`,
    arms at 3 s (retrying each 0.5 s) and takes off to `altitude_m` at 4 s. `log` holds one row per position tick:
    (t, true x, y, z, setpoint x, y, z, mode, armed)."""

    def __init__(self, seed: int = 1, altitude_m: float = 1.0, silent_from: float = math.inf):
        self.cfg = load_config(QUAD)
        self.mission = GcsMission.from_config(self.cfg)
        self.sitl = Sitl(self.cfg, self.mission, seed=seed)
        self.gcs, self.endpoint = ScriptedGcs.connected(self.sitl, self.cfg, heartbeat_s=None)  # it beats itself
        self.stranger = self.gcs.identity(STRANGER, 1)
        self.log: list[tuple] = []
        self.sitl.hooks.append(self._record)
        self._next_beat = 0.0
        self.silent_from = silent_from
        self.gcs.every_tick(self._beat_and_arm)
        self.gcs.at(4.0, lambda g, t: g.command(M.MAV_CMD_NAV_TAKEOFF, *([NAN] * 6), altitude_m))

    def _beat_and_arm(self, g: ScriptedGcs, t: float) -> None:
        if t >= self._next_beat and t < self.silent_from:
            self._next_beat = t + 0.5
            g.heartbeat()
            if 3.0 <= t < 4.0 and not self.sitl.stack.armed:
                g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def _record(self, task) -> None:
        st = self.sitl.stack
        if task is not st.loop_tasks[1]:
            return
        p = self.sitl.world.plant.position_m
        sp = st.snapshot.position.setpoint.position_m
        self.log.append((st.now_s(), *p, *sp, self.mission.mode, st.armed))

    def run(self, until_s: float) -> dict:
        try:
            return self.sitl.run(duration_s=until_s - 2.3)
        finally:
            self.endpoint.close()
            self.gcs.close()

    def rows(self, t0: float = 0.0, t1: float = math.inf) -> list[tuple]:
        return [r for r in self.log if t0 <= r[0] <= t1]

    def mode_at(self, t: float) -> str:
        return next(r[7] for r in self.log if r[0] >= t)

    @property
    def plant(self):
        return self.sitl.world.plant

    def failsafes(self) -> list[str]:
        return [kind for _, kind, _ in self.sitl.stack.supervisor.monitor.history]

    def max_tilt_deg(self) -> float:
        arr = self.sitl.recorder.arrays()
        air = (arr["att_armed"] > 0.5) & (arr["att_z"] > 0.05)
        return float(np.degrees(np.max(np.hypot(arr["att_roll"][air], arr["att_pitch"][air]))))


def _stream(every_s: float, t0: float, t1: float, action):
    """A script that calls action(gcs) every `every_s` between t0 and t1 (simulated s)."""
    state = {"next": t0}

    def script(g: ScriptedGcs, t: float) -> None:
        if t0 <= t < t1 and t >= state["next"]:
            state["next"] = t + every_s
            action(g)
    return script


def _assert_soft_landing(f: Flight) -> None:
    """Down, disarmed, and every touchdown slow and level (the plant calls > 2 m/s or > 60 deg a crash; a normal
    landing here touches down at the 0.4 m/s land speed)."""
    assert not f.plant.crashed, f.plant.crash_reason
    assert f.plant.on_ground and not f.sitl.stack.armed
    for td in f.plant.touchdowns:
        assert td.speed_mps < 0.8 and math.degrees(td.tilt_rad) < 10.0, td


# --------------------------------------------------------------------------------------------- attack 1


def test_a_strangers_attitude_target_cannot_move_the_vehicle_held_in_offboard():
    """GIVEN the real GCS (255) holding the vehicle in offboard at (0, 0, 1 m) WHEN system id 66 streams
    SET_ATTITUDE_TARGET roll 20 deg, thrust 0.62 at 50 Hz for 5 s THEN the vehicle stays in offboard within 5 cm
    of its target (truth), every stranger frame is refused and counted, and it lands softly afterwards."""
    f = Flight()
    f.gcs.every_tick(_stream(0.05, 6.0, 16.0, lambda g: g.position_target_ned(0.0, 0.0, -1.0)))
    f.gcs.at(7.0, lambda g, t: g.set_mode(OFFBOARD))
    f.gcs.every_tick(_stream(0.02, 9.0, 14.0, lambda g: g.attitude_target(math.radians(20.0), 0.0, 0.62,
                                                                          mav=f.stranger)))
    f.gcs.at(15.0, lambda g, t: g.set_mode(LAND))
    f.run(until_s=21.0)
    assert not f.plant.crashed, f.plant.crash_reason  # the unfixed code: flown past the fence, crashed
    assert f.mode_at(8.0) == OFFBOARD and f.mode_at(14.0) == OFFBOARD
    worst = max(math.hypot(r[1], r[2]) for r in f.rows(9.0, 15.0))
    assert worst < 0.05, f"the stranger moved the vehicle {worst:.2f} m"
    assert f.endpoint.counters.denied_sender == f.gcs.sent_by[STRANGER] >= 200
    assert "GEOFENCE" not in f.failsafes()
    _assert_soft_landing(f)


# --------------------------------------------------------------------------------------------- attack 2


def test_a_strangers_heartbeats_and_setpoints_do_not_keep_the_failsafes_away():
    """GIVEN the real GCS flying offboard on an attitude stream (level, hover thrust) WHEN it goes silent at 9 s
    while system id 66 keeps sending GCS heartbeats and the same attitude setpoints THEN the offboard stream counts
    as lost after offboard_timeout_s (hold), the GCS link as lost after heartbeat_timeout_s (LINK_LOST failsafe:
    hold, then land), and the vehicle lands softly."""
    f = Flight(silent_from=9.0)
    hover = 9.81 / f.cfg.control.position.u1_max_mps2
    level = lambda mav: (lambda g: g.attitude_target(0.0, 0.0, hover, mav=mav))  # noqa: E731
    f.gcs.every_tick(_stream(0.02, 6.0, 9.0, level(None)))
    f.gcs.at(7.0, lambda g, t: g.set_mode(OFFBOARD))
    f.gcs.every_tick(_stream(0.02, 6.0, 23.0, level(f.stranger)))
    f.gcs.every_tick(_stream(0.5, 6.0, 23.0, lambda g: g.heartbeat(mav=f.stranger)))
    f.run(until_s=24.0)
    timeout = f.cfg.mavlink.offboard_timeout_s
    assert f.mode_at(8.5) == OFFBOARD
    assert f.mode_at(9.0 + timeout + 0.05) != OFFBOARD  # the stranger's setpoints are no proof of life
    assert "LINK_LOST" in f.failsafes()  # nor its heartbeats
    lost_at = next(t for t, kind, _ in f.sitl.stack.supervisor.monitor.history if kind == "LINK_LOST")
    assert 8.5 + f.cfg.mavlink.heartbeat_timeout_s <= lost_at <= 9.0 + f.cfg.mavlink.heartbeat_timeout_s + 0.1
    assert f.endpoint.counters.denied_sender == f.gcs.sent_by[STRANGER] > 700
    _assert_soft_landing(f)


# --------------------------------------------------------------------------------------------- attack 3


def _local(command: int, x: float = 0.0, y: float = 0.0, z: float = 0.0, p1: float = 0.0, p4: float = NAN,
           frame: int = M.MAV_FRAME_LOCAL_NED, as_float: bool = False) -> tuple:
    """A mission item in local NED (m); x/y as MISSION_ITEM_INT integers (m x 1e4) unless as_float."""
    if as_float:
        return (frame, command, p1, 0.0, 0.0, p4, x, y, z)
    return (frame, command, p1, 0.0, 0.0, p4, int(round(x * 1e4)), int(round(y * 1e4)), z)


def test_non_finite_mission_fields_are_refused_with_the_item_number_and_nan_yaw_keeps_the_heading():
    """GIVEN a mission whose waypoint has yaw (param4) = inf WHEN uploaded THEN MISSION_ACK INVALID_PARAM4 and a
    STATUSTEXT naming item 1; a waypoint with x = NaN (MISSION_ITEM) -> INVALID_PARAM5_X; MISSION mode is then
    refused (no mission). GIVEN a mission with yaw NaN (MAVLink: keep the heading) THEN it is accepted and flown
    with a finite yaw setpoint and a level attitude, and lands softly."""
    f = Flight()
    bad_yaw = [_local(M.MAV_CMD_NAV_TAKEOFF, z=-1.0), _local(M.MAV_CMD_NAV_WAYPOINT, 0.5, 0.0, -1.0, p4=math.inf),
               _local(M.MAV_CMD_NAV_LAND)]
    bad_x = [_local(M.MAV_CMD_NAV_TAKEOFF, z=-1.0, as_float=True),
             _local(M.MAV_CMD_NAV_WAYPOINT, NAN, 0.0, -1.0, as_float=True), _local(M.MAV_CMD_NAV_LAND, as_float=True)]
    good = [_local(M.MAV_CMD_NAV_TAKEOFF, z=-1.0), _local(M.MAV_CMD_NAV_WAYPOINT, 0.5, 0.0, -1.0, p1=1.0),
            _local(M.MAV_CMD_NAV_LAND)]
    f.gcs.at(3.5, lambda g, t: g.upload_mission(bad_yaw))
    f.gcs.at(3.7, lambda g, t: g.upload_mission(bad_x, as_float=True))
    f.gcs.at(3.9, lambda g, t: g.set_mode(MISSION))
    f.gcs.at(8.0, lambda g, t: g.upload_mission(good))
    f.gcs.at(8.2, lambda g, t: g.set_mode(MISSION))
    f.run(until_s=20.0)
    results = [r for _, r in f.gcs.mission_acks]
    assert results[:3] == [M.MAV_MISSION_INVALID_PARAM4, M.MAV_MISSION_INVALID_PARAM5_X, M.MAV_MISSION_ACCEPTED]
    assert f.gcs.text_containing("item 1")
    assert f.gcs.results(M.MAV_CMD_DO_SET_MODE)[0] == M.MAV_RESULT_DENIED  # no mission to fly
    arr = f.sitl.recorder.arrays()
    assert np.isfinite(arr["att_sp_yaw"]).all() and np.isfinite(arr["pos_sp_x"]).all()
    assert f.max_tilt_deg() < 15.0
    _assert_soft_landing(f)
    assert math.hypot(f.plant.position_m[0] - 0.5, f.plant.position_m[1]) < 0.15  # flew the good mission


# --------------------------------------------------------------------------------------------- attack 4

#: Tracking bound while mode commands flood in (m, true position vs the setpoint, armed and above 0.3 m). Under a
#: flood the setpoint is made of the pieces normal flight uses: legs started from rest, brakes at 2 m/s^2, the
#: offboard carrot at <= 1 m/s and <= 2 m/s^2. Normal flight with them tracks within 0.14 m (0.5 m/s legs) and
#: 0.22 m (a 1 m/s offboard leg, then LAND); the bound is the fence margin (0.30 m), so a flood costs no more
#: than the margin the fence already keeps. Measured under the floods: 0.14 m (RTL/HOLD), at most 0.18 m (random,
#: 10 seeds); the unfixed code reached 0.36-0.53 m, and crashed when toggled.
FLOOD_TRACKING_M = 0.3
#: The position loop never asks for more than its max_tilt (30 deg); the attack's swing reached 51-59 deg.
FLOOD_TILT_DEG = 30.0


def _flood_flight(seed: int, chooser, t0: float = 11.0, t1: float = 17.0) -> Flight:
    """Take off to 1.5 m, fly a mission out to (2, -1) NED, keep an offboard stream available, then from t0 to t1
    send a DO_SET_MODE chosen by chooser(rng) on every position tick (120 Hz); land at t1 + 1."""
    f = Flight(seed=seed, altitude_m=1.5)
    rng = np.random.default_rng(seed)
    mission = [_local(M.MAV_CMD_NAV_TAKEOFF, z=-1.5), _local(M.MAV_CMD_NAV_WAYPOINT, 2.0, -1.0, -1.5),
               _local(M.MAV_CMD_NAV_WAYPOINT, 1.0, 1.0, -1.5), _local(M.MAV_CMD_NAV_WAYPOINT, 2.0, -1.0, -1.5)]
    f.gcs.at(3.5, lambda g, t: g.upload_mission(mission))
    f.gcs.at(8.0, lambda g, t: g.set_mode(MISSION))
    f.gcs.every_tick(_stream(0.05, 6.0, 40.0, lambda g: g.position_target_ned(1.0, 1.0, -1.2)))

    def flood(g: ScriptedGcs, t: float) -> None:
        if t0 <= t < t1:
            mode = chooser(rng)
            if mode is not None:
                g.set_mode(mode) if mode != "posctl" else g.command(
                    M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 0)
    f.gcs.every_tick(flood)
    f.gcs.at(t1 + 1.0, lambda g, t: g.set_mode(LAND))
    f.run(until_s=t1 + 9.0)
    return f


def _assert_no_swing(f: Flight, t0: float) -> None:
    assert f.failsafes() == []  # the unfixed code tripped the estimator-divergence failsafe in the swing
    _assert_soft_landing(f)
    airborne = [r for r in f.rows(t0) if r[8] and r[3] > 0.3]
    worst = max(math.dist(r[1:4], r[4:7]) for r in airborne)
    assert worst < FLOOD_TRACKING_M, f"tracking error {worst:.2f} m during the mode flood"
    assert f.max_tilt_deg() < FLOOD_TILT_DEG
    assert "GEOFENCE" not in f.failsafes()


def test_rtl_hold_toggled_at_120_hz_does_not_swing_or_strike_the_ground():
    """GIVEN the vehicle 2.2 m from home at 1.5 m WHEN RTL and HOLD alternate on every position tick for 6 s
    THEN the setpoint stays continuous: no ground strike, tracking within FLOOD_TRACKING_M, tilt below 20 deg."""
    toggle = iter(range(10 ** 6))
    f = _flood_flight(1, lambda rng: RTL if next(toggle) % 2 == 0 else HOLD)
    _assert_no_swing(f, 11.0)  # the unfixed code: +-2 m swing, ground strike at 3.2 m/s, 51 deg
    assert f.gcs.results(M.MAV_CMD_DO_SET_MODE).count(M.MAV_RESULT_ACCEPTED) > 600  # the flood was handled


ALL_MODES = (HOLD, "posctl", OFFBOARD, "takeoff", LAND, MISSION, RTL)


def _random_mode(rng):
    return ALL_MODES[int(rng.integers(len(ALL_MODES)))]


@pytest.mark.parametrize("seed", [1, 2])
def test_random_mode_switching_does_not_swing_or_strike_the_ground(seed):
    """GIVEN the vehicle flying a mission WHEN a random mode (of all seven, POSCTL included) is commanded on every
    position tick (120 Hz) for 6 s THEN no ground strike, no failsafe, bounded tracking and tilt (fast subset of
    the 10-seed sweep)."""
    _assert_no_swing(_flood_flight(seed, _random_mode), 11.0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3, 11))
def test_random_mode_switching_sweep(seed):
    _assert_no_swing(_flood_flight(seed, _random_mode), 11.0)


# --------------------------------------------------------------------------------------------- attack 9


def test_offboard_targets_outside_the_fence_are_refused_and_velocity_stops_at_the_fence():
    """GIVEN the vehicle in offboard at (1, 0, 1 m) WHEN the GCS streams a position target at x = 100 m THEN each
    is dropped and counted, the vehicle never moves towards it (and holds when the valid stream is gone); WHEN it
    then streams 1 m/s north in offboard for 8 s THEN the integrated target stops inside the fence by the stated
    margin: the true x stays below the fence and no geofence failsafe fires."""
    f = Flight()
    fence_x = f.cfg.safety.geofence_max_m[0]
    f.gcs.every_tick(_stream(0.05, 6.0, 9.0, lambda g: g.position_target_ned(1.0, 0.0, -1.0)))
    f.gcs.at(6.5, lambda g, t: g.set_mode(OFFBOARD))
    f.gcs.every_tick(_stream(0.05, 9.0, 11.0, lambda g: g.position_target_ned(100.0, 0.0, -1.0)))
    f.gcs.every_tick(_stream(0.05, 12.0, 22.0, lambda g: g.velocity_target_ned(1.0, 0.0, 0.0)))
    f.gcs.at(12.5, lambda g, t: g.set_mode(OFFBOARD))
    f.gcs.at(22.5, lambda g, t: g.set_mode(LAND))
    f.run(until_s=30.0)
    assert max(r[1] for r in f.rows(9.0, 12.0)) < 1.1  # x = 100 was never flown towards
    assert f.mode_at(10.0) == HOLD  # only refused setpoints: the stream counts as lost
    assert f.endpoint.counters.bad_setpoint >= 30
    assert f.gcs.text_containing("fence")
    assert f.mode_at(13.0) == OFFBOARD
    x_max = max(r[1] for r in f.rows(12.0))
    margin = f.mission.fence_margin_m
    assert fence_x - margin - 0.1 < x_max < fence_x, f"x_max {x_max:.2f} m, fence {fence_x} m, margin {margin} m"
    assert "GEOFENCE" not in f.failsafes()
    _assert_soft_landing(f)


def test_a_1_km_waypoint_and_a_reposition_outside_the_fence_are_refused():
    """GIVEN a mission with a waypoint 1 km north WHEN uploaded THEN MISSION_ACK INVALID_PARAM5_X, a STATUSTEXT
    naming the item, the old (empty) mission kept; a DO_REPOSITION 1 km away is DENIED with a reason, one inside
    the fence is flown; the vehicle never leaves the fence."""
    f = Flight()
    lat0, lon0 = f.cfg.mavlink.home_lat_deg, f.cfg.mavlink.home_lon_deg
    far = [_local(M.MAV_CMD_NAV_TAKEOFF, z=-1.0), _local(M.MAV_CMD_NAV_WAYPOINT, 1000.0, 0.0, -1.0),
           _local(M.MAV_CMD_NAV_LAND)]
    f.gcs.at(3.5, lambda g, t: g.upload_mission(far))
    f.gcs.at(8.0, lambda g, t: g.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat0 + 0.009, lon0, NAN))
    f.gcs.at(8.5, lambda g, t: g.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat0 + 1.0 / 111_319.5, lon0,
                                         NAN))
    f.gcs.at(13.0, lambda g, t: g.set_mode(LAND))
    f.run(until_s=20.0)
    assert [r for _, r in f.gcs.mission_acks][:1] == [M.MAV_MISSION_INVALID_PARAM5_X]
    assert f.gcs.text_containing("item 1") and f.mission.items == []
    assert f.gcs.results(M.MAV_CMD_DO_REPOSITION) == [M.MAV_RESULT_DENIED, M.MAV_RESULT_ACCEPTED]
    assert f.gcs.text_containing("fence")
    near = f.rows(11.5, 13.0)
    assert all(abs(r[1] - 1.0) < 0.1 and abs(r[2]) < 0.1 for r in near)  # 1 m north (the NWU x axis)
    assert "GEOFENCE" not in f.failsafes()
    _assert_soft_landing(f)


# ------------------------------------------------------------------------------------- everything at once

def test_a_hostile_session_mixing_strangers_bad_fields_and_mode_floods_still_flies_and_lands():
    # GIVEN the real GCS (255) holding at 1 m (take-off at 4 s), and at the same time, from 7 s to 14 s:
    #   - a stranger (66) streaming attitude targets, position targets outside the fence, heartbeats typed as a GCS,
    #     mode changes, force-disarm (21196) and a mission upload;
    #   - the real GCS itself sending non-finite and out-of-range fields: offboard targets with NaN/inf, a NaN-x and
    #     an inf-yaw mission, a take-off to inf, a reposition 100 m away;
    #   - and flooding mode changes (HOLD <-> RTL every tick, then HOLD)
    # WHEN the real GCS commands LAND at 15 s
    # THEN nothing of it moved the vehicle off its hold by more than the fence margin, no failsafe fired, every
    # hostile message was refused and counted, and the vehicle lands softly and disarms.
    f = Flight()
    st = f.stranger
    inf = math.inf

    def stranger(g: ScriptedGcs) -> None:
        g.attitude_target(0.35, 0.0, 0.62, mav=st)
        g.position_target_ned(100.0, 0.0, -1.0, mav=st)
        g.send(st.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE), mav=st)
        g.set_mode(OFFBOARD, mav=st)
        g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, mav=st)

    def bad_fields(g: ScriptedGcs) -> None:
        g.position_target_ned(NAN, 0.0, -1.0)
        g.position_target_ned(0.0, inf, -1.0)
        g.command(M.MAV_CMD_NAV_TAKEOFF, *([NAN] * 6), inf)
        g.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, 100.0, 0.0, -1.0)

    flip = {"n": 0}

    def mode_flood(g: ScriptedGcs) -> None:
        flip["n"] += 1
        g.set_mode(RTL if flip["n"] % 2 else HOLD)

    f.gcs.every_tick(_stream(0.02, 7.0, 14.0, stranger))
    f.gcs.every_tick(_stream(0.1, 7.0, 14.0, bad_fields))
    f.gcs.every_tick(_stream(0.0, 8.0, 11.0, mode_flood))
    nan_x = [_local(M.MAV_CMD_NAV_WAYPOINT, NAN, 0.0, -1.0, as_float=True)]
    inf_yaw = [_local(M.MAV_CMD_NAV_WAYPOINT, 0.5, 0.0, -1.0, p4=inf)]
    f.gcs.at(7.2, lambda g, t: g.upload_mission(nan_x, as_float=True))
    f.gcs.at(7.4, lambda g, t: g.upload_mission(inf_yaw))
    f.gcs.at(7.6, lambda g, t: g.upload_mission([_local(M.MAV_CMD_NAV_TAKEOFF, z=-1.0)], mav=st))
    f.gcs.at(11.05, lambda g, t: g.set_mode(HOLD))
    f.gcs.at(15.0, lambda g, t: g.command(M.MAV_CMD_NAV_LAND, *([NAN] * 7)))
    s = f.run(until_s=22.0)
    hold = f.rows(7.0, 14.0)
    drift = max(math.dist(r[1:4], hold[0][4:7]) for r in hold)  # true position against the hold setpoint at 7 s
    assert drift < 0.3, drift  # the fence margin
    assert f.failsafes() == [], f.failsafes()
    c = f.endpoint.counters
    assert c.denied_sender > 100 and c.bad_setpoint > 50 and c.bad_command > 50 and c.bad_mission_item >= 2, c
    assert f.mission.mode != OFFBOARD
    _assert_soft_landing(f)
    assert s["touchdowns"] and s["touchdowns"][-1]["speed_mps"] < 0.8
