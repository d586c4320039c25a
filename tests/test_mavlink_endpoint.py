"""The vehicle as a MAVLink 2 system: a real pymavlink ground station against a real-time SITL over loopback UDP.

One SITL runs for the whole module (the stack's start-up, with its 2 s gyro calibration, is paid once); the tests
run in file order: identity and protocols on the ground, parameters, missions, then a flight (arm, take-off,
offboard setpoint, land, disarm) checked against the simulated truth, then hostile input, then the logs.
Nothing is mocked: the client is pymavlink's mavutil, the vehicle is the unmodified FlightStack in SITL.
Timeouts bound every wait (the client's receive timeouts; no sleeps).
"""

from __future__ import annotations

import math
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import flightstack.mavlink  # noqa: F401  (sets MAVLINK20 before pymavlink.mavutil is used)
from flightstack.config import load_config
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.common import custom_mode
from flightstack.mavlink.params import load_config_with_overlay, overlay_path_for
from sim.sitl_mavlink import GcsClient as Gcs
from sim.sitl_mavlink import SitlMavlink, wait_ready

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    d = tmp_path_factory.mktemp("mavlink")
    base = d / "quad.yaml"
    shutil.copy(QUAD, base)
    cfg = load_config(base)
    gcs = Gcs()
    sitl = SitlMavlink(cfg, [f"udpout:127.0.0.1:{gcs.port}"], overlay_path=overlay_path_for(cfg),
                       param_stream_hz=1000.0, tlog_path=d / "flight.tlog")
    sitl.start()
    try:
        gcs.wait_type("HEARTBEAT", timeout_s=15.0)
        yield type("Rig", (), {"sitl": sitl, "gcs": gcs, "dir": d, "base": base, "cfg": cfg})
    finally:
        sitl.stop()
        gcs.close()


# -------------------------------------------------------------------------------------------- identity


