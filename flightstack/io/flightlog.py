"""The flight log: two fixed-record binary streams (attitude ticks, position ticks) plus a JSON header.

Format (version 1)
------------------
One run is three files that share a base path ``BASE`` (``BASE`` is the header path without ``.json``):

``BASE.json``
    UTF-8 JSON object, written once, atomically (temporary file + rename), before the first row::

        {"format": "flightstack-log", "version": 1, "byte_order": "little",
         "streams": {"attitude": {"file": "<name>.attitude.bin", "dtype": "<f8", "record_bytes": 8 * n,
                                  "columns": [...n names...], "units": [...n units...]},
                     "position": {...same keys...}},
         "n_motors": 4, "flush_period_s": 0.5, "meta": {...}}

    ``file`` is relative to the header's directory. ``meta`` is free-form and JSON-serialisable: `run_metadata`
    fills it with the configuration sources, the whole configuration (YAML keys and units, so a run can be
    re-analysed without its YAML files), the controller kinds, the loop rates and the seed.

``BASE.events.jsonl``
    The events (arming, disarming, failsafe transitions with their action, landings, warnings), one JSON object a
    line, ``{"t": <stack time [s]>, "text": "..."}``, oldest first; written at each flush (events are rare: a
    flight has tens), so a crash loses the same as for the rows. The header names the file
    (``"events": {"file": ..., "format": "jsonl"}``); a log written without an event source has an empty one.

``BASE.attitude.bin``, ``BASE.position.bin``
    No header, no padding: a sequence of records, one per tick of that loop, each record ``n`` little-endian
    IEEE-754 float64 values in the order of ``columns``. Booleans are 0.0/1.0, integer codes are exact floats,
    missing values (no mocap pose yet) are NaN. A stream therefore loads in one call::

        numpy.fromfile("BASE.attitude.bin", dtype=numpy.dtype([(c, "<f8") for c in columns]))

    (`load_log` does exactly that, after dropping a torn last record.)

Columns (units in the header; angles are the ZYX Euler angles of (2), positions world NWU, body rates FLU):

attitude, one record per attitude tick (200 Hz)
    t, armed, failsafe (code; 0 = none), roll, pitch, yaw (estimate), p, q, r (estimated body rates),
    sp_roll, sp_pitch, sp_yaw, sp_u1 (the setpoint the tick used), then for a in roll, pitch, yaw:
    eps_a, s_a, s_int_a, s_dot_a (error (4), sliding variable (4), its integral and filtered derivative (5);
    for the PID baseline s is the rate error of (24)), u2_cmd, u3_cmd, u4_cmd (controller output (18)),
    u1, u2, u3, u4 (achieved by the allocation (3b)), thrust0..thrust{n-1} [N], pulse0_us..pulse{n-1}_us,
    saturated, lateness_us, compute_us, then the extra columns.
position, one record per position tick (120 Hz)
    t, armed, x, y, z (newest mocap pose; NaN before the first), pose_age, vx, vy, vz (velocity observer),
    sp_x, sp_y, sp_z, sp_vx, sp_vy, sp_vz, sp_yaw, then for a in x, y, z: eps_a, s_a, s_int_a, s_dot_a,
    ux, uy, uz (virtual controls (6)), u1 (U1 of (16) sent to the attitude loop), tilt_limited,
    thrust_limited, lateness_us, compute_us, then the extra columns.

Crash behaviour
---------------
Rows go into a preallocated ``bytearray`` per stream (`struct.Struct.pack_into`: no allocation per row beyond the
argument tuple). Both buffers are written to the files with ``os.write`` when the stack time of a row is
``flush_period_s`` (default 0.5 s) past the previous flush, or when a buffer is full. Data handed to ``os.write``
is in the kernel and survives the death of the process (SIGKILL, an exception, the OOM killer), so a crash loses
the rows after the last flush: at most ``flush_period_s`` plus one tick (< 1 s with the default 0.5 s), and at
most one torn record at the end of a stream, which the loader ignores. Surviving a power cut needs ``fsync=True`` (an ``os.fsync`` per flush; on an SD card this may
stall the loop for milliseconds, hence off by default).

Time base: the ``t`` column is the stack-clock time of the tick [s] (simulated time in SITL): the snapshot's
``t_s`` of that loop (the IMU sample's time, or the tick's when the read failed).
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Self

import numpy as np
from flightstack.messages import AxisTrace, Snapshot

FORMAT = "flightstack-log"
VERSION = 1
#: Read limits [bytes]: a header is a few kB; the events file of the longest flight a few MB.
MAX_HEADER_BYTES = 1024 * 1024
MAX_EVENTS_BYTES = 64 * 1024 * 1024
STREAMS = ("attitude", "position")

_ATT_AXES = ("roll", "pitch", "yaw")
_POS_AXES = ("x", "y", "z")

Column = tuple[str, str]  # (name, unit)

#: The rows take an axis trace's first four fields as one slice (`attitude_row`, `position_row`): this order.
_AXIS_TRACE_HEAD = ("eps", "s", "s_int", "s_dot")
if AxisTrace._fields[:4] != _AXIS_TRACE_HEAD:
    raise ImportError(f"flightlog: AxisTrace fields {AxisTrace._fields} do not start with {_AXIS_TRACE_HEAD}")


class LogError(ValueError):
    """A flight log that cannot be read: missing, not a flight log, another version (one line, names the file)."""


def attitude_columns(n_motors: int, extra: Sequence[str | Column] = ()) -> tuple[Column, ...]:
    """(name, unit) of each column of an attitude record, in record order (angles: ZYX Euler of (2))."""
    cols: list[Column] = [("t", "s"), ("armed", "bool"), ("failsafe", "code"),
                          ("roll", "rad"), ("pitch", "rad"), ("yaw", "rad"),  # estimate
                          ("p", "rad/s"), ("q", "rad/s"), ("r", "rad/s"),  # body rates (FLU), estimator
                          ("sp_roll", "rad"), ("sp_pitch", "rad"), ("sp_yaw", "rad"), ("sp_u1", "m/s^2")]
    for ax in _ATT_AXES:  # (4), (5): eps = x_d - x; for PID s is the rate error e_r of (24)
        cols += [(f"eps_{ax}", "rad"), (f"s_{ax}", "rad/s"), (f"s_int_{ax}", "rad s"), (f"s_dot_{ax}", "rad/s^2")]
    cols += [("u2_cmd", "rad/s^2"), ("u3_cmd", "rad/s^2"), ("u4_cmd", "rad/s^2")]  # controller output (18)
    cols += [("u1", "m/s^2"), ("u2", "rad/s^2"), ("u3", "rad/s^2"), ("u4", "rad/s^2")]  # achieved by (3b)
    cols += [(f"thrust{i}", "N") for i in range(n_motors)]
    cols += [(f"pulse{i}_us", "us") for i in range(n_motors)]
    cols += [("saturated", "bool"), ("lateness_us", "us"), ("compute_us", "us")]
    return tuple(cols) + _normalise(extra)


def position_columns(extra: Sequence[str | Column] = ()) -> tuple[Column, ...]:
    """(name, unit) of each column of a position record, in record order (world NWU)."""
    cols: list[Column] = [("t", "s"), ("armed", "bool"),
                          ("x", "m"), ("y", "m"), ("z", "m"),  # newest mocap pose (NaN before the first)
                          ("pose_age", "s"),
                          ("vx", "m/s"), ("vy", "m/s"), ("vz", "m/s"),  # velocity observer
                          ("sp_x", "m"), ("sp_y", "m"), ("sp_z", "m"),
                          ("sp_vx", "m/s"), ("sp_vy", "m/s"), ("sp_vz", "m/s"), ("sp_yaw", "rad")]
    for ax in _POS_AXES:  # (4), (5)
        cols += [(f"eps_{ax}", "m"), (f"s_{ax}", "m/s"), (f"s_int_{ax}", "m s"), (f"s_dot_{ax}", "m/s^2")]
    cols += [("ux", "m/s^2"), ("uy", "m/s^2"), ("uz", "m/s^2"),  # virtual controls (6)
             ("u1", "m/s^2"),  # U1 sent to the attitude loop (16)
             ("tilt_limited", "bool"), ("thrust_limited", "bool"), ("lateness_us", "us"), ("compute_us", "us")]
    return tuple(cols) + _normalise(extra)


def _normalise(extra: Sequence[str | Column]) -> tuple[Column, ...]:
    out = []
    for c in extra:
        name, unit = (c, "") if isinstance(c, str) else (str(c[0]), str(c[1]))
        out.append((name, unit))
    return tuple(out)


def _check_names(cols: Sequence[Column], stream: str) -> None:
    names = [c[0] for c in cols]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"{stream} stream: duplicate column names {dup}")


def base_path(path: str | Path) -> Path:
    """BASE of a log from its header path (BASE.json), a stream path (BASE.<stream>.bin) or BASE itself."""
    p = Path(path)
    name = p.name
    for suffix in (".json",) + tuple(f".{s}.bin" for s in STREAMS):
        if name.endswith(suffix):
            return p.with_name(name[: -len(suffix)])
    return p


class FlightLogWriter:
    """Writes one run's log (format: module docstring). `open()` creates the files; `close()` flushes.

    Parameters
    ----------
    path: BASE of the log, or the header path BASE.json; the directory must exist.
    n_motors: number of motors (columns thrust0..thrustN-1 [N], pulse0_us.. [us]).
    extra_attitude_columns, extra_position_columns: names (or (name, unit) pairs) appended to each record, whose
        values are passed as `extra` (e.g. the SITL truth). Their count is checked on every row.
    metadata: JSON-serialisable mapping stored as the header's "meta" (see `run_metadata`).
    flush_period_s: stack-clock time between flushes [s]; a crash loses at most this much. In (0, 1].
    buffer_rows: rows buffered per stream before a forced flush (>= 1).
    fsync: os.fsync after each flush (power-cut safety at the cost of possible stalls).
    events: where the events come from: an object with ``since(seen) -> (total, [(t [s], text), ...])`` (the
        Vehicle's EventLog); read at each flush, never per row. `events_seen` is how many of its events precede
        this log (they are not written). `event(t, text)` adds one directly.
    exclusive: refuse (FileExistsError) to open over an existing log instead of truncating it.
    """

    def __init__(self, path: str | Path, n_motors: int, extra_attitude_columns: Sequence[str | Column] = (),
                 extra_position_columns: Sequence[str | Column] = (), metadata: Mapping[str, Any] | None = None,
                 flush_period_s: float = 0.5, buffer_rows: int = 512, fsync: bool = False, events: Any = None,
                 events_seen: int = 0, exclusive: bool = False) -> None:
        if not (isinstance(n_motors, int) and n_motors >= 1):
            raise ValueError(f"n_motors = {n_motors!r}: must be an int >= 1")
        if not (0.0 < flush_period_s <= 1.0):
            raise ValueError(f"flush_period_s = {flush_period_s!r}: must be in (0, 1] (a crash loses at most 1 s)")
        if buffer_rows < 1:
            raise ValueError("buffer_rows must be >= 1")
        self.base = base_path(path)
        self.n_motors = n_motors
        self.flush_period_s = float(flush_period_s)
        self.fsync = bool(fsync)
        self.columns: dict[str, tuple[Column, ...]] = {
            "attitude": attitude_columns(n_motors, extra_attitude_columns),
            "position": position_columns(extra_position_columns),
        }
        for name, cols in self.columns.items():
            _check_names(cols, name)
        self.n_extra = {"attitude": len(extra_attitude_columns), "position": len(extra_position_columns)}
        self.metadata = dict(metadata or {})
        att, pos = (struct.Struct("<" + "d" * len(self.columns[s])) for s in STREAMS)
        self._structs = (att, pos)
        # Rows are refused (ValueError) until open() and after close(), at no cost per row: the packers are
        # swapped rather than checked.
        self._att_pack = self._pos_pack = _not_open
        self._att_size = att.size
        self._pos_size = pos.size
        self._att_buf = bytearray(att.size * buffer_rows)
        self._pos_buf = bytearray(pos.size * buffer_rows)
        self._att_cap = len(self._att_buf)
        self._pos_cap = len(self._pos_buf)
        self._att_off = 0
        self._pos_off = 0
        self._att_fd = -1
        self._pos_fd = -1
        self._next_flush_t = -math.inf
        self._events = _EventStream(events, int(events_seen))
        self.exclusive = bool(exclusive)
        self.rows = {"attitude": 0, "position": 0}
        self.flushes = 0
        self.bytes_written = 0
        self.closed = False

    # ---------------------------------------------------------------------------------------------- files

    @property
    def header_path(self) -> Path:
        return self.base.with_name(self.base.name + ".json")

    def stream_path(self, stream: str) -> Path:
        return self.base.with_name(f"{self.base.name}.{stream}.bin")

    def header(self) -> dict[str, Any]:
        streams = {}
        for s in STREAMS:
            cols = self.columns[s]
            streams[s] = {"file": self.stream_path(s).name, "dtype": "<f8", "record_bytes": 8 * len(cols),
                          "columns": [c[0] for c in cols], "units": [c[1] for c in cols]}
        return {"format": FORMAT, "version": VERSION, "byte_order": "little", "streams": streams,
                "events": {"file": self.events_path.name, "format": "jsonl"},
                "n_motors": self.n_motors, "flush_period_s": self.flush_period_s, "meta": self.metadata}

    @property
    def events_path(self) -> Path:
        return self.base.with_name(f"{self.base.name}.events.jsonl")

    def open(self) -> Self:
        """Write the header (atomically) and create the empty stream files (truncating old ones)."""
        if self._att_fd >= 0:
            return self
        text = json.dumps(self.header(), indent=1, allow_nan=False)
        if self.exclusive:  # claims the name: a second writer of the same base fails here, before any rows
            fd = os.open(self.header_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text + "\n")
        else:
            tmp = self.header_path.with_name(self.header_path.name + ".tmp")
            tmp.write_text(text + "\n", encoding="utf-8")
            os.replace(tmp, self.header_path)
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_BINARY", 0)
        self._att_fd = os.open(self.stream_path("attitude"), flags, 0o644)
        self._pos_fd = os.open(self.stream_path("position"), flags, 0o644)
        self._events.fd = os.open(self.events_path, flags, 0o644)
        self._att_pack = self._structs[0].pack_into
        self._pos_pack = self._structs[1].pack_into
        self.closed = False
        return self

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------------------------------------- rows

    def attitude_row(self, snap: Snapshot, task: Any, extra: Sequence[float] = ()) -> None:
        """Append one attitude record from the vehicle's snapshot after an attitude tick (call from on_tick), with
        the tick's lateness and compute time from its task (task.last_lateness_us / last_compute_us)."""
        off = self._att_off
        a = snap.attitude
        t = a.t_s
        sp = a.setpoint
        ta, tb, tc = a.axes
        # the record's tuples splatted (AxisTrace[:4] = eps, s, s_int, s_dot: _AXIS_TRACE_HEAD); the struct's item
        # count checks the total, every row
        self._att_pack(self._att_buf, off, t, snap.armed, snap.failsafe, *a.euler_rad, *a.body_rates_rads,
                       sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.u1_mps2, *ta[:4], *tb[:4], *tc[:4],
                       ta.u, tb.u, tc.u, *a.u, *a.thrust_n, *a.pulses_us,
                       a.saturated, task.last_lateness_us, task.last_compute_us, *extra)
        self._att_off = off = off + self._att_size
        if t >= self._next_flush_t or off >= self._att_cap:
            self.flush(t)

    def position_row(self, snap: Snapshot, task: Any, extra: Sequence[float] = ()) -> None:
        """Append one position record from the vehicle's snapshot after a position tick (call from on_tick)."""
        off = self._pos_off
        ps = snap.position
        t = ps.t_s
        sp = ps.setpoint
        ta, tb, tc = ps.axes
        self._pos_pack(self._pos_buf, off, t, snap.armed, *ps.pose_position_m, ps.pose_age_s, *ps.velocity_mps,
                       *sp.position_m, *sp.velocity_mps, sp.yaw_rad, *ta[:4], *tb[:4], *tc[:4],
                       *ps.virtual_u_mps2, ps.u1_mps2, ps.tilt_limited,
                       ps.thrust_limited, task.last_lateness_us, task.last_compute_us, *extra)
        self._pos_off = off = off + self._pos_size
        if t >= self._next_flush_t or off >= self._pos_cap:
            self.flush(t)

    def on_tick(self, snap: Snapshot, task: Any, extra_attitude: Sequence[float] = (),
                extra_position: Sequence[float] = ()) -> None:
        """After any tick (for Vehicle.run's on_tick): the record of the loop that made the snapshot."""
        if snap.loop == "attitude":
            self.attitude_row(snap, task, extra_attitude)
        else:
            self.position_row(snap, task, extra_position)

    def write(self, stream: str, values: Iterable[float]) -> None:
        """Append one record of generic values (column order of the header; values[0] is t [s])."""
        vals = tuple(values)
        if stream == "attitude":
            self._att_pack(self._att_buf, self._att_off, *vals)
            self._att_off += self._att_size
            full = self._att_off >= self._att_cap
        elif stream == "position":
            self._pos_pack(self._pos_buf, self._pos_off, *vals)
            self._pos_off += self._pos_size
            full = self._pos_off >= self._pos_cap
        else:
            raise ValueError(f"stream {stream!r}: expected one of {STREAMS}")
        t = float(vals[0])
        if t >= self._next_flush_t or full:
            self.flush(t)

    # ------------------------------------------------------------------------------------------- flushing

    def flush(self, t_s: float | None = None) -> None:
        """Hand both buffers to the OS (os.write); t_s is the stack time of the flush [s], for the next one."""
        if self._att_fd < 0:
            if self.closed:
                raise ValueError("flight log is closed")
            raise ValueError("flight log is not open: call open() first")
        if self._att_off:
            self.rows["attitude"] += self._att_off // self._att_size
            self._write_all(self._att_fd, self._att_buf, self._att_off)
            self._att_off = 0
        if self._pos_off:
            self.rows["position"] += self._pos_off // self._pos_size
            self._write_all(self._pos_fd, self._pos_buf, self._pos_off)
            self._pos_off = 0
        self._flush_events()
        if self.fsync:
            os.fsync(self._att_fd)
            os.fsync(self._pos_fd)
            os.fsync(self._events.fd)
        self.flushes += 1
        if t_s is not None:
            self._next_flush_t = t_s + self.flush_period_s

    @property
    def events_seen(self) -> int:
        """How many events of the event source this log has consumed (the next log starts from here)."""
        return self._events.seen

    @property
    def events_written(self) -> int:
        """Events written to BASE.events.jsonl so far."""
        return self._events.written

    def event(self, t_s: float, text: str) -> None:
        """Add one event (stack time [s], one line of text); written at the next flush."""
        self._events.pending.append((float(t_s), str(text)))

    def _flush_events(self) -> None:
        data = self._events.drain()
        if data:
            self._write_all(self._events.fd, bytearray(data), len(data))

    def _write_all(self, fd: int, buf: bytearray, n: int) -> None:
        view = memoryview(buf)
        done = 0
        while done < n:
            done += os.write(fd, view[done:n])
        view.release()
        self.bytes_written += n

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._att_fd < 0:
            return
        try:
            self.flush()
        finally:
            os.close(self._att_fd)
            os.close(self._pos_fd)
            os.close(self._events.fd)
            self._att_fd = self._pos_fd = self._events.fd = -1
            self._att_pack = self._pos_pack = _not_open
            self.closed = True


class _EventStream:
    """The events part of a log: where they come from (`source.since`), how many of the source's were seen, the
    ones added directly, the file descriptor of BASE.events.jsonl and how many were written."""

    __slots__ = ("source", "seen", "pending", "fd", "written")

    def __init__(self, source: Any, seen: int) -> None:
        self.source, self.seen = source, seen
        self.pending: list[tuple[float, str]] = []
        self.fd = -1
        self.written = 0

    def drain(self) -> bytes:
        """The new events as JSON lines, oldest first (b"" if none); they count as written."""
        pending = self.pending
        if self.source is not None:
            self.seen, new = self.source.since(self.seen)
            pending.extend(new)
        if not pending:
            return b""
        pending.sort(key=lambda e: e[0])
        data = "".join(json.dumps({"t": t, "text": text}) + "\n" for t, text in pending).encode("utf-8")
        self.written += len(pending)
        pending.clear()
        return data


def _not_open(*args: object) -> None:
    raise ValueError("flight log is not open (call open() first) or already closed")


# ---------------------------------------------------------------------------------------------------- reading


def read_header(path: str | Path) -> dict[str, Any]:
    """The JSON header of a log (path: BASE, BASE.json or a stream file); checks format and version."""
    from flightstack.config.errors import ConfigError
    from flightstack.config.reading import read_regular_file

    base = base_path(path)
    hp = base.with_name(base.name + ".json")
    if not (hp.exists() or hp.is_symlink()):
        raise LogError(f"{hp}: no such flight log (expected BASE.json with BASE.attitude.bin, BASE.position.bin)")
    try:  # a regular file of bounded size: a FIFO or /dev/zero under the name must not hang `log info`
        header = json.loads(read_regular_file(hp, MAX_HEADER_BYTES, "flight log header").decode("utf-8"))
    except ConfigError as exc:
        raise LogError("; ".join(exc.problems)) from None
    except UnicodeDecodeError as exc:
        raise LogError(f"{hp}: cannot read the flight log header ({exc})") from None
    except (ValueError, RecursionError) as exc:  # invalid JSON, or nested deeper than the decoder recurses
        raise LogError(f"{hp}: not a {FORMAT} header (invalid JSON: {str(exc)[:120]})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        found = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise LogError(f"{hp}: not a {FORMAT} header (format = {found!r})")
    if header.get("version") != VERSION:
        raise LogError(f"{hp}: log version {header.get('version')!r}, this reader knows {VERSION}")
    streams = header.get("streams")
    for stream in STREAMS:
        s = streams.get(stream) if isinstance(streams, dict) else None
        ok = (isinstance(s, dict) and isinstance(s.get("file"), str) and isinstance(s.get("columns"), list)
              and s["columns"] and all(isinstance(c, str) for c in s["columns"])
              and isinstance(s.get("units"), list) and len(s["units"]) == len(s["columns"]) and s.get("dtype") == "<f8")
        if not ok:
            raise LogError(f"{hp}: streams.{stream}: expected file, columns, units (as many) and dtype <f8")
        _check_sibling(hp, f"streams.{stream}.file", s["file"])
    if not isinstance(header.get("n_motors"), int):
        raise LogError(f"{hp}: n_motors: expected an integer, found {header.get('n_motors')!r}")
    events = header.get("events")
    if events is not None:
        if not (isinstance(events, dict) and isinstance(events.get("file", ""), str)):
            raise LogError(f"{hp}: events: expected {{file: NAME}}, found {str(events)[:80]}")
        if "file" in events:
            _check_sibling(hp, "events.file", events["file"])
    return header


def _check_sibling(hp: Path, key: str, name: str) -> None:
    """A file the header names is a plain file name beside the header: a header that names /dev/zero, a FIFO or
    ../elsewhere is refused (the reader would read without end, block, or read another file)."""
    if not name or name != Path(name).name or name in (".", ".."):
        raise LogError(f"{hp}: {key}: expected a file name beside the header, found {name!r}")
    p = hp.parent / name
    if p.exists() and not p.is_file():
        raise LogError(f"{hp}: {key}: {name!r} is not a regular file")


def stream_dtype(header: Mapping[str, Any], stream: str) -> np.dtype:
    """Structured dtype of one stream's records (all fields little-endian float64)."""
    s = header["streams"][stream]
    return np.dtype([(name, s["dtype"]) for name in s["columns"]])


def load_log(path: str | Path) -> dict[str, np.ndarray]:
    """{'attitude': records, 'position': records}: 1-D structured arrays, one field per column (float64).

    A torn last record (the process died inside a write) is dropped; everything before it is returned."""
    base = base_path(path)
    header = read_header(base)
    out: dict[str, np.ndarray] = {}
    for stream in STREAMS:
        dt = stream_dtype(header, stream)
        p = base.parent / header["streams"][stream]["file"]
        n = p.stat().st_size // dt.itemsize if p.exists() else 0
        out[stream] = np.fromfile(p, dtype=dt, count=n) if n else np.zeros(0, dtype=dt)
    return out


def load_events(path: str | Path) -> list[tuple[float, str]]:
    """The events of a log, (t [s], text) oldest first; [] for a log without an events file. A torn last line
    (the process died inside a write) is dropped."""
    base = base_path(path)
    header = read_header(base)
    name = header.get("events", {}).get("file", f"{base.name}.events.jsonl")
    p = base.parent / name
    if not p.exists():
        return []
    from flightstack.config.errors import ConfigError
    from flightstack.config.reading import read_regular_file

    try:
        text = read_regular_file(p, MAX_EVENTS_BYTES, "flight log events file").decode("utf-8", errors="replace")
    except ConfigError as exc:
        raise LogError("; ".join(exc.problems)) from None
    out = []
    for line in text.splitlines():
        try:
            item = json.loads(line)
            out.append((float(item["t"]), str(item["text"])))
        except (ValueError, KeyError, TypeError):
            continue
    return out


def run_metadata(cfg: Any, seed: int | None = None, **more: Any) -> dict[str, Any]:
    """Header "meta" for a run of `cfg` (a flightstack.config.Config): sources, the full config, controllers,
    loop rates, seed, plus any JSON-serialisable keyword items (e.g. mission="step")."""
    from flightstack.config import config_to_dict

    meta: dict[str, Any] = {
        "config_sources": [str(s) for s in cfg.sources],
        "seed": seed,
        "attitude_controller": cfg.control.attitude.controller,
        "position_controller": cfg.control.position.controller,
        "attitude_hz": cfg.loops.attitude_hz,
        "position_hz": cfg.loops.position_hz,
        "config": config_to_dict(cfg),
    }
    meta.update(more)
    return meta
