"""A read-only MAVLink FTP server (FILE_TRANSFER_PROTOCOL, message 110) for the component-metadata files, and the
COMPONENT_METADATA message that points QGroundControl at them.

Files served (`metadata_files`): `etc/flightstack/general.json` (the general metadata: version 1, one entry of type
1 PARAMETER with its uri and fileCrc, which QGC requires) and `etc/flightstack/parameters.json` (QGC's parameter
metadata, flightstack/config/param_metadata.py). COMPONENT_METADATA (397: time_boot_ms u32, file_crc u32, uri
char[100]; CRC extra 182) carries `mftp://etc/flightstack/general.json` and the general file's CRC. The CRCs are
PX4's (reflected CRC-32 0xEDB88320, initial 0, no final XOR: `zlib.crc32(d, 0xFFFFFFFF) ^ 0xFFFFFFFF`); QGC uses
them as cache keys only, and they change whenever a file does (a file is generated from the configuration).

The payload (bytes of `payload[251]`): seq u16, session u8, opcode u8, size u8, req_opcode u8, burst_complete u8,
padding u8, offset u32, data[239]. Replies carry the request's seq + 1 (a burst counts up from there), echo the
request's session, and go to the sender's system and component. Opcodes, as QGC, MAVProxy and pymavlink's mavftp
use them:

| op | name | answer |
|---|---|---|
| 0 | None | ACK |
| 1, 2 | TerminateSession, ResetSessions | ACK (the session, or all, closed) |
| 3 | ListDirectory | entries `F<name>\\t<size>\\0` / `D<name>\\0` from entry `offset`, NAK EOF past the end |
| 4 | OpenFileRO | ACK size 4, data = the file's length (u32); NAK FileNotFound (10) otherwise, at once for MAVProxy's `@PARAM/param.pck` so it falls back to the parameter protocol |
| 5 | ReadFile | ACK with up to `size` bytes at `offset`; NAK EOF (6) at or past the end |
| 14 | CalcFileCRC32 | ACK size 4, data = zlib's CRC-32 of the file (pymavlink's `crc`) |
| 15 | BurstReadFile | ACKs of `size` bytes (at most 239) from `offset`, at most BURST_PACKETS per request, burst_complete on the last; NAK EOF at or past the end |
| other | writes, removals, ... | NAK UnknownCommand (7): the server is read-only |

Paths: leading slashes and trailing NULs are stripped (QGC sends `/etc/...`, MAVSDK `etc/...`). A request resent
with the same seq by the same sender gets the same answer again.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Callable
from typing import Any

from flightstack.mavlink import mavlink as M

PAYLOAD_BYTES = 251
HEADER_BYTES = 12
DATA_BYTES = PAYLOAD_BYTES - HEADER_BYTES
#: Packets per BurstReadFile request: the client asks again at the new offset after burst_complete, so a whole
#: file never goes out in one tick.
BURST_PACKETS = 16
MAX_SESSIONS = 8

ACK, NAK = 128, 129
OP_NONE, OP_TERMINATE, OP_RESET, OP_LIST, OP_OPEN_RO, OP_READ, OP_CRC32, OP_BURST = 0, 1, 2, 3, 4, 5, 14, 15
ERR_FAIL, ERR_EOF, ERR_UNKNOWN, ERR_NO_SESSIONS, ERR_INVALID_SESSION, ERR_NOT_FOUND = 1, 6, 7, 5, 4, 10

GENERAL_PATH = "etc/flightstack/general.json"
PARAMS_PATH = "etc/flightstack/parameters.json"


def px4_crc(data: bytes) -> int:
    """The metadata CRC as PX4 and QGC compute it (module docstring)."""
    return zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF


def metadata_files(params_doc: dict[str, Any]) -> dict[str, bytes]:
    """The served files: the parameter metadata document and the general file that points at it."""
    params = json.dumps(params_doc, separators=(",", ":")).encode()
    general = {"version": 1, "vendorName": "flightstack", "modelName": "quadrotor",
               "metadataTypes": [{"type": 1, "uri": f"mftp://{PARAMS_PATH}", "fileCrc": px4_crc(params)}]}
    return {GENERAL_PATH: json.dumps(general, separators=(",", ":")).encode(), PARAMS_PATH: params}


class ComponentMetadataMessage(M.MAVLink_message):
    """COMPONENT_METADATA (397), in no dialect pymavlink 2.4 bundles: time_boot_ms (ms), file_crc (the general
    file's CRC), uri (char[100], the general file's MAVLink FTP URI). Packed as pymavlink packs its own messages."""

    id = 397
    msgname = "COMPONENT_METADATA"
    fieldnames = ["time_boot_ms", "file_crc", "uri"]
    ordered_fieldnames = ["time_boot_ms", "file_crc", "uri"]
    fieldtypes = ["uint32_t", "uint32_t", "char"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name = {"time_boot_ms": "ms"}
    native_format = bytearray(b"<IIc")
    orders = [0, 1, 2]
    lengths = [1, 1, 1]
    array_lengths = [0, 0, 100]
    crc_extra = 182
    unpacker = struct.Struct("<II100s")
    instance_field = None
    instance_offset = -1

    def __init__(self, time_boot_ms: int, file_crc: int, uri: bytes | str):
        M.MAVLink_message.__init__(self, ComponentMetadataMessage.id, ComponentMetadataMessage.msgname)
        self._fieldnames = ComponentMetadataMessage.fieldnames
        self._instance_field = ComponentMetadataMessage.instance_field
        self._instance_offset = ComponentMetadataMessage.instance_offset
        self.time_boot_ms = time_boot_ms
        self.file_crc = file_crc
        self.uri = uri.decode() if isinstance(uri, bytes) else uri

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(self.time_boot_ms, self.file_crc,
                                                                  self.uri.encode()[:100]),
                          force_mavlink1=force_mavlink1)


M.mavlink_map.setdefault(ComponentMetadataMessage.id, ComponentMetadataMessage)  # so pymavlink parsers decode it


def _reply(seq: int, session: int, opcode: int, req_opcode: int, offset: int = 0, data: bytes = b"",
           burst_complete: int = 0) -> list[int]:
    payload = bytearray(PAYLOAD_BYTES)
    struct.pack_into("<HBBBBBBI", payload, 0, seq & 0xFFFF, session, opcode, len(data), req_opcode,
                     burst_complete, 0, offset)
    payload[HEADER_BYTES:HEADER_BYTES + len(data)] = data
    return list(payload)


def _nak(seq: int, session: int, req_opcode: int, error: int) -> list[int]:
    return _reply(seq, session, NAK, req_opcode, 0, bytes((error,)))


class FtpServer:
    """Answers FILE_TRANSFER_PROTOCOL requests from `files` (path -> bytes). `handle(payload, sender)` returns the
    reply payloads (each a list of 251 ints), in order."""

    def __init__(self, files: dict[str, bytes]):
        self.files = dict(files)
        self._sessions: dict[int, bytes] = {}
        self._last: dict[tuple[int, int], tuple[int, int, list[list[int]]]] = {}  # sender -> (seq, opcode, replies)

    def handle(self, payload: bytes, sender: tuple[int, int]) -> list[list[int]]:
        if len(payload) < HEADER_BYTES:
            return []
        seq, session, opcode, size, _, _, _, offset = struct.unpack_from("<HBBBBBBI", payload, 0)
        data = bytes(payload[HEADER_BYTES:HEADER_BYTES + min(size, DATA_BYTES)])
        last = self._last.get(sender)
        if last is not None and last[0] == seq and last[1] == opcode:
            return last[2]  # a resend: the same answer
        replies = self._answer(seq + 1, session, opcode, size, offset, data)
        self._last[sender] = (seq, opcode, replies)
        return replies

    def _answer(self, rseq: int, session: int, op: int, size: int, offset: int, data: bytes) -> list[list[int]]:
        if op in (OP_NONE,):
            return [_reply(rseq, session, ACK, op)]
        if op == OP_TERMINATE:
            self._sessions.pop(session, None)
            return [_reply(rseq, session, ACK, op)]
        if op == OP_RESET:
            self._sessions.clear()
            return [_reply(rseq, session, ACK, op)]
        if op == OP_LIST:
            return [self._list(rseq, session, offset, _path(data))]
        if op == OP_OPEN_RO:
            content = self.files.get(_path(data))
            if content is None:
                return [_nak(rseq, session, op, ERR_NOT_FOUND)]
            if session not in self._sessions and len(self._sessions) >= MAX_SESSIONS:
                return [_nak(rseq, session, op, ERR_NO_SESSIONS)]
            self._sessions[session] = content
            return [_reply(rseq, session, ACK, op, 0, struct.pack("<I", len(content)))]
        if op == OP_CRC32:
            content = self.files.get(_path(data))
            if content is None:
                return [_nak(rseq, session, op, ERR_NOT_FOUND)]
            return [_reply(rseq, session, ACK, op, 0, struct.pack("<I", zlib.crc32(content)))]
        if op in (OP_READ, OP_BURST):
            content = self._sessions.get(session)
            if content is None:
                return [_nak(rseq, session, op, ERR_INVALID_SESSION)]
            if offset >= len(content):
                return [_nak(rseq, session, op, ERR_EOF)]
            chunk = min(max(size, 1), DATA_BYTES)
            if op == OP_READ:
                return [_reply(rseq, session, ACK, op, offset, content[offset:offset + chunk])]
            out = []
            pos = offset
            while pos < len(content) and len(out) < BURST_PACKETS:
                piece = content[pos:pos + chunk]
                last = pos + len(piece) >= len(content) or len(out) == BURST_PACKETS - 1
                out.append(_reply(rseq + len(out), session, ACK, op, pos, piece, int(last)))
                pos += len(piece)
            return out
        return [_nak(rseq, session, op, ERR_UNKNOWN)]

    def _list(self, rseq: int, session: int, offset: int, directory: str) -> list[int]:
        prefix = directory.strip("/")
        prefix = prefix + "/" if prefix else ""
        names: dict[str, int | None] = {}
        for path, content in sorted(self.files.items()):
            if path.startswith(prefix):
                head, sep, _ = path[len(prefix):].partition("/")
                names[head] = None if sep else len(content)
        entries = [(f"D{n}" if s is None else f"F{n}\t{s}").encode() + b"\0" for n, s in names.items()]
        if offset >= len(entries):
            return _nak(rseq, session, OP_LIST, ERR_EOF)
        data = b""
        for e in entries[offset:]:
            if len(data) + len(e) > DATA_BYTES:
                break
            data += e
        return _reply(rseq, session, ACK, OP_LIST, offset, data)


def _path(data: bytes) -> str:
    """A request's path as served: no leading slashes, no trailing NULs (QGC sends /etc/x, MAVSDK etc/x)."""
    return data.split(b"\0", 1)[0].decode("utf-8", "replace").lstrip("/")


def component_metadata(files: dict[str, bytes], boot_ms: Callable[[], int]) -> ComponentMetadataMessage:
    """COMPONENT_METADATA for the general file of `files`."""
    return ComponentMetadataMessage(boot_ms(), px4_crc(files[GENERAL_PATH]), f"mftp://{GENERAL_PATH}")
