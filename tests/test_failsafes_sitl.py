"""Each failsafe fires in SITL under its fault, with its stated action and timing; none fires without a fault.

Faults act on the world only (bus, plant, mocap emitter, clock); the flight code meets them as on the Pi.
Fault times are seconds after the loops start (~2.3 s of simulated time, after the gyro calibration); the hover
mission is at 1 m from about 3 s after that.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission
from sim.world.faults import FaultSpecError, parse_fault
from sim.sitl import Sitl

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"


def fly(faults=(), mission="hover", seed=1, overlay=None, tmp_path=None):
    paths = [QUAD]
    if overlay:
        p = tmp_path / "overlay.yaml"
        p.write_text(yaml.safe_dump(overlay))
        paths.append(p)
    sitl = Sitl(load_config(paths), builtin_mission(mission), seed=seed, faults=[parse_fault(f) for f in faults])
    return sitl, sitl.run(timeout_s=90.0)


def fired(summary):
    return [(f["failsafe"], f["action"], f["t_s"]) for f in summary["failsafes"]]


def fault_time(summary, kind):
    return next(f["t_s"] for f in summary["faults"] if f["event"] == f"{kind} started")


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_failsafe_without_a_fault(seed):
    _, s = fly(seed=seed)
    assert s["ok"] and s["failsafes"] == [] and s["prearm_refusals"] == []


def test_short_mocap_gap_is_ridden_through():
    sitl, s = fly(["mocap-loss@6:0.3"])
    assert s["ok"], s  # the mission completes
    assert [f[0] for f in fired(s)] == ["MOCAP_GAP"]
    assert s["tracking_error"]["hold"]["max_m"] < 0.15


def test_mocap_loss_descends_blind_and_disarms_on_touchdown():
    sitl, s = fly(["mocap-loss@6"])
    t0 = fault_time(s, "mocap-loss")
    kinds = fired(s)
    lost = next(f for f in kinds if f[0] == "MOCAP_LOST")
    assert lost[1] == "BLIND_DESCENT"
    assert 0.5 <= lost[2] - t0 <= 0.5 + 0.1  # the ride-through time, then the descent
    assert s["failsafe_landed"] and not s["crashed"] and not s["armed_at_end"]
    assert s["touchdowns"][-1]["speed_mps"] < 1.0


def test_i2c_failure_lands_on_the_mocap_attitude():
    _, s = fly(["i2c-nack@6"])
    t0 = fault_time(s, "i2c-nack")
    imu = next(f for f in fired(s) if f[0] == "IMU_FAILED")
    assert imu[1] == "LAND" and imu[2] - t0 <= 0.1  # 10 failed reads at 200 Hz (+ the fault's tick)
    assert s["failsafe_landed"] and not s["crashed"]


def test_failing_pwm_writes_are_a_health_fault_that_disarms():
    """GIVEN the PCA9685 NACKs every write for 0.3 s in a hover (the outputs are stuck at their last pulses) THEN
    the supervisor sees the failed writes: OUTPUT_FAILED -> DISARM after 10 in a row (50 ms), and once the chip
    answers again the disarmed pulse is what it holds."""
    sitl, s = fly(["pwm-nack@6:0.3"])
    t0 = fault_time(s, "pwm-nack")
    out = next(f for f in fired(s) if f[0] == "OUTPUT_FAILED")
    assert out[1] == "DISARM" and 0.04 <= out[2] - t0 <= 0.07  # 10 failed writes at 200 Hz (+ the fault's tick)
    assert not s["armed_at_end"]
    disarmed, world = sitl.cfg.output.disarmed_pulse_us, sitl.world
    channels = [m.channel for m in sitl.cfg.vehicle.motors]
    held = world.pca.pulses_us(world.t_ns * 1e-9)
    assert all(abs(held[c] - disarmed) < 2.0 for c in channels), held  # the chip holds the disarmed pulse


def test_a_stop_while_the_pwm_chip_refuses_writes_retries_the_disarmed_pulse():
    """GIVEN the PCA9685 NACKs its writes for 0.3 s from 6 s of a hover, and a stop request (SIGTERM) at 6.05 s
    THEN the shutdown keeps writing the disarmed pulse until the chip takes it: it holds the disarmed pulse at the
    end, not the hover throttle it had when the writes began to fail."""
    sitl = Sitl(load_config([QUAD]), builtin_mission("hover"), seed=1, faults=[parse_fault("pwm-nack@6:0.3")])
    t_stop = []

    def stop_soon(task) -> None:
        if not t_stop and sitl.faults.log and sitl.clock.now_s() >= sitl.faults.log[0][0] + 0.05:
            t_stop.append(sitl.clock.now_s())
            sitl.request_stop("signal")

    sitl.hooks.append(stop_soon)
    sitl.run(timeout_s=30.0)
    world, disarmed = sitl.world, sitl.cfg.output.disarmed_pulse_us
    held = world.pca.pulses_us(world.t_ns * 1e-9)
    assert t_stop and all(abs(held[m.channel] - disarmed) < 2.0 for m in sitl.cfg.vehicle.motors), held


def test_stuck_imu_lands_on_the_mocap_attitude():
    _, s = fly(["imu-stuck@6"])
    t0 = fault_time(s, "imu-stuck")
    imu = next(f for f in fired(s) if f[0] == "IMU_FAILED")
    assert imu[1] == "LAND" and 0.15 <= imu[2] - t0 <= 0.3  # 40 identical samples at 200 Hz
    assert s["failsafe_landed"] and not s["crashed"]


def test_wrong_mocap_axes_are_refused_before_take_off():
    _, s = fly(["mocap-axes@0:60"])
    assert not s["crashed"] and s["landed"]
    assert s["prearm_refusals"] and "axis mapping" in s["prearm_refusals"][0]
    assert s["loops"]["attitude"]["ticks"] > 0 and s["failsafes"] == []


def test_wrong_mocap_axes_in_flight_stop_trusting_mocap():
    _, s = fly(["mocap-axes@6"])
    t0 = fault_time(s, "mocap-axes")
    bad = next(f for f in fired(s) if f[0] == "MOCAP_INCONSISTENT")
    assert bad[1] == "BLIND_DESCENT" and bad[2] - t0 < 0.6
    assert s["failsafe_landed"] and not s["crashed"]


def test_geofence_breach_lands(tmp_path):
    _, s = fly(overlay={"safety": {"geofence_max_m": [4.0, 4.0, 0.8]}}, tmp_path=tmp_path)
    fence = next(f for f in fired(s) if f[0] == "GEOFENCE")
    assert fence[1] == "LAND" and s["failsafe_landed"] and not s["crashed"]


def test_loop_stalls_land_when_sustained_but_not_once(tmp_path):
    _, once = fly(["loop-stall@6::300"])
    assert once["ok"] and once["failsafes"] == []
    assert once["loops"]["attitude"]["overruns"] >= 1
    _, s = fly(["loop-stall@6::100", "loop-stall@6.2::100", "loop-stall@6.4::100", "loop-stall@6.6::100"],
               overlay={"safety": {"overrun_max_per_window": 2}}, tmp_path=tmp_path)
    assert any(f[0] == "LOOP_OVERRUN" and f[1] == "LAND" for f in fired(s))
    assert not s["crashed"]


def test_lost_authority_is_caught_by_the_reach_time_bound():
    # GIVEN a persistent roll torque of 0.6 N·m (half the torque limit: the vehicle holds, tilted, |s| ~ 1 rad/s)
    # WHEN |s_roll| stays out of its band beyond the bound (15) plus the slack THEN the sliding-variable detector
    # flags the model mismatch and lands the vehicle.
    _, s = fly(["torque@6:10:0.6"])
    t0 = fault_time(s, "torque")
    slide = [f for f in fired(s) if f[0] == "SLIDING_FAULT"]
    assert slide and slide[0][1] == "LAND"
    assert slide[0][2] - t0 > 1.0 + 1.0  # not before the bound (about 1.3 s here) plus the 1 s slack
    assert s["failsafe_landed"] and not s["crashed"]
    # and a disturbance the controller can reject raises nothing
    _, ok = fly(["torque@6:3:0.3"])
    assert ok["ok"] and ok["failsafes"] == []


def test_tipover_disarms(tmp_path):
    # a torque far beyond the motors: the vehicle flips; it must be disarmed before it hits the ground
    _, s = fly(["torque@6:5:4.0"], overlay={"safety": {"tipover_time_s": 0.1}}, tmp_path=tmp_path)
    assert any(f[0] == "TIPOVER" and f[1] == "DISARM" for f in fired(s))
    assert not s["armed_at_end"]


def test_fault_specs_are_checked():
    assert parse_fault("motor-efficiency@10::0.6").arg == "0.6"
    assert parse_fault("mocap-loss@12:3").end_s == 15.0
    for bad in ("nothing@1", "mocap-loss", "mocap-loss@x", "mocap-loss@1:-2", "mocap-axes@1:1:sideways",
                "wind-gust@1:1:fast"):
        with pytest.raises(FaultSpecError):
            parse_fault(bad)


class HeartbeatGcs:
    """A ground station that sends a HEARTBEAT after every 40th tick (~8 Hz) to wherever the vehicle talks from."""

    def __init__(self):
        import socket as _s

        from pymavlink.dialects.v20 import common as M

        self.M = M
        self.sock = _s.socket(_s.AF_INET, _s.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.peer = None
        self.n = 0

    def hook(self, task) -> None:
        while True:
            try:
                _, self.peer = self.sock.recvfrom(4096)
            except BlockingIOError:
                break
        self.n += 1
        if self.peer is not None and self.n % 40 == 0:
            M = self.M
            hb = self.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(self.mav)
            self.sock.sendto(hb, self.peer)


def fly_with_gcs(faults, tmp_path):
    """The hover with a HeartbeatGcs heard over the world's relayed MAVLink link (a gcs-loss fault cuts it)."""
    sitl = Sitl(load_config([QUAD]), builtin_mission("hover"), faults=[parse_fault(f) for f in faults])
    gcs = HeartbeatGcs()
    endpoint = sitl.attach_mavlink([f"udpout:127.0.0.1:{gcs.port}"], overlay_path=tmp_path / "p.yaml")
    sitl.hooks.append(gcs.hook)
    try:
        s = sitl.run(timeout_s=90.0)
    finally:
        endpoint.close()
        gcs.sock.close()
        for relay in sitl.world.link_relays:
            relay.close()
    return sitl, s


