"""The ground-station input path at the endpoint + GcsMission level (no SITL): the one sender gate, and the
checks that keep every setpoint finite and inside the fence.

The endpoint is real (MavlinkEndpoint with a real UDP link on loopback, its real read loop and dispatch); the
vehicle is a kinematic stand-in with the few attributes the endpoint and the mission read (`Vehicle`), moved
towards each setpoint like test_mavlink_gcs_mission.py's. Frames are built by pymavlink's encoder.
"""

from __future__ import annotations

import math
import select
import socket
from pathlib import Path
from types import SimpleNamespace

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flightstack.config import load_config
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.endpoint import DEFAULT_STREAMS_HZ, Access, MavlinkEndpoint, Route, build_routes
from flightstack.mavlink.common import PX4_MODES
from flightstack.setpoints.ground_station import HOLD, MODES, OFFBOARD, Fence, GcsMission, MissionItem, OffboardTarget
from flightstack.setpoints.selector import SetpointSelector
from flightstack.mavlink.params import ParamStore
from flightstack.supervise.failsafe import Action, Failsafe

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"
CFG = load_config(QUAD)
DT = 1.0 / CFG.loops.position_hz
GCS, STRANGER = 255, 66
NAN, INF = math.nan, math.inf


class Safety:
    """The safety monitor's surface the endpoint uses (kill, link check, action/state)."""

    def __init__(self):
        self.action, self.state = Action.NONE, Failsafe.NONE
        self.link_checks: list[bool] = []

    def kill(self, t_s: float) -> None:
        self.action, self.state = Action.DISARM, Failsafe.KILL

    def check_link(self, t_s: float, lost: bool) -> None:
        self.link_checks.append(lost)


class Events(list):
    """The vehicle's event log surface: called with a text, `since(n)` for the ones after the first n."""

    def __init__(self, now_s):
        super().__init__()
        self.now_s = now_s

    def __call__(self, text: str) -> None:
        self.append((self.now_s(), text))

    def since(self, seen: int) -> tuple[int, list[tuple[float, str]]]:
        return len(self), self[seen:]

    @property
    def total(self) -> int:  # events said since start (the runtime's EventLog.total)
        return len(self)


class Vehicle:
    """Kinematic stand-in for the runtime's Vehicle (its public surface the endpoint's VehicleView reads): follows each setpoint at up to 3 m/s, or, while the mission
    overrides the attitude (offboard attitude), accelerates as a point mass under that tilt and thrust; cannot go
    below the ground; armed and disarmed the way the runtime does it."""

    def __init__(self, mission: GcsMission):
        self.cfg = CFG
        self.setpoint_source = mission
        # the runtime's setpoint stage (pilot authority asks it whether a scripted mission could be taken over)
        self.setpoints = SetpointSelector(mission, land_speed_mps=0.4)
        self.t = 10.0
        self.position_m = (0.0, 0.0, 0.0)
        self.velocity_mps = (0.0, 0.0, 0.0)
        self.yaw_rad = 0.0
        self.ready = True
        self.estimate = SimpleNamespace(yaw_initialized=True)
        self.armed = False
        self.events = Events(self.now_s)
        self.last_prearm_reasons: list[str] = []
        self.supervisor = SimpleNamespace(monitor=Safety())
        self.safety = self.supervisor.monitor
        stats = SimpleNamespace(ticks=0, overruns=0, compute=SimpleNamespace(total_us=0.0))
        self.loop_tasks = (SimpleNamespace(stats=stats), SimpleNamespace(stats=stats))
        self.hw = SimpleNamespace(pwm=SimpleNamespace(consecutive_failures=0))
        self.pulses_us = (1000.0,) * len(CFG.vehicle.motors)
        self.mocap = SimpleNamespace(latest=object(), age_s=lambda now: 0.0, counters=SimpleNamespace(bad_crc=0))

    def now_s(self) -> float:
        return self.t

    @property
    def event(self) -> Events:
        return self.events

    @property
    def snapshot(self) -> SimpleNamespace:
        """The fields of the runtime's Snapshot the endpoint reads, from the kinematic state (level, at rest)."""
        att = SimpleNamespace(euler_rad=(0.0, 0.0, self.yaw_rad), q_wxyz=(1.0, 0.0, 0.0, 0.0),
                              body_rates_rads=(0.0, 0.0, 0.0), accel_mps2=(0.0, 0.0, CFG.vehicle.gravity_mps2),
                              thrust_n=(0.0,) * len(CFG.vehicle.motors), setpoint=None,
                              imu_consecutive_failures=0, imu_failures=0)
        return SimpleNamespace(attitude=att, position=SimpleNamespace(setpoint=None))

    @property
    def failsafe(self) -> tuple[Failsafe, Action]:
        return self.safety.state, self.safety.action

    def check_link(self, t_s: float, lost: bool) -> None:
        self.safety.check_link(t_s, lost)

    def kill(self, reason: str) -> None:
        if self.armed:
            self.safety.kill(self.t)
        self.disarm(reason)

    def arm(self) -> bool:
        if self.safety.state != Failsafe.NONE:
            return False
        self.armed = True
        return True

    def disarm(self, reason: str = "") -> None:
        self.armed = False

    def follow(self, sp, attitude=None) -> None:
        if not self.armed:
            self.velocity_mps = (0.0, 0.0, 0.0)
            if self.position_m[2] < 0.1:
                self.safety.action, self.safety.state = Action.NONE, Failsafe.NONE  # the runtime's reset on ground
            return
        if attitude is not None:  # (roll, pitch, roll rate, pitch rate, U1): tilt the thrust, as (2) does
            roll, pitch, _, _, u1 = attitude
            g = CFG.vehicle.gravity_mps2
            c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
            fwd, left = g * math.tan(pitch), -g * math.tan(roll)
            acc = (c * fwd - s * left, s * fwd + c * left, u1 * math.cos(roll) * math.cos(pitch) - g)
            v = tuple(vi + ai * DT for vi, ai in zip(self.velocity_mps, acc))
            p = [pi + vi * DT for pi, vi in zip(self.position_m, v)]
            if p[2] < 0.0:
                p[2], v = 0.0, (v[0], v[1], 0.0)
            self.position_m, self.velocity_mps = tuple(p), v
            return
        d = [b - a for a, b in zip(self.position_m, sp.position_m)]
        n = math.sqrt(sum(c * c for c in d))
        k = min(1.0, 3.0 * DT / n) if n > 0 else 0.0
        new = [a + c * k for a, c in zip(self.position_m, d)]
        new[2] = max(0.0, new[2])
        self.velocity_mps = tuple((b - a) / DT for a, b in zip(self.position_m, new))
        self.position_m = tuple(new)
        self.yaw_rad = sp.yaw_rad