def test_heartbeat_identifies_a_generic_px4_moded_quadrotor_in_mavlink2(rig):
    """What a ground station needs to see a vehicle: sysid 1, compid 1 (QGC ignores heartbeats of other components),
    QUADROTOR, autopilot GENERIC,
    CUSTOM_MODE_ENABLED with PX4's AUTO.LOITER encoding, not armed, framed as MAVLink 2 (0xFD)."""
    hb = rig.gcs.wait_type("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    assert hb.get_srcComponent() == 1
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == custom_mode("hold") == (4 << 16) | (3 << 24)
    assert hb.get_msgbuf()[0] == 0xFD


def test_autopilot_version_and_unsupported_requests_are_answered(rig):
    """QGC's connect sequence: REQUEST_MESSAGE(AUTOPILOT_VERSION) -> ACCEPTED + the message with MAVLINK2 and
    the capability bits; AVAILABLE_MODES and COMPONENT_METADATA -> ACCEPTED; the deprecated COMPONENT_INFORMATION
    -> UNSUPPORTED at once; unknown command ->
    UNSUPPORTED; NaN in unused parameters (MAVSDK) is not an error."""
    g = rig.gcs
    ack = g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
    av = g.wait_type("AUTOPILOT_VERSION")
    for bit in (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED):
        assert av.capabilities & bit
    assert not av.capabilities & (M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
    assert av.uid != 0 and av.flight_sw_version != 0
    assert g.command(M.MAV_CMD_REQUEST_MESSAGE, 397).result == M.MAV_RESULT_ACCEPTED  # COMPONENT_METADATA
    assert g.command(M.MAV_CMD_REQUEST_MESSAGE, 395).result == M.MAV_RESULT_UNSUPPORTED  # COMPONENT_INFORMATION
    assert g.command(M.MAV_CMD_REQUEST_MESSAGE, 435, 1).result == M.MAV_RESULT_ACCEPTED  # AVAILABLE_MODES
    assert g.command(31337).result == M.MAV_RESULT_UNSUPPORTED
    assert g.command(M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1).result == M.MAV_RESULT_UNSUPPORTED
    ack = g.command(M.MAV_CMD_GET_HOME_POSITION, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    home = g.wait_type("HOME_POSITION")
    assert (home.latitude, home.longitude) == (round(47.397742e7), round(8.545594e7))


def test_parameter_list_is_complete_ordered_and_real32(rig):
    """PARAM_REQUEST_LIST to component 0: every index 0..count-1 once, in index order (MAVSDK ends on
    index+1 == count), constant count, REAL32 only, names <= 16 chars; values as in quad.yaml (Table 2)."""
    g = rig.gcs
    store = rig.sitl.params
    g.mav.param_request_list_send(1, 0)
    seen = []
    while len(seen) < store.count:
        m = g.wait_type("PARAM_VALUE", timeout_s=3.0)
        seen.append(m)
    assert [m.param_index for m in seen] == list(range(store.count))
    assert {m.param_count for m in seen} == {store.count}
    assert {m.param_type for m in seen} == {M.MAV_PARAM_TYPE_REAL32}
    values = {m.param_id: m.param_value for m in seen}
    assert values["ATT_R_KP1"] == 6.0 and math.isclose(values["ATT_R_BETA"], 0.9, rel_tol=1e-6)
    assert values["POS_X_ALPHA"] == pytest.approx(0.8) and values["LOOP_ATT_HZ"] == 200.0
    g.mav.param_request_read_send(1, 1, b"POS_Z_KP2", -1)
    assert g.wait_type("PARAM_VALUE", lambda m: m.param_id == "POS_Z_KP2").param_value == 4.0
    g.mav.param_request_read_send(1, 1, b"", 3)
    assert g.wait_type("PARAM_VALUE", lambda m: m.param_index == 3).param_id == store.table[3].name
    g.mav.param_request_read_send(1, 1, b"NOPE", -1)
    assert "NOPE" in g.text_containing("unknown parameter")


def test_a_gain_set_is_live_bumpless_and_persisted(rig):
    """GIVEN ATT_R_KP1 = 6 WHEN set to 6.5 THEN the echo carries 6.5, the running roll controller has it, and the
    overlay file written atomically gives 6.5 to a fresh configuration load (a restart)."""
    g = rig.gcs
    echo = g.param_set("ATT_R_KP1", 6.5)
    assert echo.param_value == 6.5 and echo.param_index == rig.sitl.params.index_of("ATT_R_KP1")
    assert rig.sitl.stack.control.attitude_ctrl.axes[0].gains.kp1 == 6.5
    assert rig.sitl.stack.control.attitude_ctrl.axes[1].gains.kp1 == 6.0
    deadline = time.monotonic() + 5.0
    while rig.sitl.endpoint.saves < 1:
        assert time.monotonic() < deadline, "the overlay was not written"
        g.wait_type("HEARTBEAT")
    restarted = load_config_with_overlay([rig.base])
    assert restarted.control.attitude.ftsmc.roll.kp1 == 6.5
    assert restarted.control.attitude.ftsmc.pitch.kp1 == 6.0


def test_a_bad_value_is_refused_with_the_unchanged_value_and_a_reason(rig):
    """PARAM_SET of beta = 1.5 (outside (0, 1], the finite-time condition of (15)) -> PARAM_VALUE with the old
    0.9 and a STATUSTEXT naming the parameter; a wrong type (INT32) likewise; nothing persisted."""
    g = rig.gcs
    saves = rig.sitl.endpoint.saves
    echo = g.param_set("ATT_R_BETA", 1.5)
    assert echo.param_value == pytest.approx(0.9)
    assert "<= 1" in g.text_containing("ATT_R_BETA:")
    echo = g.param_set("ATT_R_KI", 1.0, ptype=M.MAV_PARAM_TYPE_INT32)
    assert echo.param_value == 0.5
    assert "REAL32" in g.text_containing("ATT_R_KI:")
    assert rig.sitl.stack.control.attitude_ctrl.axes[0].gains.beta == 0.9
    assert rig.sitl.endpoint.saves == saves


def test_output_pulses_cannot_be_set_over_mavlink(rig):
    """The attack: PARAM_SET PWM_MIN_US = 1899, then PWM_DISARM_US = 1899 (disarmed), accepted and persisted, so the
    next start wrote 1899 us on every exit. THEN each is answered with its unchanged value and a STATUSTEXT saying
    it is read-only, and the overlay a restart loads keeps the YAML's pulses."""
    g = rig.gcs
    assert not rig.sitl.stack.armed
    for name, yaml_value in (("PWM_MIN_US", 1100.0), ("PWM_DISARM_US", 1000.0), ("PWM_MAX_US", 1900.0)):
        assert g.param_set(name, 1899.0).param_value == yaml_value
        assert "read-only" in g.text_containing(f"{name}: read-only")
    restarted = load_config_with_overlay([rig.base])
    assert (restarted.output.pulse_min_us, restarted.output.disarmed_pulse_us) == (1100.0, 1000.0)
    assert rig.sitl.stack.cfg.output.disarmed_pulse_us == 1000.0


def test_a_17_character_name_cut_to_16_by_pymavlink_is_refused(rig):
    """pymavlink cuts param_id to 16 bytes: "SAF_PA_MOC_AGE_SX" arrives as "SAF_PA_MOC_AGE_S" (once a real name).
    No name is 16 characters any more, and a full 16-byte id is refused (set and read by name) with a reason; the
    renamed parameter keeps its value."""
    g = rig.gcs
    before = rig.sitl.params.value_by_name("SAF_PA_MOCAGE_S")
    g.mav.param_set_send(1, 1, b"SAF_PA_MOC_AGE_SX", before + 1.0, M.MAV_PARAM_TYPE_REAL32)
    assert "name too long: truncated?" in g.text_containing("SAF_PA_MOC_AGE_S: name too long")
    g.texts.clear()
    g.mav.param_request_read_send(1, 1, b"SAF_PA_MOC_AGE_SX", -1)
    assert "truncated?" in g.text_containing("SAF_PA_MOC_AGE_S: name too long")
    g.mav.param_request_read_send(1, 1, b"SAF_PA_MOCAGE_S", -1)
    assert g.wait_type("PARAM_VALUE", lambda m: m.param_id == "SAF_PA_MOCAGE_S").param_value == pytest.approx(before)
    assert rig.sitl.params.value_by_name("SAF_PA_MOCAGE_S") == before


# -------------------------------------------------------------------------------------------- telemetry


def test_default_streams_health_and_message_intervals(rig):
    """Streams come unrequested (QGC's generic plugin never asks); SYS_STATUS health comes from the real flags
    (gyro, mocap, pre-arm once ready; GEOFENCE healthy with no fence: MAVProxy). SET_MESSAGE_INTERVAL changes a
    stream's rate on this link, -1 stops it, 0 restores the default; GET_MESSAGE_INTERVAL reports it."""
    g = rig.gcs
    wait_ready(g)
    st = g.last["SYS_STATUS"]
    for bit in (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_VISION_POSITION, M.MAV_SYS_STATUS_AHRS,
                M.MAV_SYS_STATUS_GEOFENCE, M.MAV_SYS_STATUS_PREARM_CHECK):
        assert st.onboard_control_sensors_health & bit
    assert st.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    gp = g.wait_type("GLOBAL_POSITION_INT")
    assert abs(gp.lat - 47.397742e7) < 100 and abs(gp.lon - 8.545594e7) < 100  # on the ground at home (< 1 cm)
    for t in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "VFR_HUD", "EXTENDED_SYS_STATE",
              "BATTERY_STATUS"):
        g.wait_type(t)
    dv = g.wait_type("DEBUG_VECT", lambda m: m.name == "POS_S")
    assert all(math.isfinite(v) for v in (dv.x, dv.y, dv.z))
    imu = g.wait_type("HIGHRES_IMU")  # at rest, level: specific force -g along FRD z
    assert imu.zacc == pytest.approx(-9.81, abs=0.5) and abs(imu.xacc) < 0.5
    at = g.wait_type("ATTITUDE_TARGET")  # what the attitude loop tracks, disarmed: level, hover thrust
    assert at.q[0] == pytest.approx(1.0, abs=0.2) and 0.0 < at.thrust <= 1.0
    pt = g.wait_type("POSITION_TARGET_LOCAL_NED")
    assert pt.coordinate_frame == M.MAV_FRAME_LOCAL_NED and abs(pt.z) < 0.2  # on the ground: z ~ 0 (NED)

    def rate(mtype: str, seconds: float) -> float:
        return g.collect(seconds).get(mtype, 0) / seconds

    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 200_000).result == 0
    assert 3.5 <= rate("ATTITUDE", 2.0) <= 6.5  # 5 Hz
    g.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
    assert g.wait_type("MESSAGE_INTERVAL").interval_us == 200_000
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1).result == 0
    assert rate("ATTITUDE", 0.6) == 0.0
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0).result == 0
    assert rate("ATTITUDE", 1.0) >= 15.0  # default 20 Hz
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 24, 1e6).result == M.MAV_RESULT_UNSUPPORTED  # no GPS