def test_gcs_link_loss_holds_then_lands(tmp_path):
    # GIVEN a ground station heard over the (relayed) MAVLink link WHEN the link drops for good in flight
    # THEN after mavlink.heartbeat_timeout_s (3 s) the vehicle holds, and after safety.link_hold_s (2 s) it lands.
    sitl, s = fly_with_gcs(["gcs-loss@6"], tmp_path)
    t0 = fault_time(s, "gcs-loss")
    link = [f for f in fired(s) if f[0] == "LINK_LOST"]
    assert link and link[0][1] == "HOLD" and 2.9 <= link[0][2] - t0 <= 3.5
    assert s["failsafe_landed"] and not s["crashed"]
    assert sitl.world.link_relays[0].dropped > 0


def test_estimator_divergence_lands_on_the_mocap_attitude():
    # GIVEN a gyro that suddenly drifts by 1 rad/s (more than the estimator's bias limit) WHEN the estimate leaves
    # the mocap attitude THEN within a few tenths of a second the attitude loop flies on mocap and lands.
    _, s = fly(["gyro-bias@6::1.0"])
    t0 = fault_time(s, "gyro-bias")
    div = next(f for f in fired(s) if f[0] == "ESTIMATOR_DIVERGED")
    assert div[1] == "LAND" and div[2] - t0 < 0.4
    assert s["failsafe_landed"] and not s["crashed"]
    assert [f[0] for f in fired(s)] == ["ESTIMATOR_DIVERGED"]  # no false tip-over from the diverged estimate