class Rig:
    """A real endpoint (UDP link to `sock`) in front of a GcsMission flown by a Vehicle. `tick()` is one position
    tick: the endpoint's on_tick (reads, supervision, answers), then the mission's setpoint, then the vehicle.
    Every setpoint is kept in `setpoints`."""

    def __init__(self):
        self.mission = GcsMission.from_config(CFG)
        self.vehicle = Vehicle(self.mission)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        port = self.sock.getsockname()[1]
        self.params = ParamStore(CFG, None)
        self.endpoint = MavlinkEndpoint(self.vehicle, [f"udpout:127.0.0.1:{port}"], params=self.params,
                                        gcs=self.mission, gcs_system_ids=CFG.mavlink.gcs_system_ids,
                                        param_worker="inline",
                                        stream_rates_hz={name: 0.0 for name, _ in DEFAULT_STREAMS_HZ.values()})
        self.endpoint.open()
        self.link = self.endpoint.links[0]
        self.parser = M.MAVLink(None, GCS, 190)
        self.parser.robust_parsing = True
        self.mavs = {sysid: M.MAVLink(None, srcSystem=sysid, srcComponent=190) for sysid in (GCS, STRANGER)}
        self.replies: list = []
        self.setpoints: list = []
        self.vehicle_addr = None
        self.tick()  # the first heartbeat tells us where the vehicle sends from

    def close(self) -> None:
        self.endpoint.close()
        self.sock.close()

    def send(self, msg, sysid: int = GCS) -> None:
        """Send one frame to the vehicle and wait (bounded) until its socket has it."""
        self.sock.sendto(msg.pack(self.mavs[sysid]), self.vehicle_addr)
        select.select([self.link.fileno()], [], [], 1.0)

    def tick(self, n: int = 1) -> None:
        v = self.vehicle
        for _ in range(n):
            v.t += DT
            v.loop_tasks[0].stats.ticks += 1
            self.endpoint.on_tick(v.loop_tasks[1])
            sp = self.mission.update(v.t, v)
            self.setpoints.append(sp)
            if self.mission.want_armed is False and v.armed:
                v.disarm("mission")
            v.follow(sp, self.mission.attitude_override(v.t))
            self._receive()

    def _receive(self) -> None:
        while True:
            try:
                data, self.vehicle_addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                return
            self.replies.extend(self.parser.parse_buffer(data) or ())

    def command(self, cmd: int, *params: float, sysid: int = GCS) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p), sysid)

    def fly(self, altitude_m: float = 1.5) -> None:
        """Arm and take off from the real GCS, then settle in hold."""
        self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.tick()
        self.command(M.MAV_CMD_NAV_TAKEOFF, *([NAN] * 6), altitude_m)
        self.tick(int(6.0 / DT))
        assert self.vehicle.armed and self.mission.airborne and self.mission.mode == HOLD

    def texts(self) -> list[str]:
        """STATUSTEXTs received, chunks (same id, chunk_seq 0, 1, ...) joined."""
        out: list[str] = []
        last_id = 0
        for m in self.replies:
            if m.get_type() != "STATUSTEXT":
                continue
            if m.id != 0 and m.id == last_id and m.chunk_seq > 0:
                out[-1] += m.text
            else:
                out.append(m.text)
            last_id = m.id
        return out

    def acks(self, command: int) -> list[int]:
        return [m.result for m in self.replies if m.get_type() == "COMMAND_ACK" and m.command == command]


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


# -------------------------------------------------------------------------------------------------- the gate


def test_a_dispatch_entry_without_an_access_class_cannot_be_built():
    """GIVEN a handler registered bare, or with a made-up class WHEN the table is built THEN it raises: every
    handler is classified read-only or authority, so none can be added that skips the sender check."""
    def handler(link, msg, now):
        return None

    with pytest.raises(TypeError, match="Route"):
        build_routes({"HEARTBEAT": handler})
    with pytest.raises(TypeError, match="access"):
        Route(handler, "authority")  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        Route(handler)  # type: ignore[call-arg]
    table = build_routes({"PING": Route(handler, Access.READ_ONLY)})
    assert table["PING"].access is Access.READ_ONLY


