"""The raw inputs of a flight, recorded next to the flight log (`BASE.inputs.bin`) for `flightstack replay`.

What the flight code sensed, at the lowest seam, in the order it happened:
- every I2C read as the bus returned it (the IMU's burst reads, register reads; a failed read as its errno), so the
  drivers, the estimator and everything after them see exactly what they saw;
- every mocap datagram as read from the socket, with its sender (IP, port) and the stack-clock time of the drain
  that read it (s, float64);
- after every tick, the tick's outputs: the snapshot's numbers (estimates, sliding variables, U, thrusts, pulses,
  failsafe and action codes, the position loop's record), as float64 — what a replay is compared with.

I2C writes are not inputs (the replay's drivers make them again) and are not recorded. The SITL's own command to the
vehicle (`request_landing` when its time is up) is recorded; ground-station commands are not yet: a flight flown from
a ground station cannot be replayed (the replay refuses it).

Format (little-endian): the line ``FSINPUTS 1\\n``, a u32 length and that many bytes of JSON (the configuration as
`config_to_dict` gives it, the mission's name, the seed, the motor count), then records, each a u8 kind:
``R`` u8 address, u8 register, u16 length, u8 ok, then length bytes (ok = 1) or an i32 errno (ok = 0);
``M`` f64 now_s, 4 bytes IPv4, u16 port, u16 length, the datagram;
``A`` / ``P`` (an attitude / position tick) u16 n, n f64;
``C`` u32 ticks before it, u16 length, JSON [method, argument] (a command to the vehicle between ticks);
``E`` f64 the stack time the flight ended at.
Records are buffered and written with `os.write` every 64 kB and at close: a crash loses at most the last 64 kB.

Cost: this runs after every tick of a recorded flight (a SITL flight with `--log`) and on every I2C read, so the
hot records are packed with precompiled structs: `InputRecorder.snapshot` packs a tick's record in one struct call
through a flattener compiled per record class (`_Flattener`; the bytes those of `tick(loop, tick_outputs(...))`),
and a read's or a mocap datagram's header and data go into the buffer without intermediate concatenations.
"""

from __future__ import annotations

import json
import math
import os
import socket
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

MAGIC = b"FSINPUTS 1\n"
SUFFIX = ".inputs.bin"
_FLUSH_BYTES = 65536
_READ = struct.Struct("<BBHB")
_ERRNO = struct.Struct("<i")
_MOCAP = struct.Struct("<d4sHH")
_TICK = struct.Struct("<H")
_END = struct.Struct("<d")
_COMMAND = struct.Struct("<IH")
_READ_OK = struct.Struct("<cBBHB")
_MOCAP_HEAD = struct.Struct("<cd4sHH")  # an "R" record's kind byte and header, ok = 1
_KIND = {"attitude": b"A", "position": b"P"}
_NUMBER = (bool, int, float)


class TickRecord(NamedTuple):
    """What is recorded after a tick: the snapshot's armed flag, failsafe and action codes, and the loop's record
    (flightstack.messages.AttitudeTick or PositionTick)."""

    armed: bool
    failsafe: int
    action: int
    tick: Any


def tick_record(snap: Any) -> TickRecord:
    """The TickRecord of a Snapshot (the record of the loop that made it)."""
    return TickRecord(snap.armed, snap.failsafe, snap.action, snap.attitude if snap.loop == "attitude" else
                      snap.position)


def tick_fields(rec: Any) -> list[str]:
    """The names of `tick_outputs(rec)`, in order: a NamedTuple's field names ('tick.' dropped), tuple items by
    index ('axes.0.s', 'pulses_us.2')."""
    out: list[str] = []
    _names(rec, "", out)
    return out


def _names(v: Any, prefix: str, out: list[str]) -> None:
    if isinstance(v, (bool, int, float)):
        out.append(prefix.rstrip("."))
    elif isinstance(v, tuple):
        fields = getattr(v, "_fields", None)
        for i, x in enumerate(v):
            key = fields[i] if fields else str(i)
            _names(x, "" if (not prefix and key == "tick") else f"{prefix}{key}.", out)


