"""The configuration's errors, and how a problem line shows a key or a value.

Every problem is one line, ``FILE: KEY: expected ..., found ...`` (or ``FILE: line N: ...``): a value from a hostile
file (a newline, a control character, a huge integer) is shown shortened and escaped, never as itself.
"""

from __future__ import annotations

import errno
import re
from typing import Any

#: Characters a problem line, a key or a one-line string never holds (C0/C1 controls, line and paragraph separators).
CONTROL_CHARS = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")


class ConfigError(Exception):
    """One or more problems in the configuration; ``problems`` lists them all (one line each)."""

    def __init__(self, problems: list[str]):
        self.problems = [one_line(p) for p in problems]
        super().__init__("\n".join(self.problems))


class BindError(OSError):
    """A socket the configuration names could not be opened at start-up (the mocap port, a MAVLink link); the
    message (`strerror`) names the key. `exit_code`: 1 when the host is busy (the port is in use: an environment
    failure, the configuration is fine), else 2 (the address is not on this host, the port is not allowed: fix the
    configuration)."""

    @property
    def exit_code(self) -> int:
        return 1 if self.errno == errno.EADDRINUSE else 2


def one_line(text: str) -> str:
    """`text` with every run of whitespace (newlines included) made one space."""
    return " ".join(str(text).split())


def short(text: str, n: int = 60) -> str:
    """`text` cut to at most `n` characters, with "..." where it was cut."""
    return text if len(text) <= n else text[: n - 3] + "..."


def describe(value: Any) -> str:
    """A found value as a problem shows it: its shortened repr and its type (a huge integer by its digit count)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**30:
        text = f"an integer of {len(str(abs(value)))} digits"
    else:
        text = short(repr(value))
    return f"{text} ({type(value).__name__})"


def key_text(key: Any) -> str:
    """A mapping key as a problem line shows it: plain if it is a printable string, else its repr."""
    if isinstance(key, str) and key and key.isprintable() and len(key) <= 60 and not CONTROL_CHARS.search(key):
        return key
    return short(repr(key))
