"""The logs directory: where flight logs go, how they are named (never overwritten), rotated by total size, listed;
and `ArmedLogger`, which writes one flight log per arming (what `flightstack run` and the systemd unit use).

Names
-----
``flight-NNNN-YYYYmmdd-HHMMSS`` on the vehicle: a sequence number one above the highest in the directory (so
the order survives a Pi whose clock jumped: it has no real-time clock before NTP), then the UTC time of the
arming. ``unique_base`` gives any other stem (the SITL's ``sitl-<mission>-seed<N>``) the UTC time and, if that
name is taken, ``-2``, ``-3``, ...; the writer then creates the header with O_EXCL, so two runs never share a log.

Rotation
--------
``rotate(directory, max_bytes)`` deletes whole logs (header, streams, events, the SITL truth) and MAVLink .tlog
files, oldest first (by modification time), until what is left takes at most ``max_bytes``; the newest log is
never deleted. It runs when the logger starts and after each log is closed (on the ground, disarmed), never in
the air.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flightstack.io.flightlog import FlightLogWriter, LogError, read_header

#: default budget of the logs directory [bytes]: ~6 h of flight at ~145 kB/s (200 Hz + 120 Hz records)
DEFAULT_MAX_TOTAL_BYTES = 3 * 1024**3
#: after a disarm the log goes on this long [s of stack time] (the touchdown, the motors spinning down)
LINGER_S = 1.0
_SEQ = re.compile(r"^flight-(\d+)-")
_LOG_SUFFIXES = (".json", ".attitude.bin", ".position.bin", ".events.jsonl", ".truth.npz")


def default_log_dir() -> Path:
    """Where `flightstack run` and `flightstack log` look by default: systemd's $LOGS_DIRECTORY (the unit's
    LogsDirectory=, /var/log/flightstack), else /var/log/flightstack if this user may write it, else
    $XDG_STATE_HOME/flightstack/logs (~/.local/state/flightstack/logs)."""
    env = os.environ.get("LOGS_DIRECTORY")
    if env:
        return Path(env.split(":")[0])
    var = Path("/var/log/flightstack")
    if var.is_dir() and os.access(var, os.W_OK | os.X_OK):
        return var
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(state) / "flightstack" / "logs"


def _utc_stamp(now_s: float | None = None) -> str:
    return time.strftime("%Y%m%d-%H%M%S", time.gmtime(time.time() if now_s is None else now_s))


def unique_base(directory: str | Path, stem: str, now_s: float | None = None) -> Path:
    """``directory/<stem>-<UTC time>``, with ``-2``, ``-3``, ... if a log of that name exists."""
    d = Path(directory)
    base = d / f"{stem}-{_utc_stamp(now_s)}"
    n = 2
    while base.with_name(base.name + ".json").exists():
        base = d / f"{stem}-{_utc_stamp(now_s)}-{n}"
        n += 1
    return base


def next_flight_base(directory: str | Path, now_s: float | None = None) -> Path:
    """``directory/flight-NNNN-<UTC time>``: NNNN one above the highest sequence number in the directory."""
    d = Path(directory)
    seqs = [int(m.group(1)) for p in d.glob("flight-*.json") if (m := _SEQ.match(p.name))]
    return unique_base(d, f"flight-{max(seqs, default=0) + 1:04d}", now_s)


@dataclass(frozen=True)
class LogEntry:
    """One flight log of a directory: its base path, bytes on disk (all its files), modification time [s]."""

    base: Path
    size_bytes: int
    mtime_s: float


def _files_of(base: Path) -> list[Path]:
    return [p for p in (base.with_name(base.name + s) for s in _LOG_SUFFIXES) if p.exists()]


def list_logs(directory: str | Path) -> list[LogEntry]:
    """The flight logs in `directory` (headers that read as flight logs), oldest first."""
    d = Path(directory)
    out = []
    for hp in d.glob("*.json"):
        try:
            read_header(hp)
        except LogError:
            continue
        base = hp.with_name(hp.name[: -len(".json")])
        files = _files_of(base)
        out.append(LogEntry(base, sum(p.stat().st_size for p in files), hp.stat().st_mtime))
    return sorted(out, key=lambda e: (e.mtime_s, e.base.name))


def rotate(directory: str | Path, max_bytes: int, keep: Path | None = None) -> list[Path]:
    """Delete the oldest logs and .tlog files of `directory` until the rest take at most `max_bytes` (never the
    newest log, nor `keep`). Returns what was deleted (bases and .tlog paths)."""
    d = Path(directory)
    items: list[tuple[float, Path, list[Path], int]] = []
    for e in list_logs(d):
        items.append((e.mtime_s, e.base, _files_of(e.base), e.size_bytes))
    for p in d.glob("*.tlog"):
        st = p.stat()
        items.append((st.st_mtime, p, [p], st.st_size))
    items.sort(key=lambda i: (i[0], str(i[1])))
    logs = [i for i in items if i[2] and i[2][0] != i[1]]
    protected = {keep} | ({logs[-1][1]} if logs else set())
    total = sum(i[3] for i in items)
    deleted = []
    for _, what, files, size in items:
        if total <= max_bytes:
            break
        if what in protected:
            continue
        for p in files:
            p.unlink(missing_ok=True)
        total -= size
        deleted.append(what)
    return deleted


class ArmedLogger:
    """One flight log per arming, for `Vehicle.run`'s on_tick: the log opens on the first armed tick (named by
    `next_flight_base`), takes every tick's record while armed and for `linger_s` after the disarm, then closes;
    the logs directory is rotated at start and after each close. The events of the vehicle's EventLog go into the
    log that is open when they are flushed (the first log also gets those since start: calibration, real-time).

    Cost per tick while no log is open: one attribute test and the armed flag; while open: the writer's row."""

    def __init__(self, directory: str | Path, n_motors: int, events: Any, metadata: Mapping[str, Any],
                 max_total_bytes: int = DEFAULT_MAX_TOTAL_BYTES, linger_s: float = LINGER_S,
                 say: Any = None) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.n_motors = n_motors
        self.events = events
        self.metadata = dict(metadata)
        self.max_total_bytes = int(max_total_bytes)
        self.linger_s = float(linger_s)
        self.say = say if say is not None else (lambda text: None)
        self.writer: FlightLogWriter | None = None
        self._row: Any = None  # the open writer's on_tick (bound once: the per-tick path is one call)
        self.logs: list[Path] = []  # every log this logger wrote, oldest first
        self._events_seen = 0
        self._disarmed_at: float | None = None
        self._rotate()

    def on_tick(self, snap: Any, task: Any) -> None:
        row = self._row
        if row is None:
            if not snap.armed:
                return
            row = self._open().on_tick
        row(snap, task)
        if snap.armed:
            if self._disarmed_at is not None:
                self._disarmed_at = None
        elif self._disarmed_at is None:
            self._disarmed_at = snap.t_s
        elif snap.t_s - self._disarmed_at >= self.linger_s:
            self.close()

    def _open(self) -> FlightLogWriter:
        base = next_flight_base(self.directory)
        meta = dict(self.metadata, start_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        self.writer = FlightLogWriter(base, self.n_motors, metadata=meta, events=self.events,
                                      events_seen=self._events_seen, exclusive=True).open()
        self._row = self.writer.on_tick
        self.logs.append(base)
        return self.writer

    def close(self) -> None:
        """Close the open log (if any) and rotate the directory (idempotent)."""
        w, self.writer, self._row = self.writer, None, None
        self._disarmed_at = None
        if w is None:
            return
        w.close()
        self._events_seen = w.events_seen
        self.say(f"flight log: {w.header_path} ({w.rows['attitude']} attitude, {w.rows['position']} position "
                 f"records, {w.events_written} events)")
        self._rotate(keep=w.base)

    def _rotate(self, keep: Path | None = None) -> None:
        for what in rotate(self.directory, self.max_total_bytes, keep=keep):
            self.say(f"flight log rotation: deleted {what}")