def test_the_endpoints_tables_classify_every_handler(rig):
    """Every message and command the endpoint handles is in a table of classified Routes; what changes state is
    authority, and only reads are open to anyone."""
    ep = rig.endpoint
    read_only = {name for name, r in ep._routes.items() if r.access is Access.READ_ONLY}
    assert read_only == {"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                         "MISSION_REQUEST", "MISSION_ACK", "FILE_TRANSFER_PROTOCOL", "TIMESYNC", "PING"}
    open_commands = {c for c, r in ep._commands.items() if r.access is Access.READ_ONLY}
    assert open_commands == {M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE,
                             M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_GET_HOME_POSITION}
    assert all(isinstance(r, Route) for r in (*ep._routes.values(), *ep._commands.values()))


def _authority_messages() -> list:
    """One well-formed frame of every authority message type the endpoint handles, each of which would change the
    vehicle if an allowed GCS sent it."""
    return [
        M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
        M.MAVLink_param_set_message(1, 1, b"ATT_R_KP1", 5.0, M.MAV_PARAM_TYPE_REAL32),
        M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (4 << 16) | (6 << 24)),  # AUTO.LAND
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 1.0, 1.0,
                                                         -2.0, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_global_int_message(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                          0b110111111000, 473977520, 85455940, 2.0, 0, 0, 0, 0,
                                                          0, 0, 0, 0),
        M.MAVLink_set_attitude_target_message(0, 1, 1, 0b111, [0.98, 0.17, 0.0, 0.0], 0, 0, 0, 0.62),
        M.MAVLink_mission_count_message(1, 1, 2, 0),
        M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0,
                                           NAN, 10000, 0, -1.0, 0),
        M.MAVLink_mission_item_message(1, 1, 0, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, NAN,
                                       1.0, 0.0, -1.0, 0),
        M.MAVLink_mission_clear_all_message(1, 1, 0),
        M.MAVLink_mission_set_current_message(1, 1, 1),
    ]


def _authority_commands() -> list[tuple]:
    """(command, params) for every command with authority, with parameters that would act."""
    lat0 = CFG.mavlink.home_lat_deg
    return [
        (M.MAV_CMD_COMPONENT_ARM_DISARM, (0, 21196)),  # force-disarm in the air
        (M.MAV_CMD_NAV_TAKEOFF, (NAN,) * 6 + (2.0,)),
        (M.MAV_CMD_NAV_LAND, ()),
        (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, ()),
        (M.MAV_CMD_DO_SET_MODE, (1, 4, 6)),
        (M.MAV_CMD_DO_REPOSITION, (-1, 0, 0, NAN, lat0 + 1e-5, CFG.mavlink.home_lon_deg, 1.0)),
        (M.MAV_CMD_MISSION_START, (0, 0)),
        (M.MAV_CMD_DO_FLIGHTTERMINATION, (1,)),
        (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE, -1)),  # the GCS's attitude stream off
    ]


def _read_only_messages() -> list:
    """One frame of every read-only message type, and COMMAND_LONGs of every read-only command."""
    cmd = M.MAVLink_command_long_message
    return [
        M.MAVLink_param_request_list_message(1, 1),
        M.MAVLink_param_request_read_message(1, 1, b"POS_Z_KP2", -1),
        M.MAVLink_mission_request_list_message(1, 1, 0),
        M.MAVLink_mission_request_int_message(1, 1, 0, 0),
        M.MAVLink_mission_request_message(1, 1, 0, 0),
        M.MAVLink_mission_ack_message(1, 1, 0, 0),
        M.MAVLink_file_transfer_protocol_message(0, 1, 1, [0] * 3 + [4] + [0] * 247),
        M.MAVLink_timesync_message(0, 123),
        M.MAVLink_ping_message(1, 2, 0, 0),
        cmd(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0),
    ]


def _state(rig: Rig) -> tuple:
    m, ep = rig.mission, rig.endpoint
    return (rig.vehicle.armed, m.mode, m.mode_changes, list(m.items), m.mission_current, m.offboard.target_t, m.offboard.attitude_t,
            m._phase, ep._gcs_seen_s, rig.link.upload, rig.params.value(rig.params.index_of("ATT_R_KP1")),
            dict(rig.link.interval_s), rig.vehicle.supervisor.monitor.state, len(m.messages))


