"""A kernel socket filter (classic BPF, Linux SO_ATTACH_FILTER) that drops MAVLink datagrams from system ids
outside an allowed set before they are queued on the socket.

Why: the endpoint's own header pre-filter (`links.Links._prefilter`) costs a recv per datagram (~2 µs in CPython
here, several times that on a Raspberry Pi). A flood faster than that, or one that arrives while the flight
process is not scheduled, fills the socket's receive buffer, and the kernel then drops whatever comes next: the
ground station's heartbeats too (44 % of all datagrams were lost that way under a 20 kHz flood from system id 66).
With this filter attached the stranger's datagrams never take buffer space, so the ground station's get through
whatever the flood's rate. The endpoint attaches it only while a flood is going on (`FloodGuard`, one per UDP
link).

The program looks at the UDP payload (for a UDP socket the filter sees the UDP header first: payload at byte 8):
MAVLink 2 (magic 0xFD) has the sender's system id at payload byte 5, MAVLink 1 (0xFE) at byte 3. A datagram
from an allowed id passes. Anything else (other ids, too short, not MAVLink) passes with probability
1/2**sample_log2 (the kernel's per-packet random number), so the endpoint still sees that the flood goes on, and
a read-only stranger is not cut off entirely; the rest is dropped and counted by the kernel in the socket's drop
counter (`kernel_drops`, SO_MEMINFO). Elsewhere than Linux `attach` returns False and nothing changes.
"""

from __future__ import annotations

import ctypes
import socket
import struct
import sys
from collections.abc import Callable, Iterable
from typing import Any

_SO_ATTACH_FILTER = 26
_SO_DETACH_FILTER = 27
_SO_MEMINFO = 55
_SK_MEMINFO_DROPS = 8  # index of the drop counter in the SO_MEMINFO array (u32 each)

_UDP_HEADER = 8
_MAGIC_V2, _MAGIC_V1 = 0xFD, 0xFE

# classic BPF opcodes (linux/filter.h)
_LD_W_ABS, _LD_B_ABS, _LD_W_LEN = 0x20, 0x30, 0x80
_JEQ_K, _JGE_K, _JA = 0x15, 0x35, 0x05
_AND_K = 0x54
_RET_K = 0x06
_SKF_AD_RANDOM = (0xFFFFF000 + 56) & 0xFFFFFFFF  # SKF_AD_OFF + SKF_AD_RANDOM: a random u32 per packet
_ACCEPT_BYTES = 0x40000  # more than any datagram: keep it whole

#: Allowed ids per program at most (jump offsets are 8 bits).
MAX_IDS = 200

#: Strangers' datagrams per position tick (~7.7 kHz at 120 Hz) that attach the kernel filter; it is released when
#: the flood, as far as the filter's 1-in-64 sample shows, has fallen below a quarter of that for 2 s.
FLOOD_PER_TICK = 64
_FLOOD_RELEASE_S = 2.0
_FLOOD_SAMPLE_LOG2 = 6  # the attached filter still passes 1 in 64 strangers' datagrams (to see the flood go on)
_KERNEL_DROPS_PERIOD_S = 1.0


def sysid_filter(allowed: Iterable[int], sample_log2: int = 6) -> list[tuple[int, int, int, int]]:
    """The program (code, jt, jf, k) for: pass MAVLink datagrams whose sender system id is in `allowed`, and
    1 in 2**sample_log2 of all others."""
    ids = sorted({int(i) for i in allowed if 0 <= int(i) <= 255})
    if len(ids) > MAX_IDS:
        raise ValueError(f"at most {MAX_IDS} allowed system ids in a socket filter, got {len(ids)}")
    p = _UDP_HEADER
    # symbolic program: ("op", k, "true label", "false label"); labels resolve to relative jumps below
    code: list[tuple] = [
        ("ldlen",), ("jge", p + 1, None, "stranger"),
        ("ldb", p), ("jeq", _MAGIC_V2, "v2", None), ("jeq", _MAGIC_V1, None, "stranger"),
        ("ldlen",), ("jge", p + 4, None, "stranger"), ("ldb", p + 3), ("ja", "check"),
        ("label", "v2"), ("ldlen",), ("jge", p + 6, None, "stranger"), ("ldb", p + 5),
        ("label", "check"),
    ]
    code += [("jeq", i, "accept", None) for i in ids]
    code += [("label", "stranger"), ("ldrand",), ("and", (1 << sample_log2) - 1), ("jeq", 0, "accept", "drop"),
             ("label", "accept"), ("ret", _ACCEPT_BYTES), ("label", "drop"), ("ret", 0)]
    where: dict[str, int] = {}
    n = 0
    for ins in code:
        if ins[0] == "label":
            where[ins[1]] = n
        else:
            n += 1
    out: list[tuple[int, int, int, int]] = []

    def rel(label: str | None, at: int) -> int:
        return 0 if label is None else where[label] - (at + 1)

    for ins in code:
        op, at = ins[0], len(out)
        if op == "label":
            continue
        if op == "ldlen":
            out.append((_LD_W_LEN, 0, 0, 0))
        elif op == "ldb":
            out.append((_LD_B_ABS, 0, 0, ins[1]))
        elif op == "ldrand":
            out.append((_LD_W_ABS, 0, 0, _SKF_AD_RANDOM))
        elif op == "and":
            out.append((_AND_K, 0, 0, ins[1]))
        elif op == "ret":
            out.append((_RET_K, 0, 0, ins[1]))
        elif op == "ja":
            out.append((_JA, 0, 0, rel(ins[1], at)))
        else:
            out.append(({"jeq": _JEQ_K, "jge": _JGE_K}[op], rel(ins[2], at), rel(ins[3], at), ins[1]))
    assert all(0 <= jt <= 255 and 0 <= jf <= 255 for _, jt, jf, _ in out)
    return out


