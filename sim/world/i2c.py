"""An emulated I2C bus with the `smbus2.SMBus` methods the drivers use (drivers/bus.py `I2CBus`).

Devices are attached by 7-bit address. A device implements `read(reg, n) -> list[int]` and
`write(reg, data)`; it handles its own auto-increment rules and may raise `OSError(EREMOTEIO)` itself to
NACK (e.g. the MPU-9250 right after H_RESET).

Behaviour copied from the real stack (the Pi's i2c-bcm2835 driver and smbus2):
- absent address: `OSError(121 EREMOTEIO)`, as i2c-bcm2835 reports any NACK;
- `read_i2c_block_data` / `write_i2c_block_data` over 32 bytes: `ValueError`, raised by smbus2 0.6.1 before
  any ioctl (`I2C_SMBUS_BLOCK_MAX = 32`; checked in /work/venv smbus2/smbus2.py);
- `i2c_rdwr`: at most one read message and it must be the last one, else `OSError(95 EOPNOTSUPP)`
  (i2c-bcm2835).
Stricter than smbus2 on purpose: register, value and address ranges are checked (smbus2's ctypes fields would
silently truncate), so a driver bug shows up as a `ValueError`.

Fault injection, per address, consumed one transaction at a time in the order injected: `inject_nack`,
`inject_timeout`, `inject_error`; `set_stuck` makes reads return what the same read returned last
(frozen data).
"""

from __future__ import annotations

import ctypes
import errno
import os
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from sim.world.devices import PlainRegisters  # noqa: F401 - re-exported (its home stays plain Python)

I2C_BLOCK_MAX = 32  # smbus2 I2C_SMBUS_BLOCK_MAX
I2C_M_RD = 0x0001  # i2c_msg.flags bit for a read message (linux/i2c.h, smbus2)
I2C_RDWR_MSG_MAX = 8192  # i2c-dev limit on one message's length


class I2CDevice(Protocol):
    """A register-level device model on the emulated bus."""

    def read(self, reg: int, n: int) -> list[int]: ...

    def write(self, reg: int, data: list[int]) -> None: ...


@dataclass(frozen=True, slots=True)
class Transaction:
    """One bus transaction, for tests that assert register sequences."""

    t_s: float | None  # bus clock at the transaction (None if the bus has no clock)
    kind: str  # "read" or "write"
    address: int
    register: int
    data: tuple[int, ...]  # bytes written, or bytes read (empty if it failed)
    errno: int | None = None  # None = acknowledged


def _oserror(code: int) -> OSError:
    return OSError(code, os.strerror(code))


