"""MAVLink 2 message signing: the key file, and signing set up on pymavlink MAVLink objects.

Key file: one line of 64 hexadecimal characters, the 32-byte secret key itself (not a passphrase), mode 0600.
`load_key` refuses a file that group or others may read or write (`st_mode & 0o077`).

Policy (`setup_signing`): outgoing frames are signed; an incoming frame is accepted only if its signature is
valid and its timestamp newer than the last one of its stream (link id, system, component) or, for a stream not
seen yet, at most one minute older than ours (pymavlink's rule, MAVLink signing spec). The only message accepted
unsigned is RADIO_STATUS, which a SiK radio injects itself (ArduPilot's policy). HEARTBEAT is NOT accepted
unsigned: a forged GCS heartbeat would otherwise hold off the link-loss failsafe.

One change to pymavlink: its `check_signature` records a frame's timestamp for its stream *before* checking the
hash, so one forged frame with a far-future timestamp would make every later genuine frame of that stream look
like a replay (a denial of service by anyone on the link). `_check_signature_hash_first` checks the hash first and
is installed on each MAVLink object this module sets up.

Time: the signing timestamp is in 10 µs units since 2015-01-01 00:00 UTC; it is read from the wall clock once at
setup (not per tick) and advances by one per frame sent and to the newest valid timestamp received.
"""

from __future__ import annotations

import hashlib
import os
import stat
import sys
import time
import types
from pathlib import Path
from typing import Any

KEY_BYTES = 32
_EPOCH_2015_S = 1420070400  # 2015-01-01T00:00:00Z, the MAVLink signing epoch
_NEW_STREAM_WINDOW = 6000 * 1000  # 60 s in 10 µs units: pymavlink's acceptance window for a new stream
_MSG_ID_RADIO_STATUS = 109

#: Message ids accepted without a (valid) signature.
UNSIGNED_ALLOWED_IDS = frozenset({_MSG_ID_RADIO_STATUS})


class KeyFileError(ValueError):
    """The key file is missing, malformed or readable by others."""


def load_key(path: str | Path) -> bytes:
    """The 32-byte secret key from `path` (64 hex characters, whitespace around them ignored).

    Raises KeyFileError if the file is missing, not a regular file (a FIFO would block the read), not 64 hex
    characters, or accessible by group/others."""
    p = Path(path)
    try:
        st = p.stat()
    except (OSError, ValueError) as exc:
        raise KeyFileError(f"signing key file {p}: {getattr(exc, 'strerror', None) or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"signing key file {p} is not a regular file")
    if st.st_mode & 0o077:
        raise KeyFileError(f"signing key file {p} is accessible by group or others (mode "
                           f"{stat.S_IMODE(st.st_mode):04o}); run: chmod 600 {p}")
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):  # replaced since the stat above
                raise KeyFileError(f"signing key file {p} is not a regular file")
            raw = os.read(fd, 4 * KEY_BYTES + 64)  # a key line and some whitespace; more is not a key file
        finally:
            os.close(fd)
    except OSError as exc:
        raise KeyFileError(f"signing key file {p}: {exc.strerror or exc}") from None
    text = raw.decode("ascii", errors="replace").strip()
    if len(text) != 2 * KEY_BYTES:
        raise KeyFileError(f"signing key file {p}: expected {2 * KEY_BYTES} hex characters, got {len(text)}")
    try:
        return bytes.fromhex(text)
    except ValueError:
        raise KeyFileError(f"signing key file {p}: not hexadecimal") from None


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


def key_path_for(cfg: Any) -> Path | None:
    """mavlink.signing_key_file resolved against the first configuration file's folder; None = signing off."""
    name = cfg.mavlink.signing_key_file
    if not name:
        return None
    p = Path(name)
    if p.is_absolute() or not cfg.sources:
        return p
    return Path(cfg.sources[0]).resolve().parent / p


def wall_timestamp() -> int:
    """Now as a signing timestamp (10 µs units since 2015-01-01 UTC); wall clock, read at setup only."""
    return int((max(time.time(), _EPOCH_2015_S) - _EPOCH_2015_S) * 100_000)


def _allow_unsigned(mav: Any, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED_IDS


def _check_signature_hash_first(self: Any, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """pymavlink's check with the hash verified before the stream's timestamp is touched (see module doc)."""
    sig = self.signing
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
            return False  # replay (or reordering): not newer than the last accepted frame of this stream
    elif timestamp + _NEW_STREAM_WINDOW < sig.timestamp:
        return False  # a new stream more than a minute in the past: a recording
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
    mav.check_signature = types.MethodType(_check_signature_hash_first, mav)


def is_signed_frame(frame: bytes | bytearray) -> bool:
    """True if a raw MAVLink 2 frame carries the signed flag (incompat_flags bit 0)."""
    return len(frame) > 2 and frame[0] == 0xFD and bool(frame[2] & 0x01)
