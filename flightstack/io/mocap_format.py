"""The mocap wire format: MAVLink 2 ATT_POS_MOCAP / VISION_POSITION_ESTIMATE, and mocap axis conventions.

One module owns the format; the stack's receiver (`flightstack.io.mocap`) and the SITL emitter
(`sim.world.mocap_emitter`) both use it, so existing MAVLink mocap bridges (MAVProxy's optitrack module, PX4-style
vision bridges) work unchanged. The axis conventions below are also those of the NatNet input
(`flightstack.io.natnet`, Motive directly): Motive streams Y-up (`yup`) unless its Up Axis is set to Z (`zup`), and
sends quaternions as (qx, qy, qz, qw), which that module reorders to (w, x, y, z) before `to_stack`.

Messages (MAVLink common.xml):
- ATT_POS_MOCAP (id 138): time_usec, q (w, x, y, z), x, y, z in metres, NED world / FRD body per the spec,
  covariance[21] (extension; NaN in the first element means "unknown").
- VISION_POSITION_ESTIMATE (id 102): usec, x, y, z (m), roll, pitch, yaw (rad, ZYX Euler), covariance[21],
  reset_counter.

Axis conventions. The stack's world frame is NWU (x north/forward, y west/left, z up, as in the paper's (2)) and its body
frame FLU (x forward, y left, z up). A mocap system
expresses both its world frame and the rigid body's own axes in one convention; a convention is a proper
rotation C (3x3, det +1) with

    p_stack = C p_mocap,      R_stack = C R_mocap C^T,      i.e. q_stack = q_C (x) q_mocap (x) q_C^-1.

The vector part of a quaternion transforms like a vector under that similarity and w is unchanged, so the
code applies C to (x, y, z) of the quaternion directly. All built-in C are signed permutations, so the
conversion is exact in floating point and `from_stack` inverts `to_stack` bit for bit.
"""

from __future__ import annotations

import binascii
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

# The v20 dialect module always frames MAVLink 2 (WIRE_PROTOCOL_VERSION "2.0"); the MAVLINK20 environment
# variable (which pymavlink reads at import to choose MAVLink 2 over its default, MAVLink 1) only matters to
# pymavlink.mavutil, which this module does not use.
from pymavlink.dialects.v20 import common as mavlink2

from flightstack.rotation import euler_to_quat, matrix_to_quat, quat_to_euler

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

ATT_POS_MOCAP = "ATT_POS_MOCAP"
VISION_POSITION_ESTIMATE = "VISION_POSITION_ESTIMATE"
MOCAP_MESSAGES = (ATT_POS_MOCAP, VISION_POSITION_ESTIMATE)

#: MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY: the component id an external pose source usually sends from.
DEFAULT_SOURCE_COMPONENT = mavlink2.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY

# Covariance "unknown" per common.xml: NaN in the first element. MAVLink 2 truncates trailing zero bytes, so
# this costs 4 bytes on the wire (48 -> 52 bytes for ATT_POS_MOCAP).
_COVARIANCE_UNKNOWN = [math.nan] + [0.0] * 20


# ------------------------------------------------------------------------------------------------------------
# Axis conventions
# ------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AxisMap:
    """A mocap axis convention: p_stack = matrix . p_mocap (rows), q_stack = q_c (x) q_mocap (x) q_c^-1."""

    name: str
    matrix: Mat3  # C, rows; proper rotation
    q_c: Quat  # the same rotation as a unit quaternion (w >= 0)


def make_axis_map(name: str, matrix: Sequence[Sequence[float]]) -> AxisMap:
    """Build an AxisMap from a 3x3 matrix (rows, p_stack = C p_mocap); raises ValueError unless C is a
    proper rotation (orthonormal to 1e-9, det +1)."""
    rows = tuple(tuple(float(v) for v in row) for row in matrix)
    if len(rows) != 3 or any(len(r) != 3 for r in rows):
        raise ValueError(f"axis map {name!r}: matrix must be 3x3")
    for i in range(3):
        for j in range(3):
            dot = sum(rows[i][k] * rows[j][k] for k in range(3))
            if abs(dot - (1.0 if i == j else 0.0)) > 1e-9:
                raise ValueError(f"axis map {name!r}: matrix is not orthonormal")
    (a, b, c), (d, e, f), (g, h, i) = rows
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if abs(det - 1.0) > 1e-9:
        raise ValueError(f"axis map {name!r}: det = {det:g}, a mirror is not a rotation")
    m: Mat3 = (rows[0], rows[1], rows[2])  # type: ignore[assignment]
    return AxisMap(name=name, matrix=m, q_c=matrix_to_quat(m))