class EmulatedBus:
    """Emulated /dev/i2c-N. Context manager; `close()` makes further calls fail with EBADF.

    now_s: optional clock used to timestamp the transaction log (s).
    record: keep a log of transactions (`log`), at most `log_maxlen` entries (oldest dropped).
    """

    def __init__(
        self,
        *,
        now_s: Callable[[], float] | None = None,
        record: bool = False,
        log_maxlen: int = 100_000,
    ) -> None:
        self._now_s = now_s
        self._devices: dict[int, I2CDevice] = {}
        self._faults: dict[int, deque[int]] = {}
        self._stuck: set[int] = set()
        self._flips: dict[int, deque[tuple[tuple[int, int], ...]]] = {}  # by address, per read: (byte index, XOR mask)s
        self._last_reads: dict[int, list[int]] = {}  # by (address << 24 | register << 16 | length)
        self._pointer: dict[int, int] = {}  # register pointer per address, for i2c_rdwr reads
        self._closed = False
        self.record = record
        self.log: deque[Transaction] = deque(maxlen=log_maxlen)
        self.transactions = 0  # every transaction attempted, logged or not

    # --- wiring ----------------------------------------------------------------------------------------
    def attach(self, address: int, device: I2CDevice) -> None:
        """Put `device` on the bus at 7-bit `address`."""
        _check_address(address)
        if address in self._devices:
            raise ValueError(f"address 0x{address:02X} already in use")
        self._devices[address] = device

    def detach(self, address: int) -> None:
        """Remove the device at `address` (it then NACKs, like a disconnected wire)."""
        self._devices.pop(address, None)

    def device(self, address: int) -> I2CDevice:
        return self._devices[address]

    # --- fault injection -------------------------------------------------------------------------------
    def inject_error(self, address: int, code: int, count: int = 1) -> None:
        """The next `count` transactions to `address` fail with OSError(code)."""
        self._faults.setdefault(address, deque()).extend([code] * count)

    def inject_nack(self, address: int, count: int = 1) -> None:
        """The next `count` transactions to `address` are NACKed: OSError(121 EREMOTEIO)."""
        self.inject_error(address, errno.EREMOTEIO, count)

    def inject_timeout(self, address: int, count: int = 1) -> None:
        """The next `count` transactions to `address` time out: OSError(110 ETIMEDOUT)."""
        self.inject_error(address, errno.ETIMEDOUT, count)

    def inject_bitflips(self, address: int, count: int, flips: tuple[tuple[int, int], ...]) -> None:
        """The next `count` reads from `address` come back with byte `index` of the data XORed with `mask` for
        each (index, mask) of `flips` (bits flipped on the wire: I2C has no checksum, so the master reads them as
        data). A byte beyond a shorter read is left out."""
        for index, mask in flips:
            _check_byte(mask, "mask")
            if index < 0:
                raise ValueError(f"byte index must be >= 0, got {index}")
        self._flips.setdefault(address, deque()).extend([flips] * count)

    def clear_faults(self, address: int | None = None) -> None:
        if address is None:
            self._faults.clear()
            self._flips.clear()
        else:
            self._faults.pop(address, None)
            self._flips.pop(address, None)

    def set_stuck(self, address: int, stuck: bool) -> None:
        """While stuck, every read from `address` returns the bytes the same (register, length) read
        returned last (frozen sensor data). Writes still reach the device."""
        if stuck:
            self._stuck.add(address)
        else:
            self._stuck.discard(address)

    def pending_faults(self, address: int) -> int:
        return len(self._faults.get(address, ()))

    # --- log helpers -----------------------------------------------------------------------------------
    def writes(self, address: int) -> list[tuple[int, tuple[int, ...]]]:
        """(register, data) of every acknowledged write to `address`, oldest first (needs record=True)."""
        return [
            (t.register, t.data)
            for t in self.log
            if t.address == address and t.kind == "write" and t.errno is None
        ]

    # --- smbus2 API ------------------------------------------------------------------------------------
    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        return self._read(i2c_addr, register, 1)[0]

    def write_byte_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        _check_byte(value, "value")
        self._write(i2c_addr, register, [value])

    def read_i2c_block_data(
        self, i2c_addr: int, register: int, length: int, force: bool | None = None
    ) -> list[int]:
        if length > I2C_BLOCK_MAX:
            raise ValueError("Desired block length over %d bytes" % I2C_BLOCK_MAX)
        if length < 0:
            raise ValueError("negative block length")
        return self._read(i2c_addr, register, length)

    def write_i2c_block_data(
        self, i2c_addr: int, register: int, data: Sequence[int], force: bool | None = None
    ) -> None:
        if len(data) > I2C_BLOCK_MAX:
            raise ValueError("Data length cannot exceed %d bytes" % I2C_BLOCK_MAX)
        values = list(data)
        if not isinstance(data, (bytes, bytearray)):  # their items are ints 0..255 already (the driver's buffer)
            for v in values:
                _check_byte(v, "data byte")
        self._write(i2c_addr, register, values)

    def i2c_rdwr(self, *i2c_msgs: Any) -> None:
        """Combined transfer of smbus2 `i2c_msg` objects (or objects with addr, flags, len, buf).

        A write message is [register, data...]; a read message reads from the register pointer the previous
        write set (auto-increment as the device defines). i2c-bcm2835 rule: one read message, last.
        """
        self._check_open()
        reads = [k for k, m in enumerate(i2c_msgs) if m.flags & I2C_M_RD]
        if len(reads) > 1 or (reads and reads[0] != len(i2c_msgs) - 1):
            raise _oserror(errno.EOPNOTSUPP)
        for msg in i2c_msgs:
            if msg.len > I2C_RDWR_MSG_MAX:
                raise _oserror(errno.EINVAL)
            if msg.flags & I2C_M_RD:
                reg = self._pointer.get(msg.addr, 0)
                data = self._read(msg.addr, reg, msg.len)
                _fill(msg, data)
            else:
                payload = list(bytes(msg))
                if not payload:
                    self._transfer_check(msg.addr, "write", 0, ())
                    continue
                reg, rest = payload[0], payload[1:]
                if rest:
                    self._write(msg.addr, reg, rest)
                else:
                    self._transfer_check(msg.addr, "write", reg, ())
                    self._pointer[msg.addr] = reg

    def close(self) -> None:
        self._closed = True

    def __enter__(self) -> EmulatedBus:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close()

    # --- internals -------------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise _oserror(errno.EBADF)

    def _t(self) -> float | None:
        return self._now_s() if self._now_s is not None else None

    def _log(self, kind: str, address: int, register: int, data: Sequence[int], code: int | None) -> None:
        if self.record:  # the tuple is built only when recording (the per-tick path does not record)
            self.log.append(Transaction(self._t(), kind, address, register, tuple(data), code))

    def _transfer_check(self, address: int, kind: str, register: int, data: Sequence[int]) -> I2CDevice:
        """Address phase: open bus, injected faults, device present. Returns the device."""
        if self._closed:
            raise _oserror(errno.EBADF)
        # the range checks inline for the ints every driver passes; anything else through the checks that raise
        if type(address) is not int or not 0 <= address <= 0x7F:
            _check_address(address)
        if type(register) is not int or not 0 <= register <= 0xFF:
            _check_byte(register, "register")
        self.transactions += 1
        faults = self._faults.get(address)
        if faults:
            code = faults.popleft()
            self._log(kind, address, register, data if kind == "write" else (), code)
            raise _oserror(code)
        device = self._devices.get(address)
        if device is None:
            self._log(kind, address, register, data if kind == "write" else (), errno.EREMOTEIO)
            raise _oserror(errno.EREMOTEIO)
        return device

    def _read(self, address: int, register: int, n: int) -> list[int]:
        device = self._transfer_check(address, "read", register, ())
        # (address, register, length) as one int (no tuple per read): 7 + 8 bits above a length < 2**16
        key = (address << 24) | (register << 16) | n
        if address in self._stuck and key in self._last_reads:
            data = list(self._last_reads[key])
        else:
            try:
                data = list(device.read(register, n))
            except OSError as exc:
                self._log("read", address, register, (), exc.errno)
                raise
            self._last_reads[key] = data
        if self._flips:
            flips = self._flips.get(address)
            if flips:
                data = list(data)  # (not the stuck copy)
                for index, mask in flips.popleft():
                    if index < len(data):
                        data[index] ^= mask
        self._pointer[address] = (register + n) & 0xFF
        if self.record:
            self._log("read", address, register, data, None)
        return data

    def _write(self, address: int, register: int, data: list[int]) -> None:
        device = self._transfer_check(address, "write", register, data)
        try:
            device.write(register, data)
        except OSError as exc:
            self._log("write", address, register, data, exc.errno)
            raise
        self._pointer[address] = (register + len(data)) & 0xFF
        if self.record:
            self._log("write", address, register, data, None)


def _check_address(address: int) -> None:
    if not 0 <= address <= 0x7F:
        raise ValueError(f"7-bit I2C address out of range: {address!r}")


def _check_byte(v: int, what: str) -> None:
    if not isinstance(v, int) or not 0 <= v <= 0xFF:
        raise ValueError(f"{what} must be an int 0..255, got {v!r}")


def _fill(msg: Any, data: list[int]) -> None:
    """Copy read bytes into an i2c_msg buffer (ctypes pointer) or a bytearray `buf`."""
    raw = bytes(data)
    if isinstance(msg.buf, bytearray):
        msg.buf[: len(raw)] = raw
    else:
        ctypes.memmove(msg.buf, raw, len(raw))
