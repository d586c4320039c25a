"""The I2C bus as the drivers see it: the few `smbus2.SMBus` methods they call.

A real bus comes from `open_smbus()`, the only place that imports smbus2 (lazily, so tests and SITL run
without it). The simulator passes `sim.world.i2c.EmulatedBus`, which implements the same methods. Errors arrive as
`OSError` with `.errno` (raised by the ioctl; Linux i2c-bcm2835.c and Documentation/i2c/fault-codes.rst):
121 EREMOTEIO = any NACK on i2c-bcm2835 (device missing, wrong address, a glitch), 110 ETIMEDOUT = the transfer
did not complete in time (bus stuck), 5 EIO = other controller errors (e.g. a clock-stretch timeout). Those three are transient enough to retry; anything else is a bug or a
configuration problem and is raised by the drivers.
"""

from __future__ import annotations

import errno
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

# i2c-bcm2835 errors that a retry can cure (see the module docstring). Other errnos propagate.
RETRYABLE_ERRNOS: frozenset[int] = frozenset({errno.EREMOTEIO, errno.ETIMEDOUT, errno.EIO})

# smbus2 / Linux I2C_SMBUS_BLOCK_MAX: read_i2c_block_data / write_i2c_block_data move at most 32 bytes.
I2C_BLOCK_MAX = 32


@runtime_checkable
class I2CBus(Protocol):
    """The subset of `smbus2.SMBus` the drivers use. Addresses are 7-bit; registers and bytes 0..255."""

    def read_byte_data(self, i2c_addr: int, register: int) -> int: ...

    def write_byte_data(self, i2c_addr: int, register: int, value: int) -> None: ...

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int) -> list[int]: ...

    def write_i2c_block_data(self, i2c_addr: int, register: int, data: Sequence[int]) -> None: ...

    def i2c_rdwr(self, *i2c_msgs: Any) -> None: ...

    def close(self) -> None: ...


class BusUnavailableError(RuntimeError):
    """The I2C bus device cannot be opened (smbus2 missing, /dev/i2c-N missing or not permitted)."""


def open_smbus(bus_number: int, *, force: bool = False) -> I2CBus:
    """Open `/dev/i2c-<bus_number>` with smbus2 (imported here, lazily).

    force=True uses I2C_SLAVE_FORCE: the plain I2C_SLAVE ioctl fails with EBUSY if a kernel driver (e.g. an
    inv-mpu6050 overlay) has claimed the address.
    Raises BusUnavailableError with the fix in the message.
    """
    try:
        import smbus2  # noqa: PLC0415  (lazy on purpose: only the Pi needs it)
    except ImportError as exc:
        raise BusUnavailableError(
            "smbus2 is not installed; install it (pip install smbus2) to use a real I2C bus"
        ) from exc
    path = f"/dev/i2c-{bus_number}"
    try:
        return smbus2.SMBus(bus_number, force=force)
    except FileNotFoundError as exc:
        raise BusUnavailableError(
            f"{path} does not exist: enable I2C (dtparam=i2c_arm=on in /boot/firmware/config.txt, /boot/config.txt "
            "before bookworm) and load i2c-dev (modprobe i2c-dev)"
        ) from exc
    except PermissionError as exc:
        raise BusUnavailableError(
            f"no permission to open {path}: add the service user to group 'i2c'"
        ) from exc