def test_a_mocap_glitch_across_the_fence_is_not_believed():
    # GIVEN a hover 4 m inside the fence WHEN the poses jump 5 m for 0.1 s (a reflection: outside the fence, and
    # outside the observer's gate) THEN the fence and the landing read the filtered position: no failsafe, the
    # vehicle holds (before: GEOFENCE -> a landing flown from the false position, 1.4 m/s touchdown)
    _, s = fly(["mocap-jump@6:0.1:5"])
    assert s["ok"] and s["failsafes"] == [], s["failsafes"]
    assert s["tracking_error"]["hold"]["max_m"] < 0.15


def test_a_real_breach_still_lands(tmp_path):
    # a mission that really flies through a fence 0.5 m ahead: the filtered position crosses it too
    plan = tmp_path / "through.yaml"
    plan.write_text("mission:\n  - takeoff: {altitude_m: 1.0}\n  - goto: {position_m: [1.5, 0.0, 1.0]}\n"
                    "  - land: {}\n")
    over = tmp_path / "fence.yaml"
    over.write_text(yaml.safe_dump({"safety": {"geofence_max_m": [0.5, 4.0, 3.0]}}))
    from flightstack.setpoints.missions import load_mission
    s = Sitl(load_config([QUAD, over]), load_mission(str(plan)), seed=1).run(timeout_s=60.0)
    fence = next(f for f in fired(s) if f[0] == "GEOFENCE")
    assert fence[1] == "LAND" and s["failsafe_landed"] and not s["crashed"]


