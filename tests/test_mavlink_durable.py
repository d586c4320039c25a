"""MAVLink durability: what the vehicle confirmed survives a SIGKILL, signed frames cannot be replayed across a
restart, and a flood from a system id that may not command does not cost the real ground station its link.

Every vehicle here is real: `flightstack sitl --mission gcs` in a child process (killed with SIGKILL, like
systemd's final kill of the whole control group), or the endpoint on a real-time SITL in a thread, with a pymavlink
ground station over loopback UDP on ephemeral ports. Every wait has a deadline.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

import flightstack.mavlink  # noqa: F401  (sets MAVLINK20 before pymavlink.mavutil is used)
from flightstack.config import ConfigError, load_config
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.params import load_config_with_overlay, overlay_path_for
from flightstack.mavlink.signing import (
    SAVE_PERIOD_S,
    STATE_FILE_NAME,
    SigningState,
    boot_timestamp,
    generate_key,
    read_state,
    save_state,
    setup_signing,
    to_timestamp,
)
from sim.sitl_mavlink import GcsClient, SitlMavlink

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"


# ------------------------------------------------------------------------- PARAM_VALUE only once on disk


def _vehicle_process(d: Path, gcs_port: int) -> subprocess.Popen:
    """`flightstack sitl --mission gcs` with its overlay in `d` (params_overlay is relative to the first config
    file), in its own session so that the whole group (the parameter worker too) can be killed at once."""
    fast = d / "fast.yaml"
    fast.write_text("imu:\n  calibration_samples: 20\n")  # the start-up gyro calibration is not under test here
    cmd = [sys.executable, "-m", "flightstack.tools.cli", "sitl", "--mission", "gcs", "--config", str(d / "quad.yaml"),
           "--config", str(fast), "--mavlink", f"udpout:127.0.0.1:{gcs_port}", "--mocap-port", "0", "--quiet"]
    return subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT)] + sys.path)})


def _kill_during_a_set_loop(d: Path, rng: random.Random) -> tuple[float, float | None]:
    """Stream PARAM_SETs of ATT_R_KP1 = 6.001, 6.002, ... every few ms without waiting (a client's set loop),
    collect the PARAM_VALUEs, and SIGKILL the vehicle's process group right after a PARAM_VALUE arrives, at a
    random moment. Returns (the highest value the vehicle confirmed, the value in the overlay on disk after)."""
    shutil.copy(QUAD, d / "quad.yaml")
    gcs = GcsClient()
    proc = _vehicle_process(d, gcs.port)
    sent: set[float] = set()
    confirmed = None
    try:
        gcs.wait_type("HEARTBEAT", timeout_s=30.0)
        assert gcs.param_set("ATT_R_KP1", 6.0).param_value == 6.0  # the pipeline is up
        t_kill = time.monotonic() + rng.uniform(0.2, 0.5)
        next_send, k = 0.0, 0
        while True:
            now = time.monotonic()
            assert now < t_kill + 5.0, "no PARAM_VALUE after the kill moment"
            if now >= next_send:
                k += 1
                value = round(6.0 + 0.001 * k, 3)
                gcs.mav.param_set_send(1, 1, b"ATT_R_KP1", value, 9)
                sent.add(value)
                next_send = now + 0.003
            m = gcs.conn.recv_match(type="PARAM_VALUE", blocking=False)
            if m is None or m.param_id != "ATT_R_KP1":
                continue
            v = round(m.param_value, 3)
            if v in sent:
                confirmed = v if confirmed is None else max(confirmed, v)
                if now >= t_kill:
                    break  # kill right after a confirmation: the moment a save still in flight would be lost
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10.0)
        proc.stderr.close()
        gcs.close()
    assert confirmed is not None
    overlay = d / "params.yaml"
    on_disk = yaml.safe_load(overlay.read_text())["control"]["attitude"]["ftsmc"]["roll"]["kp1"] if overlay.exists() else None
    return confirmed, on_disk


def _check_kills(tmp_path: Path, runs: int, seed: int) -> None:
    rng = random.Random(seed)
    for i in range(runs):
        d = tmp_path / f"run{i}"
        d.mkdir()
        confirmed, on_disk = _kill_during_a_set_loop(d, rng)
        # on disk: the last confirmed value, or the one set after it (its save may have finished before the kill)
        assert on_disk is not None and on_disk >= confirmed, f"run {i}: confirmed {confirmed}, on disk {on_disk}"


def test_every_confirmed_parameter_is_on_disk_after_sigkill(tmp_path):
    """GIVEN a ground station streaming sets of a gain WHEN the vehicle's process group is SIGKILLed right after
    a PARAM_VALUE, at a random moment THEN the overlay on disk holds the highest confirmed value or a later one,
    in every run (before the fix the confirmation went out before the save, and such kills lost it)."""
    _check_kills(tmp_path, runs=2, seed=11)


@pytest.mark.slow
def test_every_confirmed_parameter_is_on_disk_after_sigkill_many_runs(tmp_path):
    _check_kills(tmp_path, runs=30, seed=12)


# ----------------------------------------------------------------------- signing across a restart


class FakeWallClock:
    """The wall clock the vehicle's signing reads (s since the Unix epoch); the test moves it."""

    def __init__(self) -> None:
        self.t = time.time()

    def __call__(self) -> float:
        return self.t


def _signed_gcs(key: bytes, clock: FakeWallClock) -> GcsClient:
    gcs = GcsClient()
    gcs.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None,
                           initial_timestamp=to_timestamp(clock()))
    return gcs


