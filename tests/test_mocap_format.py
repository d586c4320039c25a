"""Mocap wire format: axis conventions, MAVLink encoding and the parser's classification of bad data."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightstack.io import mocap_format as mf
from flightstack.rotation import (
    euler_to_quat,
    quat_conj,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_to_euler,
    quat_to_matrix,
)

CONVENTIONS = sorted(mf.AXES)

coord = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False)
positions = st.tuples(coord, coord, coord)
unit = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
quaternions = (
    st.tuples(unit, unit, unit, unit).filter(lambda q: sum(v * v for v in q) > 0.01).map(quat_normalize)
)


def _close(a, b, tol=1e-12):
    return all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


def _same_rotation(qa, qb, tol=1e-6):
    """q and -q are the same rotation."""
    return _close(qa, qb, tol) or _close(qa, tuple(-v for v in qb), tol)


def _matmul(a, b):
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3))


def _transpose(a):
    return tuple(tuple(a[j][i] for j in range(3)) for i in range(3))


# ---------------------------------------------------------------------------------------------- conventions


@pytest.mark.parametrize("name", CONVENTIONS)
def test_every_convention_is_a_proper_rotation(name):
    """GIVEN a named convention THEN C is orthonormal with det +1 (a mirror would flip handedness)."""
    c = mf.AXES[name].matrix
    ctc = _matmul(_transpose(c), c)
    for i in range(3):
        for j in range(3):
            assert ctc[i][j] == pytest.approx(1.0 if i == j else 0.0, abs=1e-12)
    (a, b, cc), (d, e, f), (g, h, i) = c
    assert a * (e * i - f * h) - b * (d * i - f * g) + cc * (d * h - e * g) == pytest.approx(1.0)
    # q_c is the same rotation as the matrix.
    r = quat_to_matrix(mf.AXES[name].q_c)
    assert all(_close(r[k], c[k], 1e-12) for k in range(3))


def test_make_axis_map_rejects_a_mirror_and_a_non_rotation():
    """GIVEN a reflection (det -1) or a scaled matrix WHEN building an axis map THEN ValueError."""
    with pytest.raises(ValueError):
        mf.make_axis_map("mirror", ((1, 0, 0), (0, 1, 0), (0, 0, -1)))
    with pytest.raises(ValueError):
        mf.make_axis_map("scaled", ((2, 0, 0), (0, 1, 0), (0, 0, 1)))
    with pytest.raises(ValueError):
        mf.axis_map("enu-ish")


@settings(max_examples=200, deadline=None)
@given(name=st.sampled_from(CONVENTIONS), p=positions, q=quaternions)
def test_round_trip_from_stack_then_to_stack_is_identity(name, p, q):
    """GIVEN a random stack pose WHEN converted to a mocap convention and back THEN it is unchanged."""
    pm, qm = mf.from_stack(name, p, q)
    p2, q2 = mf.to_stack(name, pm, qm)
    assert _close(p2, p)
    assert _close(q2, q)
    # and the other way round
    p3, q3 = mf.from_stack(name, *mf.to_stack(name, p, q))
    assert _close(p3, p) and _close(q3, q)


@settings(max_examples=200, deadline=None)
@given(name=st.sampled_from(CONVENTIONS), p=positions, q=quaternions)
def test_to_stack_is_the_similarity_transform(name, p, q):
    """GIVEN a mocap pose THEN p_stack = C p, q_stack = q_C (x) q (x) q_C^-1 and R_stack = C R C^T."""
    am = mf.AXES[name]
    c = am.matrix
    ps, qs = mf.to_stack(name, p, q)
    assert _close(ps, tuple(sum(c[i][k] * p[k] for k in range(3)) for i in range(3)), 1e-9)
    sandwich = quat_mul(quat_mul(am.q_c, q), quat_conj(am.q_c))
    assert _same_rotation(qs, sandwich, 1e-12)
    r_expected = _matmul(_matmul(c, quat_to_matrix(q)), _transpose(c))
    r_stack = quat_to_matrix(qs)
    assert all(_close(r_stack[k], r_expected[k], 1e-9) for k in range(3))


def test_ned_flips_y_z_and_the_sign_of_pitch_and_yaw():
    """GIVEN a NED/FRD pose (MAVLink spec) THEN in NWU/FLU y and z flip, roll stays, pitch and yaw flip
    (the same frame rotated 180 deg about x)."""
    p, q = mf.to_stack("ned", (1.0, 2.0, 3.0), euler_to_quat(0.1, 0.2, 0.3))
    assert p == (1.0, -2.0, -3.0)
    roll, pitch, yaw = quat_to_euler(q)
    assert (roll, pitch, yaw) == pytest.approx((0.1, -0.2, -0.3), abs=1e-12)


def test_ned_nose_east_points_to_stack_minus_y():
    """GIVEN a vehicle yawed +90 deg in NED (nose east) THEN its body x axis points east = -y in NWU."""
    _, q = mf.to_stack("ned", (0.0, 0.0, 0.0), euler_to_quat(0.0, 0.0, math.pi / 2))
    assert quat_rotate(q, (1.0, 0.0, 0.0)) == pytest.approx((0.0, -1.0, 0.0), abs=1e-12)
    # body z (FLU up) stays world up for a level vehicle
    assert quat_rotate(q, (0.0, 0.0, 1.0)) == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)


def test_yup_matches_the_px4_motive_mapping():
    """GIVEN a Motive (y-up) pose THEN converting it to NED gives PX4's documented mapping
    position (x, z, -y), quaternion (w, x, z, -y) (PX4 docs, external position estimation: Motive streams
    x forward, y up, z right unless its Up axis is set to Z)."""
    p_motive = (1.0, 2.0, 3.0)
    q_motive = quat_normalize((0.9, 0.1, -0.2, 0.3))
    p_stack, q_stack = mf.to_stack("yup", p_motive, q_motive)
    p_ned, q_ned = mf.from_stack("ned", p_stack, q_stack)
    w, x, y, z = q_motive
    assert p_ned == pytest.approx((1.0, 3.0, -2.0), abs=1e-12)
    assert q_ned == pytest.approx((w, x, z, -y), abs=1e-12)


def test_yup_up_is_stack_up_and_right_is_minus_y():
    """GIVEN Motive axes (x forward, y up, z right) THEN Motive +y is NWU +z and Motive +z is NWU -y."""
    assert mf.to_stack("yup", (0.0, 1.0, 0.0), (1.0, 0.0, 0.0, 0.0))[0] == pytest.approx((0.0, 0.0, 1.0))
    assert mf.to_stack("yup", (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))[0] == pytest.approx((0.0, -1.0, 0.0))
    assert (
        mf.AXES["zup"].matrix == mf.AXES["nwu"].matrix == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    )


# ---------------------------------------------------------------------------------------------- encoding


def _f32(v):
    return struct.unpack("<f", struct.pack("<f", v))[0]


def test_att_pos_mocap_encodes_as_mavlink2_and_parses_back():
    """GIVEN a pose encoded with pymavlink THEN it is a MAVLink 2 frame (0xFD) with id 138 and parses back
    to the same values (float32 on the wire, common.xml)."""
    mav = mf.make_mav(42)
    q = quat_normalize((0.8, 0.1, 0.2, -0.3))
    frame = mf.encode_att_pos_mocap(mav, 1_234_567, (1.5, -2.25, -0.75), q)
    assert frame[0] == 0xFD
    assert frame[7] | (frame[8] << 8) | (frame[9] << 16) == 138
    assert frame[5] == 42
    poses = list(mf.MocapParser().parse(frame))
    assert len(poses) == 1
    name, sysid, t_us, p, qp = poses[0]
    assert (name, sysid, t_us) == ("ATT_POS_MOCAP", 42, 1_234_567)
    assert p == (1.5, -2.25, -0.75)
    assert qp == tuple(_f32(v) for v in q)


def test_covariance_unknown_is_nan_in_the_first_element():
    """GIVEN no covariance THEN the frame says 'unknown' as common.xml asks: NaN in covariance[0]."""
    parser_mav = mf.mavlink2.MAVLink(None)
    frame = mf.encode_att_pos_mocap(mf.make_mav(1), 1, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    (msg,) = parser_mav.parse_buffer(frame)
    assert math.isnan(msg.covariance[0])


def test_vision_position_estimate_round_trips_attitude_through_euler():
    """GIVEN a pose encoded as VISION_POSITION_ESTIMATE (id 102, Euler angles) THEN the parser gives back
    the same rotation as a quaternion."""
    q = quat_normalize((0.7, -0.2, 0.4, 0.5))
    frame = mf.encode_vision_position_estimate(mf.make_mav(7), 99, (0.5, 0.25, -1.0), q)
    assert frame[7] | (frame[8] << 8) | (frame[9] << 16) == 102
    ((name, sysid, t_us, p, qp),) = list(mf.MocapParser().parse(frame))
    assert (name, sysid, t_us, p) == ("VISION_POSITION_ESTIMATE", 7, 99, (0.5, 0.25, -1.0))
    assert _same_rotation(qp, q, 1e-6)


def test_sequence_number_advances_per_frame():
    """GIVEN two encoded frames THEN the MAVLink seq byte advances (as MAVLink.send would)."""
    mav = mf.make_mav(1)
    a = mf.encode_att_pos_mocap(mav, 1, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    b = mf.encode_att_pos_mocap(mav, 2, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert b[4] == (a[4] + 1) % 256


# ---------------------------------------------------------------------------------------------- parsing


def _frame(t_us=1000, p=(1.0, 2.0, 3.0), q=(1.0, 0.0, 0.0, 0.0), sysid=1):
    return mf.encode_att_pos_mocap(mf.make_mav(sysid), t_us, p, q)


def test_several_frames_in_one_datagram_parse_in_order():
    """GIVEN a datagram carrying two poses THEN both come out, in order."""
    poses = [tuple(x) for x in mf.MocapParser().parse(_frame(1) + _frame(2, p=(4.0, 5.0, 6.0)))]
    assert [(t, p) for _, _, t, p, _ in poses] == [(1, (1.0, 2.0, 3.0)), (2, (4.0, 5.0, 6.0))]


def test_bad_crc_is_counted_as_bad_crc():
    """GIVEN a frame whose checksum byte is flipped THEN no pose and bad_crc = 1 (pymavlink with
    robust_parsing returns MAVLink_bad_data 'invalid MAVLink CRC')."""
    frame = bytearray(_frame())
    frame[-1] ^= 0x5A
    parser = mf.MocapParser()
    assert list(parser.parse(bytes(frame))) == []
    assert parser.counters.bad_crc == 1
    # a flipped payload bit is caught the same way
    frame = bytearray(_frame())
    frame[20] ^= 0x01
    assert list(parser.parse(bytes(frame))) == []
    assert parser.counters.bad_crc == 2


def test_junk_bytes_are_garbage_and_do_not_hide_a_following_frame():
    """GIVEN junk with no MAVLink start byte, then a valid frame THEN garbage = 1 and the pose parses."""
    parser = mf.MocapParser()
    junk = bytes(range(0x10, 0x60))
    poses = list(parser.parse(junk + _frame()))
    assert len(poses) == 1
    assert parser.counters.garbage == 1


def test_truncated_frame_is_counted_and_does_not_poison_the_next_datagram():
    """GIVEN a datagram cut inside a frame THEN truncated = 1, and the next (valid) datagram still parses:
    pymavlink would otherwise keep the partial frame and splice it with the next datagram."""
    parser = mf.MocapParser()
    assert list(parser.parse(_frame()[:20])) == []
    assert parser.counters.truncated == 1
    assert len(list(parser.parse(_frame(2000)))) == 1
    assert parser.counters.bad_crc == 0 and parser.counters.garbage == 0


def test_unknown_message_id_is_counted():
    """GIVEN a well-formed frame with a message id not in the common dialect THEN unknown_msg = 1."""
    frame = bytearray(_frame())
    frame[7], frame[8], frame[9] = 0xEE, 0xEE, 0x00
    parser = mf.MocapParser()
    assert list(parser.parse(bytes(frame))) == []
    assert parser.counters.unknown_msg == 1


def test_other_valid_messages_are_ignored_not_errors():
    """GIVEN a valid HEARTBEAT THEN it is counted as ignored_msg, not as an error."""
    mav = mf.make_mav(1)
    hb = bytes(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav))
    parser = mf.MocapParser()
    assert list(parser.parse(hb)) == []
    c = parser.counters
    assert (c.ignored_msg, c.bad_crc, c.garbage, c.unknown_msg, c.truncated) == (1, 0, 0, 0, 0)


def test_non_finite_values_are_passed_through_for_the_receiver_to_reject():
    """GIVEN NaN in the position or in a VISION_POSITION_ESTIMATE angle THEN the parser returns the pose
    with NaN in it (not a parse error)."""
    parser = mf.MocapParser()
    ((_, _, _, p, _),) = list(parser.parse(_frame(p=(math.nan, 0.0, 0.0))))
    assert math.isnan(p[0])
    mav = mf.make_mav(1)
    vpe = bytes(
        mav.vision_position_estimate_encode(5, 0.0, 0.0, 0.0, 0.0, 0.0, math.inf, [0.0] * 21, 0).pack(mav)
    )
    ((_, _, _, _, q),) = list(parser.parse(vpe))
    assert all(math.isnan(v) for v in q)


# --- the parser's one-frame fast path ----------------------------------------------------------------------


def _slow_parser(**kw) -> mf.MocapParser:
    """A parser with the fast path off: every datagram through pymavlink (the reference)."""
    parser = mf.MocapParser(**kw)
    parser._fast = False
    return parser


def _frames() -> list[bytes]:
    mav = mf.make_mav(7)
    good = [mf.encode_att_pos_mocap(mav, 10**6 * k + 17, (0.5 * k, -1.25, 2.0), (0.9, 0.1 * k, -0.2, 0.3))
            for k in range(3)]
    full_cov = mf.encode_att_pos_mocap(mav, 5, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0), covariance=[0.1] * 21)
    zeros = mf.encode_att_pos_mocap(mav, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), covariance=[0.0] * 21)
    vision = mf.encode_vision_position_estimate(mav, 9, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))
    return [*good, full_cov, zeros, vision]


def test_mavlink_crc_is_pymavlinks_x25():
    from pymavlink.dialects.v20 import common as mavlink2

    for frame in _frames():
        data = frame[1:-2] + bytes([mavlink2.MAVLink_att_pos_mocap_message.crc_extra])
        assert mf.mavlink_crc(data) == mavlink2.x25crc(data).crc


def test_fast_path_decodes_exactly_what_pymavlink_decodes_and_rejects_what_it_rejects():
    # GIVEN valid frames (trimmed and full payloads, all-zero payload, another message) and, from each, damaged
    # copies: every single-byte change, the frame cut short or extended, two frames in one datagram
    import random

    rng = random.Random(14)
    frames = _frames()
    datagrams = list(frames) + [frames[0] + frames[1], frames[0][:-1], frames[0] + b"\x00", b"", b"\xfd"]
    for frame in frames:
        for i in range(len(frame)):
            b = bytearray(frame)
            b[i] ^= 1 << rng.randrange(8)
            datagrams.append(bytes(b))
    fast, slow = mf.MocapParser(), _slow_parser()
    assert fast._fast and not slow._fast
    # WHEN each is parsed by the fast parser and by pymavlink alone THEN the poses and every counter agree
    for d in datagrams:
        for view in (d, memoryview(bytearray(d))):
            assert list(fast.parse(view)) == list(slow.parse(view)), d.hex()
    assert fast.counters == slow.counters
    assert slow.counters.bad_crc > 0 and slow.counters.garbage > 0  # the damaged copies were rejected


def test_a_signed_link_never_takes_the_fast_path():
    parser = mf.MocapParser(signing_key=bytes(range(32)))
    assert not parser._fast
    assert parser.parse(_frames()[0]) == [] and parser.counters.unsigned == 1


def test_the_fast_encoder_builds_pymavlinks_bytes():
    # GIVEN random poses, covariances (unknown, all zero, full) and every sequence number, around the wrap
    import random

    from pymavlink.dialects.v20 import common as mavlink2

    rng = random.Random(3)
    fast, ref = mf.make_mav(9), mf.make_mav(9)
    fast.seq = ref.seq = 250
    for k in range(300):
        t = rng.randrange(0, 2**40)
        p = [rng.uniform(-50, 50) for _ in range(3)]
        q = [rng.uniform(-1, 1) for _ in range(4)]
        cov = (None, [0.0] * 21, [rng.random() for _ in range(21)])[k % 3]
        # WHEN the fast path and pymavlink's own encoder (what the fast path replaces) encode it
        got = mf.encode_att_pos_mocap(fast, t, p, q, cov)
        msg = ref.att_pos_mocap_encode(t, q, p[0], p[1], p[2], mf._COVARIANCE_UNKNOWN if cov is None else cov)
        want = mf._pack(ref, msg)
        # THEN the bytes, the sequence and the counters are the same
        assert got == want, k
        assert (fast.seq, fast.total_packets_sent, fast.total_bytes_sent) == (
            ref.seq, ref.total_packets_sent, ref.total_bytes_sent)
    assert mavlink2.MAVLINK_MSG_ID_ATT_POS_MOCAP == got[7] | got[8] << 8 | got[9] << 16


def test_a_signing_sender_is_encoded_by_pymavlink():
    from flightstack.mavlink.signing import setup_signing

    mav = mf.make_mav(9)
    setup_signing(mav, bytes(range(32)), sign_outgoing=True, allow_unsigned=False)
    frame = mf.encode_att_pos_mocap(mav, 1, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
    assert frame[2] & 0x01 and len(frame) == 10 + frame[1] + 2 + 13  # signed: incompat flag and 13-byte signature
