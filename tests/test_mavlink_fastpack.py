"""The fast MAVLink 2 framing (`flightstack.mavlink.fastpack`) sends exactly pymavlink's bytes: for every message
of the dialect (zero fields, so the trailing-zero stripping reaches its one-byte floor, and non-zero ones), for the
streams a real lockstep SITL flight sends, with the sequence number wrapping; a signed link keeps pymavlink's own
path (and so its signature)."""

from __future__ import annotations

import socket
import tempfile
from pathlib import Path

import pytest

from flightstack.config import load_layered
from flightstack.mavlink import fastpack
from flightstack.mavlink import mavlink as M
from flightstack.setpoints.missions import builtin_mission

QUAD = str(Path(__file__).resolve().parents[1] / "config" / "quad.yaml")


class Wire:
    """A MAVLink object's file: keeps every frame written."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


def _pair(system: int = 7, component: int = 1) -> tuple[M.MAVLink, M.MAVLink]:
    return (M.MAVLink(Wire(), srcSystem=system, srcComponent=component),
            M.MAVLink(Wire(), srcSystem=system, srcComponent=component))


def _value(ftype: str, n: int, k: int) -> object:
    """A field value of a MAVLink type (k varies it; 0 gives zeros), an array of n when n > 0."""
    if ftype == "char":
        return b"" if k == 0 else b"AB"[: min(2, n or 1)]
    base = 0 if k == 0 else (1.5 * k if ftype in ("float", "double") else k % 100 + 1)
    return [base] * n if n else base


def _message(cls: type, k: int):
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return cls(*(_value(types[f], lengths[f], k) for f in cls.fieldnames))


@pytest.mark.parametrize("k", [0, 3])
def test_every_dialect_message_frames_as_pymavlink_does(k: int) -> None:
    ref, fast = _pair()
    framer = fastpack.Framer()
    classes = sorted((c for c in set(M.mavlink_map.values()) if c.__module__ == M.__name__), key=lambda c: c.id)
    assert len(classes) > 200
    for cls in classes * 2:  # twice: the sequence number wraps past 255
        msg = _message(cls, k)
        ref.send(msg)
        want = ref.file.frames[-1]
        framer.send(fast, _message(cls, k))
        assert fast.file.frames[-1] == want, cls.__name__
        assert bytes(msg.get_msgbuf()) == want and msg.get_payload() == want[10:-2]
    # the sequence numbers wrapped alike, and the counters advanced alike
    assert fast.seq == 2 * len(classes) % 256 and (fast.seq, fast.total_packets_sent, fast.total_bytes_sent) == (
        ref.seq, ref.total_packets_sent, ref.total_bytes_sent)


def test_the_streams_of_a_real_flight_are_byte_identical_to_pymavlink() -> None:
    # GIVEN the endpoint of a lockstep SITL flight: every stream's builder, fed by a flying vehicle
    from sim.sitl import Sitl

    cfg = load_layered([QUAD])
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sitl = Sitl(cfg, builtin_mission("demo"), lockstep=True, mocap_port=0)
    endpoint = sitl.attach_mavlink([f"udpout:127.0.0.1:{sink.getsockname()[1]}"], overlay_path=None)
    sink.setblocking(False)
    datagrams: list[bytes] = []

    def drain(task: object) -> None:  # the ground station reads as it goes (its socket buffer is small)
        while True:
            try:
                datagrams.append(sink.recv(4096))
            except BlockingIOError:
                return

    sitl.hooks.append(drain)
    try:
        sitl.run(duration_s=4.0)
        for relay in sitl.world.link_relays:  # what the last tick sent
            relay.service()
        drain(None)
        builder = endpoint._telemetry._builder
        now = sitl.world.t_ns * 1e-9
        ref, fast = _pair(1, 1)
        framer = fastpack.Framer()
        sent = 0
        for _ in range(2):
            for mid, build in builder.streams.items():
                out = build(now)
                for msg in out if isinstance(out, list) else [out] if out is not None else []:
                    ref.send(msg)
                    framer.send(fast, msg)
                    sent += 1
            for msg in (builder.heartbeat(now), ref.statustext_encode(6, b"takeoff", 0, 0)):
                ref.send(msg)
                framer.send(fast, msg)
                sent += 1
        # THEN every frame is pymavlink's, byte for byte
        assert sent > 30 and fast.file.frames == ref.file.frames
        # AND what the vehicle put on the wire during the flight parses back cleanly (a real socket)
        parser = M.MAVLink(None)
        got, multi = 0, 0
        for data in datagrams:
            msgs = parser.parse_buffer(data) or []
            multi += len(msgs) > 1  # a tick's telemetry shares a datagram
            for msg in msgs:
                assert msg.get_type() != "BAD_DATA"
                got += 1
        assert got > 20 and multi > 0
        # AND nothing was lost on the way: every message the endpoint counted as sent arrived
        assert got == endpoint._links.counters.sent
    finally:
        sitl.close_mavlink()
        sink.close()


def test_a_batch_is_pymavlinks_frames_back_to_back_in_one_write() -> None:
    ref, fast = _pair()
    ref.seq = fast.seq = 254  # the batch's sequence numbers wrap
    msgs = [ref.attitude_encode(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0), ref.vfr_hud_encode(1.0, 1.0, 90, 40, 489.0, 0.1),
            ref.debug_vect_encode(b"ATT_S", 12345, 0.1, 0.0, -0.2)]
    for msg in msgs:
        ref.send(msg)
    fastpack.Framer().send_many(fast, msgs)
    assert fast.file.frames == [b"".join(ref.file.frames)]  # one write
    assert (fast.seq, fast.total_packets_sent, fast.total_bytes_sent) == (
        ref.seq, ref.total_packets_sent, ref.total_bytes_sent) and fast.seq == 1
    parsed = M.MAVLink(None).parse_buffer(fast.file.frames[0])
    assert [m.get_type() for m in parsed] == ["ATTITUDE", "VFR_HUD", "DEBUG_VECT"]
    assert [m.get_seq() for m in parsed] == [254, 255, 0]


def test_a_hand_written_message_class_keeps_its_own_pack() -> None:
    from flightstack.mavlink.ftp import ComponentMetadataMessage

    ref, fast = _pair()
    ref.send(ComponentMetadataMessage(1000, 0xABCD, "mftp://@MAVLink/general.json"))
    fastpack.Framer().send(fast, ComponentMetadataMessage(1000, 0xABCD, "mftp://@MAVLink/general.json"))
    assert fast.file.frames == ref.file.frames and b"general.json" in fast.file.frames[0]


def test_a_signed_link_keeps_pymavlinks_path() -> None:
    ref, fast = _pair()
    for mav in (ref, fast):
        mav.signing.secret_key = bytes(range(32))
        mav.signing.link_id = 0
        mav.signing.timestamp = 1000
        mav.signing.sign_outgoing = True
    assert not fastpack.fast_path_applies(fast)
    msg = ref.attitude_encode(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    ref.send(msg)
    fastpack.Framer().send(fast, ref.attitude_encode(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    frame = ref.file.frames[0]
    assert fast.file.frames == ref.file.frames
    assert frame[2] & M.MAVLINK_IFLAG_SIGNED and len(frame) == 10 + frame[1] + 2 + 13  # the 13-byte signature