def test_a_stranger_can_change_nothing(rig):
    """GIVEN the vehicle flying in hold for the real GCS WHEN system id 66 sends every authority message type and
    every authority COMMAND the endpoint handles THEN each is refused before its handler and counted
    (denied_sender), answered DENIED where the protocol has an answer, and the vehicle's state is unchanged;
    every read-only type and command from it is answered and changes nothing."""
    rig.fly()
    before = _state(rig)
    rig.replies.clear()
    denied0 = rig.endpoint.counters.denied_sender
    frames = _authority_messages()
    for msg in frames:
        rig.send(msg, STRANGER)
        rig.tick()
    for cmd, params in _authority_commands():
        rig.command(cmd, *params, sysid=STRANGER)
        rig.tick()
    rig.tick(5)
    assert rig.endpoint.counters.denied_sender - denied0 == len(frames) + len(_authority_commands())
    assert _state(rig)[:-1] == before[:-1] and rig.vehicle.armed
    for cmd, _ in _authority_commands():
        assert rig.acks(cmd) == [M.MAV_RESULT_DENIED], cmd
    assert [m.result for m in rig.replies if m.get_type() == "COMMAND_ACK" and m.command == M.MAVLINK_MSG_ID_SET_MODE
            ] == [M.MAV_RESULT_DENIED]
    assert [m.type for m in rig.replies if m.get_type() == "MISSION_ACK"] == [M.MAV_MISSION_DENIED] * 2
    echo = [m for m in rig.replies if m.get_type() == "PARAM_VALUE" and m.param_id == "ATT_R_KP1"]
    assert [m.param_value for m in echo] == [6.0]  # the unchanged value: the client sees the set failed
    assert any("system 66 is not in mavlink.gcs_system_ids" in text for text in rig.texts())
    # reads stay open to anyone, and change nothing either
    for msg in _read_only_messages():
        rig.send(msg, STRANGER)
        rig.tick()
    rig.tick(2)
    assert rig.endpoint.counters.denied_sender - denied0 == len(frames) + len(_authority_commands())
    assert _state(rig)[:-1] == before[:-1]
    got = {m.get_type() for m in rig.replies}
    assert {"PARAM_VALUE", "MISSION_COUNT", "FILE_TRANSFER_PROTOCOL", "TIMESYNC", "PING", "MESSAGE_INTERVAL",
            "AUTOPILOT_VERSION", "HOME_POSITION"} <= got
    assert any(m.get_type() == "PARAM_VALUE" and m.param_id == "POS_Z_KP2" for m in rig.replies)


def test_only_an_allowed_senders_heartbeat_is_the_gcs_link(rig):
    """GIVEN a GCS heard once WHEN only a stranger's GCS-typed heartbeats follow THEN the link is lost after
    heartbeat_timeout_s all the same; the real GCS's heartbeat brings it back."""
    rig.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    rig.tick()
    assert not rig.endpoint.gcs_lost
    for _ in range(int((CFG.mavlink.heartbeat_timeout_s + 0.5) / 0.25)):
        rig.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), STRANGER)
        rig.tick(int(0.25 / DT))
    assert rig.endpoint.gcs_lost
    rig.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    rig.tick()
    assert not rig.endpoint.gcs_lost


# ---------------------------------------------------------------------------------- bad fields, one at a time


@pytest.mark.parametrize("params, why", [
    ((NAN,), "arm (param1) is NaN"),
    ((INF,), "arm (param1) is inf"),
    ((2.0,), "an integer in [0, 1]"),
    ((1.0, INF), "force (param2) is inf"),
])
def test_arm_refuses_non_finite_or_out_of_range_parameters(rig, params, why):
    rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, *params)
    rig.tick()
    assert rig.acks(M.MAV_CMD_COMPONENT_ARM_DISARM) == [M.MAV_RESULT_DENIED] and not rig.vehicle.armed
    assert any(why in text for text in rig.texts()), rig.texts()
    assert rig.endpoint.counters.bad_command == 1 and rig.endpoint.counters.handler_errors == 0


@pytest.mark.parametrize("cmd, params", [
    (M.MAV_CMD_DO_SET_MODE, (1, INF, 0)),  # int(inf) used to raise inside the handler: no ACK at all
    (M.MAV_CMD_DO_SET_MODE, (1, 4, 1e30)),
    (M.MAV_CMD_MISSION_START, (INF,)),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (INF, 1000)),
    (M.MAV_CMD_REQUEST_MESSAGE, (-INF,)),
    (M.MAV_CMD_DO_FLIGHTTERMINATION, (NAN,)),
    (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, INF)),
    (M.MAV_CMD_DO_REPOSITION, (-1, 0, 0, 1e30, NAN, NAN, NAN)),
    (M.MAV_CMD_DO_REPOSITION, (-1, 0, 0, NAN, 47.4, NAN, 1.0)),  # latitude without longitude
])
def test_commands_refuse_unusable_parameters_with_an_ack(rig, cmd, params):
    """Every refusal is COMMAND_ACK DENIED with a STATUSTEXT reason; nothing raises in a handler."""
    rig.fly()
    before = _state(rig)
    rig.replies.clear()
    rig.command(cmd, *params)
    rig.tick()
    assert rig.acks(cmd) == [M.MAV_RESULT_DENIED]
    assert rig.endpoint.counters.handler_errors == 0
    assert _state(rig)[:-1] == before[:-1]


def test_nan_means_unset_where_mavlink_says_so(rig):
    """ARM with p2 NaN (MAVSDK) arms; TAKEOFF with p7 NaN climbs to the default altitude; DO_REPOSITION with NaN
    yaw, latitude/longitude NaN and an altitude moves only up, keeping the heading and the horizontal position."""
    rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN)
    rig.tick()
    assert rig.vehicle.armed
    rig.command(M.MAV_CMD_NAV_TAKEOFF, *([NAN] * 7))
    rig.tick(int(5.0 / DT))
    assert rig.vehicle.position_m[2] == pytest.approx(rig.mission.limits.takeoff_altitude_m, abs=0.05)
    yaw = rig.setpoints[-1].yaw_rad
    rig.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, NAN, NAN, 2.0)
    rig.tick(int(4.0 / DT))
    assert rig.acks(M.MAV_CMD_DO_REPOSITION) == [M.MAV_RESULT_ACCEPTED]
    sp = rig.setpoints[-1]
    assert sp.position_m[:2] == pytest.approx((0.0, 0.0), abs=1e-6) and sp.position_m[2] == pytest.approx(2.0)
    assert sp.yaw_rad == yaw and rig.mission.mode == HOLD