def _signed_vehicle(d: Path, gcs: GcsClient, clock: FakeWallClock) -> SitlMavlink:
    cfg = load_config_with_overlay([d / "quad.yaml", d / "signed.yaml"])  # what a restart loads
    sitl = SitlMavlink(cfg, [f"udpout:127.0.0.1:{gcs.port}"], overlay_path=overlay_path_for(cfg),
                       param_worker="thread", signing_clock=clock)
    sitl.start()
    gcs.wait_type("HEARTBEAT", timeout_s=30.0)  # signed by the vehicle and accepted by the ground station
    return sitl


@pytest.mark.parametrize("stop", ["clean", "crash"])
def test_a_signed_param_set_captured_before_a_restart_is_refused_after_it(tmp_path, stop):
    """The attack: a signed PARAM_SET (ATT_R_KP1 = 7.0) captured while the vehicle ran, replayed ~5 s after a fresh
    start, was accepted (a new stream at most a minute old) and persisted. GIVEN a pymavlink ground station that
    signs, the frame captured from it and applied, then a later set to 6.5 WHEN the vehicle restarts on the same
    state file (after a clean stop, or from the checkpoint a crash leaves) and the frame is replayed 5 s later (of
    the injected clock) THEN it is refused and counted as a replay, the value and the overlay stay 6.5, and a
    genuine ground station started after the restart sets parameters normally."""
    shutil.copy(QUAD, tmp_path / "quad.yaml")
    key = generate_key(tmp_path / "vehicle.key")
    (tmp_path / "signed.yaml").write_text("imu:\n  calibration_samples: 20\n"
                                          "mavlink:\n  signing_key_file: vehicle.key\n")
    state = tmp_path / STATE_FILE_NAME
    clock = FakeWallClock()
    gcs = _signed_gcs(key, clock)
    sitl = _signed_vehicle(tmp_path, gcs, clock)
    try:
        captured = gcs.mav.param_set_encode(1, 1, b"ATT_R_KP1", 7.0, 9).pack(gcs.mav)  # what went over the air
        gcs.conn.write(captured)
        gcs.wait_type("PARAM_VALUE", lambda m: m.param_id == "ATT_R_KP1" and m.param_value == 7.0)
        clock.t += 1.0
        assert gcs.param_set("ATT_R_KP1", 6.5).param_value == 6.5
        left_by_a_crash = state.read_bytes()  # the checkpoint on disk while running (clean: false)
    finally:
        sitl.stop()
        gcs.close()
    assert json.loads(state.read_text())["clean"] is True  # close() saved the exact final timestamp
    if stop == "crash":
        state.write_bytes(left_by_a_crash)  # SIGKILL: close() never ran, the running checkpoint is what is left
    overlay = tmp_path / "params.yaml"
    assert yaml.safe_load(overlay.read_text())["control"]["attitude"]["ftsmc"]["roll"]["kp1"] == 6.5

    clock.t += 4.0  # the replay comes 5 s after the capture
    gcs2 = _signed_gcs(key, clock)  # a genuine ground station started after the restart
    sitl2 = _signed_vehicle(tmp_path, gcs2, clock)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        c = sitl2.endpoint.counters
        vehicle = ("127.0.0.1", sitl2.endpoint.links[0].conn.port.getsockname()[1])
        attacker.sendto(captured, vehicle)
        gcs2.wait(lambda m: c.replayed >= 1, 5.0, "the replay counted")
        assert (c.replayed, c.bad_signature, c.param_sets) == (1, 1, 0)
        assert sitl2.stack.control.attitude_ctrl.axes[0].gains.kp1 == 6.5
        assert yaml.safe_load(overlay.read_text())["control"]["attitude"]["ftsmc"]["roll"]["kp1"] == 6.5
        assert gcs2.param_set("ATT_R_KP1", 6.25).param_value == 6.25  # the genuine station still works
        assert sitl2.stack.control.attitude_ctrl.axes[0].gains.kp1 == 6.25 and c.replayed == 1
    finally:
        attacker.close()
        sitl2.stop()
        gcs2.close()


