"""MAVLink 2 signing: the key file, keygen, the vehicle's endpoint with a key (real-time SITL over loopback UDP,
a pymavlink client with and without the key), and the mocap receiver with a key.

The signing rules come from the MAVLink signing spec (mavlink-devguide message_signing.md): SHA-256 over key +
frame, 6-byte signature, 48-bit timestamp in 10 µs units since 2015 that must increase per stream (link id,
system, component); a new stream may be at most one minute behind. Every wait has a deadline; no sleeps.
"""

from __future__ import annotations

import os
import selectors
import shutil
import socket
import stat
import time
from pathlib import Path

import pytest

import flightstack.mavlink  # noqa: F401  (sets MAVLINK20 before pymavlink.mavutil is used)
from flightstack.io import mocap_format as mf
from flightstack.tools.cli import main as cli_main
from flightstack.config import load_config
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.signing import (
    KeyFileError,
    generate_key,
    is_signed_frame,
    key_path_for,
    load_key,
    setup_signing,
    wall_timestamp,
)
from sim.sitl_mavlink import GcsClient, SitlMavlink, wait_ready
from flightstack.io.mocap import MocapReceiver

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
POLL_TIMEOUT_S = 3.0


# -------------------------------------------------------------------------------------------- key file


def test_generate_then_load_roundtrips_with_mode_0600_and_refuses_to_overwrite(tmp_path):
    """GIVEN a fresh path WHEN generate_key THEN the file is 0600, holds 64 hex chars and load_key returns the
    same 32 bytes; WHEN generate_key again THEN it refuses and the key is unchanged."""
    p = tmp_path / "k.key"
    key = generate_key(p)
    assert len(key) == 32
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    assert p.read_text().strip() == key.hex() and len(key.hex()) == 64
    assert load_key(p) == key
    with pytest.raises(KeyFileError, match="exists"):
        generate_key(p)
    assert load_key(p) == key
    assert generate_key(tmp_path / "k2.key") != key  # os.urandom, not a constant


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o620, 0o602, 0o644])
def test_load_key_refuses_a_file_group_or_others_can_access(tmp_path, mode):
    """GIVEN a valid key file readable or writable by group/others THEN load_key fails, naming the file and
    the fix (chmod 600); after chmod 600 it loads."""
    p = tmp_path / "k.key"
    p.write_text(KEY.hex() + "\n")
    os.chmod(p, mode)
    with pytest.raises(KeyFileError) as err:
        load_key(p)
    assert str(p) in str(err.value) and "chmod 600" in str(err.value)
    os.chmod(p, 0o600)
    assert load_key(p) == KEY


@pytest.mark.parametrize("text", ["", "00" * 31, "00" * 33, "zz" * 32, "passphrase"])
def test_load_key_refuses_anything_but_64_hex_chars(tmp_path, text):
    p = tmp_path / "k.key"
    p.write_text(text)
    os.chmod(p, 0o600)
    with pytest.raises(KeyFileError, match=str(p)):
        load_key(p)


def test_load_key_missing_file_names_it(tmp_path):
    with pytest.raises(KeyFileError, match="nope.key"):
        load_key(tmp_path / "nope.key")


def test_cli_keygen_writes_a_key_prints_the_hex_and_refuses_to_overwrite(tmp_path, capsys):
    """`flightstack keygen FILE`: exit 0, the printed text has the hex key and says it is the key itself
    (not a MAVProxy passphrase); a second run exits 1 and leaves the file alone."""
    p = tmp_path / "vehicle.key"
    assert cli_main(["keygen", str(p)]) == 0
    out = capsys.readouterr().out
    key = load_key(p)
    assert key.hex() in out and "32-byte" in out and "passphrase" in out
    assert cli_main(["keygen", str(p)]) == 1
    assert "exists" in capsys.readouterr().err
    assert load_key(p) == key


def test_config_key_path_resolves_against_the_first_config_file(tmp_path):
    """mavlink.signing_key_file: '' = off (None); a relative name is next to the first --config file."""
    base = tmp_path / "quad.yaml"
    shutil.copy(QUAD, base)
    assert key_path_for(load_config(base)) is None
    over = tmp_path / "sign.yaml"
    over.write_text("mavlink:\n  signing_key_file: vehicle.key\n")
    assert key_path_for(load_config([base, over])) == tmp_path / "vehicle.key"


# ----------------------------------------------------------------------------------- frame-level checks


def _signed_mav(key: bytes, link_id: int, sysid: int = 255, compid: int = 190, ts: int | None = None):
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    setup_signing(mav, key, link_id=link_id, initial_timestamp=ts)
    return mav