def tick_outputs(rec: Any) -> tuple[float, ...]:
    """The numbers of a tick record (AttitudeTick / PositionTick, nested tuples), flattened, as floats; strings
    (the phase name) are left out."""
    out: list[float] = []
    _flatten(rec, out)
    return tuple(out)


def _flatten(v: Any, out: list[float]) -> None:
    if isinstance(v, tuple):
        _flatten_items(v, out)
    elif isinstance(v, (bool, int, float)):
        out.append(float(v))


def _flatten_items(v: tuple, out: list[float]) -> None:
    """The items of a tuple, depth first: a float leaf (most of them) appended here instead of in a call per
    leaf (this runs after every tick of a recorded flight)."""
    append = out.append
    for x in v:
        t = type(x)
        if t is float or t is int or t is bool:
            append(float(x))
        elif isinstance(x, tuple):
            _flatten_items(x, out)
        elif isinstance(x, (bool, int, float)):  # a subclass (numpy.float64, an IntEnum)
            append(float(x))


def _leaf_exprs(v: Any, expr: str) -> list[str]:
    """The expressions of `v`'s numeric leaves, depth first, as `_flatten` visits them (`expr` names `v`): a tuple
    of numbers is one splat, a number its expression, anything else (a string, a dataclass) nothing."""
    if isinstance(v, _NUMBER):
        return [expr]
    if not isinstance(v, tuple):
        return []
    if all(isinstance(x, _NUMBER) for x in v):
        return [f"*{expr}"] if v else []
    out: list[str] = []
    for i, x in enumerate(v):
        out += _leaf_exprs(x, f"{expr}[{i}]")
    return out


class _Flattener:
    """The numbers of one record class's ticks (`tick_outputs` of a TickRecord), as the arguments of one struct
    pack: a function of the loop's record compiled from the first record seen, whose shape (which fields are
    numbers, tuples or neither) its NamedTuple fixes. The struct's item count checks the length on every call; a
    record of another shape (a tuple's length changed, a field of another kind) makes the pack or the splat raise,
    and that record takes the generic path (`tick_outputs`)."""

    __slots__ = ("leaves", "pack", "n")

    def __init__(self, tick: Any) -> None:
        exprs = _leaf_exprs(tick, "t")
        # compiled once per record class from the record's own structure (indices and splats only)
        self.leaves = eval(f"lambda t: ({', '.join(exprs)},)" if exprs else "lambda t: ()")  # noqa: S307
        self.n = 3 + len(self.leaves(tick))  # armed, failsafe, action, then the record's numbers
        self.pack = struct.Struct(f"<cH{self.n}d").pack


