"""A fast path for framing and sending the vehicle's own unsigned MAVLink 2 messages, byte-identical to pymavlink's.

pymavlink's `MAVLink.send(msg)` packs every message through generic code (a header object per frame, the wire
version parsed from a string, a bytearray grown three times, a CRC object): ~10 µs of a ~15 µs send here, most of
the telemetry's cost at the default stream rates (~120 messages per simulated second). `send` below frames the same
message with one precompiled struct and one CRC call:

- the payload is the message class's struct over its fields in pymavlink's wire order (`payload_packer`, the
  expression of the class's generated `pack`, built once per class), extension fields included;
- MAVLink 2 framing: trailing zero bytes of the payload stripped (at least one byte kept), the 10-byte header
  (0xFD, length, incompat 0, compat 0, sequence, system, component, 24-bit message id), the payload, then the
  CRC-16/MCRF4XX of everything after the magic byte plus the message's CRC_EXTRA, little-endian;
- the frame goes out through the connection's own `write` (udpin clients, broadcast address learning unchanged),
  and the MAVLink object's sequence and counters advance as pymavlink's `send` advances them; the message keeps
  its `_payload`, `_msgbuf` (bytes) and `_crc` (what the .tlog and `get_msgbuf()` read).

The vehicle's telemetry skips pymavlink's message objects altogether (`Encoders`, `Packed`): `Encoders().attitude(
time_boot_ms, roll, ...)` takes the arguments of pymavlink's `attitude_encode` and returns the payload already packed
(the class's struct over the values in wire order, trailing zeros stripped) with its id and CRC_EXTRA; framing it
per link is then one header pack, one CRC call and a concatenation. A built message is shared by every link.

Anything else takes pymavlink's own path: a signed link (the signature needs pymavlink's signing state), a send
callback, MAVLink 1 framing, a message class the dialect did not generate (a hand-written one packs itself). There
a `Packed` becomes pymavlink's own message first (`Packed.to_message`: the unsigned frame decoded by pymavlink), so
the signature is pymavlink's. `tests/test_mavlink_fastpack.py` holds every message of the dialect, with random field
values, and every streamed message of a real flight to pymavlink's bytes, signed and unsigned.
"""

from __future__ import annotations

import inspect
import keyword
import re
import struct
from collections.abc import Callable
from typing import Any

from flightstack.mavlink import mavlink as M

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_V2 = float(M.WIRE_PROTOCOL_VERSION) == 2.0
_mcrf4xx = getattr(M, "mcrf4xx", None)  # fastcrc's CRC-16/MCRF4XX, as pymavlink uses it when installed
_EXTRA_BYTE = tuple(bytes((i,)) for i in range(256))  # CRC_EXTRA as the one byte the CRC ends with
_FORMAT_ITEM = re.compile(r"(\d*)([xcbB?hHiIlLqQnNefdspP])")


def _crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (the MAVLink X.25 checksum) of data, continued from crc (0xFFFF: a new one)."""
    if _mcrf4xx is not None:
        return _mcrf4xx(data, crc)
    x = M.x25crc()
    x.crc = crc
    x.accumulate(data)
    return x.crc


#: `_crc16` itself where fastcrc is installed (its mcrf4xx takes the same arguments): no Python frame per CRC.
_crc16_fn: Callable[[bytes, int], int] = _mcrf4xx if _mcrf4xx is not None else _crc16


def payload_packer(cls: type) -> Callable[[Any], bytes]:
    """A function msg -> the full (unstripped) payload of a pymavlink message class, the same expression its
    generated `pack` evaluates: the class's struct over its fields in wire order (`ordered_fieldnames`), a
    numeric array field element by element (`array_lengths`), a char array (format "Ns") as the one bytes value
    pymavlink keeps in `_<name>_raw`."""
    items = _FORMAT_ITEM.findall(cls.unpacker.format)
    if len(items) != len(cls.ordered_fieldnames):
        raise ValueError(f"{cls.__name__}: {len(items)} format items for {len(cls.ordered_fieldnames)} fields")
    parts = []
    for name, n, (_, kind) in zip(cls.ordered_fieldnames, cls.array_lengths, items):
        if not name.isidentifier():
            raise ValueError(f"{cls.__name__}: field {name!r}")
        if kind == "s":  # pymavlink keeps a char array's bytes as given in _<name>_raw (<name> is its text)
            parts.append(f"m._{name}_raw")
        elif n:
            parts += [f"m.{name}[{i}]" for i in range(n)]
        else:
            parts.append(f"m.{name}")
    # evaluated once per message class, from pymavlink's own field names (checked identifiers above)
    return eval(f"lambda m, _pack=_pack: _pack({', '.join(parts)})", {"_pack": cls.unpacker.pack})  # noqa: S307


class Packed:
    """One message of the dialect packed from its field values (`Encoders`): the message id, the MAVLink 2 payload
    (trailing zero bytes stripped, at least one kept), the class's CRC_EXTRA and the class. It answers what the
    endpoint and the .tlog ask of a sent message (`get_msgId`, `get_payload`, `get_type`)."""

    __slots__ = ("msgid", "payload", "crc_extra", "cls")

    def __init__(self, msgid: int, payload: bytes, crc_extra: int, cls: type):
        self.msgid = msgid
        self.payload = payload
        self.crc_extra = crc_extra
        self.cls = cls

    def get_msgId(self) -> int:  # noqa: N802  pymavlink's name
        return self.msgid

    def get_payload(self) -> bytes:
        return self.payload

    def get_type(self) -> str:
        return self.cls.msgname

    def frame(self, seq: int, system: int, component: int) -> bytes:
        """The unsigned MAVLink 2 frame (what pymavlink sends for this message with that sequence and ids): the
        10-byte header, the payload, the CRC-16/MCRF4XX of all after the magic byte and CRC_EXTRA, little-endian."""
        mid = self.msgid
        payload = self.payload
        body = _HEADER.pack(253, len(payload), 0, 0, seq, system, component, mid & 0xFFFF, mid >> 16) + payload
        return body + _CRC.pack(_crc16_fn(body[1:] + _EXTRA_BYTE[self.crc_extra], 0xFFFF))

    def to_message(self) -> Any:
        """The same message as pymavlink's own object (its class, its field values): the unsigned frame decoded by
        a parser without signing. For the paths that need pymavlink's `send` (a signed link)."""
        return M.MAVLink(None).decode(bytearray(self.frame(0, 0, 0)))


