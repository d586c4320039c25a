"""A scripted ground station for lockstep SITL runs: real pymavlink frames over real loopback UDP, acting at
simulated times so that a run stays repeatable for its seed.

The vehicle's endpoint is given a `udpout:127.0.0.1:<ScriptedGcs.port>` link. `attach(sitl, endpoint)` puts the
station's `hook` after the endpoint in the SITL's tick hooks and ties both directions to the lockstep clock:

- vehicle -> station: before acting, the hook receives until it has every message the endpoint says it sent
  (`endpoint.counters.sent`; counted as frames: a datagram may carry a few), with a real-time timeout;
- station -> vehicle: the clock does not pass an instant until the endpoint has decoded every frame the station
  sent (`endpoint.counters.received`), the same rule the world's mocap stream obeys (sim/world/lockstep.py).

So each command, setpoint or mission item is handled at a defined simulated time, and every answer the station
reacts to (COMMAND_ACK, MISSION_REQUEST_INT, MISSION_ACK, STATUSTEXT) has arrived when it looks. Several
identities can talk through one socket (`identity(sysid, compid)`): the real GCS and a stranger, for instance.

Scripts are callables `f(gcs, t_s)` run after every position tick (120 Hz), or one-shot actions `at(t_s, f)`.
Times are the simulated clock's seconds. This is test and demo tooling for the simulated world; the flight code
never imports it.
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections.abc import Callable, Sequence
from typing import Any

from flightstack.mavlink import mavlink as M
from flightstack.mavlink.common import PX4_MODES

Script = Callable[["ScriptedGcs", float], None]

# SET_POSITION_TARGET_* type_mask bits mean "ignore this field"
_IGNORE_POSITION = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_IGNORE_VELOCITY = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_IGNORE_ACCEL = (M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE)


class ScriptedGcs:
    """A ground station driven from the SITL's tick hook.

    sysid, compid: the default identity (QGroundControl's 255/190 by default).
    sync_timeout_s: wall-clock bound on waiting for the vehicle's messages (a lockstep run fails loudly past it).
    """

    def __init__(self, sysid: int = 255, compid: int = 190, sync_timeout_s: float = 10.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self.mav = self.identity(sysid, compid)
        self._parser = M.MAVLink(None, sysid, compid)
        self._parser.robust_parsing = True
        self.sync_timeout_s = sync_timeout_s
        self.vehicle: tuple[str, int] | None = None  # where the vehicle's link sends from
        self.sent = 0  # datagrams sent to the vehicle
        self.sent_by: dict[int, int] = {}  # ... by source system id
        self.datagrams_received = 0
        self.frames_received = 0  # MAVLink frames in them (a tick's telemetry shares one datagram)
        self.messages: dict[str, int] = {}  # message counts by type
        self.last: dict[str, Any] = {}  # newest message by type
        self.acks: list[tuple[float, int, int]] = []  # (t_s, command, result)
        self.mission_acks: list[tuple[float, int]] = []  # (t_s, MAV_MISSION_RESULT)
        self.texts: list[tuple[float, str]] = []
        self.reached: list[int] = []  # MISSION_ITEM_REACHED seqs, in order
        self.collected: dict[str, list[tuple[float, Any]]] = {}  # every (t_s, message) of the types named here
        self.mission_currents: list[tuple[float, int, int, int]] = []  # (t_s, seq, total, mission_state)
        self.downloaded: list[Any] | None = None  # MISSION_ITEM_INT of the last download, once complete
        self._download: list[Any] | None = None
        self._download_count = 0
        self.scripts: list[Script] = []
        self._actions: list[tuple[float, Script]] = []
        self._upload: list[tuple] | None = None
        self._upload_mav: Any = None
        self._upload_float = False
        self._vehicle_sent: Callable[[], int] | None = None
        self._now_s: Callable[[], float] = lambda: 0.0
        self._position_task: Any = None
        self.t_s = 0.0

    # ------------------------------------------------------------------------------------------- wiring

    def attach(self, sitl: Any, endpoint: Any) -> None:
        """Run after the endpoint on every tick of `sitl` (a sim.sitl.Sitl) and keep both directions in lockstep."""
        self._vehicle_sent = lambda: endpoint.counters.sent
        self._now_s = sitl.clock.now_s
        self._position_task = sitl.stack.loop_tasks[1]
        c = endpoint.counters
        # every frame the station sent is accounted for once the endpoint decoded it or dropped it unparsed (the
        # header pre-filter's budget for other system ids, the allowed senders' backlog)
        sitl.clock.attach(lambda: self.sent, lambda: c.received + c.prefiltered + c.backlog_dropped)
        sitl.hooks.append(self.hook)

    @classmethod
    def connected(cls, sitl: Any, cfg: Any, heartbeat_s: float | None = 0.5) -> tuple[ScriptedGcs, Any]:
        """A station and the vehicle's MAVLink endpoint for `sitl`, wired in lockstep (the endpoint runs on every
        tick, then the station), the station beating every `heartbeat_s` (None: no heartbeat script)."""
        from flightstack.mavlink.endpoint import attach_endpoint

        gcs = cls()
        endpoint = attach_endpoint(sitl.stack, cfg, links=[f"udpout:127.0.0.1:{gcs.port}"], overlay_path=None,
                                   param_worker="inline")
        sitl.hooks.append(endpoint.on_tick)
        gcs.attach(sitl, endpoint)
        if heartbeat_s is not None:
            gcs.heartbeat_every(heartbeat_s)
        return gcs, endpoint

    def identity(self, sysid: int, compid: int = 190) -> Any:
        """A pymavlink encoder that frames as (sysid, compid) (MAVLink 2)."""
        return M.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def close(self) -> None:
        self.sock.close()

    # ------------------------------------------------------------------------------------------ scripting

    def every_tick(self, script: Script) -> None:
        self.scripts.append(script)

    def heartbeat_every(self, period_s: float = 0.5) -> None:
        """A heartbeat at the first position tick at or after each `period_s` (2 Hz by default: a ground station's
        link, as QGroundControl and MAVProxy keep it), from the next tick on, before the scripts added after it."""
        next_t = [0.0]

        def beat(g: ScriptedGcs, t: float) -> None:
            if t >= next_t[0]:
                next_t[0] = t + period_s
                g.heartbeat()

        self.every_tick(beat)

    def at(self, t_s: float, action: Script) -> None:
        """Run `action(gcs, t)` once, at the first position tick at or after t_s (simulated s)."""
        self._actions.append((t_s, action))
        self._actions.sort(key=lambda a: a[0])

    def hook(self, task: Any) -> None:
        self._drain()
        if task is not self._position_task or self.vehicle is None:
            return
        t = self._now_s()
        self.t_s = t
        while self._actions and self._actions[0][0] <= t:
            _, action = self._actions.pop(0)
            action(self, t)
        for script in self.scripts:
            script(self, t)

    # -------------------------------------------------------------------------------------------- sending

    def send(self, msg: Any, mav: Any = None) -> None:
        """Frame `msg` with `mav` (default: this station's identity) and send it to the vehicle."""
        if self.vehicle is None:
            return
        mav = mav or self.mav
        self.sock.sendto(msg.pack(mav), self.vehicle)
        self.sent += 1
        self.sent_by[mav.srcSystem] = self.sent_by.get(mav.srcSystem, 0) + 1

    def heartbeat(self, mav: Any = None) -> None:
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), mav)

    def command(self, cmd: int, *params: float, mav: Any = None) -> None:
        """COMMAND_LONG to the vehicle (missing params are 0)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p), mav)

    def set_mode(self, mode: str, mav: Any = None) -> None:
        """DO_SET_MODE in PX4's encoding, as MAVSDK and QGC send it (p1 CUSTOM_MODE_ENABLED, p2 main, p3 sub)."""
        main, sub = PX4_MODES[mode]
        self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, mav=mav)

    def position_target_ned(self, x: float, y: float, z: float, *, yaw: float | None = None,
                            mav: Any = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, position only (yaw too if given), local NED (m, rad)."""
        mask = _IGNORE_VELOCITY | _IGNORE_ACCEL | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        if yaw is None:
            mask |= M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        self.send(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw or 0.0, 0.0), mav)

    def velocity_target_ned(self, vx: float, vy: float, vz: float, mav: Any = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, velocity only (m/s, NED), yaw and yaw rate ignored."""
        mask = (_IGNORE_POSITION | _IGNORE_ACCEL | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        self.send(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vx, vy, vz, 0, 0, 0, 0.0, 0.0), mav)

    def attitude_target(self, roll_frd_rad: float, pitch_frd_rad: float, thrust: float, mav: Any = None) -> None:
        """SET_ATTITUDE_TARGET: attitude (NED/FRD, yaw 0) and collective thrust 0..1, body rates ignored."""
        q = _quat_from_euler(roll_frd_rad, pitch_frd_rad, 0.0)
        self.send(M.MAVLink_set_attitude_target_message(0, 1, 1, 0b0000_0111, q, 0.0, 0.0, 0.0, thrust), mav)

    def upload_mission(self, items: Sequence[tuple], mav: Any = None, as_float: bool = False) -> None:
        """Start a mission upload. items: (frame, command, p1, p2, p3, p4, x, y, z) with x/y as MISSION_ITEM_INT
        integers (local frames: m x 1e4), or as MISSION_ITEM floats (m, or deg for global frames) if as_float.
        The hook answers each MISSION_REQUEST(_INT); the MISSION_ACK lands in `mission_acks`."""
        self._upload = list(items)
        self._upload_mav = mav or self.mav
        self._upload_float = as_float
        self.send(M.MAVLink_mission_count_message(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION), mav)

    def download_mission(self, mav: Any = None) -> None:
        """Start a mission download (MISSION_REQUEST_LIST, then MISSION_REQUEST_INT per item, MISSION_ACK at the
        end, as QGC and MAVSDK do); the items land in `downloaded`."""
        self._download = []
        self.downloaded = None
        self.send(M.MAVLink_mission_request_list_message(1, 1, M.MAV_MISSION_TYPE_MISSION), mav)

    # ------------------------------------------------------------------------------------------ receiving

    def _drain(self) -> None:
        """Receive what the vehicle sent; in lockstep, wait (bounded) until everything it counted has arrived."""
        want = self._vehicle_sent() if self._vehicle_sent is not None else 0
        deadline = time.monotonic() + self.sync_timeout_s
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                if self.frames_received >= want:
                    return
                if time.monotonic() > deadline:
                    raise TimeoutError(f"scripted GCS: the vehicle sent {want} messages, "
                                       f"{self.frames_received} arrived") from None
                select.select([self.sock], [], [], 0.05)  # the kernel has not delivered the rest yet
                continue
            self.vehicle = addr
            self.datagrams_received += 1
            for msg in self._parser.parse_buffer(data) or ():
                self.frames_received += 1
                self._on_message(msg)

    def _on_message(self, msg: Any) -> None:
        mtype = msg.get_type()
        self.messages[mtype] = self.messages.get(mtype, 0) + 1
        self.last[mtype] = msg
        t = self._now_s()
        if mtype in self.collected:
            self.collected[mtype].append((t, msg))
        if mtype == "COMMAND_ACK":
            self.acks.append((t, msg.command, msg.result))
        elif mtype == "STATUSTEXT":
            self.texts.append((t, msg.text))
        elif mtype == "MISSION_ACK":
            self.mission_acks.append((t, msg.type))
            self._upload = None
        elif mtype == "MISSION_ITEM_REACHED":
            self.reached.append(msg.seq)
        elif mtype == "MISSION_CURRENT":
            self.mission_currents.append((t, msg.seq, msg.total, msg.mission_state))
        elif mtype == "MISSION_COUNT" and self._download is not None:
            self._download_count = msg.count
            self._next_download()
        elif mtype == "MISSION_ITEM_INT" and self._download is not None and msg.seq == len(self._download):
            self._download.append(msg)
            self._next_download()
        elif mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and self._upload is not None:
            if 0 <= msg.seq < len(self._upload):
                frame, command, p1, p2, p3, p4, x, y, z = self._upload[msg.seq]
                kind = M.MAVLink_mission_item_message if self._upload_float else M.MAVLink_mission_item_int_message
                self.send(kind(1, 1, msg.seq, frame, command, int(msg.seq == 0), 1, p1, p2, p3, p4, x, y, z,
                               M.MAV_MISSION_TYPE_MISSION), self._upload_mav)

    def _next_download(self) -> None:
        got = self._download
        assert got is not None
        if len(got) < self._download_count:
            self.send(M.MAVLink_mission_request_int_message(1, 1, len(got), M.MAV_MISSION_TYPE_MISSION))
            return
        self.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION))
        self.downloaded, self._download = got, None

    def collect(self, *types: str) -> None:
        """Keep every message of these types (in `collected`, by type), not only the newest."""
        for t in types:
            self.collected.setdefault(t, [])

    def results(self, command: int) -> list[int]:
        """Every COMMAND_ACK result received for `command`, in order."""
        return [r for _, c, r in self.acks if c == command]

    def text_containing(self, fragment: str) -> list[str]:
        return [text for _, text in self.texts if fragment in text]


def _quat_from_euler(roll: float, pitch: float, yaw: float) -> list[float]:
    """ZYX Euler angles (rad) -> quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy]