def test_ftp_is_nakked_so_clients_fall_back_to_the_parameter_protocol(rig):
    """MAVProxy tries an FTP parameter download first (@PARAM/param.pck): a NAK (opcode 129, error 10 FileNotFound)
    with the request's opcode and seq + 1 makes it fall back at once (about 1 s, instead of ~11 s of FTP time-outs);
    the metadata files are served (tests/test_component_metadata_sitl.py)."""
    g = rig.gcs
    payload = bytearray(251)
    name = b"@PARAM/param.pck?withdefaults=1"
    payload[0:2] = (41).to_bytes(2, "little")
    payload[3] = 4  # OpenFileRO
    payload[4] = len(name)
    payload[12:12 + len(name)] = name
    g.mav.file_transfer_protocol_send(0, 1, 1, list(payload))
    m = g.wait_type("FILE_TRANSFER_PROTOCOL")
    p = bytes(m.payload)
    assert int.from_bytes(p[0:2], "little") == 42 and p[3] == 129 and p[5] == 4 and p[12] == 10


# ---------------------------------------------------------------------------------------------- missions


def _item(seq, command, x=0.0, y=0.0, z=0.0, frame=M.MAV_FRAME_LOCAL_NED, p1=0.0, p4=math.nan):
    return (1, 1, seq, frame, command, 0, 1, p1, 0.0, 0.0, p4, int(x * 1e4), int(y * 1e4), z, 0)


