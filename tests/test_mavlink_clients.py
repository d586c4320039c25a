"""Real ground-station software against the SITL vehicle over loopback: MAVProxy and MAVSDK (MAVSDK drives a GENERIC
vehicle whose custom_mode uses PX4's encoding and sends NaN in unused command parameters; mavsdk < 4 ships the
mavsdk_server binary, mavsdk >= 4 does not; MAVProxy runs headless but its --cmd runs before the first heartbeat, so
commands go through piped stdin). Each test skips when its package is missing (pip names: MAVProxy, "mavsdk<4").

MAVProxy reads commands from a piped stdin only in its interactive mode (`--non-interactive` ignores stdin and
`--cmd` runs before the first heartbeat), so the test drives it like a user: write a command, read its output
until the expected line appears, with a deadline on each step.
"""

from __future__ import annotations

import asyncio
import importlib.util
import os
import selectors
import shutil
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

from flightstack.config import load_config
from sim.sitl_mavlink import SitlMavlink

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def free_tcp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Console:
    """A MAVProxy process whose stdout is read until expected text appears."""

    def __init__(self, argv: list[str], cwd: Path):
        self.p = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  cwd=cwd, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        os.set_blocking(self.p.stdout.fileno(), False)
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.p.stdout, selectors.EVENT_READ)
        self.buf = ""
        self.log = ""

    def expect(self, fragment: str, timeout_s: float = 20.0) -> str:
        """Consume output up to and including `fragment`; returns the rest of that line."""
        deadline = time.monotonic() + timeout_s
        while fragment not in self.buf:
            assert time.monotonic() < deadline, f"MAVProxy did not print {fragment!r}; output:\n{self.log[-3000:]}"
            if self.sel.select(0.1):
                chunk = self.p.stdout.read()
                if chunk:
                    self.buf += chunk
                    self.log += chunk
                elif self.p.poll() is not None:
                    raise AssertionError(f"MAVProxy exited; output:\n{self.log[-3000:]}")
        i = self.buf.index(fragment) + len(fragment)
        rest, self.buf = self.buf[i:], self.buf[i:]
        while "\n" not in rest and time.monotonic() < deadline:
            if self.sel.select(0.1):
                rest += self.p.stdout.read() or ""
                self.buf = rest
        return rest.split("\n", 1)[0]

    def send(self, line: str) -> None:
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()

    def close(self) -> None:
        try:
            self.p.stdin.close()
        except OSError:
            pass
        self.p.terminate()
        try:
            self.p.wait(10)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
        self.p.stdout.close()


MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")


@pytest.mark.skipif(importlib.util.find_spec("MAVProxy") is None or not Path(MAVPROXY).exists(),
                    reason="MAVProxy is not installed (pip install MAVProxy)")