def _decoder(key: bytes):
    mav = M.MAVLink(None)
    mav.robust_parsing = True
    setup_signing(mav, key, sign_outgoing=False)
    return mav


def test_decoder_accepts_signed_rejects_unsigned_wrong_key_replay_and_old_stream():
    """The receive rules on a bare MAVLink object (spec: message_signing.md, timestamps and new streams)."""
    dec = _decoder(KEY)
    tx = _signed_mav(KEY, link_id=3)
    first = tx.heartbeat_encode(6, 8, 0, 0, 0).pack(tx)
    assert is_signed_frame(first)
    assert dec.parse_char(first).get_type() == "HEARTBEAT"
    assert dec.parse_char(bytes(first)).get_type() == "BAD_DATA"  # the same bytes again: replay
    assert dec.parse_char(tx.heartbeat_encode(6, 8, 0, 0, 0).pack(tx)).get_type() == "HEARTBEAT"  # newer ts
    plain = M.MAVLink(None, srcSystem=255, srcComponent=190)
    assert dec.parse_char(plain.heartbeat_encode(6, 8, 0, 0, 0).pack(plain)).get_type() == "BAD_DATA"
    radio = plain.radio_status_encode(200, 190, 100, 50, 40, 0, 0).pack(plain)
    assert dec.parse_char(radio).get_type() == "RADIO_STATUS"  # the one message allowed unsigned
    wrong = _signed_mav(OTHER_KEY, link_id=4)
    assert dec.parse_char(wrong.heartbeat_encode(6, 8, 0, 0, 0).pack(wrong)).get_type() == "BAD_DATA"
    # a new stream whose clock is 2 minutes behind ours (a recording) is refused; 30 s behind is accepted
    old = _signed_mav(KEY, link_id=5, ts=wall_timestamp() - 120 * 100_000)
    assert dec.parse_char(old.heartbeat_encode(6, 8, 0, 0, 0).pack(old)).get_type() == "BAD_DATA"
    recent = _signed_mav(KEY, link_id=6, ts=wall_timestamp() - 30 * 100_000)
    assert dec.parse_char(recent.heartbeat_encode(6, 8, 0, 0, 0).pack(recent)).get_type() == "HEARTBEAT"


def test_forged_future_timestamp_does_not_lock_out_the_real_stream():
    """GIVEN a forger (wrong key) who sends on the genuine stream's (link, sys, comp) with a timestamp a day
    ahead THEN the genuine sender's next frame is still accepted (stock pymavlink records the timestamp before
    checking the hash, which would make every genuine frame look like a replay)."""
    dec = _decoder(KEY)
    good = _signed_mav(KEY, link_id=7)
    assert dec.parse_char(good.heartbeat_encode(6, 8, 0, 0, 0).pack(good)).get_type() == "HEARTBEAT"
    forger = _signed_mav(OTHER_KEY, link_id=7, ts=good.signing.timestamp + 86400 * 100_000)
    assert dec.parse_char(forger.heartbeat_encode(6, 8, 0, 0, 0).pack(forger)).get_type() == "BAD_DATA"
    assert dec.parse_char(good.heartbeat_encode(6, 8, 0, 0, 0).pack(good)).get_type() == "HEARTBEAT"