# ned: the MAVLink spec (x north/forward, y east/right, z down; body FRD). The same frame as NWU/FLU rotated
# by 180 deg about x: x stays, y and z flip, pitch and yaw flip sign.
_NED = make_axis_map("ned", ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)))
# nwu / zup: Vicon-style z-up, x forward, y left: already the stack's frame.
_NWU = make_axis_map("nwu", ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))
# yup: OptiTrack Motive default (x forward, y up, z right; Motive streams Y-up unless its Up axis is set to Z).
# PX4's external-vision docs map Motive to NED as x=x, y=z, z=-y; composed with NED -> NWU (y, z flip): NWU = (x, -z, y), a +90 deg turn about x.
_YUP = make_axis_map("yup", ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)))

#: The named conventions accepted by the YAML key `mocap.axes`.
AXES: dict[str, AxisMap] = {
    "ned": _NED,
    "nwu": _NWU,
    "zup": AxisMap(name="zup", matrix=_NWU.matrix, q_c=_NWU.q_c),
    "yup": _YUP,
}


def axis_map(axes: str | AxisMap) -> AxisMap:
    """Resolve a convention name (`ned`, `nwu`, `zup`, `yup`) or pass an AxisMap through."""
    if isinstance(axes, AxisMap):
        return axes
    try:
        return AXES[axes]
    except KeyError:
        raise ValueError(f"unknown mocap axis convention {axes!r}; expected one of {sorted(AXES)}") from None


def to_stack(axes: str | AxisMap, position: Sequence[float], q_wxyz: Sequence[float]) -> tuple[Vec3, Quat]:
    """Mocap-convention pose -> stack pose: position (m) in NWU and q (w, x, y, z) body FLU -> world NWU."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = axis_map(axes).matrix
    px, py, pz = position
    w, x, y, z = q_wxyz
    return (
        (a00 * px + a01 * py + a02 * pz, a10 * px + a11 * py + a12 * pz, a20 * px + a21 * py + a22 * pz),
        (w, a00 * x + a01 * y + a02 * z, a10 * x + a11 * y + a12 * z, a20 * x + a21 * y + a22 * z),
    )


def from_stack(axes: str | AxisMap, position: Sequence[float], q_wxyz: Sequence[float]) -> tuple[Vec3, Quat]:
    """Stack pose (NWU, q body FLU -> NWU) -> mocap convention: the exact inverse of `to_stack` (C^T)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = axis_map(axes).matrix
    px, py, pz = position
    w, x, y, z = q_wxyz
    return (
        (a00 * px + a10 * py + a20 * pz, a01 * px + a11 * py + a21 * pz, a02 * px + a12 * py + a22 * pz),
        (w, a00 * x + a10 * y + a20 * z, a01 * x + a11 * y + a21 * z, a02 * x + a12 * y + a22 * z),
    )


# ------------------------------------------------------------------------------------------------------------
# Encoding
# ------------------------------------------------------------------------------------------------------------


def make_mav(source_system: int, source_component: int = DEFAULT_SOURCE_COMPONENT) -> mavlink2.MAVLink:
    """A pymavlink MAVLink 2 (common dialect) object for encoding, with the sender's ids."""
    return mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)


def _pack(mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message) -> bytes:
    buf = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256  # what MAVLink.send() does; pack() alone does not advance the sequence
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(buf)
    return buf


def _pack_unsigned(mav: mavlink2.MAVLink, msg_id: int, crc_extra: bytes, payload: bytes) -> bytes:
    """An unsigned MAVLink 2 frame exactly as pymavlink's MAVLink_message._pack builds it (trailing zero bytes of
    the payload trimmed, at least one kept; header '<BBBBBBBHB'; X.25 CRC with CRC-extra), with _pack's sequence
    and counters."""
    return _pack_body(mav, msg_id, crc_extra, payload.rstrip(b"\x00") or payload[:1])


def _pack_body(mav: mavlink2.MAVLink, msg_id: int, crc_extra: bytes, body: bytes) -> bytes:
    """`_pack_unsigned` of a payload already trimmed of its trailing zero bytes (body)."""
    header = _MAV2_HEADER_STRUCT.pack(_MAV2_MAGIC, len(body), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                                      msg_id & 0xFFFF, msg_id >> 16)
    crc = mavlink_crc(header[1:] + body + crc_extra)
    buf = header + body + _CRC_STRUCT.pack(crc)
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(buf)
    return buf