def test_mavproxy_connects_reads_sets_and_arms(tmp_path):
    """GIVEN MAVProxy 1.8 on the vehicle's link THEN it connects, gets all parameters (its FTP attempt is NAKed,
    so the parameter protocol follows at once), sets a gain (fetched back changed), reports a refused set with the
    vehicle's reason, arms, takes off to 1 m, lands by MAV_CMD_NAV_LAND and disarms on touchdown."""
    port = free_udp_port()
    base = tmp_path / "quad.yaml"
    shutil.copy(QUAD, base)
    cfg = load_config(base)
    sitl = SitlMavlink(cfg, [f"udpout:127.0.0.1:{port}"], overlay_path=tmp_path / "params.yaml")
    sitl.start()
    mp = Console([sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--state-basedir", str(tmp_path)],
                 tmp_path)
    try:
        mp.expect("online system 1")
        count = mp.expect("Received ", timeout_s=30.0)
        assert count.startswith(f"{sitl.params.count} parameters")
        mp.send("param set ATT_R_KP1 6.3")
        for _ in range(30):  # the set is asynchronous (validated and saved by the worker process): fetch until
            mp.send("param fetch ATT_R_KP1")  # the vehicle reports the new value
            if mp.expect("ATT_R_KP1 = ").startswith("6.3"):
                break
            time.sleep(0.5)
        else:
            raise AssertionError("ATT_R_KP1 never read back as 6.3; output:\n" + mp.log[-4000:])
        assert sitl.stack.control.attitude_ctrl.axes[0].gains.kp1 == pytest.approx(6.3)
        mp.send("param set ATT_R_BETA 1.5")
        assert "expected <= 1" in mp.expect("ATT_R_BETA: ")
        assert "invalid returned value 0.89999" in mp.expect("Failed to set ATT_R_BETA to 1.5")
        for _ in range(20):  # the vehicle is ready a few seconds after boot; until then arming is DENIED (and on a
            mp.send("arm throttle")  # loaded machine the real-time pre-arm timing check may refuse for a moment)
            if mp.expect("COMPONENT_ARM_DISARM: ").startswith("ACCEPTED"):
                break
            time.sleep(0.5)
        else:
            raise AssertionError("arming was never accepted; output:\n" + mp.log[-3000:])
        assert sitl.stack.armed
        mp.send("takeoff 1")
        assert mp.expect("NAV_TAKEOFF: ").startswith("ACCEPTED")
        deadline = time.monotonic() + 20.0
        while sitl.sitl.world.plant.position_m[2] < 0.8:
            assert time.monotonic() < deadline, "the vehicle did not climb to 1 m"
            time.sleep(0.1)
        mp.send("long NAV_LAND 0 0 0 0 0 0 0")  # MAVProxy has no mode names for a generic autopilot
        deadline = time.monotonic() + 30.0
        while sitl.stack.armed:  # lands and disarms on touchdown
            assert time.monotonic() < deadline, f"no landing; MAVProxy output:\n{mp.log[-2000:]}"
            time.sleep(0.1)
        assert sitl.sitl.world.plant.on_ground and not sitl.sitl.world.plant.crashed
    finally:
        mp.close()
        sitl.stop()


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # mavsdk 3 uses importlib.resources.path
@pytest.mark.skipif(importlib.util.find_spec("mavsdk") is None, reason='MAVSDK is not installed (pip install "mavsdk<4")')
def test_mavsdk_connects_arms_takes_off_flies_offboard_lands_and_disarms(tmp_path):
    """GIVEN MAVSDK 3 (gRPC, its own mavsdk_server) THEN it sees a PX4-moded vehicle: HOLD, is_armable from
    SYS_STATUS; arm, takeoff (p7 = 2 m above home, other params NaN), offboard set_position_ned (DO_SET_MODE
    129/6/0 after a setpoint stream), land, disarm on touchdown; parameters read and set; a refused set fails."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        from mavsdk import System
        from mavsdk.offboard import PositionNedYaw
        from mavsdk.param import ParamError
        from mavsdk.telemetry import FlightMode
    udp, grpc = free_udp_port(), free_tcp_port()
    sitl = SitlMavlink(load_config(QUAD), [f"udpout:127.0.0.1:{udp}"], overlay_path=tmp_path / "params.yaml")
    sitl.start()

    async def first(stream, pred):
        async for item in stream:
            if pred(item):
                return item

    async def fly():
        drone = System(port=grpc)
        await drone.connect(system_address=f"udpin://127.0.0.1:{udp}")
        await first(drone.core.connection_state(), lambda s: s.is_connected)
        await first(drone.telemetry.health(), lambda h: h.is_armable and h.is_local_position_ok)
        assert await first(drone.telemetry.flight_mode(), lambda m: True) == FlightMode.HOLD
        await drone.action.arm()
        await drone.action.takeoff()
        await first(drone.telemetry.in_air(), lambda a: a)
        await first(drone.telemetry.position_velocity_ned(), lambda p: p.position.down_m < -1.9)
        await drone.offboard.set_position_ned(PositionNedYaw(0.5, -0.3, -2.0, 0.0))
        await drone.offboard.start()
        assert await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.OFFBOARD)
        await first(drone.telemetry.position_velocity_ned(),
                    lambda p: abs(p.position.north_m - 0.5) < 0.05 and abs(p.position.east_m + 0.3) < 0.05)
        north, east, down = sitl.truth_position_ned()
        assert abs(north - 0.5) < 0.1 and abs(east + 0.3) < 0.1 and abs(down + 2.0) < 0.1
        await drone.action.land()
        await first(drone.telemetry.in_air(), lambda a: not a)
        await first(drone.telemetry.armed(), lambda a: not a)
        assert await drone.param.get_param_float("ATT_R_KP1") == 6.0
        await drone.param.set_param_float("ATT_R_KP1", 6.25)
        assert await drone.param.get_param_float("ATT_R_KP1") == 6.25
        with pytest.raises(ParamError):
            await drone.param.set_param_float("ATT_R_BETA", 1.5)

    try:
        asyncio.run(asyncio.wait_for(fly(), 90.0))
        assert not sitl.sitl.world.plant.crashed and sitl.sitl.world.plant.on_ground
    finally:
        sitl.stop()


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.skipif(importlib.util.find_spec("mavsdk") is None, reason='MAVSDK is not installed (pip install "mavsdk<4")')
def test_mavsdk_mission_plugin_uploads_starts_completes_and_downloads(tmp_path):
    """GIVEN MAVSDK 3's mission plugin WHEN it uploads two global waypoints with a speed (it adds DO_CHANGE_SPEED,
    frame MAV_FRAME_MISSION, after each: once refused as "mission item 1 refused (command 178, frame 2)"), starts the
    mission in the air THEN mission_progress ends finished (current == total), the vehicle is at the last waypoint
    (truth), and download_mission gives back the two waypoints."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        from mavsdk import System
        from mavsdk.action import ActionError
        from mavsdk.mission import MissionItem, MissionPlan
    from flightstack.mavlink.frames import global_from_local

    cfg = load_config(QUAD)
    home = (cfg.mavlink.home_lat_deg, cfg.mavlink.home_lon_deg, cfg.mavlink.home_alt_m)
    udp, grpc = free_udp_port(), free_tcp_port()
    sitl = SitlMavlink(cfg, [f"udpout:127.0.0.1:{udp}"], overlay_path=None)
    sitl.start()

    def item(north: float, west: float) -> MissionItem:
        lat, lon, _ = global_from_local((north, west, 0.0), *home)
        return MissionItem(lat, lon, 1.0, 0.4, True, float("nan"), float("nan"), MissionItem.CameraAction.NONE,
                           float("nan"), float("nan"), float("nan"), float("nan"), float("nan"),
                           MissionItem.VehicleAction.NONE)

    async def first(stream, pred):
        async for it in stream:
            if pred(it):
                return it

    async def fly():
        drone = System(port=grpc)
        await drone.connect(system_address=f"udpin://127.0.0.1:{udp}")
        await first(drone.core.connection_state(), lambda s: s.is_connected)
        await first(drone.telemetry.health(), lambda h: h.is_armable and h.is_local_position_ok)
        await drone.mission.upload_mission(MissionPlan([item(0.4, 0.0), item(0.4, 0.4)]))
        await drone.action.set_takeoff_altitude(1.0)
        for attempt in range(5):  # a loaded machine can leave a pre-arm check (estimator settling) failing briefly
            try:
                await drone.action.arm()
                break
            except ActionError:
                if attempt == 4:
                    raise
                await asyncio.sleep(1.0)
        await drone.action.takeoff()
        await first(drone.telemetry.position_velocity_ned(), lambda p: p.position.down_m < -0.9)
        await drone.mission.start_mission()
        done = await first(drone.mission.mission_progress(), lambda p: p.total == 2 and p.current == p.total)
        assert done.current == 2
        north, east, _ = sitl.truth_position_ned()
        assert abs(north - 0.4) < 0.12 and abs(east + 0.4) < 0.12  # NED east = -west
        plan = await drone.mission.download_mission()
        assert len(plan.mission_items) == 2
        assert abs(plan.mission_items[1].longitude_deg - item(0.4, 0.4).longitude_deg) < 1e-6
        await drone.action.land()
        await first(drone.telemetry.armed(), lambda a: not a)

    try:
        asyncio.run(asyncio.wait_for(fly(), 120.0))
        assert not sitl.sitl.world.plant.crashed
    finally:
        sitl.stop()