def encoder(cls: type) -> Callable[..., Packed]:
    """A function with the arguments of pymavlink's `<name>_encode` for message class `cls` (its `fieldnames`, in
    that order) returning the message as a `Packed`: the payload is the class's struct over the values in wire
    order (`ordered_fieldnames`; a numeric array element by element, a char array as the bytes given), the
    expression of the class's generated `pack`, so the bytes and the errors (struct.error on a value out of range)
    are pymavlink's."""
    items = _FORMAT_ITEM.findall(cls.unpacker.format)
    if len(items) != len(cls.ordered_fieldnames):
        raise ValueError(f"{cls.__name__}: {len(items)} format items for {len(cls.ordered_fieldnames)} fields")
    for name in cls.fieldnames:
        if not name.isidentifier() or keyword.iskeyword(name):
            raise ValueError(f"{cls.__name__}: field {name!r}")
    # the extension fields' defaults (0, or an array of 0) as pymavlink's <name>_encode has them
    params = list(inspect.signature(getattr(M.MAVLink, f"{cls.msgname.lower()}_encode")).parameters.values())[1:]
    if [p.name for p in params] != list(cls.fieldnames):
        raise ValueError(f"{cls.__name__}: encode arguments {[p.name for p in params]} != {cls.fieldnames}")
    defaults = tuple(p.default for p in params if p.default is not inspect.Parameter.empty)
    parts = []
    for name, n, (_, kind) in zip(cls.ordered_fieldnames, cls.array_lengths, items):
        if kind == "s" or not n:
            parts.append(name)
        else:
            parts += [f"{name}[{i}]" for i in range(n)]
    src = (f"def encode({', '.join(cls.fieldnames)}):\n"
           f"    p = _pack({', '.join(parts)})\n"
           "    if p[-1] == 0:\n"
           "        p = p.rstrip(b'\\0') or p[:1]\n"
           "    return _Packed(_mid, p, _extra, _cls)\n")
    scope: dict[str, Any] = {"_pack": cls.unpacker.pack, "_Packed": Packed, "_mid": cls.id,
                             "_extra": cls.crc_extra, "_cls": cls}
    # compiled once per message class, from pymavlink's own field names (checked identifiers above)
    exec(src, scope)  # noqa: S102
    encode = scope["encode"]
    encode.__defaults__ = defaults or None
    return encode


class Encoders:
    """`Encoders().<name>(...)`: the encoder (`encoder`) of the dialect's message <name> (lower case, as pymavlink's
    `<name>_encode`), built at its first use and kept on this object."""

    def __getattr__(self, name: str) -> Callable[..., Packed]:
        cls = getattr(M, f"MAVLink_{name}_message", None)
        if cls is None or name.startswith("_"):
            raise AttributeError(name)
        enc = encoder(cls)
        setattr(self, name, enc)
        return enc


