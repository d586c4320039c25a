"""NatNet input (flightstack/io/natnet.py) and the SITL's emulated Motive (sim/world/natnet_emitter.py): an
independent client (the `natnet` package from PyPI) reads our emitter's packets with the same poses; the receiver
drops and counts every bad packet; unicast and multicast on loopback; a lockstep SITL flight on NatNet and a fuzz
of the NatNet port during one."""

from __future__ import annotations

import math
import socket
import struct
from pathlib import Path

import numpy as np
import pytest

from flightstack.config import load_config
from flightstack.io.mocap_format import from_stack, to_stack
from flightstack.io.natnet import (NAT_CONNECT, NAT_REQUEST_MODELDEF, NatNetReceiver, message, parse_frame,
                                   parse_model_names, parse_server_info, split_header)
from flightstack.setpoints.missions import builtin_mission
from sim.sitl import Sitl
from sim.world.faults import FaultInjector
from sim.world.natnet_emitter import NatNetEmitter, encode_frame, encode_model_defs, encode_server_info

natnet = pytest.importorskip("natnet")

ROOT = Path(__file__).resolve().parents[1]
# A pose of the vehicle in the stack's frame (NWU, q body FLU -> NWU): 1 m up, yawed, a little rolled.
TRUTH = ((0.4, -0.3, 1.0), (0.9659258262890683, 0.04, 0.0, 0.2588190451025208))
VERSIONS = [(3, 1), (4, 1)]


def _truth():
    q = TRUTH[1]
    n = math.sqrt(sum(v * v for v in q))
    return TRUTH[0], tuple(v / n for v in q)