def encode_att_pos_mocap(
    mav: mavlink2.MAVLink,
    time_usec: int,
    position_mocap: Sequence[float],
    q_mocap: Sequence[float],
    covariance: Sequence[float] | None = None,
) -> bytes:
    """One ATT_POS_MOCAP frame (bytes). time_usec: sender timestamp (µs); position (m) and q (w, x, y, z) in
    the mocap convention (NED/FRD per the spec); covariance: 21 floats, None = unknown (NaN first element)."""
    cov = _COVARIANCE_UNKNOWN if covariance is None else list(covariance)
    if not mav.signing.sign_outgoing:  # the bytes pymavlink would build, ~5x faster (struct + crc_hqx)
        q = q_mocap
        if covariance is None:
            # The unknown covariance is a NaN and 20 zeros, which MAVLink 2 trims: the trimmed payload is the head
            # (time, q, position) and the NaN, packed as such (no 120-byte pack to trim again; every SITL pose)
            return _pack_body(mav, _ATT_POS_MOCAP_ID, _ATT_POS_MOCAP_CRC_EXTRA, _ATT_POS_MOCAP_HEAD.pack(
                int(time_usec), float(q[0]), float(q[1]), float(q[2]), float(q[3]), float(position_mocap[0]),
                float(position_mocap[1]), float(position_mocap[2])) + _COVARIANCE_UNKNOWN_TRIMMED)
        return _pack_unsigned(mav, _ATT_POS_MOCAP_ID, _ATT_POS_MOCAP_CRC_EXTRA, _ATT_POS_MOCAP_STRUCT.pack(
            int(time_usec), float(q[0]), float(q[1]), float(q[2]), float(q[3]), float(position_mocap[0]),
            float(position_mocap[1]), float(position_mocap[2]), *cov))
    msg = mav.att_pos_mocap_encode(
        int(time_usec),
        [float(v) for v in q_mocap],
        float(position_mocap[0]),
        float(position_mocap[1]),
        float(position_mocap[2]),
        cov,
    )
    return _pack(mav, msg)


def encode_vision_position_estimate(
    mav: mavlink2.MAVLink,
    time_usec: int,
    position_mocap: Sequence[float],
    q_mocap: Sequence[float],
    covariance: Sequence[float] | None = None,
    reset_counter: int = 0,
) -> bytes:
    """One VISION_POSITION_ESTIMATE frame (bytes). The attitude goes out as ZYX Euler angles (rad) of q_mocap
    (for `ned` these are the usual NED/FRD roll, pitch, yaw). reset_counter: bump when the origin jumps."""
    roll, pitch, yaw = quat_to_euler(
        (float(q_mocap[0]), float(q_mocap[1]), float(q_mocap[2]), float(q_mocap[3]))
    )
    cov = _COVARIANCE_UNKNOWN if covariance is None else list(covariance)
    msg = mav.vision_position_estimate_encode(
        int(time_usec),
        float(position_mocap[0]),
        float(position_mocap[1]),
        float(position_mocap[2]),
        roll,
        pitch,
        yaw,
        cov,
        int(reset_counter),
    )
    return _pack(mav, msg)


# ------------------------------------------------------------------------------------------------------------
# Parsing
# ------------------------------------------------------------------------------------------------------------


@dataclass(slots=True)
class ParseCounters:
    """Frames rejected by the parser, by kind (counts since start)."""

    bad_crc: int = 0  # a complete frame whose checksum (with CRC-extra) did not match
    garbage: int = 0  # bytes that do not start a MAVLink frame (counted once per run of junk)
    truncated: int = 0  # a datagram that ended inside a frame
    unknown_msg: int = 0  # a well-formed frame with a message id the common dialect does not have
    malformed: int = 0  # other decoder errors (bad incompat flags, unpack errors)
    ignored_msg: int = 0  # valid MAVLink messages that are not mocap poses (e.g. HEARTBEAT)
    unsigned: int = 0  # signing on: an unsigned frame (dropped: anyone on the network could have sent it)
    bad_signature: int = 0  # signing on: wrong key, altered frame, or replay (timestamp not newer)


