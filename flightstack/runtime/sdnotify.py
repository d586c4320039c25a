"""systemd notification protocol (sd_notify) without dependencies: one AF_UNIX datagram per message.

With `Type=notify` systemd waits for READY=1 before it calls the unit started; with `WatchdogSec=` it sets
`$WATCHDOG_USEC` and kills the unit (SIGABRT) if no WATCHDOG=1 arrives within that time (sd_notify(3), systemd.service(5)).
`$NOTIFY_SOCKET` is a path or an abstract socket written `@name` (the `@` stands for a leading NUL byte).

Everything is a no-op when `$NOTIFY_SOCKET` is unset (a run from the shell, SITL, tests). Sending never raises:
a failed send (systemd gone, socket full) is counted in `send_failures` and returns False, because the flight
loop must not die of a notification.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping


class SdNotifier:
    """Sends sd_notify messages to one socket.

    address: `$NOTIFY_SOCKET` as systemd gives it: a filesystem path, or `@name` for an abstract socket
        (None: disabled, every call is a no-op).
    watchdog_usec: `$WATCHDOG_USEC`, the watchdog timeout (µs); None or 0: no watchdog.
    The socket is created on the first send, not in the constructor.
    """

    _WATCHDOG = b"WATCHDOG=1"

    def __init__(self, address: str | None, watchdog_usec: int | None = None) -> None:
        self.address = address or None
        # Linux abstract namespace: the address starts with a NUL byte; systemd writes it as '@'.
        self._target: str | None = None
        if self.address is not None:
            self._target = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        self.watchdog_usec = int(watchdog_usec) if watchdog_usec else 0
        # Ping at half the timeout (sd_watchdog_enabled(3) recommends half).
        self.watchdog_interval_s = self.watchdog_usec * 1e-6 / 2.0 if self.watchdog_usec else 0.0
        self._interval_ns = self.watchdog_usec * 500  # half of the timeout, in ns
        self._next_ping_ns: int | None = None
        self._sock: socket.socket | None = None
        self.sent = 0
        self.send_failures = 0
        self.last_error: OSError | None = None

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, pid: int | None = None) -> SdNotifier:
        """From `$NOTIFY_SOCKET` and `$WATCHDOG_USEC`. The watchdog is ignored when `$WATCHDOG_PID` names
        another process (systemd sets it for the main process only; a child must not ping for it)."""
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET") or None
        usec_text = env.get("WATCHDOG_USEC", "")
        try:
            usec = int(usec_text) if usec_text else 0
        except ValueError:
            usec = 0
        wd_pid = env.get("WATCHDOG_PID", "")
        if wd_pid and wd_pid.isdigit() and int(wd_pid) != (os.getpid() if pid is None else pid):
            usec = 0
        return cls(address, usec if usec > 0 else None)

    @property
    def enabled(self) -> bool:
        return self._target is not None

    @property
    def watchdog_enabled(self) -> bool:
        return self._target is not None and self.watchdog_usec > 0

    def notify(self, message: str | bytes) -> bool:
        """Send one message (e.g. 'READY=1' or 'STATUS=...\\nREADY=1'). True if sent; False if disabled or failed."""
        target = self._target
        if target is None:
            return False
        data = message.encode("utf-8") if isinstance(message, str) else message
        try:
            if self._sock is None:
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                sock.setblocking(False)  # never block the loop if systemd does not read
                self._sock = sock
            self._sock.sendto(data, target)
        except OSError as exc:
            self.send_failures += 1
            self.last_error = exc
            return False
        self.sent += 1
        return True

    def ready(self) -> bool:
        return self.notify("READY=1")

    def watchdog(self) -> bool:
        return self.notify(self._WATCHDOG)

    def watchdog_if_due(self, now_ns: int) -> bool:
        """For the loop: ping if half the watchdog timeout has passed since the last ping (monotonic ns).
        Cheap when not due (one comparison). True if a ping was sent now."""
        if not self._interval_ns or self._target is None:
            return False
        nxt = self._next_ping_ns
        if nxt is not None and now_ns < nxt:
            return False
        self._next_ping_ns = now_ns + self._interval_ns
        return self.notify(self._WATCHDOG)

    def status(self, text: str) -> bool:
        """STATUS=... (shown by `systemctl status`); one line."""
        return self.notify("STATUS=" + text.replace("\n", " "))

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