def _client(port_to: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    sock.connect(("127.0.0.1", port_to))
    return sock


def _run(emitter: NatNetEmitter, t_end_s: float, step_s: float = 0.001) -> None:
    for k in range(int(round(t_end_s / step_s)) + 1):
        emitter.on_time(k * step_s, _truth)


@pytest.mark.parametrize("version", VERSIONS)
def test_the_natnet_package_reads_our_emitter_with_the_same_poses(version):
    """SERVERINFO, MODELDEF and frames from the emulated Motive, parsed by natnet 0.3.0 (PyPI) and by ours."""
    v = natnet.Version(version[0], version[1], 0, 0)  # four components: natnet's compare needs them
    with NatNetEmitter(np.random.default_rng(0), version=version, latency_s=0.005, position_noise_m=0.0,
                       attitude_noise_rad=0.0, rigid_body_id=7, rigid_body_name="quad") as em:
        cl = _client(em.port)
        cl.send(message(NAT_CONNECT, b"Ping\0"))
        cl.send(message(NAT_REQUEST_MODELDEF, b"\0"))  # natnet sends 1-byte requests: accepted
        _run(em, 0.05)
        datagrams = []
        while True:
            try:
                datagrams.append(cl.recv(65536))
            except socket.timeout:
                break
            if len(datagrams) >= 7:
                break
        cl.close()
    info, defs, frames = datagrams[0], datagrams[1], datagrams[2:]
    # SERVERINFO
    buf = natnet.packet_buffer.PacketBuffer(info)
    assert buf.read("<HH") == (1, len(info) - 4)
    si = natnet.ServerInfo.read_from_buffer(buf, None)
    assert si.application_name == "Motive"
    assert (si.nat_net_protocol_version.major, si.nat_net_protocol_version.minor) == version
    ours = parse_server_info(split_header(info)[1])
    assert ours.version == version and ours.clock_hz == 10_000_000 and len(info) - 4 == 279
    # MODELDEF: the name -> Streaming ID map
    buf = natnet.packet_buffer.PacketBuffer(defs)
    assert buf.read("<HH")[0] == 5
    dd = natnet.DataDescriptions.read_from_buffer(buf, v)
    assert [(r.name, r.id_num) for r in dd.rigid_bodies] == [("quad", 7)]
    assert parse_model_names(split_header(defs)[1], version) == {"quad": 7}
    # Frames: the same fields in both parsers, and the pose is the truth in Motive's Y-up axes
    p_y, q_y = from_stack("yup", *_truth())
    assert len(frames) == 5
    for d in frames:
        buf = natnet.packet_buffer.PacketBuffer(d)
        assert buf.read("<HH") == (7, len(d) - 4)
        f = natnet.DataFrame.read_from_buffer(buf, v)
        # natnet never reads the end tag (and skips 4.1's precision timestamps): where its pointer stops
        assert buf.pointer == len(d) - (12 if version >= (4, 1) else 4)
        ours = parse_frame(split_header(d)[1], version)
        assert f.prefix.frame_number == ours.frame_number
        (rb,) = f.rigid_bodies
        (mine,) = ours.rigid_bodies
        assert rb.id_num == mine.id == 7 and rb.tracking_valid and mine.tracking_valid
        assert tuple(rb.pos) == mine.position_m and tuple(rb.rot) == mine.q_xyzw
        assert rb.pos == pytest.approx(p_y, abs=1e-6)
        assert rb.rot == pytest.approx((q_y[1], q_y[2], q_y[3], q_y[0]), abs=1e-6)
        s = f.suffix
        assert s.timestamp == ours.timestamp_s == pytest.approx(f.prefix.frame_number / 120.0)
        assert (s.stamp_camera_mid_exposure, s.stamp_data_received, s.stamp_transmit) == (
            ours.mid_exposure_ticks, ours.data_received_ticks, ours.transmit_ticks)
        assert (s.stamp_transmit - s.stamp_camera_mid_exposure) / 1e7 == pytest.approx(0.005)
        assert len(d) == (126 if version >= (4, 1) else 82) + 38  # the sizes Motive's frames have


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("by_name", [False, True])
def test_receiver_flies_on_the_emitter_unicast(version, by_name):
    """CONNECT -> SERVERINFO (-> MODELDEF by name) -> frames: the pose is the truth in the stack frame, stamped
    with the camera's mid-exposure time; Motive's latency field is read."""
    with NatNetEmitter(np.random.default_rng(1), version=version, latency_s=0.02, position_noise_m=0.0,
                       attitude_noise_rad=0.0, rigid_body_id=3, rigid_body_name="quad") as em:
        rx = NatNetReceiver(0, server=("127.0.0.1", em.port), axes="yup", rigid_body_id=0 if by_name else 3,
                            rigid_body_name="quad" if by_name else "")
        with rx:
            for k in range(400):
                t = k * 0.001
                rx.service(t)
                em.on_time(t, _truth)
                rx.drain(t)
    c = rx.counters
    assert rx.connected and c.server_infos == 1 and c.model_defs == (1 if by_name else 0)
    assert c.accepted >= 44 and c.truncated == c.malformed == c.body_absent == 0
    pose = rx.latest
    p, q = _truth()
    assert pose.position_m == pytest.approx(p, abs=1e-6) and pose.q_wxyz == pytest.approx(q, abs=1e-6)
    assert rx.reported_latency_s == pytest.approx(0.02)
    assert pose.t_s - pose.sender_t_s == pytest.approx(0.02, abs=1.5e-3)  # arrival - capture = the latency
    assert rx.rate_hz == pytest.approx(120.0, rel=1e-3)


def _bound_udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _connected_receiver(version=(4, 1), **kw) -> tuple[NatNetReceiver, socket.socket]:
    """A receiver that has had its SERVERINFO from a fake Motive (a plain socket we drive by hand)."""
    server = _bound_udp()
    rx = NatNetReceiver(0, server=server.getsockname(), axes="yup", **kw)
    rx.open()
    rx.service(0.0)
    server.settimeout(2.0)
    data, addr = server.recvfrom(1024)
    assert split_header(data)[0] == NAT_CONNECT and len(data) == 4 + 269
    server.sendto(encode_server_info(version, 1_000_000), addr)
    _drain_all(rx, 0.0)
    assert rx.connected
    return rx, server


def _drain_all(rx: NatNetReceiver, t: float) -> None:
    for _ in range(50):
        if rx.drain(t) == 0:
            import time

            time.sleep(0.002)
            if rx.drain(t) == 0:
                return


def _frame(version, n=1, valid=True, pos=(0.1, 1.0, -0.2), q=(0.0, 0.0, 0.0, 1.0), frame=10, params=0, mid=None):
    mid = frame * 10_000 if mid is None else mid
    return encode_frame(version, frame, [(1, pos, q, 0.0, valid)] * n, frame / 100.0, mid, mid + 100, mid + 500,
                        params)


@pytest.mark.parametrize("version", VERSIONS)
def test_every_bad_packet_is_counted_and_dropped(version):
    rx, server = _connected_receiver(version)
    addr = ("127.0.0.1", rx.port)
    good = _frame(version)
    payload = bytearray(good[4:])
    bad_tag = bytearray(good)
    bad_tag[-4:] = struct.pack("<i", 5)
    huge_count = bytearray(good)
    struct.pack_into("<i", huge_count, 4 + 4, 10_000_000)  # marker-set count no datagram can hold
    cases = {
        "truncated": [good[:-1], good[:3], message(7, bytes(payload))[:40]],
        "malformed": [bytes(bad_tag), bytes(huge_count)],
        "oversized": [message(7, bytes(17000))],
        "non_finite": [_frame(version, pos=(math.nan, 0.0, 0.0), frame=11),
                       _frame(version, q=(math.inf, 0.0, 0.0, 1.0), frame=12)],
        "bad_quaternion": [_frame(version, q=(0.0, 0.0, 0.0, 2.0), frame=13)],
        "not_tracked": [_frame(version, valid=False, frame=14)],
        "ignored_msg": [message(8, b"hello\0")],
    }
    for datagrams in cases.values():
        for d in datagrams:
            server.sendto(d, addr)
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    foreign.bind(("127.0.0.2", 0))
    foreign.sendto(_frame(version, frame=15), addr)
    other = _bound_udp()  # allowlisted address, not Motive's command port: no pose, no change of frame layout
    other.sendto(encode_server_info((3, 0), 1_000_000), addr)
    other.sendto(_frame(version, frame=16), addr)
    _drain_all(rx, 0.1)
    c = rx.counters
    for kind, datagrams in cases.items():
        assert getattr(c, kind) == len(datagrams), kind
    assert c.foreign_source == 3 and c.accepted == 0 and rx.latest is None
    assert rx.server_info.version == version
    server.sendto(_frame(version, frame=20), addr)  # the stream still works afterwards
    _drain_all(rx, 0.2)
    assert c.accepted == 1 and rx.latest.position_m == pytest.approx((0.1, 0.2, 1.0), abs=1e-6)
    for s in (rx, server, foreign, other):
        s.close()


def test_frames_before_serverinfo_and_an_old_server_are_refused():
    server = _bound_udp()
    rx = NatNetReceiver(0, server=server.getsockname(), axes="yup")
    with rx:
        server.sendto(_frame((4, 1)), ("127.0.0.1", rx.port))
        _drain_all(rx, 0.0)
        assert rx.counters.no_server_info == 1 and rx.latest is None
        rx.service(0.0)
        _, addr = server.recvfrom(1024)
        server.sendto(encode_server_info((2, 10), 1_000_000), addr)
        _drain_all(rx, 0.0)
        assert rx.counters.unsupported_version == 1 and not rx.connected
    server.close()


def test_a_pinned_version_parses_without_serverinfo_and_connect_is_retried():
    server = _bound_udp()
    server.settimeout(2.0)
    rx = NatNetReceiver(0, server=server.getsockname(), axes="yup", version=(3, 1), retry_s=0.5)
    with rx:
        for t in (0.0, 0.2, 0.5, 0.9, 1.0):
            rx.service(t)
        connects = [server.recvfrom(1024)[0] for _ in range(3)]  # at 0.0, 0.5 and 1.0: once per retry_s
        assert all(split_header(d)[0] == NAT_CONNECT and d[4 + 264 + 1:4 + 264 + 3] == b"\x03\x01"
                   for d in connects)
        server.sendto(_frame((3, 1)), ("127.0.0.1", rx.port))
        _drain_all(rx, 1.0)
        assert rx.counters.accepted == 1
    server.close()


def test_a_changed_model_list_re_reads_the_names():
    rx, server = _connected_receiver((4, 1), rigid_body_id=0, rigid_body_name="quad")
    server.settimeout(2.0)
    addr = ("127.0.0.1", rx.port)
    rx.service(0.0)
    assert split_header(server.recvfrom(1024)[0])[0] == NAT_REQUEST_MODELDEF
    server.sendto(encode_model_defs((4, 1), [("other", 1), ("quad", 2)]), addr)
    server.sendto(encode_frame((4, 1), 1, [(1, (0, 0, 0), (0, 0, 0, 1), 0.0, True),
                                           (2, (0, 5, 0), (0, 0, 0, 1), 0.0, True)], 0.01, 10, 20, 30), addr)
    _drain_all(rx, 0.01)
    assert rx.latest.position_m == pytest.approx((0.0, 0.0, 5.0))  # id 2 = "quad", Y-up 5 m is NWU z
    # Motive renumbered: frame params bit 1 set -> MODELDEF requested again, the new id used once it arrives
    server.sendto(encode_frame((4, 1), 2, [(9, (0, 1, 0), (0, 0, 0, 1), 0.0, True)], 0.02, 20, 30, 40, 0x02), addr)
    _drain_all(rx, 2.0)
    assert NAT_REQUEST_MODELDEF in _requests(server)  # (and a KEEPALIVE: 2 s passed)
    assert rx.counters.body_absent == 1
    server.sendto(encode_model_defs((4, 1), [("quad", 9)]), addr)
    server.sendto(encode_frame((4, 1), 3, [(9, (0, 1, 0), (0, 0, 0, 1), 0.0, True)], 0.03, 30, 40, 50), addr)
    _drain_all(rx, 2.01)
    assert rx.latest.position_m == pytest.approx((0.0, 0.0, 1.0))
    rx.close()
    server.close()


def _requests(server: socket.socket) -> list[int]:
    """The message ids of every request waiting at the fake Motive."""
    server.settimeout(0.2)
    ids = []
    try:
        while True:
            ids.append(split_header(server.recvfrom(1024)[0])[0])
    except socket.timeout:
        return ids


def _free_port() -> int:
    s = _bound_udp()
    port = s.getsockname()[1]
    s.close()
    return port


def test_multicast_on_loopback():
    """Frames to the group (239.255.42.99) on a free data port, received by a receiver that joined it on
    127.0.0.1; commands stay unicast."""
    port = _free_port()
    try:
        em = NatNetEmitter(np.random.default_rng(2), multicast=True, data_port=port, position_noise_m=0.0,
                           attitude_noise_rad=0.0)
        em.open()
    except OSError as exc:
        pytest.skip(f"no multicast on loopback here: {exc}")
    rx = NatNetReceiver(0, server=("127.0.0.1", em.port), axes="yup", multicast=True, data_port=port)
    try:
        rx.open()
    except OSError as exc:
        em.close()
        pytest.skip(f"cannot join the group here: {exc}")
    try:
        for k in range(200):
            t = k * 0.001
            rx.service(t)
            em.on_time(t, _truth)
            rx.drain(t)
        _drain_all(rx, 0.2)
    finally:
        rx.close()
        em.close()
    assert rx.counters.accepted >= 20 and rx.server_info.multicast
    assert rx.latest.position_m == pytest.approx(_truth()[0], abs=1e-6)


def test_zup_stream_round_trips():
    """With Motive's Up Axis set to Z the stream is the stack's frame already (`mocap.axes: zup`)."""
    p, q = _truth()
    assert to_stack("zup", *from_stack("zup", p, q)) == (p, q)
    p_y, q_y = from_stack("yup", p, q)
    assert p_y == (p[0], p[2], -p[1])  # Motive Y-up: (x, z, -y) of NWU


# ------------------------------------------------------------------------------------------------ SITL flights


def _natnet_cfg(sim_version: str = "4.1", **natnet_keys):
    """config/quad.yaml with the mocap on NatNet (the stack's client and the emulated Motive)."""
    from flightstack.config.loader import load_docs, read_yaml

    base = ROOT / "config" / "quad.yaml"
    overlay = {"mocap": {"source": "natnet", "axes": "yup", "natnet": natnet_keys},
               "sim": {"mocap": {"protocol": "natnet", "axes": "yup", "natnet_version": sim_version}}}
    return load_docs([(base, read_yaml(base)), ("natnet-overlay", overlay)])


def test_a_lockstep_sitl_flight_on_natnet():
    """The whole hover mission on NatNet (4.1, unicast, Y-up, rigid body picked by name): it flies as well as on
    MAVLink, every datagram is read, every pose accepted."""
    cfg = _natnet_cfg("4.1", rigid_body_id=0, rigid_body_name="quad")
    sitl = Sitl(cfg, builtin_mission("hover"), seed=1)
    s = sitl.run(timeout_s=120.0)
    assert s["ok"], s
    assert s["tracking_error"]["hold"]["mean_m"] < 0.02
    c, em = s["mocap"], sitl.world.emitter
    assert isinstance(em, NatNetEmitter) and c["server_infos"] == 1 and c["model_defs"] >= 1
    assert c["accepted"] >= 0.99 * (em.datagrams_sent - 2) and c["malformed"] == c["truncated"] == 0
    assert c["not_tracked"] == 0 and c["time_backwards"] == 0


def test_natnet_tracking_loss_in_flight_is_a_mocap_gap():
    """Motive loses the rigid body for 0.4 s (longer than mocap.timeout_s, within the ride-through) (frames keep coming with tracking-valid clear): no pose is taken
    from them, the ride-through holds, the flight completes."""
    from sim.world.faults import FaultInjector, parse_fault

    cfg = _natnet_cfg("3.1")
    sitl = Sitl(cfg, builtin_mission("hover"), seed=2)
    sitl.faults = FaultInjector([parse_fault("mocap-loss@6:0.4")])
    s = sitl.run(timeout_s=120.0)
    assert s["ok"], s
    assert s["mocap"]["not_tracked"] >= 45  # 0.4 s at 120 Hz, each frame counted, none taken as a pose
    assert [f["failsafe"] for f in s["failsafes"]] == ["MOCAP_GAP"]


class NatNetHostile(FaultInjector):
    """After every tick, a few bad datagrams to the stack's NatNet port (at most `budget`): corrupt ones on the
    trusted path (from the emulated Motive's own command socket: garbage, truncated, oversized, bad counts and
    tags, non-finite, |q| != 1, tracking lost) and well-formed poses and SERVERINFOs from senders that are not
    Motive (another port of the allowlisted host, an address off the allowlist)."""

    def __init__(self, port: int, seed: int, per_tick: int = 3, budget: int = 9000):
        super().__init__([])
        self.port, self.per_tick, self.budget = port, per_tick, budget
        self.rng = np.random.default_rng(seed)
        self.motive: socket.socket | None = None  # the emulated Motive's socket, once the world has one
        self.local = _bound_udp()
        self.foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.foreign.bind(("127.0.0.2", 0))
        self.sent = 0
        self.pending = [None]

    def datagram(self, t_s: float) -> tuple[socket.socket, bytes]:
        rng, motive = self.rng, self.motive
        kind = int(rng.integers(0, 9))
        now = dict(frame=int(t_s * 120), mid=int(t_s * 1e7))
        good = _frame((4, 1), pos=(0.0, 1.0, 0.0), **now)
        if kind == 0:
            return motive, rng.bytes(int(rng.integers(1, 300)))
        if kind == 1:
            return motive, good[: int(rng.integers(1, len(good) - 1))]
        if kind == 2:
            return motive, _frame((4, 1), pos=(float(rng.choice([math.nan, math.inf])), 0.0, 0.0), **now)
        if kind == 3:
            return motive, _frame((4, 1), valid=False, **now)
        if kind == 4:
            return motive, message(7, rng.bytes(60000))  # oversized
        if kind == 5:
            bad = bytearray(good)
            struct.pack_into("<i", bad, 4 + 4 * int(rng.integers(1, 4)), int(rng.integers(2, 2**31)))  # a count
            bad[-1] ^= 0x10  # and the end tag
            return motive, bytes(bad)
        if kind == 6:
            return motive, _frame((4, 1), q=(0.0, 0.0, 0.0, 1.5), **now)
        if kind == 7:
            return self.local, good if rng.random() < 0.5 else encode_server_info((3, 0), 1)  # not Motive's port
        return self.foreign, good

    def step(self, world, t0_s: float) -> None:
        if world.emitter is None:
            return
        self.motive = world.emitter._sock
        for _ in range(self.per_tick):
            if self.sent >= self.budget:
                return
            sock, data = self.datagram(world.t_ns * 1e-9)
            sock.sendto(data, ("127.0.0.1", self.port))
            self.sent += 1

    def close(self) -> None:
        self.local.close()
        self.foreign.close()


def test_fuzz_of_the_natnet_port_during_a_flight():
    cfg = _natnet_cfg("4.1")
    port = _free_port()
    sitl = Sitl(cfg, builtin_mission("hover"), seed=3, mocap_port=port)
    hostile = NatNetHostile(port, seed=5)
    sitl.faults = hostile
    try:
        s = sitl.run(timeout_s=120.0)
    finally:
        hostile.close()
    assert hostile.sent > 5000
    assert s["ok"], s
    assert s["tracking_error"]["hold"]["mean_m"] < 0.05
    c = s["mocap"]
    assert c["datagrams_read"] >= hostile.sent + sitl.world.emitter.datagrams_sent - 10
    for kind in ("oversized", "truncated", "foreign_source", "non_finite", "not_tracked", "malformed",
                 "bad_quaternion"):
        assert c[kind] > 0, kind
    assert c["accepted"] >= 0.95 * sitl.world.emitter.datagrams_sent  # the genuine stream kept flowing
    assert s["loops"]["attitude"]["overruns"] == 0 and s["loops"]["position"]["overruns"] == 0


@pytest.mark.parametrize("keys, expected", [
    ({"mocap": {"natnet": {"server_address": "10.0.0.5"}}}, "mocap.natnet.server_address: expected an address in "
                                                            "mocap.allowlist ['127.0.0.1']"),
    ({"mocap": {"natnet": {"server_address": "motive.lab"}}}, "mocap.natnet.server_address: expected an IPv4"),
    ({"mocap": {"natnet": {"multicast": True, "multicast_group": "10.1.1.1"}}},
     "mocap.natnet.multicast_group: expected an IPv4 multicast address"),
    ({"mocap": {"natnet": {"rigid_body_id": 0}}}, "mocap.natnet.rigid_body_name: expected the rigid body's name"),
    ({"mocap": {"natnet": {"version": "2.10"}}}, "mocap.natnet.version: expected one of ['auto', '3.0'"),
    ({"mocap": {"source": "mavlink"}}, "sim.mocap.protocol: expected the protocol mocap.source receives (mavlink)"),
])
def test_natnet_config_errors_name_the_key(keys, expected):
    from flightstack.config import ConfigError
    from flightstack.config.loader import load_docs, read_yaml

    base = ROOT / "config" / "quad.yaml"
    overlay = {"mocap": {"source": "natnet", "axes": "yup", **keys.get("mocap", {})},
               "sim": {"mocap": {"protocol": "natnet"}}}
    with pytest.raises(ConfigError) as err:
        load_docs([(base, read_yaml(base)), ("natnet.yaml", overlay)])
    assert expected in str(err.value), str(err.value)
    assert "natnet.yaml: " in str(err.value)  # the file that set the key is named


def test_build_mocap_picks_the_natnet_receiver():
    from flightstack.io.mocap import MocapReceiver
    from flightstack.runtime.build import build_mocap

    rx, key = build_mocap(_natnet_cfg("4.1", rigid_body_id=4, version="3.1"), 0)
    assert isinstance(rx, NatNetReceiver) and key is None and rx._pinned == (3, 1) and rx._body_id == 4
    plain, _ = build_mocap(load_config(ROOT / "config" / "quad.yaml"), 0)
    assert type(plain) is MocapReceiver
