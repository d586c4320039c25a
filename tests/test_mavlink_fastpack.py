"""The fast MAVLink 2 framing (`flightstack.mavlink.fastpack`) sends exactly pymavlink's bytes: for every message
of the dialect (zero fields, so the trailing-zero stripping reaches its one-byte floor, and non-zero ones), packed
from pymavlink's message objects or straight from random field values (`Encoders`), for the streams a real lockstep
SITL flight sends, with the sequence number wrapping; a signed link keeps pymavlink's own path (and so its
signature), and pymavlink's parser (what QGroundControl-style clients run) reads the stream back."""

from __future__ import annotations

import math
import random
import socket
import struct
from pathlib import Path

import pytest

from flightstack.config import load_layered
from flightstack.mavlink import fastpack
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.telemetry import DEFAULT_STREAMS_HZ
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


class Recording:
    """fastpack.Encoders that also keep each call's (name, arguments, Packed)."""

    def __init__(self) -> None:
        self._fast = fastpack.Encoders()
        self.calls: list[tuple[str, tuple, fastpack.Packed]] = []

    def __getattr__(self, name: str):
        enc = getattr(self._fast, name)

        def encode(*args):
            out = enc(*args)
            self.calls.append((name, args, out))
            return out
        return encode


_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
           "int32_t": (-2 ** 31, 2 ** 31 - 1), "uint32_t": (0, 2 ** 32 - 1), "int64_t": (-2 ** 63, 2 ** 63 - 1),
           "uint64_t": (0, 2 ** 64 - 1), "uint8_t_mavlink_version": (0, 255)}


def _random_value(rng: random.Random, ftype: str, n: int) -> object:
    """A random value of a MAVLink type (an array of n when n > 0); zeros often, so trailing zeros get stripped."""
    if ftype == "char":
        return bytes(rng.choice((0, rng.randrange(32, 127))) for _ in range(rng.randrange(0, (n or 1) + 1)))

    def one() -> object:
        if rng.random() < 0.3:
            return 0
        if ftype in ("float", "double"):
            return rng.choice((rng.uniform(-1e4, 1e4), rng.uniform(-1.0, 1.0), math.nan, math.inf, -0.0))
        lo, hi = _RANGES[ftype]
        return rng.randint(lo, hi)
    return [one() for _ in range(n)] if n else one()


def _random_args(rng: random.Random, cls: type) -> list:
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return [_random_value(rng, types[f], lengths[f]) for f in cls.fieldnames]


def _dialect_classes() -> list[type]:
    return sorted((c for c in set(M.mavlink_map.values()) if c.__module__ == M.__name__), key=lambda c: c.id)


@pytest.mark.parametrize("signed", [False, True])
def test_every_dialect_message_packed_from_random_values_is_pymavlinks_frame(signed: bool) -> None:
    # GIVEN pymavlink and the fast path on the same link state (signed: the same key, link id and timestamp)
    rng = random.Random(14)
    ref, fast = _pair()
    if signed:
        for mav in (ref, fast):
            mav.signing.secret_key = bytes(range(32))
            mav.signing.link_id = 3
            mav.signing.timestamp = 123456
            mav.signing.sign_outgoing = True
    enc, framer = fastpack.Encoders(), fastpack.Framer()
    classes = _dialect_classes()
    sent = 0
    for cls in classes * 4:  # four random value sets each; the sequence number wraps
        name = cls.msgname.lower()
        args = _random_args(rng, cls)
        ref.send(getattr(ref, f"{name}_encode")(*args))
        # WHEN the same values are packed straight into bytes and framed
        packed = getattr(enc, name)(*args)
        frame = framer.send(fast, packed)
        sent += 1
        # THEN the frame, the payload and the link counters are pymavlink's
        want = ref.file.frames[-1]
        assert fast.file.frames[-1] == want == frame, (cls.__name__, args)
        assert packed.get_payload() == want[10:10 + want[1]] and packed.get_msgId() == cls.id
        assert packed.get_type() == cls.msgname
    assert (fast.seq, fast.total_packets_sent, fast.total_bytes_sent) == (
        ref.seq, ref.total_packets_sent, ref.total_bytes_sent) and sent == 4 * len(classes) > 800
    if signed:
        assert all(f[2] & M.MAVLINK_IFLAG_SIGNED for f in fast.file.frames)


def test_a_batch_of_packed_messages_parses_back_with_their_values() -> None:
    # GIVEN a tick's telemetry packed from values, sent as one datagram
    enc, framer = fastpack.Encoders(), fastpack.Framer()
    _, fast = _pair(1, 1)
    fast.seq = 250
    msgs = [enc.attitude(1234, 0.1, -0.2, 3.0, 0.01, 0.02, -0.03), enc.debug_vect(b"ATT_S", 99, 1.0, 0.0, 0.0),
            enc.sys_status(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13), enc.battery_status(
                0, 1, 2, 32767, [65535] * 10, -1, -1, -1, -1)]
    frames = framer.send_many(fast, msgs)
    # THEN pymavlink's parser reads every message back, field values and sequence numbers included
    parsed = M.MAVLink(None).parse_buffer(fast.file.frames[0])
    assert b"".join(frames) == fast.file.frames[0] and len(fast.file.frames) == 1
    assert [m.get_type() for m in parsed] == ["ATTITUDE", "DEBUG_VECT", "SYS_STATUS", "BATTERY_STATUS"]
    assert [m.get_seq() for m in parsed] == [250, 251, 252, 253] and fast.seq == 254
    att, dbg, status, battery = parsed
    assert att.time_boot_ms == 1234 and att.pitch == pytest.approx(-0.2) and att.yawspeed == pytest.approx(-0.03)
    assert dbg.name == "ATT_S" and dbg.time_usec == 99 and status.errors_count4 == 13
    assert battery.voltages == [65535] * 10 and battery.current_battery == -1