#: One decoded pose: (msg_name, srcSystem, time_usec, position (m), q (w, x, y, z)), in the mocap convention.
RawPose = tuple[str, int, int, Vec3, Quat]

_NAN_Q: Quat = (math.nan, math.nan, math.nan, math.nan)
_HEADER_LEN_V1 = 6  # pymavlink's HEADER_LEN_V1; its parser's idle expected_length is this + 2


# The one-frame fast paths of MocapParser (see there) and of encode_att_pos_mocap: a datagram that is exactly one unsigned MAVLink 2
# ATT_POS_MOCAP frame with a good checksum is decoded with struct, the way pymavlink decodes it (zero-trimmed
# payload padded back to its full 120 bytes, then '<Q4ffff21f'); anything else goes through pymavlink.
_MAV2_MAGIC = 0xFD
_MAV2_HEADER = 10  # magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)
_ATT_POS_MOCAP_ID = mavlink2.MAVLINK_MSG_ID_ATT_POS_MOCAP
_ATT_POS_MOCAP_CRC_EXTRA = bytes([mavlink2.MAVLink_att_pos_mocap_message.crc_extra])
_ATT_POS_MOCAP_LEN = mavlink2.MAVLink_att_pos_mocap_message.unpacker.size  # 120
_ATT_POS_MOCAP_HEAD = struct.Struct("<Q7f")  # time_usec, q[4], x, y, z: the first 36 payload bytes
_ATT_POS_MOCAP_STRUCT = mavlink2.MAVLink_att_pos_mocap_message.unpacker  # '<Q4ffff21f', the whole payload
_MAV2_HEADER_STRUCT = struct.Struct("<BBBBBBBHB")  # pymavlink's MAVLink_header.pack for MAVLink 2
_CRC_STRUCT = struct.Struct("<H")
_ZEROS = bytes(_ATT_POS_MOCAP_LEN)
#: What is left of the unknown covariance (NaN, then 20 zeros) after MAVLink 2's trim of trailing zero bytes: the
#: NaN (its last byte, 0x7F, is not zero)
_COVARIANCE_UNKNOWN_TRIMMED = struct.pack("<f", _COVARIANCE_UNKNOWN[0])
#: Bit-reversal of a byte: MAVLink's CRC-16/MCRF4XX is CRC-CCITT (binascii.crc_hqx, C speed) on reflected bits.
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_ATT_POS_MOCAP_ID3 = _ATT_POS_MOCAP_ID.to_bytes(3, "little")  # a MAVLink 2 msgid: 3 bytes, little-endian
_ATT_POS_MOCAP_CRC_EXTRA_REV = _ATT_POS_MOCAP_CRC_EXTRA.translate(_REV8)


def mavlink_crc(data: bytes) -> int:
    """MAVLink's X.25 checksum (CRC-16/MCRF4XX: poly 0x1021 reflected, init 0xFFFF) of data (the frame from the
    length byte to the end of the payload, then the message's CRC-extra byte)."""
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


def _fast_att_pos_mocap(datagram: bytes | bytearray | memoryview) -> RawPose | None:
    """The pose of a datagram that is exactly one unsigned, well-formed MAVLink 2 ATT_POS_MOCAP frame; None
    for anything else (the caller then parses it with pymavlink, which counts what is wrong with it).

    Per datagram (~1 µs here): one copy to bytes (indexing bytes is cheaper than a memoryview), the msgid compared
    as its three bytes, the CRC over the bit-reversed frame without building the header + payload + CRC-extra
    string (crc_hqx continues over the reversed CRC-extra byte), and the head unpacked from the frame itself."""
    frame = bytes(datagram)
    size = len(frame)
    if size < _MAV2_HEADER + 2 or frame[0] != _MAV2_MAGIC:
        return None
    n = frame[1]
    if size != _MAV2_HEADER + n + 2 or n > _ATT_POS_MOCAP_LEN or frame[2] != 0 or frame[7:10] != _ATT_POS_MOCAP_ID3:
        return None
    c = binascii.crc_hqx(_ATT_POS_MOCAP_CRC_EXTRA_REV, binascii.crc_hqx(frame[1:-2].translate(_REV8), 0xFFFF))
    if (_REV8[c & 0xFF] << 8) | _REV8[c >> 8] != frame[-2] | (frame[-1] << 8):
        return None
    if n < 36:  # MAVLink 2 trims the payload's trailing zeros: pad the head back
        t_us, qw, qx, qy, qz, x, y, z = _ATT_POS_MOCAP_HEAD.unpack_from(frame[_MAV2_HEADER:-2] + _ZEROS[: 36 - n])
    else:
        t_us, qw, qx, qy, qz, x, y, z = _ATT_POS_MOCAP_HEAD.unpack_from(frame, _MAV2_HEADER)
    return (ATT_POS_MOCAP, frame[5], t_us, (x, y, z), (qw, qx, qy, qz))