def test_setpoint_streams_drop_and_count_what_cannot_be_flown(rig):
    """Offboard setpoints with a used NaN/inf field, a target outside the fence, an out-of-range thrust or a
    non-unit quaternion are dropped and counted; none is proof of life (OFFBOARD stays refused); a NaN in a field
    the type_mask ignores is harmless."""
    rig.fly()
    rig.replies.clear()
    bad = [
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, NAN, 0, -1,
                                                         0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 100.0, 0,
                                                         -1, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b100111000111, 0, 0, 0,
                                                         INF, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_attitude_target_message(0, 1, 1, 0b111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 5.0),
        M.MAVLink_set_attitude_target_message(0, 1, 1, 0b111, [0.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5),
        M.MAVLink_set_attitude_target_message(0, 1, 1, 0b111, [NAN, 0.0, 0.0, 0.0], 0, 0, 0, 0.5),
    ]
    for msg in bad:
        rig.send(msg)
        rig.tick()
    assert rig.endpoint.counters.bad_setpoint == len(bad)
    assert not rig.mission.offboard_fresh(rig.vehicle.t)
    rig.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    rig.tick()
    assert rig.acks(M.MAV_CMD_DO_SET_MODE) == [M.MAV_RESULT_DENIED] and rig.mission.mode == HOLD
    ok = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 1.0, 0,
                                                          -1.5, NAN, NAN, NAN, INF, INF, INF, NAN, NAN)
    rig.send(ok)
    rig.tick()
    assert rig.endpoint.counters.bad_setpoint == len(bad) and rig.mission.offboard_fresh(rig.vehicle.t)


# ------------------------------------------------------------------------------------ the property test

_FLOAT = st.one_of(st.sampled_from([NAN, INF, -INF, 1e30, -1e30, 3.4e38, 0.0, -0.0, 1.0, -1.0, 0.5, 3.9, 4.1,
                                    -4.1, 100.0, 1e-40, 21196.0, 6.0, 4.0]),
                   st.floats(-5.0, 5.0, width=32),  # plausible values, near and across the fence (+-4 m)
                   st.floats(width=32, allow_nan=True, allow_infinity=True))
_INT_RANGE = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
              "uint32_t": (0, 2 ** 32 - 1), "int32_t": (-2 ** 31, 2 ** 31 - 1), "uint64_t": (0, 2 ** 64 - 1),
              "int64_t": (-2 ** 63, 2 ** 63 - 1)}
#: Fields where random values only test "not for us": biased to what the vehicle handles.
_BIASED = {
    "target_system": st.sampled_from([0, 1, 1, 1, 7]),
    "target_component": st.sampled_from([0, 1, 1, 42]),
    "mission_type": st.sampled_from([0, 0, 0, 1, 255]),
    "command": st.sampled_from([M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
                                M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_DO_REPOSITION,
                                M.MAV_CMD_MISSION_START, M.MAV_CMD_DO_FLIGHTTERMINATION, M.MAV_CMD_NAV_WAYPOINT,
                                M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_SET_MESSAGE_INTERVAL, 31337]),
    "coordinate_frame": st.sampled_from([1, 7, 8, 12, 5, 6, 3, 0, 200]),
    "frame": st.sampled_from([1, 1, 6, 3, 0, 2, 5, 200]),
    "type_mask": st.one_of(st.sampled_from([0, 0b110111111000, 0b100111000111, 0b110000111111, 0b111, 0b0,
                                            0b1000000, 0b10000000]), st.integers(0, 65535)),
    "seq": st.integers(0, 3),
    "count": st.integers(0, 4),
    "base_mode": st.sampled_from([0, 1, 129, 255]),
    "custom_mode": st.sampled_from([mode[0] << 16 | mode[1] << 24 for mode in PX4_MODES.values()] + [0, 2 ** 32 - 1]),
    "param_id": st.sampled_from([b"ATT_R_KP1", b"POS_X_KP1", b"NOPE", b""]),
}


def _field(ftype: str, name: str, length: int):
    if name in _BIASED:
        if ftype in _INT_RANGE:  # the same bias for every message, within this message's field type
            lo, hi = _INT_RANGE[ftype]
            return _BIASED[name].map(lambda v, lo=lo, hi=hi: v if lo <= v <= hi else v % (hi + 1))
        return _BIASED[name]
    if ftype in ("float", "double"):
        base = _FLOAT
    elif ftype == "char":
        return st.binary(max_size=length or 16)
    else:
        lo, hi = _INT_RANGE[ftype]
        base = st.one_of(st.sampled_from([lo, hi, 0, 1]), st.integers(lo, hi))
    return st.lists(base, min_size=length, max_size=length) if length else base


def _message(name: str):
    cls = M.mavlink_map[getattr(M, f"MAVLINK_MSG_ID_{name}")]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    fields = [_field(t, f, lengths.get(f, 0)) for f, t in zip(cls.fieldnames, cls.fieldtypes)]
    return st.tuples(*fields).map(lambda values, c=cls: c(*values))


