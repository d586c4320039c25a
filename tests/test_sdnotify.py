"""sd_notify over a real AF_UNIX datagram socket, a path and an abstract (@name) one."""

from __future__ import annotations

import os
import socket
import uuid

import pytest

from flightstack.runtime.sdnotify import SdNotifier


@pytest.fixture
def path_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    assert len(path) < 108  # sun_path limit
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(2.0)
    yield path, s
    s.close()


def recv(s: socket.socket) -> bytes:
    return s.recv(4096)


def test_unset_environment_is_a_silent_no_op():
    n = SdNotifier.from_env({})
    assert not n.enabled and not n.watchdog_enabled and n.watchdog_interval_s == 0.0
    assert n.ready() is False and n.watchdog() is False and n.watchdog_if_due(0) is False
    assert n.sent == 0 and n.send_failures == 0


def test_messages_arrive_on_a_path_socket(path_socket):
    path, s = path_socket
    # GIVEN the environment systemd sets for Type=notify with WatchdogSec=1s
    n = SdNotifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000"}, pid=os.getpid())
    # THEN the ping interval is half the timeout (sd_watchdog_enabled(3))
    assert n.watchdog_enabled and n.watchdog_interval_s == 0.5
    assert n.ready() and recv(s) == b"READY=1"
    assert n.watchdog() and recv(s) == b"WATCHDOG=1"
    assert n.status("armed\nhover") and recv(s) == b"STATUS=armed hover"  # one line
    assert n.stopping() and recv(s) == b"STOPPING=1"
    assert n.sent == 4
    n.close()


def test_abstract_socket_at_sign_is_a_leading_nul():
    name = f"flightstack-test-{uuid.uuid4().hex}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(2.0)
    try:
        n = SdNotifier.from_env({"NOTIFY_SOCKET": "@" + name})
        assert n.ready() and recv(s) == b"READY=1"
        n.close()
    finally:
        s.close()


def test_watchdog_if_due_pings_at_half_the_timeout(path_socket):
    path, s = path_socket
    n = SdNotifier(path, watchdog_usec=1_000_000)
    ms = 1_000_000
    sent = [t for t in (0, 100 * ms, 499 * ms, 500 * ms, 999 * ms, 1000 * ms) if n.watchdog_if_due(t)]
    # pings at 0, 0.5 s, 1.0 s: never more than 0.5 s apart, and not every tick
    assert sent == [0, 500 * ms, 1000 * ms]
    assert [recv(s) for _ in sent] == [b"WATCHDOG=1"] * 3


def test_watchdog_for_another_pid_is_ignored(path_socket):
    path, _ = path_socket
    # WATCHDOG_PID names the main process; a child (or a wrong pid) must not ping for it
    n = SdNotifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"}, pid=4242)
    assert n.enabled and not n.watchdog_enabled and n.watchdog_if_due(0) is False


def test_send_failure_is_counted_not_raised(tmp_path):
    # GIVEN a socket path nobody listens on (systemd gone) WHEN notifying THEN False, counted, no exception
    n = SdNotifier(str(tmp_path / "missing.sock"))
    assert n.ready() is False and n.send_failures == 1 and n.last_error is not None