def test_boot_timestamp_arithmetic_and_a_bad_state_file():
    """Boot at max(clock, stored + 60 s + 10 us) after a clean stop, max(clock, stored + save period + 60 s + 10 us)
    after a crash; the clock wins when it is ahead; an unusable state file is a configuration error naming it."""
    s, w, p = 10**12, 60 * 100_000, int(SAVE_PERIOD_S * 100_000)
    assert boot_timestamp(None, s) == s
    assert boot_timestamp((s, True), s) == s + w + 1
    assert boot_timestamp((s, False), s) == s + p + w + 1
    assert boot_timestamp((s, False), s + 10**9) == s + 10**9


def test_a_corrupt_signing_state_file_is_refused_by_name(tmp_path):
    bad = tmp_path / STATE_FILE_NAME
    for text in ("", "{}", '{"timestamp": -1, "clean": true}', '{"timestamp": 5, "clean": "yes"}', "[1]"):
        bad.write_text(text)
        with pytest.raises(ConfigError) as err:
            read_state(bad)
        assert len(err.value.problems) == 1 and err.value.problems[0].startswith(f"{bad}: timestamp: expected")
    assert read_state(tmp_path / "none.json") is None
    bad.write_text("[" * 1500 + "]" * 1500)  # nested past the decoder's recursion: was a RecursionError traceback
    with pytest.raises(ConfigError, match="timestamp: expected"):
        read_state(bad)
    bad.unlink()
    os.mkfifo(bad)  # reading it blocked the vehicle's start for ever
    with pytest.raises(ConfigError, match="it is a FIFO"):
        read_state(bad)


def test_checkpoints_follow_the_timestamp_and_links_share_one_stream_table(tmp_path):
    """GIVEN a signing state on a file WHEN the wall clock advances THEN a checkpoint falls due every half save
    period (and not before); a frame accepted on one link is refused as a replay on another (one stream table)."""
    clock = FakeWallClock()
    st = SigningState(bytes(range(32)), tmp_path / STATE_FILE_NAME, clock=clock)
    boot = st.open()
    assert read_state(tmp_path / STATE_FILE_NAME) == (boot, False)  # on disk before any frame
    a, b = M.MAVLink(None), M.MAVLink(None)
    a.robust_parsing = b.robust_parsing = True  # a refused frame is BAD_DATA, as on the endpoint's links
    st.attach(a, 0)
    st.attach(b, 1)
    assert st.due(0.0) is None
    clock.t += SAVE_PERIOD_S / 2 + 0.5
    ts = st.due(1.0)
    assert ts is not None and ts >= to_timestamp(clock())
    save_state(st.path, ts, False)
    st.saved(ts)
    clock.t += 1.0
    assert st.due(2.0) is None
    tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
    setup_signing(tx, bytes(range(32)), link_id=3, initial_timestamp=st.current())
    frame = tx.heartbeat_encode(6, 8, 0, 0, 0).pack(tx)
    assert a.parse_char(frame).get_type() == "HEARTBEAT"
    assert b.parse_char(bytes(frame)).get_type() == "BAD_DATA" and b.signing.replay