@pytest.mark.parametrize("seed", [1, 2])
def test_no_false_alarm_at_a_tilted_touchdown_in_random_wind(seed, tmp_path):
    # GIVEN the Fig. 6c random force (12 N) WHEN the demo lands, tilted by the wind THEN no failsafe: the plant now
    # rocks the vehicle level on its legs with the rates the gyro sees (before: the plant levelled it at once and
    # 36 of 40 flights ended with ESTIMATOR_DIVERGED 0.1 s after touchdown). 40 seeds: the slow test below.
    _, s = fly(mission="demo", seed=seed, overlay={"sim": {"disturbance": {"random_force_max_n": 12.0}}},
               tmp_path=tmp_path)
    assert s["ok"] and s["failsafes"] == [] and not s["crashed"], (s["failsafes"], s["touchdowns"])


@pytest.mark.slow
def test_no_false_alarm_at_tilted_touchdowns_in_random_wind_over_40_seeds(tmp_path):
    # No failsafe in any of the 40 (before: 36 ended with ESTIMATOR_DIVERGED at the tilted touchdown). Crashes are
    # counted apart: the 12 N force is more than the lateral authority at the 30 deg tilt limit (1.2 kg x g x tan 30
    # = 6.8 N), so the vehicle lands while pushed sideways; measured: 1 of 40 (seed 27, 2.3 m/s with 2.05 m/s of it
    # sideways, 27.6 deg), the README says so.
    alarms, crashes = [], []
    for seed in range(1, 41):
        _, s = fly(mission="demo", seed=seed, overlay={"sim": {"disturbance": {"random_force_max_n": 12.0}}},
                   tmp_path=tmp_path)
        if s["failsafes"] or s["prearm_refusals"]:
            alarms.append((seed, s["failsafes"]))
        if s["crashed"]:
            crashes.append((seed, s["touchdowns"]))
    assert alarms == []
    assert len(crashes) <= 1, crashes


def test_a_mocap_yaw_rate_the_gyro_does_not_see_refuses_arming_with_the_reason():
    # GIVEN poses whose heading turns at 0.5 rad/s while the vehicle sits still (a wrong rigid body, a mapping that
    # turns another axis into yaw) WHEN the mission tries to arm THEN the pre-arm check compares the poses' yaw
    # rate with the gyro and refuses, naming both rates; the mission is abandoned on the ground
    sitl, s = fly(["mocap-spin@0::0.5"])
    refusal = s["prearm_refusals"][0]
    assert "mocap yaw rate +0.5" in refusal and "gyro" in refusal
    assert not s["crashed"] and s["failsafes"] == [] and all(not d["airborne"] for d in s["disarms"])
    assert not any(text == "armed" for _, text in sitl.stack.report().events)


@pytest.mark.slow
def test_no_failsafe_false_alarm_over_30_seeds_of_the_demo(tmp_path):
    # Issue 13, item 2: the shipped configuration, no fault, no wind: no failsafe, no pre-arm refusal and no crash in
    # any of seeds 1-30 (measured: 0 of 30; estimator RMS error 0.019-0.025 deg roll, 0.025-0.029 deg pitch).
    bad = []
    for seed in range(1, 31):
        _, s = fly(mission="demo", seed=seed)
        if s["failsafes"] or s["prearm_refusals"] or s["crashed"] or not s["ok"]:
            bad.append((seed, s["failsafes"], s["prearm_refusals"], s["crashed"]))
    assert bad == []
