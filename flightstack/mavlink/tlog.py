"""A telemetry log (.tlog) of every MAVLink frame sent and received, in the format QGC, MAVProxy and pymavlink's
mavlogdump.py read: each record is an 8-byte big-endian timestamp (µs since the Unix epoch) followed by the raw
frame as it went over the wire.

The writer is buffered (one `write` of a few hundred bytes per record into a large user-space buffer; the OS
write happens when the buffer fills or on `flush`) so that the control loop never waits on the disk; call `flush`
about once a second and `close` at exit.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

_TS = struct.Struct(">Q")


def wall_clock_us() -> int:
    """Microseconds since the Unix epoch (the .tlog time base)."""
    return time.time_ns() // 1000


class TlogWriter:
    """Append-only .tlog writer.

    Parameters
    ----------
    path: the file to create (its folder is created if needed; an existing file is appended to).
    clock_us: time source in µs since the epoch (default: the wall clock; a test may inject its own).
    buffer_bytes: size of the user-space buffer (bytes)."""

    def __init__(self, path: str | Path, clock_us: Callable[[], int] = wall_clock_us, buffer_bytes: int = 1 << 16):
        self.path = Path(path)
        self._clock_us = clock_us
        self._buffer_bytes = buffer_bytes
        self._f: BinaryIO | None = None
        self.records = 0
        self.bytes = 0

    def open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab", buffering=self._buffer_bytes)  # noqa: SIM115  open until close()

    def write(self, frame: bytes | bytearray, t_us: int | None = None) -> None:
        """One record: timestamp (µs since the epoch; now by default) + the raw frame."""
        f = self._f
        if f is None:
            return
        f.write(_TS.pack(self._clock_us() if t_us is None else t_us) + bytes(frame))
        self.records += 1
        self.bytes += 8 + len(frame)

    def write_many(self, frames: list[bytes], t_us: int | None = None) -> None:
        """One record per frame, all with one timestamp (µs since the epoch; now by default), in one buffered
        write: the frames of one datagram."""
        f = self._f
        if f is None or not frames:
            return
        ts = _TS.pack(self._clock_us() if t_us is None else t_us)
        f.write(b"".join(ts + bytes(frame) for frame in frames))
        self.records += len(frames)
        self.bytes += 8 * len(frames) + sum(len(frame) for frame in frames)

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