# ------------------------------------------------------------------ a flood from a stranger's system id

_FLOOD = r"""
import os, socket, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as m2
host, port, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
mav = m2.MAVLink(None, 66, 1)  # valid frames from a system id that may not command
frames = [mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav),
          mav.command_long_encode(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0).pack(mav),
          mav.param_set_encode(1, 1, b"ATT_R_KP1", 1000.0, 9).pack(mav),
          mav.param_request_read_encode(1, 1, b"ATT_R_KP1", -1).pack(mav)]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setblocking(False)
n, refused, t_end = 0, 0, time.monotonic() + seconds
while time.monotonic() < t_end:
    for f in frames:
        try:
            s.sendto(f, (host, port))
            n += 1
        except BlockingIOError:
            refused += 1
print(n, refused)
"""


def test_a_flood_from_a_stranger_costs_the_ground_station_nothing(tmp_path):
    """The attack: 20 kHz of valid frames from system id 66 dropped 44 % of all datagrams unread, the real ground
    station's heartbeats with them, and in 2 of 4 runs the vehicle declared the link lost. GIVEN a vehicle with an
    allowed ground station (255) that sends HEARTBEAT at 1 Hz and a PARAM_REQUEST_READ at 10 Hz WHEN another
    process floods valid frames from system id 66 (heartbeats, force-disarm, PARAM_SET, reads) as fast as it can
    for 2 s THEN the link is never lost, every request of the ground station is answered, the stranger changes
    nothing, and its frames are dropped by the header pre-filter (counted) without costing the loops their rate."""
    shutil.copy(QUAD, tmp_path / "quad.yaml")
    (tmp_path / "fast.yaml").write_text("imu:\n  calibration_samples: 20\n")
    cfg = load_config([tmp_path / "quad.yaml", tmp_path / "fast.yaml"])
    gcs = GcsClient()
    sitl = SitlMavlink(cfg, [f"udpout:127.0.0.1:{gcs.port}"], param_worker="thread")
    sitl.start()
    flood = None
    try:
        gcs.wait_type("HEARTBEAT", timeout_s=30.0)
        ep = sitl.endpoint
        gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.wait(lambda m: ep._gcs_seen_s > -1e300, 3.0, "the vehicle hears the ground station")
        vehicle = ep.links[0].conn.port.getsockname()
        ticks0 = sitl.stack.loop_tasks[0].stats.ticks
        flood = subprocess.Popen([sys.executable, "-c", _FLOOD, vehicle[0], str(vehicle[1]), "2.0"],
                                 stdout=subprocess.PIPE, text=True, env={**os.environ, "MAVLINK20": "1"})
        t0 = time.monotonic()
        asked, answered = set(), set()
        next_hb, next_req, k = t0, t0, 0
        while time.monotonic() - t0 < 2.0 or flood.poll() is None:
            now = time.monotonic()
            assert now - t0 < 20.0, "the flood did not end"
            if now >= next_hb:
                gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb += 1.0
            if now >= next_req and now - t0 < 2.0:
                index = k % sitl.params.count
                gcs.mav.param_request_read_send(1, 1, b"", index)
                asked.add(index)
                k += 1
                next_req += 0.1
            m = gcs.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.01)
            if m is not None:
                answered.add(m.param_index)
            assert not ep.gcs_lost, "the vehicle lost its ground station"
        wall = time.monotonic() - t0
        rate = (sitl.stack.loop_tasks[0].stats.ticks - ticks0) / wall
        sent, _ = (int(x) for x in flood.communicate(timeout=10)[0].split())
        c = ep.counters
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline:  # the last answers, the kernel's drop count (1 Hz), the release
            if time.monotonic() >= next_hb:
                gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb += 1.0
            assert not ep.gcs_lost, "the vehicle lost its ground station"
            m = gcs.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.05)
            if m is not None:
                answered.add(m.param_index)
            if asked <= answered and c.prefiltered + c.kernel_dropped >= 0.9 * sent and not ep.links[0].kernel_filter:
                break
        print(f"flood: {sent} datagrams ({sent / 2.0:.0f}/s) from sysid 66; kernel_dropped {c.kernel_dropped}, "
              f"prefiltered {c.prefiltered}, denied_sender {c.denied_sender}; GCS requests answered "
              f"{len(asked & answered)}/{len(asked)}; attitude {rate:.0f} ticks/s")
        assert sent > 10_000
        assert asked <= answered and len(asked) >= 15  # every request of the ground station answered
        assert not ep.gcs_lost and not any("GCS heartbeat lost" in text for _, text in sitl.stack.event.items)
        assert c.floods >= 1 and c.prefiltered > 0 and c.denied_sender > 0
        assert c.prefiltered + c.kernel_dropped >= 0.9 * sent  # the drops are counted
        assert not ep.links[0].kernel_filter  # released once the flood is over
        assert not sitl.stack.armed and sitl.stack.control.attitude_ctrl.axes[0].gains.kp1 == 6.0
        assert rate > 0.85 * 200.0
    finally:
        if flood is not None and flood.poll() is None:
            flood.kill()
            flood.wait()
        sitl.stop()
        gcs.close()


