"""The MAVLink 2 signing key file named by ``mavlink.signing_key_file``, read where the configuration check and
the MAVLink signing can both use it (`flightstack.mavlink.signing.load_key` is the protocol side's caller).

Key file: one line of 64 hexadecimal characters, the 32-byte secret key itself (not a passphrase), readable and
writable by its owner only (mode 0600). A file that group or others may read or write (``st_mode & 0o077``) is
refused: the key is what lets a ground station arm the vehicle. A FIFO or device is refused from its `stat`
before it is opened (reading a FIFO would block until a writer comes).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

from flightstack.config.errors import ConfigError

#: The secret key's length (bytes); the file holds it as twice as many hex characters.
KEY_BYTES = 32


class KeyFileError(ConfigError, ValueError):
    """The key file is missing, malformed or readable by others (a configuration error: one line, no traceback)."""

    def __init__(self, message: str):
        super().__init__([message])


def read_key(path: str | Path) -> bytes:
    """The 32-byte secret key from `path` (64 hex characters, whitespace around them ignored).

    Raises KeyFileError if the file is missing, not a regular file, not 64 hex characters, or accessible by
    group/others."""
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


def key_path_for(cfg: Any) -> Path | None:
    """mavlink.signing_key_file resolved against the first configuration file's folder; None = signing off.

    `cfg`: a `flightstack.config.Config` (anything with ``mavlink.signing_key_file`` and ``sources``)."""
    name = cfg.mavlink.signing_key_file
    if not name:
        return None
    p = Path(name)
    if p.is_absolute() or not cfg.sources:
        return p
    return Path(cfg.sources[0]).resolve().parent / p
