"""MAVLink 2 message signing: the key file, and signing set up on pymavlink MAVLink objects.

Key file: one line of 64 hexadecimal characters, the 32-byte secret key itself (not a passphrase), mode 0600.
`load_key` (`flightstack.config.keyfile.read_key`, which the configuration check uses too) refuses a file that
group or others may read or write (`st_mode & 0o077`).

Policy (`setup_signing`): outgoing frames are signed; an incoming frame is accepted only if its signature is
valid and its timestamp newer than the last one of its stream (link id, system, component) or, for a stream not
seen yet, at most one minute older than ours (pymavlink's rule, MAVLink signing spec). The only message accepted
unsigned is RADIO_STATUS, which a SiK radio injects itself (ArduPilot's policy). HEARTBEAT is NOT accepted
unsigned: a forged GCS heartbeat would otherwise hold off the link-loss failsafe.

One change to pymavlink: its `check_signature` records a frame's timestamp for its stream *before* checking the
hash, so one forged frame with a far-future timestamp would make every later genuine frame of that stream look
like a replay (a denial of service by anyone on the link). `_check_signature_hash_first` checks the hash first and
is installed on each MAVLink object this module sets up.

Time: the signing timestamp is in 10 µs units since 2015-01-01 00:00 UTC. It advances by one per frame sent, to the
newest valid timestamp received, and (`SigningState`) to the wall clock once a second.

Replay across a restart (`SigningState`). After a restart the stream table is empty, so without more a frame
captured before the restart is accepted as a "new stream" if it is at most one minute older than the vehicle's
timestamp. So the newest timestamp is persisted, and at boot the vehicle starts from

    max(clock, stored + SAVE_PERIOD_S + 60 s)     after a crash (the state was last checkpointed while running),
    max(clock, stored + 60 s + 10 µs)             after a clean stop (close() saved the exact final value),

which refuses every frame accepted before the restart (the spec's and ArduPilot's arithmetic, MAVLink signing
spec "timestamp handling"; ArduPilot saves every 30 s and boots at stored + 60 s, which leaves ~30 s replayable).
A checkpoint is written whenever the timestamp has grown by half a save period since the last one on disk (so
with the wall-clock refresh, about every 5 s; and at once after a jump), always atomically: temp file, fsync,
rename, fsync of the folder (`flightstack.io.atomic.write_atomic`). The boot value itself is written before any frame is read,
so a crash right after a start cannot fall back to an older value. The stream table is shared by all links of
the vehicle, so a frame captured on one link cannot be replayed on another.

After a restart the vehicle's timestamp may be up to ~70 s ahead of the wall clock. pymavlink (so MAVProxy) and
the MAVLink C library (QGroundControl) raise their own timestamp to a valid signed frame they receive, so a
ground station that hears the vehicle's signed heartbeat before it sends carries on; one that only sends, seeded
from its own clock, is refused until that clock is within a minute of the vehicle's. If the vehicle's clock was
ever far in the future (a bad RTC), delete the state file to start over.

Where: `signing_state.json` in the folder of the parameter overlay (mavlink.params_overlay: the systemd
StateDirectory /var/lib/flightstack on an installed Pi), `state_path_for`. Without an overlay path nothing is
persisted and the boot timestamp is the clock alone.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

from flightstack.config.errors import ConfigError
from flightstack.io.atomic import write_atomic
# The key file is read by the configuration check too; its names stay importable from here for existing callers.
from flightstack.config.keyfile import KEY_BYTES, KeyFileError, key_path_for, read_key  # noqa: F401

_EPOCH_2015_S = 1420070400  # 2015-01-01T00:00:00Z, the MAVLink signing epoch
_NEW_STREAM_WINDOW = 6000 * 1000  # 60 s in 10 µs units: pymavlink's acceptance window for a new stream
_MSG_ID_RADIO_STATUS = 109

#: Message ids accepted without a (valid) signature.
UNSIGNED_ALLOWED_IDS = frozenset({_MSG_ID_RADIO_STATUS})


#: The signing state is checkpointed at least this often (s of signing time, see the module docstring).
SAVE_PERIOD_S = 10.0
#: The signing state's file name, in the folder of the parameter overlay.
STATE_FILE_NAME = "signing_state.json"
_TICKS_PER_S = 100_000  # signing timestamp units (10 µs) per second
_MAX_TIMESTAMP = (1 << 48) - 1


def load_key(path: str | Path) -> bytes:
    """The 32-byte secret key from `path` (`flightstack.config.keyfile.read_key`: 64 hex characters, a regular
    file readable by its owner only). Raises KeyFileError."""
    return read_key(path)


def generate_key(path: str | Path) -> bytes:
    """Write a new random key to `path` (created 0600, refused if the file exists); returns the key."""
    p = Path(path)
    key = os.urandom(KEY_BYTES)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f"signing key file {p} exists; not overwriting it (delete it first to replace "
                           f"the key, then give the new key to every ground station)") from None
    with os.fdopen(fd, "w", encoding="ascii") as f:
        os.fchmod(f.fileno(), 0o600)  # whatever the umask
        f.write(key.hex() + "\n")
    return key


def usage_text(path: str | Path, key: bytes) -> str:
    """How to use a key file with the stack and the ground stations (printed by `flightstack keygen`)."""
    return (
        f"wrote a MAVLink 2 signing key to {path} (mode 0600).\n"
        f"The file holds the 32-byte secret key itself, in hex:\n  {key.hex()}\n"
        f"Vehicle: set mavlink.signing_key_file: {path} in the YAML; unsigned or wrongly signed messages are then\n"
        f"ignored (only RADIO_STATUS may be unsigned), and mocap poses must be signed with the same key.\n"
        f"Ground station:\n"
        f"- pymavlink: conn.setup_signing(bytes.fromhex('<the hex above>'), sign_outgoing=True)\n"
        f"- MAVSDK: pass the 32 bytes (bytes.fromhex of the hex above) as the signing key.\n"
        f"- MAVProxy: `signing setup <passphrase>` hashes a passphrase (SHA-256) into the key, so it cannot take\n"
        f"  this file's key; to share a key with MAVProxy write the hex of SHA-256(passphrase) here instead\n"
        f"  (python3 -c \"import hashlib; print(hashlib.sha256(b'<passphrase>').hexdigest())\" > FILE; chmod 600\n"
        f"  FILE). The vehicle ignores SETUP_SIGNING: the key is changed only in this file, never over the air.\n"
        f"Keep the key secret; anyone with it can command the vehicle.\n"
    )


def keygen_command(path: str | Path) -> int:
    """`flightstack keygen FILE`: write a new key, print how to use it; 0 on success, 1 if refused."""
    try:
        key = generate_key(path)
    except (KeyFileError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(usage_text(path, key), end="")
    return 0


def to_timestamp(unix_s: float) -> int:
    """Unix time (s) as a signing timestamp (10 µs units since 2015-01-01 UTC; a clock before 2015 gives 0)."""
    return int((max(unix_s, _EPOCH_2015_S) - _EPOCH_2015_S) * _TICKS_PER_S)


def wall_timestamp() -> int:
    """Now (the wall clock) as a signing timestamp."""
    return to_timestamp(time.time())


def state_path_for(overlay_path: str | Path | None) -> Path | None:
    """Where the signing state lives: next to the parameter overlay (None: no overlay, nothing persisted)."""
    return None if overlay_path is None else Path(overlay_path).parent / STATE_FILE_NAME


def read_state(path: str | Path) -> tuple[int, bool] | None:
    """(stored timestamp, written by a clean stop) from the state file; None if there is none yet.
    A file that exists but cannot be used raises ConfigError naming it (never a silent fallback to the clock)."""
    from flightstack.config.reading import read_regular_file

    p = Path(path)
    if not (p.exists() or p.is_symlink()):
        return None
    # a regular file of at most 4 kB (the state is ~150 bytes): a FIFO there must not hang the start
    text = read_regular_file(p, 4096, "signing state file").decode("utf-8", errors="replace")
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):
        doc = None
    ts = doc.get("timestamp") if isinstance(doc, dict) else None
    clean = doc.get("clean") if isinstance(doc, dict) else None
    if not isinstance(ts, int) or isinstance(ts, bool) or not 0 <= ts <= _MAX_TIMESTAMP or not isinstance(clean, bool):
        raise ConfigError([f"{p}: timestamp: expected the signing state {{\"timestamp\": 0..2^48-1, \"clean\": "
                           f"true|false}}, found {text.strip()[:80]!r} (delete the file to start from the clock; "
                           f"frames captured in the last minute before the restart could then be replayed)"])
    return ts, clean


def save_state(path: str | Path, timestamp: int, clean: bool) -> None:
    """Write the signing state atomically (a plain function: may run in the parameter worker process)."""
    doc = {"timestamp": int(timestamp), "clean": bool(clean),
           "note": "MAVLink signing: the newest timestamp (10 us since 2015); the next start refuses older frames"}
    write_atomic(Path(path), json.dumps(doc) + "\n")


def boot_timestamp(stored: tuple[int, bool] | None, now: int, save_period_s: float = SAVE_PERIOD_S) -> int:
    """The timestamp to start from: max(clock, stored + (save period, unless the stop was clean) + 60 s + 10 µs),
    so that every frame accepted before the restart is more than a minute behind it (module docstring)."""
    if stored is None:
        return now
    ts, clean = stored
    margin = _NEW_STREAM_WINDOW + 1 + (0 if clean else int(math.ceil(save_period_s * _TICKS_PER_S)))
    return min(max(now, ts + margin), _MAX_TIMESTAMP)


class SigningState:
    """The signing timestamp of one vehicle, shared by its links and persisted across restarts.

    Parameters
    ----------
    key: the 32-byte secret.
    path: the state file (None: not persisted; boot from the clock alone).
    clock: wall time in s since the Unix epoch (default time.time; a test injects its own).
    save_period_s: the checkpoint period that the boot arithmetic assumes (s).

    Use: `open()` before the first frame (returns the boot timestamp), `attach(mav, link_id)` for each link,
    `due(now_s)` once per tick (a timestamp to checkpoint, or None), `saved(ts)` when that checkpoint is on disk,
    `close()` at exit (the clean final save). Control thread only."""

    def __init__(self, key: bytes, path: str | Path | None, *, clock: Callable[[], float] = time.time,
                 save_period_s: float = SAVE_PERIOD_S):
        if len(key) != KEY_BYTES:
            raise ValueError(f"signing key must be {KEY_BYTES} bytes, got {len(key)}")
        self.key = bytes(key)
        self.path = None if path is None else Path(path)
        self.clock = clock
        self.save_period_s = float(save_period_s)
        self.mavs: list[Any] = []
        self.streams: dict[tuple[int, int, int], int] = {}  # (link id, system, component) -> newest timestamp
        self.boot = 0
        self.stored: tuple[int, bool] | None = None  # what the file held at open()
        self.durable = 0  # the newest timestamp known to be on disk
        self._next_refresh_s = -math.inf

    def open(self) -> int:
        """Read the state, compute the boot timestamp and put it on disk (synchronously: the loops are not running
        yet) before any frame is accepted."""
        now = to_timestamp(self.clock())
        if self.path is None:
            self.boot = now
            return now
        self.stored = read_state(self.path)
        self.boot = boot_timestamp(self.stored, now, self.save_period_s)
        try:
            save_state(self.path, self.boot, clean=False)
        except OSError as exc:  # without it a restart could not refuse what was captured before: do not start
            raise ConfigError([f"{self.path}: cannot write the signing state ({exc.strerror or exc}); the folder "
                               f"of mavlink.params_overlay must be writable"]) from None
        self.durable = self.boot
        return self.boot

    def attach(self, mav: Any, link_id: int) -> None:
        """Sign on `mav` (one link) from the boot timestamp, with the vehicle's shared stream table."""
        setup_signing(mav, self.key, link_id=link_id, initial_timestamp=self.boot)
        mav.signing.stream_timestamps = self.streams
        self.mavs.append(mav)

    def current(self) -> int:
        """The newest timestamp of any link (sent or accepted)."""
        return max((m.signing.timestamp for m in self.mavs), default=self.boot)

    def due(self, now_s: float) -> int | None:
        """Once a second, raise every link to max(links, wall clock); return the timestamp to checkpoint if it has
        grown by half a save period since the last one on disk (None: nothing to save, or no file)."""
        if now_s >= self._next_refresh_s:
            self._next_refresh_s = now_s + 1.0
            ts = max(self.current(), to_timestamp(self.clock()))
            for m in self.mavs:
                m.signing.timestamp = ts
        if self.path is None:
            return None
        ts = self.current()
        return ts if ts - self.durable >= self.save_period_s * _TICKS_PER_S / 2 else None

    def saved(self, ts: int) -> None:
        """A checkpoint of `ts` is on disk."""
        self.durable = max(self.durable, ts)

    def close(self) -> None:
        """The clean stop: save the exact final timestamp (nothing is accepted after this)."""
        if self.path is not None:
            ts = self.current()
            save_state(self.path, ts, clean=True)
            self.durable = ts