def test_the_kernel_filter_passes_allowed_ids_samples_the_rest_and_counts_its_drops():
    """The socket filter on a real UDP socket: MAVLink 2 and MAVLink 1 frames from allowed ids pass, a stranger's
    pass about 1 in 64 (the kernel's random sample), the others are counted in the socket's drop counter; after
    detach everything passes again."""
    from pymavlink.dialects.v10 import common as M1

    from flightstack.mavlink import sockfilter

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        if not sockfilter.attach(rx, sockfilter.sysid_filter({255, 245}, sample_log2=6)):
            pytest.skip("this system has no socket filters (not Linux)")
        v2 = M.MAVLink(None, srcSystem=255, srcComponent=190)
        v1 = M1.MAVLink(None, srcSystem=245, srcComponent=190)
        st = M.MAVLink(None, srcSystem=66, srcComponent=1)
        good = [v2.heartbeat_encode(6, 8, 0, 0, 0).pack(v2), v1.heartbeat_encode(6, 8, 0, 0, 0).pack(v1)]
        assert good[1][0] == 0xFE
        stranger = st.heartbeat_encode(6, 8, 0, 0, 0).pack(st)
        drops0 = sockfilter.kernel_drops(rx)
        for f in good:
            tx.sendto(f, rx.getsockname())
        n = 2000
        for _ in range(n):
            tx.sendto(stranger, rx.getsockname())
        got = []
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            try:
                got.append(rx.recv(300))
            except BlockingIOError:
                if sockfilter.kernel_drops(rx) - drops0 + len(got) >= n + 2:
                    break
                time.sleep(0.01)
        passed = sum(g == stranger for g in got)
        assert all(f in got for f in good)
        assert 0 < passed < 200  # ~31 expected; P(0) ~ 1e-14
        assert sockfilter.kernel_drops(rx) - drops0 == n - passed
        sockfilter.detach(rx)
        tx.sendto(stranger, rx.getsockname())
        deadline = time.monotonic() + 2.0
        while True:
            try:
                assert rx.recv(300) == stranger
                break
            except BlockingIOError:
                assert time.monotonic() < deadline, "nothing passes after detach"
                time.sleep(0.01)
    finally:
        rx.close()
        tx.close()


def test_an_unwritable_signing_state_is_a_start_up_error(tmp_path):
    """GIVEN the state file's folder does not exist (or is not writable) THEN opening the signing state fails with
    one configuration error naming the file, before any frame could be accepted."""
    st = SigningState(bytes(range(32)), tmp_path / "missing" / STATE_FILE_NAME)
    with pytest.raises(ConfigError) as err:
        st.open()
    assert err.value.problems[0].startswith(f"{tmp_path / 'missing' / STATE_FILE_NAME}: cannot write")
