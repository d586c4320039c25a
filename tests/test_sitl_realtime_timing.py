"""In real-time SITL the loops' lateness and overruns are measured on the wall clock (the simulated clock reports
wall-derived time and the world catches up to it), so a stalled or starved flight process trips the loop-overrun
failsafe and the pre-arm timing check, as it would on the Pi. In lockstep they are not a measurement and the
summary says so. (These flights run in real time: ~10 s each.)"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission
from sim.world.faults import parse_fault
from sim.world.lockstep import SimClock
from sim.sitl import Sitl
from sim.world.world import World

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"


def test_the_real_time_clock_reads_the_wall_and_the_world_catches_up_after_a_stall():
    # GIVEN the real-time simulated clock WHEN the process stalls 80 ms between two waits THEN now_ns() moved on
    # with the wall clock and the next wait brings the world up to it (the world flew on without the stack)
    cfg = load_config(QUAD)
    world = World(cfg, seed=1)
    clock = SimClock(world, realtime=True)
    clock.wait_until(10_000_000, lambda timeout_s: time.sleep(timeout_s))
    assert world.t_ns == pytest.approx(10_000_000, abs=3_000_000)
    time.sleep(0.08)  # the stall
    now = clock.now_ns()
    assert now - 10_000_000 >= 80_000_000
    clock.wait_until(15_000_000, lambda timeout_s: None)  # a deadline long past: returns at once, world caught up
    assert world.t_ns >= now and clock.now_ns() - 15_000_000 >= 70_000_000  # how late that tick would start


def test_lockstep_summary_does_not_report_a_fake_lateness():
    s = Sitl(load_config(QUAD), builtin_mission("hover"), seed=1).run(duration_s=2.0)
    assert s["timing"] == "not measured (lockstep)"
    assert s["loops"]["attitude"]["lateness"] == "not measured (lockstep)"


def test_real_time_stalls_trip_the_loop_overrun_failsafe_and_the_vehicle_lands():
    # GIVEN a real-time hover WHEN, at 1 m, the flight process is stalled 30 ms every 60 ms for 1 s (the loop-stall
    # fault sleeps the process for real) THEN the overruns, measured on the wall clock, exceed the default 20 per
    # second, LOOP_OVERRUN lands the vehicle, and it lands under control.
    faults = [parse_fault(f"loop-stall@{4.0 + 0.06 * i:.2f}::30") for i in range(17)]
    sitl = Sitl(load_config(QUAD), builtin_mission("hover"), seed=1, lockstep=False, faults=faults)
    s = sitl.run(timeout_s=40.0)
    overrun = [f for f in s["failsafes"] if f["failsafe"] == "LOOP_OVERRUN"]
    assert overrun and overrun[0]["action"] == "LAND", s["failsafes"]
    assert s["timing"] == "wall clock"
    loops = s["loops"]
    assert loops["attitude"]["overruns"] + loops["position"]["overruns"] > 20  # both loops count (safety.py)
    assert loops["attitude"]["lateness"]["max_us"] >= 30_000
    assert s["failsafe_landed"] and not s["crashed"] and s["disarmed_in_air"] == []


def test_a_process_starved_before_take_off_is_refused_arming_by_the_timing_check(tmp_path):
    # GIVEN `flightstack sitl --mission hover` in real time (a subprocess) WHEN, from the moment its loops run,
    # it is starved from outside (SIGSTOP 60 ms, SIGCONT, every 0.3 s for 3 s) THEN the pre-arm timing check
    # refuses arming (the lateness and overruns it measures are the wall clock's) and it never arms.
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    summary = tmp_path / "s.json"
    proc = subprocess.Popen([sys.executable, "-m", "flightstack", "sitl", "--config", str(QUAD), "--mission", "hover",
                             "--mocap-port", "0", "--mavlink", f"udpout:127.0.0.1:{sink.getsockname()[1]}",
                             "--json", str(summary)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=dict(os.environ), cwd=tmp_path)
    try:
        seen = b""
        t0 = time.monotonic()
        while b"loops running" not in seen and time.monotonic() - t0 < 30.0:
            if select.select([proc.stderr], [], [], 0.2)[0]:
                seen += os.read(proc.stderr.fileno(), 65536)
        assert b"loops running" in seen, seen
        t_starve = time.monotonic()
        while time.monotonic() - t_starve < 3.0:
            proc.send_signal(signal.SIGSTOP)
            time.sleep(0.06)
            proc.send_signal(signal.SIGCONT)
            time.sleep(0.24)
        proc.send_signal(signal.SIGTERM)  # still on the ground: a clean stop
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        sink.close()
    err = seen.decode() + err.decode()
    assert proc.returncode == 0, (out, err)
    s = json.loads(summary.read_text())
    assert any("loop timing" in r for r in s["prearm_refusals"]), s["prearm_refusals"]
    assert "armed\n" not in err.replace("disarmed", "") and s["disarms"] == []
    assert s["loops"]["attitude"]["lateness"]["max_us"] >= 50_000  # the 60 ms stops, seen on the wall clock