class InputRecorder:
    """Writes `BASE.inputs.bin` (see the module docstring). `bus(real)` wraps the I2C bus the drivers use,
    `mocap(now_s, datagram, addr)` is the mocap receiver's tap, `tick(snapshot)` runs after every tick."""

    def __init__(self, base: str | Path, header: dict[str, Any]) -> None:
        self.path = Path(str(base) + SUFFIX)
        self._fd: int | None = None
        self._buf = bytearray()
        self.header = header  # written at open(): set it before
        self.records = 0
        self.ticks = 0
        self._flatteners: dict[type, _Flattener] = {}  # per tick record class (`snapshot`)

    def retarget(self, base: str | Path) -> None:
        """Write to BASE.inputs.bin instead (before `open`): the flight log's name is chosen when it opens."""
        self.path = Path(str(base) + SUFFIX)

    def open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        head = json.dumps(self.header, sort_keys=True).encode()
        os.write(self._fd, MAGIC + struct.pack("<I", len(head)) + head)
        self._flush()

    def bus(self, real: Any) -> RecordingBus:
        return RecordingBus(real, self)

    def _add(self, data: bytes) -> None:
        self._buf += data
        self.records += 1
        if len(self._buf) >= _FLUSH_BYTES and self._fd is not None:
            self._flush()

    def _flush(self) -> None:
        if self._fd is not None and self._buf:
            os.write(self._fd, self._buf)
            self._buf.clear()

    def read(self, address: int, register: int, data: Sequence[int] | None, errno_: int = 0) -> None:
        if data is None:
            self._add(b"R" + _READ.pack(address, register, 0, 0) + _ERRNO.pack(errno_))
            return
        buf = self._buf  # the header, then the bytes (a successful read: every IMU sample)
        buf += _READ_OK.pack(b"R", address, register, len(data), 1)
        buf += bytes(data)
        self.records += 1
        if len(buf) >= _FLUSH_BYTES and self._fd is not None:
            self._flush()

    def mocap(self, now_s: float, datagram: bytes | memoryview, addr: tuple[str, int]) -> None:
        buf = self._buf  # the header, then the datagram (every mocap datagram read)
        buf += _MOCAP_HEAD.pack(b"M", now_s, socket.inet_aton(addr[0]), addr[1], len(datagram))
        buf += datagram
        self.records += 1
        if len(buf) >= _FLUSH_BYTES and self._fd is not None:
            self._flush()

    def tick(self, loop: str, outputs: Sequence[float]) -> None:
        self.ticks += 1
        self._add((b"A" if loop == "attitude" else b"P") + _TICK.pack(len(outputs))
                  + struct.pack(f"<{len(outputs)}d", *outputs))

    def snapshot(self, snap: Any) -> None:
        """After a tick: its record from the vehicle's Snapshot, the same bytes as
        ``tick(snap.loop, tick_outputs(tick_record(snap)))`` in one struct pack (`_Flattener`)."""
        loop = snap.loop
        rec = snap.attitude if loop == "attitude" else snap.position
        flat = self._flatteners.get(type(rec))
        if flat is None:
            flat = self._flatteners[type(rec)] = _Flattener(rec)
        try:
            data = flat.pack(_KIND[loop], flat.n, snap.armed, snap.failsafe, snap.action, *flat.leaves(rec))
        except (struct.error, TypeError, IndexError):  # a record of another shape: the generic path
            self.tick(loop, tick_outputs(tick_record(snap)))
            return
        self.ticks += 1
        buf = self._buf
        buf += data
        self.records += 1
        if len(buf) >= _FLUSH_BYTES and self._fd is not None:
            self._flush()

    def command(self, name: str, arg: str) -> None:
        """A command given to the vehicle between ticks (e.g. the SITL's `request_landing` at its time-out), after
        the ticks recorded so far."""
        body = json.dumps([name, arg]).encode()
        self._add(b"C" + _COMMAND.pack(self.ticks, len(body)) + body)

    def close(self, end_s: float) -> None:
        """Write the end record and the rest of the buffer (idempotent)."""
        if self._fd is None:
            return
        self._buf += b"E" + _END.pack(end_s)
        self._flush()
        os.close(self._fd)
        self._fd = None


class RecordingBus:
    """The I2C bus as the drivers see it, recording what every read returned (`drivers/bus.py` surface)."""

    def __init__(self, real: Any, recorder: InputRecorder) -> None:
        self._real = real
        self._rec = recorder
        # the writes (every attitude tick's PWM block) go to the real bus's own methods, not through __getattr__
        for name in ("write_byte_data", "write_i2c_block_data"):
            method = getattr(real, name, None)
            if method is not None:
                setattr(self, name, method)

    def read_byte_data(self, i2c_addr: int, register: int, *args: Any) -> int:
        try:
            v = self._real.read_byte_data(i2c_addr, register, *args)
        except OSError as exc:
            self._rec.read(i2c_addr, register, None, exc.errno or 0)
            raise
        self._rec.read(i2c_addr, register, [v])
        return v

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, *args: Any) -> list[int]:
        try:
            v = self._real.read_i2c_block_data(i2c_addr, register, length, *args)
        except OSError as exc:
            self._rec.read(i2c_addr, register, None, exc.errno or 0)
            raise
        self._rec.read(i2c_addr, register, v)
        return v

    def __getattr__(self, name: str) -> Any:  # writes and the rest go to the real bus unrecorded
        return getattr(self._real, name)


# ------------------------------------------------------------------------------------------------ reading