class Framer:
    """Frames and sends unsigned MAVLink 2 messages as pymavlink does (module docstring); one per endpoint, with
    its cache of payload packers per message class."""

    def __init__(self) -> None:
        # per message class: its payload packer, or None for a class the dialect did not generate (a hand-written
        # message with its own `pack`, e.g. ftp.ComponentMetadataMessage: pymavlink's path)
        self._packers: dict[type, Callable[[Any], bytes] | None] = {}

    def packer(self, cls: type) -> Callable[[Any], bytes] | None:
        """The payload packer of a message class (None: not one the dialect generated)."""
        try:
            return self._packers[cls]
        except KeyError:
            pack = payload_packer(cls) if cls.__module__ == M.__name__ else None
            self._packers[cls] = pack
            return pack

    def frame_v2(self, msg: Any, seq: int, system: int, component: int) -> bytes:
        """The unsigned MAVLink 2 frame of `msg` (what pymavlink's `msg.pack(mav)` returns for a MAVLink object
        with that sequence and ids and signing off); sets msg._payload, _msgbuf, _crc and the header's fields as
        pymavlink does."""
        pack = self.packer(type(msg))
        if pack is None:
            raise TypeError(f"{type(msg).__name__}: not a message class of the dialect")
        payload = pack(msg)
        if payload[-1] == 0:  # trailing zero bytes stripped, at least one kept
            payload = payload.rstrip(b"\0") or payload[:1]
        plen = len(payload)
        h = msg._header
        mid = h.msgId
        body = _HEADER.pack(253, plen, 0, 0, seq, system, component, mid & 0xFFFF, mid >> 16) + payload
        # one CRC over everything after the magic byte and then the message's CRC_EXTRA byte
        crc = _crc16(body[1:] + _EXTRA_BYTE[msg.crc_extra])
        frame = body + _CRC.pack(crc)
        h.mlen, h.seq, h.srcSystem, h.srcComponent, h.incompat_flags, h.compat_flags = plen, seq, system, component, 0, 0
        msg._payload = payload
        msg._crc = crc
        msg._msgbuf = frame
        return frame

    def send(self, mav: Any, msg: Any) -> bytes:
        """What `mav.send(msg)` does, through the fast framing when it applies (see the module docstring); msg a
        pymavlink message or a `Packed`. Returns the frame written (what the .tlog records)."""
        if not fast_path_applies(mav):
            if type(msg) is Packed:
                msg = msg.to_message()
            mav.send(msg)
            return bytes(msg.get_msgbuf())
        if type(msg) is Packed:
            buf = msg.frame(mav.seq, mav.srcSystem, mav.srcComponent)
        elif self.packer(type(msg)) is None:
            mav.send(msg)
            return bytes(msg.get_msgbuf())
        else:
            buf = self.frame_v2(msg, mav.seq, mav.srcSystem, mav.srcComponent)
        mav.file.write(buf)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return buf

    def send_many(self, mav: Any, msgs: list[Any]) -> list[bytes]:
        """What `mav.send(msg)` for each of msgs does, as one write: the frames (consecutive sequence numbers)
        concatenated in one datagram, so a tick's few telemetry messages cost one system call (MAVLink readers
        parse every frame of a datagram; mavlink-router and MAVProxy pack them so). One message, or anything
        the fast path does not frame: one `send` each. Returns the frames, in order."""
        if len(msgs) < 2 or not fast_path_applies(mav):
            return [self.send(mav, msg) for msg in msgs]
        seq, system, component = mav.seq, mav.srcSystem, mav.srcComponent
        frames = []
        header, crc_pack, crc16, extra_byte = _HEADER.pack, _CRC.pack, _crc16_fn, _EXTRA_BYTE
        for msg in msgs:
            if type(msg) is Packed:  # Packed.frame written out (the telemetry's frames: one call fewer each)
                mid = msg.msgid
                payload = msg.payload
                body = header(253, len(payload), 0, 0, seq, system, component, mid & 0xFFFF, mid >> 16) + payload
                frames.append(body + crc_pack(crc16(body[1:] + extra_byte[msg.crc_extra], 0xFFFF)))
            elif self.packer(type(msg)) is not None:
                frames.append(self.frame_v2(msg, seq, system, component))
            else:  # a hand-written message class packs itself: the batch one `send` each (nothing written yet)
                return [self.send(mav, m) for m in msgs]
            seq = (seq + 1) % 256
        buf = b"".join(frames)
        mav.file.write(buf)
        mav.seq = seq
        mav.total_packets_sent += len(msgs)
        mav.total_bytes_sent += len(buf)
        return frames


def fast_path_applies(mav: Any) -> bool:
    """The fast path frames exactly what pymavlink would on this MAVLink object: MAVLink 2, unsigned, no send
    callback."""
    return _V2 and not mav.signing.sign_outgoing and mav.send_callback is None