def test_a_value_out_of_range_raises_as_pymavlinks_pack_does() -> None:
    enc = fastpack.Encoders()
    with pytest.raises(struct.error):
        enc.attitude(-1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # time_boot_ms is uint32
    with pytest.raises(AttributeError):
        enc.no_such_message  # noqa: B018


def test_a_packed_message_on_a_failing_link_is_counted_not_raised() -> None:
    # a link whose socket fails: the message is counted as a send error, the caller goes on
    from flightstack.mavlink.common import EndpointCounters
    from flightstack.mavlink.links import Links

    class Broken(Wire):
        def write(self, buf: bytes) -> None:
            raise OSError("network is unreachable")

    links = Links([], EndpointCounters(), ids=(1, 1), gcs_system_ids=frozenset({255}), max_messages_per_tick=8,
                  stranger_messages_per_tick=4, tick_hz=100.0, tlog_path=None, event=lambda text: None)

    class FakeLink:
        mav = M.MAVLink(Broken(), srcSystem=1, srcComponent=1)

    enc = fastpack.Encoders()
    links.send_many(FakeLink, [enc.attitude(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)] * 3)  # type: ignore[arg-type]
    links.send(FakeLink, enc.heartbeat(2, 0, 0, 0, 3, 3))  # type: ignore[arg-type]
    assert links.counters.send_errors == 4 and links.counters.sent == 0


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
        builder._enc = rec = Recording()  # the same builders, their values also kept for pymavlink
        now = sitl.world.t_ns * 1e-9
        ref, fast = _pair(1, 1)
        framer = fastpack.Framer()
        sent = 0
        for _ in range(5):  # DEBUG_VECT's full set goes out every 5th time
            outs = [builder.heartbeat(now)]
            for mid, build in builder.streams.items():
                out = build(now)
                outs += out if isinstance(out, list) else [out] if out is not None else []
            assert all(isinstance(p, fastpack.Packed) for p in outs)
            for packed in outs:
                framer.send(fast, packed)
                sent += 1
            for name, args, packed in rec.calls:  # what pymavlink makes of the same values
                ref.send(getattr(ref, f"{name}_encode")(*args))
            rec.calls.clear()
            status = ref.statustext_encode(6, b"takeoff", 0, 0)
            ref.send(status)
            framer.send(fast, status)
        # THEN every frame is pymavlink's, byte for byte
        assert sent > 80 and fast.file.frames == ref.file.frames
        assert {m.get_type() for m in M.MAVLink(None).parse_buffer(b''.join(fast.file.frames))} >= {
            name for name, _ in DEFAULT_STREAMS_HZ.values()} | {"HEARTBEAT"}
        # (DEBUG_VECT: every sliding variable of both loops, by name, over its five rounds)
        names = {m.name for m in M.MAVLink(None).parse_buffer(b"".join(fast.file.frames)) if m.get_type() == "DEBUG_VECT"}
        assert names == {f"{loop}_{tag}" for loop in ("ATT", "POS") for tag in ("S", "EPS", "SINT", "SDOT", "U", "SAT")}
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


def test_a_batch_with_a_hand_written_message_goes_one_send_each_in_order() -> None:
    from flightstack.mavlink.ftp import ComponentMetadataMessage

    ref, fast = _pair()
    enc = fastpack.Encoders()
    args = (1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    meta = (1000, 0xABCD, "mftp://@MAVLink/general.json")
    ref.send(ref.attitude_encode(*args))
    ref.send(ComponentMetadataMessage(*meta))
    ref.send(ref.attitude_encode(*args))
    frames = fastpack.Framer().send_many(fast, [enc.attitude(*args), ComponentMetadataMessage(*meta),
                                                enc.attitude(*args)])
    assert fast.file.frames == ref.file.frames == frames and fast.seq == 3


def test_the_tlog_records_a_datagrams_frames_with_one_timestamp_and_pymavlink_reads_them(tmp_path: Path) -> None:
    from pymavlink import mavutil

    from flightstack.mavlink.tlog import TlogWriter

    enc, framer = fastpack.Encoders(), fastpack.Framer()
    _, fast = _pair(1, 1)
    frames = framer.send_many(fast, [enc.attitude(5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
                                     enc.vfr_hud(1.0, 1.0, 90, 40, 489.0, 0.1)])
    tlog = TlogWriter(tmp_path / "t.tlog", clock_us=lambda: 1_700_000_000_000_000)
    tlog.open()
    tlog.write_many(frames)
    tlog.write_many([])  # nothing: no record
    tlog.close()
    data = (tmp_path / "t.tlog").read_bytes()
    assert data == b"".join(struct.pack(">Q", 1_700_000_000_000_000) + f for f in frames)
    assert tlog.records == 2 and tlog.bytes == len(data)
    log = mavutil.mavlink_connection(str(tmp_path / "t.tlog"))
    got = [log.recv_match(), log.recv_match()]
    assert [m.get_type() for m in got] == ["ATTITUDE", "VFR_HUD"] and got[0].time_boot_ms == 5
    assert got[1]._timestamp == 1_700_000_000.0 and log.recv_match() is None
