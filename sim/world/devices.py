"""Plain devices for the emulated I2C bus that tests and fault scenarios subclass. This module stays plain Python:
the compiled world's classes (mypyc, see setup.py) are native and take no interpreted subclass, so a class meant to
be subclassed lives here (sim.world.i2c re-exports it)."""

from __future__ import annotations

from collections.abc import Sequence


class PlainRegisters:
    """A 256-byte register file with auto-increment and no behaviour (like the kernel's i2c-stub)."""

    def __init__(self, initial: Sequence[int] | None = None) -> None:
        self.regs = bytearray(256)
        if initial is not None:
            self.regs[: len(initial)] = bytes(initial)

    def read(self, reg: int, n: int) -> list[int]:
        return [self.regs[(reg + i) & 0xFF] for i in range(n)]

    def write(self, reg: int, data: list[int]) -> None:
        for i, v in enumerate(data):
            self.regs[(reg + i) & 0xFF] = v