# ---------------------------------------------------------------------------------- endpoint (SITL)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """A real-time SITL whose config names a key file (the from_config wiring, no signing_key argument), and a
    pymavlink GCS that signs with the key and accepts only signed frames from the vehicle."""
    d = tmp_path_factory.mktemp("signing")
    base = d / "quad.yaml"
    shutil.copy(QUAD, base)
    generate_key(d / "vehicle.key")
    over = d / "sign.yaml"
    over.write_text("mavlink:\n  signing_key_file: vehicle.key\n")
    cfg = load_config([base, over])
    key = load_key(d / "vehicle.key")
    gcs = GcsClient()
    gcs.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None, link_id=1)
    sitl = SitlMavlink(cfg, [f"udpout:127.0.0.1:{gcs.port}"], overlay_path=None, param_worker="thread")
    sitl.start()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    try:
        gcs.wait_type("HEARTBEAT", timeout_s=15.0)
        vehicle = ("127.0.0.1", sitl.endpoint.links[0].conn.port.getsockname()[1])
        yield type("Rig", (), {"sitl": sitl, "gcs": gcs, "key": key, "tx": tx, "vehicle": vehicle})
    finally:
        tx.close()
        sitl.stop()
        gcs.close()


def _until(rig, cond, what: str, timeout_s: float = POLL_TIMEOUT_S):
    """Keep receiving (the GCS records everything) until cond() holds."""
    rig.gcs.wait(lambda m: cond(), timeout_s, what)


def _param(rig, name: str) -> float:
    rig.gcs.mav.param_request_read_send(1, 1, name.encode(), -1)
    return rig.gcs.wait_type("PARAM_VALUE", lambda m: m.param_id == name).param_value


def test_vehicle_signs_everything_it_sends(rig):
    """GIVEN the GCS rejects unsigned frames THEN it still hears HEARTBEAT and SYS_STATUS, each frame carrying
    the signed flag, and the GCS counted no bad signature."""
    hb = rig.gcs.wait_type("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    assert is_signed_frame(hb.get_msgbuf())
    assert is_signed_frame(rig.gcs.wait_type("SYS_STATUS").get_msgbuf())
    assert rig.gcs.mav.signing.goodsig_count > 0 and rig.gcs.mav.signing.badsig_count == 0


def test_signed_param_set_and_arm_work(rig):
    """A signed PARAM_SET is applied (echo with the new value); a signed ARM is accepted, DISARM too."""
    assert rig.gcs.param_set("ATT_R_KP1", 6.25).param_value == pytest.approx(6.25)
    wait_ready(rig.gcs, timeout_s=15.0)
    assert rig.gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert rig.sitl.stack.armed
    assert rig.gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
    assert not rig.sitl.stack.armed


@pytest.mark.parametrize("kind", ["unsigned", "wrong_key"])
def test_unsigned_or_wrongly_signed_writes_are_ignored_and_counted(rig, kind):
    """GIVEN frames from sysid 255 (an allowed GCS id) without the key: ARM, PARAM_SET, an offboard setpoint,
    a mission count, a heartbeat THEN each is counted (`unsigned` or `bad_signature`), none is answered: the
    vehicle stays disarmed and the parameter keeps its value."""
    before = _param(rig, "ATT_R_KP2")
    if kind == "unsigned":
        mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    else:
        mav = _signed_mav(OTHER_KEY, link_id=1)  # even the genuine GCS's stream id
    frames = [
        mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0).pack(mav),
        mav.param_set_encode(1, 1, b"ATT_R_KP2", before + 1.0, M.MAV_PARAM_TYPE_REAL32).pack(mav),
        mav.set_position_target_local_ned_encode(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0xFF8, 0, 0, -5, 0, 0, 0, 0, 0, 0,
                                                 0, 0).pack(mav),
        mav.mission_count_encode(1, 1, 3, 0).pack(mav),
        mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav),
    ]
    c = rig.sitl.endpoint.counters
    n0 = c.unsigned if kind == "unsigned" else c.bad_signature
    handled0 = c.commands + c.param_sets
    for f in frames:
        assert is_signed_frame(f) == (kind == "wrong_key")
        rig.tx.sendto(f, rig.vehicle)
    counter = (lambda: c.unsigned) if kind == "unsigned" else (lambda: c.bad_signature)
    _until(rig, lambda: counter() >= n0 + len(frames), f"{kind} frames counted")
    assert counter() == n0 + len(frames)
    assert c.commands + c.param_sets == handled0
    assert _param(rig, "ATT_R_KP2") == pytest.approx(before)  # a signed read still works, value unchanged
    assert not rig.sitl.stack.armed
    assert "MISSION_REQUEST_INT" not in rig.gcs.count and "MISSION_REQUEST" not in rig.gcs.count


def test_unsigned_radio_status_is_accepted(rig):
    """RADIO_STATUS (injected by a SiK radio, which cannot sign) is decoded, not counted as unsigned."""
    c = rig.sitl.endpoint.counters
    mav = M.MAVLink(None, srcSystem=51, srcComponent=68)
    n_unsigned, n_ignored = c.unsigned, c.ignored
    rig.tx.sendto(mav.radio_status_encode(200, 190, 100, 50, 40, 0, 0).pack(mav), rig.vehicle)
    _until(rig, lambda: c.ignored > n_ignored, "RADIO_STATUS decoded")
    assert c.unsigned == n_unsigned


def test_replayed_signed_param_set_is_rejected(rig):
    """GIVEN a validly signed PARAM_SET(A) captured on the wire and applied, then a signed PARAM_SET(B)
    WHEN the exact bytes of the first are sent again THEN the vehicle rejects them (timestamp not newer,
    `bad_signature`) and the value stays B."""
    g = rig.gcs
    mav = _signed_mav(rig.key, link_id=9)  # the attacker needs a frame the real GCS signed: make one
    captured = mav.param_set_encode(1, 1, b"ATT_P_KP1", 5.5, M.MAV_PARAM_TYPE_REAL32).pack(mav)
    rig.tx.sendto(captured, rig.vehicle)
    g.wait_type("PARAM_VALUE", lambda m: m.param_id == "ATT_P_KP1" and abs(m.param_value - 5.5) < 1e-6)
    assert g.param_set("ATT_P_KP1", 7.0).param_value == pytest.approx(7.0)
    c = rig.sitl.endpoint.counters
    n0, r0, sets0 = c.bad_signature, c.replayed, c.param_sets
    rig.tx.sendto(captured, rig.vehicle)
    _until(rig, lambda: c.bad_signature > n0, "replay counted")
    assert c.param_sets == sets0 and c.replayed == r0 + 1  # the right key: counted as a replay
    assert _param(rig, "ATT_P_KP1") == pytest.approx(7.0)


# ------------------------------------------------------------------------------------------------ mocap


def _drain_until(rx: MocapReceiver, sock: socket.socket, datagrams) -> None:
    target = ("127.0.0.1", rx.port)
    expected = rx.counters.datagrams_read + len(datagrams)
    for d in datagrams:
        sock.sendto(d, target)
    with selectors.DefaultSelector() as sel:
        sel.register(rx.fileno(), selectors.EVENT_READ)
        deadline = time.monotonic() + POLL_TIMEOUT_S
        while rx.counters.datagrams_read < expected:
            assert time.monotonic() < deadline, "datagrams were not delivered on loopback"
            if sel.select(timeout=0.05):
                rx.drain(10.0)


def test_mocap_with_a_key_accepts_signed_poses_and_drops_forged_ones():
    """GIVEN a receiver with the key THEN a signed pose is accepted; an unsigned pose (a forger on the Wi-Fi)
    is dropped as `unsigned`, a pose signed with another key and a replay of the signed one as
    `bad_signature`; the accepted pose is the signed one."""
    rx = MocapReceiver(0, signing_key=KEY)
    rx.open()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        good = mf.make_mav(1)
        setup_signing(good, KEY, sign_outgoing=True, allow_unsigned=False)
        signed = mf.encode_att_pos_mocap(good, 1_000_000, (1.0, 2.0, -3.0), (1.0, 0.0, 0.0, 0.0))
        _drain_until(rx, s, [signed])
        assert rx.counters.accepted == 1 and rx.latest.position_m == pytest.approx((1.0, -2.0, 3.0))
        forged = mf.encode_att_pos_mocap(mf.make_mav(1), 2_000_000, (9.0, 9.0, -9.0), (1.0, 0.0, 0.0, 0.0))
        bad = mf.make_mav(1)
        setup_signing(bad, OTHER_KEY)
        wrong = mf.encode_att_pos_mocap(bad, 3_000_000, (9.0, 9.0, -9.0), (1.0, 0.0, 0.0, 0.0))
        _drain_until(rx, s, [forged, wrong, signed])
        assert (rx.counters.unsigned, rx.counters.bad_signature, rx.counters.accepted) == (1, 2, 1)
        assert rx.latest.position_m == pytest.approx((1.0, -2.0, 3.0))
    finally:
        s.close()
        rx.close()


def test_mocap_emitter_with_the_key_is_accepted_without_it_refused():
    """The SITL emitter signs when given the key: a keyed receiver accepts its stream; an unkeyed emitter's
    stream is dropped as unsigned (so SITL with signing must give both the key)."""
    import numpy as np

    from sim.world.mocap_emitter import MocapEmitter

    def truth():
        return (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)

    for emitter_key, want_accepted in ((KEY, True), (None, False)):
        rx = MocapReceiver(0, signing_key=KEY)
        rx.open()
        em = MocapEmitter(("127.0.0.1", rx.port), np.random.default_rng(0), signing_key=emitter_key)
        em.open()
        try:
            with selectors.DefaultSelector() as sel:
                sel.register(rx.fileno(), selectors.EVENT_READ)
                while (t := em.next_event_s()) <= 0.1:
                    em.on_time(t, truth)
                    deadline = time.monotonic() + POLL_TIMEOUT_S
                    while rx.counters.datagrams_read < em.datagrams_sent:
                        assert time.monotonic() < deadline
                        if sel.select(timeout=0.05):
                            rx.drain(t)
            n = em.datagrams_sent
            assert n >= 10
            if want_accepted:
                assert rx.counters.accepted == n and rx.counters.unsigned == 0
            else:
                assert rx.counters.accepted == 0 and rx.counters.unsigned == n
        finally:
            em.close()
            rx.close()