@dataclass
class Recording:
    """A loaded `BASE.inputs.bin`: the header, the I2C reads in order, the mocap drains in order, the ticks'
    outputs in order, and the end time (NaN if the file was cut short)."""

    header: dict[str, Any]
    reads: list[tuple[int, int, bytes | None, int]] = field(default_factory=list)  # (addr, reg, data | None, errno)
    mocap: list[tuple[float, bytes, tuple[str, int]]] = field(default_factory=list)
    commands: list[tuple[int, str, str]] = field(default_factory=list)  # (ticks before it, method, argument)
    ticks: list[tuple[str, tuple[float, ...]]] = field(default_factory=list)
    end_s: float = math.nan


class RecordingError(ValueError):
    """A file that is not a complete inputs recording (one line: what and where)."""


#: The largest recording read [bytes] (an hour of flight is of the order of 100 MB).
MAX_RECORDING_BYTES = 1024 ** 3


def load_inputs(path: str | Path) -> Recording:
    """The recording at `path`. RecordingError (one line) for anything that is not a complete recording: a FIFO or
    device under the name, a file over MAX_RECORDING_BYTES, a bad header (not JSON, nested past the decoder's
    recursion, not an object with the recorded configuration), a torn record."""
    from flightstack.config.errors import ConfigError
    from flightstack.config.reading import read_regular_file

    try:
        data = read_regular_file(path, MAX_RECORDING_BYTES, "inputs recording")
    except ConfigError as exc:
        raise RecordingError("; ".join(exc.problems)) from None
    if not data.startswith(MAGIC) or len(data) < len(MAGIC) + 4:
        raise RecordingError(f"{path}: not an inputs recording (no {MAGIC[:-1].decode()!r} header)")
    (n,) = struct.unpack_from("<I", data, len(MAGIC))
    off = len(MAGIC) + 4
    try:
        header = json.loads(data[off:off + n])
    except (ValueError, RecursionError) as exc:
        raise RecordingError(f"{path}: header at byte {off}: {str(exc)[:120]}") from None
    if not (isinstance(header, dict) and isinstance(header.get("config"), dict)):
        raise RecordingError(f"{path}: header at byte {off}: expected an object with the recorded configuration")
    rec = Recording(header)
    off += n
    try:
        for kind, item, off in _records(data, off):
            if kind == "R":
                rec.reads.append(item)
            elif kind == "M":
                rec.mocap.append(item)
            elif kind in "AP":
                rec.ticks.append(("attitude" if kind == "A" else "position", item))
            elif kind == "C":
                rec.commands.append(item)
            else:
                rec.end_s = item
    except (struct.error, IndexError):
        raise RecordingError(f"{path}: truncated record at byte {off}") from None
    return rec


def _records(data: bytes, off: int) -> Iterator[tuple[str, Any, int]]:
    end = len(data)
    while off < end:
        kind = chr(data[off])
        start = off
        off += 1
        if kind == "R":
            addr, reg, n, ok = _READ.unpack_from(data, off)
            off += _READ.size
            if ok:
                if off + n > end:
                    raise IndexError
                item: Any = (addr, reg, bytes(data[off:off + n]), 0)
                off += n
            else:
                item = (addr, reg, None, _ERRNO.unpack_from(data, off)[0])
                off += _ERRNO.size
        elif kind == "M":
            now_s, ip, port, n = _MOCAP.unpack_from(data, off)
            off += _MOCAP.size
            if off + n > end:
                raise IndexError
            item = (now_s, bytes(data[off:off + n]), (socket.inet_ntoa(ip), port))
            off += n
        elif kind in "AP":
            (n,) = _TICK.unpack_from(data, off)
            off += _TICK.size
            item = struct.unpack_from(f"<{n}d", data, off)
            off += 8 * n
        elif kind == "C":
            k, n = _COMMAND.unpack_from(data, off)
            off += _COMMAND.size
            name, arg = json.loads(data[off:off + n])
            item = (k, str(name), str(arg))
            off += n
        elif kind == "E":
            item = _END.unpack_from(data, off)[0]
            off += _END.size
        else:
            raise RecordingError(f"unknown record kind {data[start]!r} at byte {start}")
        yield kind, item, off
