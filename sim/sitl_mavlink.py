"""A SITL flight with the MAVLink endpoint attached, run in a background thread (tests, demos).

`SitlMavlink` is `Sitl` with `Sitl.attach_mavlink` (the endpoint as `flightstack run` builds it, its `udpout:`
links through the world's relays) and `Sitl.run` in a thread: the same start-up, run-on after the last disarm,
real-time GC freeze and summary as `flightstack sitl --mavlink`. The ground station (a pymavlink script,
MAVProxy, MAVSDK) runs in the caller's thread or process and talks to the vehicle over real loopback UDP.

Only the test helpers may read the simulated truth (`truth_position_ned`): the stack never sees it.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any, Self

from flightstack.config import Config
from flightstack.mavlink import frames
from flightstack.mavlink import mavutil
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.endpoint import MavlinkEndpoint
from flightstack.setpoints.ground_station import GcsMission
from flightstack.mavlink.params import ParamStore
from sim.sitl import Sitl

HARNESS_STOP = "stopped by the harness"  # the summary's stop reason after SitlMavlink.stop()


class SitlMavlink:
    """A real-time (or lockstep) SITL with a MAVLink endpoint, flown from a background thread.

    Parameters
    ----------
    cfg: the configuration (loaded with its overlay if one is in use).
    links: the endpoint's connection strings (e.g. "udpout:127.0.0.1:<the client's port>").
    overlay_path: where accepted parameter sets are persisted (None: in memory only).
    mission: the setpoint source (default: a GcsMission built from cfg).
    realtime: pace the simulated clock to the wall clock (a real client needs it); False = lockstep.
    seed: world seed (default cfg.sim.seed).
    endpoint_kw: more MavlinkEndpoint keyword arguments (param_stream_hz, tlog_path, stream_rates_hz, ...).

    The flight runs until `stop()` (or until the mission, a failsafe or a crash ends it); then `summary` holds
    `Sitl.run`'s summary, or `error` what the flight code raised (re-raised by `stop()`).
    """

    def __init__(self, cfg: Config, links: list[str], *, overlay_path: str | Path | None = None,
                 mission: Any = None, realtime: bool = True, seed: int | None = None, **endpoint_kw: Any):
        self.cfg = cfg
        self.mission = mission if mission is not None else GcsMission.from_config(cfg)
        self.sitl = Sitl(cfg, self.mission, seed=seed, lockstep=not realtime, mocap_port=0)
        self.stack = self.sitl.stack
        self._links = links
        self._overlay_path = overlay_path
        self._endpoint_kw = endpoint_kw
        self.endpoint: MavlinkEndpoint | None = None
        self.params: ParamStore | None = None
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.summary: dict[str, Any] | None = None
        self.started = threading.Event()  # set once the loops run (after the gyro calibration) or the run failed

    def start(self) -> None:
        """Open the endpoint (exactly as the `sitl` command does) and fly in a background thread."""
        kw = self._endpoint_kw
        self.endpoint = self.sitl.attach_mavlink(self._links, overlay_path=self._overlay_path, **kw)
        self.params = self.endpoint.params
        self._thread = threading.Thread(target=self._run, name="sitl", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            self.summary = self.sitl.run(timeout_s=math.inf, on_start=self.started.set)
        except BaseException as exc:  # noqa: BLE001  kept and re-raised in the caller's thread by stop()
            self.error = exc
        finally:
            self.started.set()
            self.sitl.close_mavlink()

    def stop(self, timeout_s: float = 20.0) -> None:
        """Stop the loops (disarmed pulses, the run-on, the summary), close the endpoint (it flushes the
        overlay); re-raise a loop error."""
        self.sitl.request_stop(HARNESS_STOP)
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise RuntimeError("the SITL thread did not stop")
        if self.error is not None:
            raise self.error

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def truth_position_ned(self) -> tuple[float, float, float]:
        """The simulated vehicle's true position, in MAVLink's NED (test oracle only)."""
        return frames.ned_from_nwu(self.sitl.world.plant.position_m)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class GcsClient:
    """A small pymavlink ground station for tests and demos (loopback UDP, MAVLink 2, common dialect): it
    listens on an ephemeral port (`port`, for the vehicle's "udpout:127.0.0.1:<port>" link) and records every
    message it sees while waiting for the one it wants. Every wait has a deadline."""

    def __init__(self, sysid: int = 255, compid: int = 190):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=sysid, source_component=compid,
                                               dialect="common")
        self.port = self.conn.port.getsockname()[1]
        self.mav = self.conn.mav
        self.texts: list[str] = []
        self.last: dict[str, object] = {}
        self.count: dict[str, int] = {}

    def wait(self, pred, timeout_s: float = 5.0, what: str = "message", every=None):
        """Receive until pred(message); `every()` (e.g. a setpoint stream) is called about every 50 ms."""
        deadline = time.monotonic() + timeout_s
        next_every = 0.0
        while time.monotonic() < deadline:
            if every is not None and time.monotonic() >= next_every:
                every()
                next_every = time.monotonic() + 0.05
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            t = m.get_type()
            self.last[t] = m
            self.count[t] = self.count.get(t, 0) + 1
            if t == "STATUSTEXT":
                self.texts.append(m.text)
            if pred(m):
                return m
        raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")

    def collect(self, seconds: float) -> dict[str, int]:
        """Receive for `seconds`; how many of each type arrived."""
        n0 = dict(self.count)
        try:
            self.wait(lambda m: False, seconds)
        except TimeoutError:
            pass  # the window is over: that is the point
        return {t: c - n0.get(t, 0) for t, c in self.count.items()}

    def wait_type(self, mtype: str, cond=lambda m: True, timeout_s: float = 5.0, every=None):
        return self.wait(lambda m: m.get_type() == mtype and cond(m), timeout_s, mtype, every)

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait_type("COMMAND_ACK", lambda m: m.command == cmd, timeout_s)

    def param_set(self, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32):
        self.mav.param_set_send(1, 1, name.encode(), value, ptype)
        return self.wait_type("PARAM_VALUE", lambda m: m.param_id == name)

    def text_containing(self, fragment: str, timeout_s: float = 3.0) -> str:
        for t in self.texts:
            if fragment in t:
                return t
        return self.wait_type("STATUSTEXT", lambda m: fragment in m.text, timeout_s).text

    def close(self):
        self.conn.close()


def wait_ready(gcs: GcsClient, timeout_s: float = 10.0) -> None:
    """Until SYS_STATUS reports the pre-arm check healthy (the stack is ready to arm)."""
    gcs.wait_type("SYS_STATUS", lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
                  timeout_s=timeout_s)