def test_mission_upload_download_and_empty_fence_and_rally(rig):
    """Upload (MISSION_COUNT -> the vehicle asks MISSION_REQUEST_INT for each -> MISSION_ACK ACCEPTED), download
    gives the same items back; fence and rally lists are empty with the mission_type echoed; an unsupported item
    is refused with MAV_MISSION_UNSUPPORTED."""
    g = rig.gcs
    items = [_item(0, M.MAV_CMD_NAV_TAKEOFF, z=-1.0), _item(1, M.MAV_CMD_NAV_WAYPOINT, 0.5, -0.2, -1.0, p1=1.0),
             _item(2, M.MAV_CMD_NAV_LAND)]
    g.mav.mission_count_send(1, 1, len(items), 0)
    for _ in items:
        req = g.wait_type("MISSION_REQUEST_INT")
        g.mav.mission_item_int_send(*items[req.seq])
    ack = g.wait_type("MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == 0
    wp = rig.sitl.mission.items[1]
    assert wp.command == "waypoint" and wp.position_m == pytest.approx((0.5, 0.2, 1.0))  # NED -> NWU
    g.mav.mission_request_list_send(1, 1, 0)
    assert g.wait_type("MISSION_COUNT").count == 3
    g.mav.mission_request_int_send(1, 1, 1, 0)
    back = g.wait_type("MISSION_ITEM_INT")
    assert (back.command, back.x, back.y, back.z) == (M.MAV_CMD_NAV_WAYPOINT, 5000, -2000, -1.0)
    for mtype in (M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY):
        g.mav.mission_request_list_send(1, 1, mtype)
        c = g.wait_type("MISSION_COUNT", lambda m, t=mtype: m.mission_type == t)
        assert c.count == 0
    g.mav.mission_count_send(1, 1, 1, 0)
    g.wait_type("MISSION_REQUEST_INT")
    g.mav.mission_item_int_send(*_item(0, M.MAV_CMD_DO_SET_SERVO))
    assert g.wait_type("MISSION_ACK").type == M.MAV_MISSION_UNSUPPORTED
    g.mav.mission_clear_all_send(1, 1, 0)
    assert g.wait_type("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert rig.sitl.mission.items == []


# ------------------------------------------------------------------------------------------------ flight


def _close(a, b, tol):
    return all(abs(x - y) <= tol for x, y in zip(a, b))


def test_arm_takeoff_offboard_setpoint_land_disarm_against_the_truth(rig):
    """GIVEN the vehicle ready on the ground WHEN a GCS arms it, takes off to 1 m, flies an offboard local-NED
    setpoint (0.5 m north, 0.3 m west = NED y -0.3), lands THEN every ACK is ACCEPTED, LOCAL_POSITION_NED agrees
    with the simulated truth in NED (z = -1 at 1 m up), the NWU truth really is 0.3 m *west*, a normal disarm in
    the air is DENIED, and after touchdown the vehicle disarms itself (LANDED ON_GROUND)."""
    g, sitl = rig.gcs, rig.sitl
    wait_ready(g)
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    g.wait_type("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED  # on the ground: fine
    g.wait_type("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, math.nan).result == M.MAV_RESULT_ACCEPTED  # MAVSDK NaN
    ack = g.command(M.MAV_CMD_NAV_TAKEOFF, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, 1.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    g.wait_type("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_TAKEOFF)
    g.wait_type("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, timeout_s=8.0)
    lp = g.wait_type("LOCAL_POSITION_NED", lambda m: abs(m.z + 1.0) < 0.05, timeout_s=5.0)
    assert _close((lp.x, lp.y, lp.z), sitl.truth_position_ned(), 0.05)
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_DENIED
    assert "in the air" in g.text_containing("disarm denied")

    target = (0.5, -0.3, -1.0)  # NED: 0.5 m north, 0.3 m west, 1 m up
    mask = 2552 | 1024  # MAVSDK set_position_ned (2552: use x, y, z, yaw), with the yaw ignored too

    def send_setpoint():
        g.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, *target, 0, 0, 0, 0, 0, 0,
                                                 0, 0)

    for _ in range(5):
        send_setpoint()
    ack = g.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED, 6, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED  # p1 = 129 like MAVSDK: SAFETY_ARMED there is not an arm request
    g.wait_type("HEARTBEAT", lambda m: m.custom_mode == custom_mode("offboard"), every=send_setpoint)
    worst = 0.0
    deadline = time.monotonic() + 10.0
    settled = 0
    while settled < 10:  # ten LOCAL_POSITION_NED in a row (0.5 s at 20 Hz) within 5 cm of the target
        assert time.monotonic() < deadline, "the offboard setpoint was not reached"
        lp = g.wait_type("LOCAL_POSITION_NED", every=send_setpoint)
        worst = max(worst, max(abs(a - b) for a, b in zip((lp.x, lp.y, lp.z), sitl.truth_position_ned())))
        settled = settled + 1 if _close((lp.x, lp.y, lp.z), target, 0.05) else 0
    assert worst < 0.1  # estimate vs truth while moving (mocap latency 4 ms, noise 0.5 mm)
    x, y, z = sitl.sitl.world.plant.position_m  # NWU truth
    assert _close((x, y, z), (0.5, 0.3, 1.0), 0.06)

    assert g.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
    g.wait_type("HEARTBEAT", lambda m: m.custom_mode == custom_mode("land"))
    g.wait_type("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_LANDING)
    g.wait_type("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=10.0)
    g.wait_type("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED  # already disarmed
    assert not sitl.stack.armed and sitl.sitl.world.plant.on_ground and not sitl.sitl.world.plant.crashed
    assert _close(sitl.sitl.world.plant.position_m[:2], (0.5, 0.3), 0.1)  # landed where it was


def test_force_disarm_and_commands_from_strangers(rig):
    """Force-disarm (p2 = 21196) always disarms; a system id outside gcs_system_ids may read but not command."""
    g = rig.gcs
    wait_ready(g)  # run alone (or first) the vehicle has only just started: its pre-arm check is not yet healthy
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196).result == M.MAV_RESULT_ACCEPTED
    assert not rig.sitl.stack.armed
    stranger = Gcs(sysid=42)
    try:
        vehicle_addr = next(iter(g.conn.clients))
        stranger.conn.port.sendto(stranger.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(
            stranger.mav), vehicle_addr)
        ack = g.wait_type("COMMAND_ACK", lambda m: m.target_system == 42)  # the vehicle answers on its GCS link
        assert ack.result == M.MAV_RESULT_DENIED and not rig.sitl.stack.armed
    finally:
        stranger.close()


# ------------------------------------------------------------------------------------------ hostile input


_FLOOD = r"""
import os, socket, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as m2
host, port, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
mav = m2.MAVLink(None, 77, 1)
frames = [mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), b"\x00garbage\xfe\x07" * 20,
          mav.command_long_encode(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)[:-1] + b"\x00"]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setblocking(False)
n, t_end = 0, time.monotonic() + seconds
while time.monotonic() < t_end and n < 3000000:
    try:
        s.sendto(frames[n % 3], (host, port))
    except BlockingIOError:
        pass
    n += 1
print(n)
"""


def test_bad_crc_unknown_ids_truncated_frames_and_a_flood_leave_the_loops_running(rig):
    """GIVEN frames with a bad CRC (an ARM command), an unknown message id, a datagram cut inside a frame, then
    2 s of flood from another process THEN the bad ARM is not executed, every kind is counted, the frame after the
    truncated one is answered, the attitude loop keeps ~200 ticks/s of wall time during the flood, heartbeats keep
    coming, no tick handles more than max_messages_per_tick, and the vehicle answers normally afterwards."""
    g, sitl = rig.gcs, rig.sitl
    c = sitl.endpoint.counters
    addr = next(iter(g.conn.clients))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        mav = g.mav
        arm = bytearray(mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))
        arm[-1] ^= 0xFF  # CRC broken
        before = (c.bad_crc, c.unknown_msg, c.truncated)
        raw.sendto(bytes(arm), addr)
        unknown = bytearray(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav))
        unknown[7:10] = (0x0ABCDE).to_bytes(3, "little")  # a message id no dialect has
        raw.sendto(bytes(unknown), addr)
        good = mav.param_request_read_encode(1, 1, b"", 5).pack(mav)
        raw.sendto(good[:9], addr)  # a datagram that ends inside the frame
        raw.sendto(good, addr)
        m = g.wait_type("PARAM_VALUE", lambda m: m.param_index == 5)
        assert m.param_id == sitl.params.table[5].name
        assert (c.bad_crc, c.unknown_msg, c.truncated) == (before[0] + 1, before[1] + 1, before[2] + 1)
        assert not sitl.stack.armed
        ticks0, wall0 = sitl.stack.loop_tasks[0].stats.ticks, time.monotonic()
        hb0, sent0 = g.count.get("HEARTBEAT", 0), sitl.endpoint.heartbeats_sent
        flood = subprocess.Popen([sys.executable, "-c", _FLOOD, addr[0], str(addr[1]), "2.0"],
                                 stdout=subprocess.PIPE, text=True, env={**os.environ, "MAVLINK20": "1"})
        try:
            out, _ = flood.communicate(timeout=30)
        finally:
            flood.kill()
        ticks1, wall1 = sitl.stack.loop_tasks[0].stats.ticks, time.monotonic()
        assert int(out) > 1000  # the flood did happen
        assert wall1 - wall0 >= 2.0
        assert sitl.endpoint.heartbeats_sent - sent0 >= 1  # 1 Hz from the control loop, flood or not
        rate = (ticks1 - ticks0) / (wall1 - wall0)
        assert rate > 0.85 * 200.0, f"attitude loop at {rate:.0f} ticks/s during the flood"
        assert c.max_per_tick <= sitl.endpoint.max_messages_per_tick
        assert c.garbage > 0 and c.bad_crc > before[0] + 1
        # the vehicle answers normally afterwards. This ground station did not read its socket while the flood
        # ran, so its own receive buffer may still be full of telemetry: it asks again, as real clients do.
        for attempt in range(3):
            g.mav.param_request_read_send(1, 1, b"POS_Z_KP2", -1)
            try:
                g.wait_type("PARAM_VALUE", lambda m: m.param_id == "POS_Z_KP2", timeout_s=1.0)
                break
            except TimeoutError:
                assert attempt < 2, "the vehicle does not answer after the flood"
        assert g.count.get("HEARTBEAT", 0) - hb0 >= 1  # and they reached the GCS
        assert sitl.running and sitl.error is None
    finally:
        raw.close()


# ------------------------------------------------------------------------------------------------- logs


def test_tlog_has_every_direction_and_mavlogdump_reads_it(rig):
    """GIVEN the flight above WHEN the endpoint is closed THEN the .tlog (8-byte big-endian µs + raw frame) is
    read by pymavlink's mavlogdump.py: it holds what the vehicle sent (HEARTBEAT from 1) and what it received
    (COMMAND_LONG from 255)."""
    rig.sitl.stop()
    path = rig.dir / "flight.tlog"
    assert path.stat().st_size > 0
    out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--show-source", "--types",
                          "HEARTBEAT,COMMAND_LONG,PARAM_SET", str(path)], capture_output=True, text=True, timeout=60,
                         check=False, env={**os.environ, "MAVLINK20": "1", "MAVLINK_DIALECT": "common"})
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert any("HEARTBEAT" in ln and "srcSystem=1 " in ln for ln in lines)
    assert any("COMMAND_LONG" in ln and "srcSystem=255" in ln for ln in lines)
    assert any("PARAM_SET" in ln and "ATT_R_KP1" in ln for ln in lines)
    stamps = [ln.split(": ", 1)[0] for ln in lines if ln[:4].isdigit()]
    assert stamps == sorted(stamps)  # timestamps in order


def test_offboard_attitude_target_is_followed(tmp_path):
    """GIVEN the vehicle hovering from a GCS take-off WHEN the GCS streams SET_ATTITUDE_TARGET (roll 5 deg right in
    FRD, which is +5 deg about the shared x axis in the stack's FLU too; thrust at hover) and switches to offboard
    THEN the true roll follows it; when the stream stops the vehicle leaves offboard (hold), then lands."""
    shutil.copy(QUAD, tmp_path / "quad.yaml")
    cfg = load_config(tmp_path / "quad.yaml")
    g = Gcs()
    sitl = SitlMavlink(cfg, [f"udpout:127.0.0.1:{g.port}"], overlay_path=tmp_path / "params.yaml")
    sitl.start()
    try:
        _fly_attitude_offboard(g, sitl)
    finally:
        sitl.stop()


def _fly_attitude_offboard(g, sitl) -> None:
    g.wait_type("HEARTBEAT", timeout_s=15.0)
    wait_ready(g)
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    ack = g.command(M.MAV_CMD_NAV_TAKEOFF, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, 1.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    g.wait_type("LOCAL_POSITION_NED", lambda m: abs(m.z + 1.0) < 0.1, timeout_s=10.0)
    roll_frd = math.radians(5.0)
    q = [math.cos(roll_frd / 2), math.sin(roll_frd / 2), 0.0, 0.0]  # NED/FRD quaternion, roll only
    hover = 9.81 / sitl.stack.cfg.control.position.u1_max_mps2

    def send():
        g.mav.set_attitude_target_send(0, 1, 1, 0b00000111, q, 0, 0, 0, hover)  # body rates ignored

    for _ in range(5):
        send()
    ack = g.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    g.wait_type("HEARTBEAT", lambda m: m.custom_mode == custom_mode("offboard"), every=send)
    t0 = time.monotonic()
    rolls = []
    while time.monotonic() - t0 < 1.0:
        g.wait_type("ATTITUDE", every=send)
        rolls.append(sitl.sitl.world.plant.euler()[0])
    assert math.degrees(sum(rolls[-10:]) / 10) == pytest.approx(5.0, abs=2.5)
    # the stream stops: offboard loss -> hold, then the offboard-loss landing and the disarm on touchdown
    g.wait_type("HEARTBEAT", lambda m: m.custom_mode != custom_mode("offboard"), timeout_s=5.0)
    g.wait_type("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=30.0)
    assert not sitl.sitl.world.plant.crashed
    g.wait_type("HEARTBEAT", timeout_s=3.0)  # still alive and listening after the landing