def attach(sock: socket.socket, program: list[tuple[int, int, int, int]]) -> bool:
    """Attach `program` to `sock` (replacing any filter); False if this system cannot (not Linux, refused)."""
    if not sys.platform.startswith("linux"):
        return False
    body = b"".join(struct.pack("HBBI", code, jt, jf, k) for code, jt, jf, k in program)
    buf = ctypes.create_string_buffer(body, len(body))
    fprog = struct.pack("HP", len(program), ctypes.addressof(buf))  # struct sock_fprog; the kernel copies it
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER, fprog)
    except OSError:
        return False
    return True


def detach(sock: socket.socket) -> None:
    """Remove the filter (no-op if none)."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_DETACH_FILTER, 0)
    except OSError:
        pass  # none attached, or not supported: nothing to remove


def kernel_drops(sock: socket.socket) -> int | None:
    """The socket's drop counter since it was created (filtered out, or the receive buffer was full); None where
    the kernel does not tell (not Linux, older than 4.12)."""
    if not sys.platform.startswith("linux"):
        return None
    size = 4 * (_SK_MEMINFO_DROPS + 1)
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO, size)
    except OSError:
        return None
    if len(raw) < size:
        return None
    return struct.unpack_from("I", raw, 4 * _SK_MEMINFO_DROPS)[0]


class FloodGuard:
    """The flood guard of one UDP link's socket. The header pre-filter counts the strangers' datagrams it reads
    (`seen`); once per position tick `once_per_tick` attaches the kernel filter when more than FLOOD_PER_TICK
    arrived since the last tick, releases it when the flood is over, and adds the socket's kernel drops to the
    endpoint's `kernel_dropped` once a second.

    sock: the link's receive socket. url: the link's name (for the events). allowed_ids: the ground stations'
    system ids (what the filter lets through). tick_hz: the position loop's rate (Hz)."""

    def __init__(self, sock: socket.socket, url: str, allowed_ids: Iterable[int], tick_hz: float):
        self._sock = sock
        self._url = url
        self._allowed = tuple(allowed_ids)
        self._release_hz = FLOOD_PER_TICK * tick_hz / 4  # the flood is over below this rate (datagrams/s)
        self.seen = 0  # datagrams from other system ids read from the socket
        self._mark = 0  # `seen` at the last position tick
        self.attached = False  # the kernel socket filter is attached
        self._failed = False  # this system refused it: do not try again
        self._window = 0  # strangers seen since the filter's last release check
        self._release_check_s = 0.0
        self._drops_seen: int | None = None  # the socket's drop counter when last read
        self._next_drops_s = 0.0

    def once_per_tick(self, now: float, counters: Any, event: Callable[[str], None]) -> None:
        """Attach or release the filter as the flood starts or ends (said as an event; `counters.floods` counts
        the starts); add new kernel drops to `counters.kernel_dropped`."""
        if self.seen == self._mark and not self.attached and now < self._next_drops_s:
            return  # no stranger since the last tick, no filter to release, drops not due: nothing (most ticks)
        seen = self.seen - self._mark
        self._mark = self.seen
        sock = self._sock
        if not self.attached:
            if seen >= FLOOD_PER_TICK and not self._failed:
                if attach(sock, sysid_filter(self._allowed, _FLOOD_SAMPLE_LOG2)):
                    self.attached = True
                    self._window = 0
                    self._release_check_s = now + _FLOOD_RELEASE_S
                    counters.floods += 1
                    event(f"MAVLink flood from other system ids on {self._url}: dropping them in the kernel")
                else:
                    self._failed = True
        else:
            self._window += seen
            if now >= self._release_check_s:
                rate_hz = self._window * (1 << _FLOOD_SAMPLE_LOG2) / _FLOOD_RELEASE_S
                if rate_hz < self._release_hz:
                    detach(sock)
                    self.attached = False
                    event(f"MAVLink flood on {self._url} over: kernel filter released")
                self._window = 0
                self._release_check_s = now + _FLOOD_RELEASE_S
        drops = kernel_drops(sock) if now >= self._next_drops_s else None
        if drops is not None:
            self._next_drops_s = now + _KERNEL_DROPS_PERIOD_S
            if self._drops_seen is not None:
                counters.kernel_dropped += (drops - self._drops_seen) & 0xFFFFFFFF
            self._drops_seen = drops