#: Every message type the endpoint accepts (its dispatch table), generated field by field from pymavlink's
#: definitions: every field of every accepted message gets random and extreme values.
_ACCEPTED = ["HEARTBEAT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "COMMAND_LONG", "COMMAND_INT",
             "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET",
             "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
             "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_ACK", "FILE_TRANSFER_PROTOCOL",
             "TIMESYNC", "PING"]
_SENDER = st.sampled_from([GCS, GCS, GCS, STRANGER])


def _set_mode(mode: str):
    main, sub = PX4_MODES[mode]
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, main, sub, 0, 0, 0, 0)


def _with_seq(items: list, mission_type: int) -> list:
    """Mission items renumbered 0.. (what an upload sends), in the mission_type of the upload."""
    for i, item in enumerate(items):
        item.seq, item.mission_type, item.target_system, item.target_component = i, mission_type, 1, 1
    return items


#: One step of a session: a single random frame; a whole mission upload (MISSION_COUNT, then its items in order,
#: with random fields); a stream of random setpoints (re-sent at 20 Hz for up to 5 s, so that an accepted bad
#: target would really be flown) with a switch to OFFBOARD; or a mode change. Each step is (sender, frames,
#: position ticks to run after them, frames re-sent every 6 ticks meanwhile).
_SINGLE = st.tuples(_SENDER, st.one_of(*[_message(n) for n in _ACCEPTED]).map(lambda m: [m]), st.integers(1, 30),
                    st.just([]))
_UPLOAD = st.tuples(_SENDER, st.tuples(st.sampled_from([0, 0, 0, 1]), st.lists(st.one_of(
    _message("MISSION_ITEM_INT"), _message("MISSION_ITEM")), min_size=1, max_size=4)).map(
    lambda a: [M.MAVLink_mission_count_message(1, 1, len(a[1]), a[0])] + _with_seq(a[1], a[0])), st.integers(1, 5),
    st.just([]))
_SETPOINTS = st.lists(st.one_of(*[_message(n) for n in (
    "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET")]), min_size=1,
    max_size=3)
_STREAM = st.builds(lambda sender, sps, ticks: (sender, sps + [_set_mode(OFFBOARD)], ticks, sps),
                    _SENDER, _SETPOINTS, st.integers(1, 600))
_PLAUSIBLE_ITEM = st.builds(
    lambda cmd, p1, p4, x, y, z: M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_LOCAL_NED, cmd, 0, 1, p1,
                                                                     0.0, 0.0, p4, x, y, z, 0),
    st.sampled_from([M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME,
                     M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH]),
    st.one_of(st.just(NAN), st.floats(0.0, 2.0)), st.one_of(st.just(NAN), st.floats(-180.0, 180.0)),
    st.integers(-50_000, 50_000), st.integers(-50_000, 50_000), st.floats(-3.5, 0.5))
#: A mission a GCS could mean (local NED items near and across the fence: x, y within +-5 m): some are flown.
_FLYABLE_UPLOAD = st.tuples(st.just(GCS), st.lists(_PLAUSIBLE_ITEM, min_size=1, max_size=4).map(
    lambda items: [M.MAVLink_mission_count_message(1, 1, len(items), 0)] + _with_seq(items, 0)
    + [_set_mode("mission")]), st.integers(30, 240), st.just([]))
_POS_ONLY, _VEL_ONLY, _POS_VEL = 0b110111111000, 0b110111000111, 0b110111000000
_LAT0, _LON0 = CFG.mavlink.home_lat_deg, CFG.mavlink.home_lon_deg
#: Setpoints a client could mean: positions within +-8 m (inside and outside the +-4 m fence, in local, offset and
#: body frames), velocities within +-2 m/s, global positions within ~+-11 m of home, attitudes up to 40 deg.
_PLAUSIBLE_SETPOINT = st.one_of(
    st.builds(lambda frame, mask, p, v, yaw: M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, *p, *v, 0.0, 0.0, 0.0, yaw, 0.0),
        st.sampled_from([M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED,
                         M.MAV_FRAME_BODY_NED]),
        st.sampled_from([_POS_ONLY, _VEL_ONLY, _POS_VEL, _POS_ONLY & ~M.POSITION_TARGET_TYPEMASK_YAW_IGNORE]),
        st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(-4, 1)),
        st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-1, 1)), st.floats(-7, 7)),
    st.builds(lambda dlat, dlon, alt: M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _POS_ONLY, round((_LAT0 + dlat) * 1e7),
        round((_LON0 + dlon) * 1e7), alt, 0, 0, 0, 0, 0, 0, 0, 0),
        st.floats(-1e-4, 1e-4), st.floats(-1e-4, 1e-4), st.floats(-1, 4)),
    st.builds(lambda r, p, thrust: M.MAVLink_set_attitude_target_message(
        0, 1, 1, 0b111, [math.cos(r / 2) * math.cos(p / 2), math.sin(r / 2) * math.cos(p / 2),
                         math.cos(r / 2) * math.sin(p / 2), -math.sin(r / 2) * math.sin(p / 2)], 0, 0, 0, thrust),
        st.floats(-0.7, 0.7), st.floats(-0.7, 0.7), st.floats(0.3, 0.9)))
_PLAUSIBLE_STREAM = st.builds(lambda sps, ticks: (GCS, sps + [_set_mode(OFFBOARD)], ticks, sps),
                              st.lists(_PLAUSIBLE_SETPOINT, min_size=1, max_size=2), st.integers(60, 720))