class MocapParser:
    """Turns one UDP datagram into the mocap poses it carries, counting what it rejects.

    Wraps a pymavlink MAVLink 2 parser with robust_parsing=True, which returns MAVLink_bad_data objects
    for junk bytes ("Bad prefix") and bad checksums ("invalid MAVLink CRC ...") and MAVLink_unknown objects
    for ids outside the dialect, instead of raising (checked in tests/test_mocap_format.py). A datagram is
    self-contained: a partial frame left at its end is counted as truncated and discarded, so it cannot be
    spliced with the next datagram (pymavlink would otherwise keep it buffered).

    Non-finite values are returned as they are (the receiver rejects them). For VISION_POSITION_ESTIMATE the
    Euler angles are converted to a quaternion (ZYX); a non-finite angle gives an all-NaN quaternion.

    signing_key: the 32-byte MAVLink 2 signing secret; given, only frames validly signed with it and newer than
    the last of their stream are decoded (flightstack.mavlink.signing); unsigned ones count as `unsigned`, the
    rest as `bad_signature`. None: no signing check.
    """

    def __init__(self, counters: ParseCounters | None = None, signing_key: bytes | None = None) -> None:
        self.counters = counters if counters is not None else ParseCounters()
        self._mav = mavlink2.MAVLink(None)
        self._mav.robust_parsing = True
        # The one-frame fast path decodes the common case (one unsigned ATT_POS_MOCAP frame per datagram) in ~1 µs
        # instead of pymavlink's ~10 µs (on a Pi ~10x both); with signing every frame goes through pymavlink.
        self._fast = signing_key is None
        if signing_key is not None:
            from flightstack.mavlink.signing import setup_signing

            setup_signing(self._mav, signing_key, sign_outgoing=False, allow_unsigned=False)
        self._out: list[RawPose] = []

    def parse(self, datagram: bytes | bytearray | memoryview) -> list[RawPose]:
        """Poses in `datagram`, in order. The returned list is reused by the next call: copy it to keep it."""
        out = self._out
        out.clear()
        if self._fast:
            pose = _fast_att_pos_mocap(datagram)
            if pose is not None:
                out.append(pose)
                return out
        mav = self._mav
        msgs = mav.parse_buffer(datagram)
        if mav.buf_len() > 0:
            # The datagram ended inside a frame; a UDP datagram is never continued by the next one.
            self.counters.truncated += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = _HEADER_LEN_V1 + 2
        if msgs is None:
            return out
        c = self.counters
        for m in msgs:
            mid = m.get_msgId()
            if mid == mavlink2.MAVLINK_MSG_ID_ATT_POS_MOCAP:
                q = m.q
                out.append(
                    (
                        ATT_POS_MOCAP,
                        m.get_srcSystem(),
                        m.time_usec,
                        (m.x, m.y, m.z),
                        (q[0], q[1], q[2], q[3]),
                    )
                )
            elif mid == mavlink2.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE:
                r, p, y = m.roll, m.pitch, m.yaw
                if math.isfinite(r) and math.isfinite(p) and math.isfinite(y):
                    qv = euler_to_quat(r, p, y)
                else:
                    qv = _NAN_Q
                out.append((VISION_POSITION_ESTIMATE, m.get_srcSystem(), m.usec, (m.x, m.y, m.z), qv))
            elif mid == mavlink2.MAVLINK_MSG_ID_BAD_DATA:
                reason = m.reason
                if reason == "Bad prefix":
                    c.garbage += 1
                elif reason.startswith("invalid MAVLink CRC"):
                    c.bad_crc += 1
                elif reason == "Invalid signature":
                    data = m.data
                    if len(data) > 2 and data[0] == 0xFD and data[2] & 0x01:
                        c.bad_signature += 1
                    else:
                        c.unsigned += 1
                else:
                    c.malformed += 1
            elif mid == mavlink2.MAVLINK_MSG_ID_UNKNOWN:
                c.unknown_msg += 1
            else:
                c.ignored_msg += 1
        return out