def _allow_unsigned(mav: Any, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED_IDS


def _check_signature_hash_first(self: Any, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """pymavlink's check with the hash verified before the stream's timestamp is touched (see module doc).
    Sets `self.signing.replay` to whether a refusal was a replay (right key, timestamp too old)."""
    sig = self.signing
    sig.replay = False
    h = hashlib.sha256(sig.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != msgbuf[-6:]:
        return False
    tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
    timestamp = tlow + (thigh << 32)
    stream_key = (msgbuf[-13], src_system, src_component)
    last = sig.stream_timestamps.get(stream_key)
    if last is not None:
        if timestamp <= last:
            sig.replay = True
            return False  # replay (or reordering): not newer than the last accepted frame of this stream
    elif timestamp + _NEW_STREAM_WINDOW < sig.timestamp:
        sig.replay = True
        return False  # a new stream more than a minute in the past: a recording (or one from before a restart)
    sig.stream_timestamps[stream_key] = timestamp
    sig.timestamp = max(sig.timestamp, timestamp)
    return True


def setup_signing(mav: Any, key: bytes, *, link_id: int = 0, sign_outgoing: bool = True,
                  allow_unsigned: bool = True, initial_timestamp: int | None = None) -> None:
    """Sign on a pymavlink MAVLink object (`conn.mav` of a mavutil connection, or a bare dialect MAVLink).

    key: the 32-byte secret. link_id: this link's id in our signatures (0..255). sign_outgoing: sign what it
    sends. allow_unsigned: accept RADIO_STATUS unsigned (False: nothing unsigned). initial_timestamp: 10 µs units
    since 2015 (None: the wall clock now)."""
    if len(key) != KEY_BYTES:
        raise ValueError(f"signing key must be {KEY_BYTES} bytes, got {len(key)}")
    s = mav.signing
    s.secret_key = bytes(key)
    s.sign_outgoing = bool(sign_outgoing)
    s.allow_unsigned_callback = _allow_unsigned if allow_unsigned else None
    s.link_id = int(link_id) & 0xFF
    s.timestamp = wall_timestamp() if initial_timestamp is None else int(initial_timestamp)
    s.replay = False
    mav.check_signature = types.MethodType(_check_signature_hash_first, mav)


def is_signed_frame(frame: bytes | bytearray) -> bool:
    """True if a raw MAVLink 2 frame carries the signed flag (incompat_flags bit 0)."""
    return len(frame) > 2 and frame[0] == 0xFD and bool(frame[2] & 0x01)