_MODE = st.tuples(_SENDER, st.sampled_from(sorted(MODES)).map(lambda mode: [_set_mode(mode)]), st.integers(1, 90),
                  st.just([]))
_STEP = st.one_of(_SINGLE, _SINGLE, _UPLOAD, _FLYABLE_UPLOAD, _STREAM, _PLAUSIBLE_STREAM, _PLAUSIBLE_STREAM, _MODE)

def test_the_accepted_message_set_is_the_endpoints(rig):
    """The property test below covers the endpoint's whole dispatch table."""
    assert set(_ACCEPTED) == set(rig.endpoint._routes) | {"COMMAND_LONG", "COMMAND_INT"}


def _session(steps: list, start_mode: str) -> None:
    """GIVEN the vehicle flying near a corner of the fence (then start_mode) WHEN `steps` arrive THEN every setpoint
    the GcsMission produced is finite and inside the fence, and the last guard never had to step in."""
    rig = Rig()
    try:
        rig.fly()
        # out to a corner, near the fence (NED 3.2, 3.2, -2.4: the target box ends 0.3 m inside +-4 m and 3 m up)
        near_fence = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                                      3.2, 3.2, -2.4, 0, 0, 0, 0, 0, 0, 0, 0)
        rig.send(near_fence)
        rig.send(_set_mode(OFFBOARD))
        for _ in range(80):
            rig.send(near_fence)
            rig.tick(6)
        rig.send(_set_mode(start_mode))
        rig.tick(5)
        for sysid, msgs, ticks, stream in steps:
            for msg in msgs:
                rig.send(msg, sysid)
                rig.tick()  # the vehicle answers (MISSION_REQUEST ...) before the next frame, as a GCS waits
            for k in range(ticks):
                if stream and k % 6 == 5:
                    for msg in stream:
                        rig.send(msg, sysid)
                rig.tick()
        rig.tick(int(3.0 / DT))
        fence = Fence.from_config(CFG)
        for sp in rig.setpoints:
            values = (*sp.position_m, *sp.velocity_mps, *sp.accel_mps2, sp.yaw_rad)
            assert all(math.isfinite(v) for v in values), sp
            assert fence.contains(sp.position_m), sp
        assert rig.mission.guard_trips == 0
        assert rig.endpoint.counters.handler_errors == 0
    finally:
        rig.close()


_SESSION = (st.lists(_STEP, min_size=1, max_size=12), st.sampled_from([HOLD, OFFBOARD, "mission", "rtl"]))


def test_a_position_target_with_an_outward_velocity_then_a_lost_stream_stays_inside_the_fence():
    """Found by the property test below (hypothesis, a run's saved example): from near the fence's corner, an
    offboard stream of a position 3 m east with a 1 m/s east velocity feed-forward (type_mask 3520) for 2 s, then
    the stream stops. The feed-forward carried the carrot past the target box (0.3 m inside the fence), and the
    HOLD's brake from its speed stopped beyond the fence: the last guard had to replace the setpoint. Now the
    carrot stays in the target box and the brake stops inside the fence."""
    sp = [M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 3520, 0.0, 3.0, 0.0,
                                                          0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]
    _session([(GCS, [M.MAVLink_param_request_list_message(0, 0)], 1, []),
              (GCS, [M.MAVLink_heartbeat_message(0, 0, 0, 50593792, 0, 0)], 1, []),
              (GCS, sp + [_set_mode(OFFBOARD)], 242, sp)], HOLD)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(*_SESSION)
def test_no_message_sequence_makes_a_setpoint_non_finite_or_outside_the_fence(steps, start_mode):
    """Random sessions of every accepted message type (single frames with random and extreme fields: NaN, +-inf,
    1e30, integer extremes; whole mission uploads; setpoint bursts into OFFBOARD; mode changes), from the GCS or a
    stranger: every setpoint stays finite and inside the fence (fast subset: 40 sessions)."""
    _session(steps, start_mode)


@pytest.mark.slow
@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(*_SESSION)
def test_no_message_sequence_makes_a_setpoint_non_finite_or_outside_the_fence_sweep(steps, start_mode):
    _session(steps, start_mode)


# ------------------------------------------------------------------- mode changes keep the setpoint continuous


class Flyer:
    """GcsMission + Vehicle without the endpoint: commands are GcsMission calls, one tick per position period."""

    def __init__(self):
        self.mission = GcsMission.from_config(CFG)
        self.vehicle = Vehicle(self.mission)
        self.setpoints: list = []

    def tick(self, n: int = 1, each=None) -> None:
        v, m = self.vehicle, self.mission
        for _ in range(n):
            v.t += DT
            if each is not None:
                each(self)
            sp = m.update(v.t, v)
            self.setpoints.append(sp)
            if m.want_armed is False and v.armed:
                v.disarm("mission")
            v.follow(sp, m.attitude_override(v.t))

    def fly(self, altitude_m: float = 1.5) -> None:
        self.vehicle.armed = True
        self.tick()
        assert self.mission.takeoff(altitude_m, self.vehicle.t, self.vehicle) == (True, "")
        self.tick(int(5.0 / DT))


