"""`flightstack sitl --speedup N` (issue 15): the simulated clock runs at N x the wall clock in real time, and what a
ground-station client counts in wall time stays right for it (the heartbeat at 1 Hz of wall time, telemetry rates,
the GCS heartbeat timeout, the offboard stream timeout, the mission retry)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.endpoint import attach_endpoint
from flightstack.setpoints.ground_station import GcsMission
from sim.sitl import Sitl
from sim.world.lockstep import SimClock
from sim.world.world import World

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"


@pytest.mark.parametrize("n", [1.0, 5.0])
def test_the_simulated_clock_runs_n_times_the_wall_clock(n):
    world = World(load_config(QUAD), 1)  # a real one: the compiled clock takes nothing else
    world.t_ns = 2_300_000_000
    clock = SimClock(world, realtime=True, speedup=n)
    t0, w0 = clock.now_ns(), time.monotonic_ns()
    assert abs(t0 - world.t_ns) < 50_000_000  # the first reading starts at the world's time
    time.sleep(0.2)
    t1, w1 = clock.now_ns(), time.monotonic_ns()
    assert (t1 - t0) == pytest.approx(n * (w1 - w0), rel=0.05)


@pytest.mark.parametrize("n, realtime", [(0.5, True), (21.0, True), (2.0, False)])
def test_a_speedup_outside_1_to_20_or_in_lockstep_is_refused(n, realtime):
    with pytest.raises(ValueError, match="speedup"):
        SimClock(World(load_config(QUAD), 1), realtime=realtime, speedup=n)


def test_client_facing_timings_are_scaled_to_wall_time():
    cfg = load_config(QUAD)
    gcs = GcsMission.from_config(cfg)
    sitl = Sitl(cfg, gcs, seed=1)
    ep = attach_endpoint(sitl.stack, cfg, links=["udpout:127.0.0.1:9"], overlay_path=None, param_worker="inline",
                         wall_speedup=5.0)
    try:
        assert ep._telemetry.heartbeat_period_s == 5.0  # 1 Hz of wall time
        assert ep._gcs_link.heartbeat_timeout_s == 5.0 * cfg.mavlink.heartbeat_timeout_s
        assert gcs.time_scale == 5.0
        t = 100.0
        gcs.offboard.target_t = t
        assert gcs.offboard_fresh(t + 4.0 * cfg.mavlink.offboard_timeout_s)  # 0.8 of the timeout in wall time
        assert not gcs.offboard_fresh(t + 6.0 * cfg.mavlink.offboard_timeout_s)
        link = ep.links[0]
        att = link.streams.interval_s[M.MAVLINK_MSG_ID_ATTITUDE]
        assert att == pytest.approx(5.0 / 20.0)  # ATTITUDE at its 20 Hz of wall time
    finally:
        ep.close()


@pytest.mark.parametrize("extra, fragment", [(["--speedup", "30"], "--speedup: expected 1..20"),
                                             (["--speedup", "4", "--lockstep"], "--speedup: real time only")])
def test_the_command_refuses_a_bad_speedup_in_one_line(tmp_path, extra, fragment):
    out = subprocess.run([sys.executable, "-m", "flightstack", "sitl", "--config", str(QUAD), "--mission", "hover",
                          "--mocap-port", "0", *extra], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2 and fragment in out.stderr and "Traceback" not in out.stderr