def _jumps(setpoints: list, a_mps2: float) -> list[tuple[int, float]]:
    """Ticks where the velocity changed by more than a * dt between two velocities that are not at rest (|v| above
    what one tick of braking removes). A jump from or to rest is a leg starting or arriving; any other is a swing in
    the making."""
    out = []
    rest = a_mps2 * DT + 1e-6
    for i in range(1, len(setpoints)):
        v0, v1 = setpoints[i - 1].velocity_mps, setpoints[i].velocity_mps
        if math.hypot(*v0) > rest and math.hypot(*v1) > rest:
            dv = math.dist(v0, v1)
            if dv > a_mps2 * DT + 1e-6:
                out.append((i, dv))
    return out


def test_hold_in_motion_brings_the_setpoint_to_rest_where_it_is_not_where_the_vehicle_was_measured():
    """GIVEN a waypoint leg at 0.5 m/s, the vehicle measured 0.4 m behind its setpoint WHEN HOLD THEN the setpoint
    decelerates along its path at brake_accel_mps2 (position and velocity continuous) and rests within
    v^2 / (2 a) of where it was, not at the measured position."""
    f = Flyer()
    f.fly()
    m, v = f.mission, f.vehicle
    m.reposition((2.0, 0.0, None), None, None, v.t, v)
    f.tick(int(2.0 / DT))
    sp0 = f.setpoints[-1]
    assert math.hypot(*sp0.velocity_mps) == pytest.approx(m.limits.cruise_speed_mps)
    v.position_m = (sp0.position_m[0] - 0.4, sp0.position_m[1], sp0.position_m[2])  # lagging behind
    assert m.set_mode(HOLD, v.t, v) == (True, "")
    f.tick(int(1.0 / DT))
    after = f.setpoints[-int(1.0 / DT) - 1:]
    assert _jumps(after, m.limits.brake_accel_mps2) == []
    assert max(math.dist(a.position_m, b.position_m) for a, b in zip(after, after[1:])) <= m.limits.cruise_speed_mps * DT + 1e-9
    rest = f.setpoints[-1]
    assert rest.velocity_mps == (0.0, 0.0, 0.0)
    stop = m.limits.cruise_speed_mps ** 2 / (2 * m.limits.brake_accel_mps2)
    assert rest.position_m[0] == pytest.approx(sp0.position_m[0] + stop, abs=m.limits.cruise_speed_mps * DT)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(sorted(MODES) + ["reposition"]), st.integers(1, 40)), min_size=1,
                max_size=40))
def test_no_sequence_of_mode_changes_makes_the_setpoint_jump(changes):
    """GIVEN the vehicle flying out on a leg, with an offboard stream and a mission available WHEN any sequence of
    mode changes (and repositions) arrives, as fast as every tick THEN the setpoint never jumps: each tick it
    moves at most the fastest setpoint speed, and its velocity never changes by more than brake_accel_mps2 * dt
    between two values that are not at rest (legs start from rest and stop at rest)."""
    f = Flyer()
    f.fly()
    m, v = f.mission, f.vehicle
    m.set_items([MissionItem("waypoint", (2.0, 1.0, 1.5)), MissionItem("waypoint", (-1.0, 2.0, 1.0), hold_s=0.5),
                 MissionItem("rtl")])

    def stream(flyer):
        m.offboard_setpoint(flyer.vehicle.t, OffboardTarget(position_m=(-2.0, -2.0, 2.0)))

    m.reposition((2.5, -1.0, 2.0), None, None, v.t, v)
    f.tick(int(1.5 / DT), stream)
    start = len(f.setpoints) - 1
    for mode, ticks in changes:
        if mode == "reposition":
            m.reposition((-2.0, 2.0, None), None, None, v.t, v)
        else:
            m.set_mode(mode, v.t, v)
        f.tick(ticks, stream)
    sps = f.setpoints[start:]
    vmax = max(m.limits.cruise_speed_mps, m.limits.offboard_max_speed_mps, m.limits.takeoff_speed_mps, m.limits.land_speed_mps)
    assert max(math.dist(a.position_m, b.position_m) for a, b in zip(sps, sps[1:])) <= vmax * DT * 1.001
    assert _jumps(sps, m.limits.brake_accel_mps2) == []
    assert m.guard_trips == 0


def test_attitude_offboard_cannot_fly_the_vehicle_out_of_the_fence():
    """GIVEN the vehicle in attitude offboard WHEN the stream holds a 30 deg roll towards the fence (an allowed
    GCS, a valid setpoint) THEN the mission leaves offboard when a hold could no longer stop inside the fence,
    brakes from the vehicle's own position and velocity, and the vehicle stops inside the fence."""
    f = Flyer()
    f.fly()
    m, v = f.mission, f.vehicle
    fence = Fence.from_config(CFG)
    hover = CFG.vehicle.gravity_mps2 / CFG.control.position.u1_max_mps2 / math.cos(math.radians(30))

    def stream(flyer):
        m.attitude_setpoint(flyer.vehicle.t, math.radians(30.0), 0.0, hover)  # roll right: towards -y (NWU)

    f.tick(1, stream)
    assert m.set_mode(OFFBOARD, v.t, v) == (True, "")
    f.tick(int(6.0 / DT), stream)
    assert m.mode == HOLD and "offboard attitude would leave the fence: hold" in m.messages
    assert fence.contains(v.position_m) and math.hypot(*v.velocity_mps) < 0.05
    assert v.position_m[1] < -2.0  # it did fly the attitude until then
    assert m.guard_trips == 0
