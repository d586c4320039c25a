"""Emulated I2C bus: the smbus2 behaviours the drivers rely on (block transfers of at most 32 bytes, errors as
OSError with the errno i2c-bcm2835 reports, one read message last in i2c_rdwr) and fault injection."""

from __future__ import annotations

import errno

import pytest
import smbus2

from drivers.bus import I2CBus
from sim.world.i2c import EmulatedBus, PlainRegisters


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def make_bus(record: bool = True) -> tuple[EmulatedBus, PlainRegisters]:
    clock = Clock()
    bus = EmulatedBus(now_s=clock, record=record)
    dev = PlainRegisters(list(range(256)))
    bus.attach(0x68, dev)
    return bus, dev


def test_emulated_bus_satisfies_the_driver_protocol():
    # GIVEN an emulated bus  THEN it has every method drivers/bus.py I2CBus names
    bus, _ = make_bus()
    assert isinstance(bus, I2CBus)


def test_absent_address_nacks_with_eremoteio_on_every_call():
    # GIVEN nothing at 0x40  WHEN any transfer is addressed to it
    # THEN OSError errno 121 (EREMOTEIO), as i2c-bcm2835 reports any NACK
    bus, _ = make_bus()
    calls = [
        lambda: bus.read_byte_data(0x40, 0),
        lambda: bus.write_byte_data(0x40, 0, 1),
        lambda: bus.read_i2c_block_data(0x40, 0, 4),
        lambda: bus.write_i2c_block_data(0x40, 0, [1, 2]),
    ]
    for call in calls:
        with pytest.raises(OSError) as info:
            call()
        assert info.value.errno == errno.EREMOTEIO == 121


def test_block_transfers_over_32_bytes_raise_valueerror_like_smbus2():
    # GIVEN smbus2 0.6.1 (I2C_SMBUS_BLOCK_MAX = 32): its SMBus raises ValueError before any ioctl
    real = smbus2.SMBus()  # not opened: the length check comes first
    with pytest.raises(ValueError):
        real.read_i2c_block_data(0x68, 0, 33)
    with pytest.raises(ValueError):
        real.write_i2c_block_data(0x68, 0, [0] * 33)
    # WHEN the emulated bus gets the same calls  THEN it raises the same; 32 bytes are fine
    bus, _ = make_bus()
    with pytest.raises(ValueError):
        bus.read_i2c_block_data(0x68, 0, 33)
    with pytest.raises(ValueError):
        bus.write_i2c_block_data(0x68, 0, [0] * 33)
    assert bus.read_i2c_block_data(0x68, 0x10, 32) == list(range(0x10, 0x30))
    bus.write_i2c_block_data(0x68, 0, [7] * 32)


def test_block_read_and_write_use_the_device_auto_increment():
    # GIVEN a plain register file  WHEN a block is written at 0x20 and read back
    bus, dev = make_bus()
    bus.write_i2c_block_data(0x68, 0x20, [0xAA, 0xBB, 0xCC])
    # THEN consecutive registers hold the bytes
    assert bus.read_i2c_block_data(0x68, 0x1F, 5) == [0x1F, 0xAA, 0xBB, 0xCC, 0x23]
    assert bus.read_byte_data(0x68, 0x21) == 0xBB


def test_out_of_range_values_are_rejected():
    # GIVEN the emulator is stricter than smbus2's ctypes fields (which would truncate silently)
    bus, _ = make_bus()
    with pytest.raises(ValueError):
        bus.write_byte_data(0x68, 0, 256)
    with pytest.raises(ValueError):
        bus.write_i2c_block_data(0x68, 0, [1, -1])
    with pytest.raises(ValueError):
        bus.read_byte_data(0x80, 0)


def test_injected_nacks_hit_the_next_transactions_only_at_that_address():
    # GIVEN two devices and 2 NACKs injected at 0x68
    bus, _ = make_bus()
    bus.attach(0x40, PlainRegisters())
    bus.inject_nack(0x68, 2)
    # WHEN transactions follow
    # THEN the first two to 0x68 fail with 121, 0x40 is unaffected, then 0x68 recovers
    for _ in range(2):
        assert bus.read_byte_data(0x40, 0) == 0
        with pytest.raises(OSError) as info:
            bus.read_byte_data(0x68, 5)
        assert info.value.errno == errno.EREMOTEIO
    assert bus.read_byte_data(0x68, 5) == 5
    assert bus.pending_faults(0x68) == 0


def test_injected_timeout_reports_etimedout():
    # GIVEN a timeout injected  THEN errno 110 ETIMEDOUT (i2c-bcm2835: the transfer did not complete in time, bus stuck)
    bus, _ = make_bus()
    bus.inject_timeout(0x68, 1)
    with pytest.raises(OSError) as info:
        bus.write_byte_data(0x68, 0, 1)
    assert info.value.errno == errno.ETIMEDOUT == 110
    bus.write_byte_data(0x68, 0, 1)


def test_stuck_device_returns_the_bytes_of_the_last_identical_read():
    # GIVEN a read of 4 bytes at 0x3B, then the bus is set stuck and the device data change
    bus, dev = make_bus()
    first = bus.read_i2c_block_data(0x68, 0x3B, 4)
    bus.set_stuck(0x68, True)
    dev.regs[0x3B] = 0x00
    # WHEN the same read repeats  THEN it returns the old bytes (frozen data)
    assert bus.read_i2c_block_data(0x68, 0x3B, 4) == first
    # WHEN unstuck  THEN the new data appear
    bus.set_stuck(0x68, False)
    assert bus.read_i2c_block_data(0x68, 0x3B, 4)[0] == 0x00


def test_log_records_transactions_in_order_with_errors():
    # GIVEN record=True  WHEN writes, a NACKed write and a read happen
    bus, _ = make_bus()
    bus.write_byte_data(0x68, 0x6B, 0x80)
    bus.inject_nack(0x68)
    with pytest.raises(OSError):
        bus.write_byte_data(0x68, 0x1A, 0x02)
    bus.write_i2c_block_data(0x68, 0x1A, [0x02, 0x04])
    bus.read_byte_data(0x68, 0x75)
    # THEN the log shows them in order; writes() lists only acknowledged writes
    kinds = [(t.kind, t.register, t.errno) for t in bus.log]
    assert kinds == [("write", 0x6B, None), ("write", 0x1A, 121), ("write", 0x1A, None), ("read", 0x75, None)]
    assert bus.writes(0x68) == [(0x6B, (0x80,)), (0x1A, (0x02, 0x04))]


def test_context_manager_closes_and_a_closed_bus_fails_with_ebadf():
    bus, _ = make_bus()
    with bus as b:
        assert b.read_byte_data(0x68, 1) == 1
    with pytest.raises(OSError) as info:
        bus.read_byte_data(0x68, 1)
    assert info.value.errno == errno.EBADF


def test_i2c_rdwr_with_smbus2_messages():
    # GIVEN smbus2 i2c_msg objects: write [reg] then read n (the FIFO-style >32-byte read)
    bus, _ = make_bus()
    w = smbus2.i2c_msg.write(0x68, [0x40])
    r = smbus2.i2c_msg.read(0x68, 40)
    bus.i2c_rdwr(w, r)
    # THEN the read buffer holds the 40 registers from 0x40
    assert list(r) == list(range(0x40, 0x68))
    # AND a write message [reg, data...] writes
    bus.i2c_rdwr(smbus2.i2c_msg.write(0x68, [0x10, 9, 8]))
    assert bus.read_i2c_block_data(0x68, 0x10, 2) == [9, 8]


def test_i2c_rdwr_refuses_two_reads_like_bcm2835():
    # GIVEN i2c-bcm2835 accepts only one read message, and it must be last  THEN EOPNOTSUPP (95)
    bus, _ = make_bus()
    with pytest.raises(OSError) as info:
        bus.i2c_rdwr(smbus2.i2c_msg.read(0x68, 1), smbus2.i2c_msg.read(0x68, 1))
    assert info.value.errno == errno.EOPNOTSUPP
    with pytest.raises(OSError):
        bus.i2c_rdwr(smbus2.i2c_msg.read(0x68, 1), smbus2.i2c_msg.write(0x68, [0]))


def test_device_raised_nack_propagates_and_is_logged():
    # GIVEN a device that NACKs by raising (as the MPU-9250 does after H_RESET)
    class Busy(PlainRegisters):
        def read(self, reg: int, n: int) -> list[int]:
            raise OSError(errno.EREMOTEIO, "busy")

    bus = EmulatedBus(record=True)
    bus.attach(0x10, Busy())
    with pytest.raises(OSError) as info:
        bus.read_byte_data(0x10, 0)
    assert info.value.errno == errno.EREMOTEIO
    assert bus.log[-1].errno == errno.EREMOTEIO


def test_open_smbus_explains_a_missing_bus_device():
    # GIVEN no /dev/i2c-250 (containers and CI have no i2c-dev)  THEN a clear error naming the device node
    import os

    from drivers.bus import BusUnavailableError, open_smbus

    if os.path.exists("/dev/i2c-250"):
        pytest.skip("this machine has /dev/i2c-250")
    with pytest.raises(BusUnavailableError) as info:
        open_smbus(250)
    assert "/dev/i2c-250" in str(info.value)


def test_registers_out_of_range_or_not_ints_are_rejected_before_the_device_sees_them():
    # GIVEN a bus with a device  WHEN a driver passes a register that no 8-bit register pointer can hold
    bus, _ = make_bus()
    for bad in (256, -1, 1.5, "0x3B"):
        # THEN a ValueError (a TypeError from the compiled world's typed signature for a non-int), and the
        # transaction was never counted or delivered
        with pytest.raises((ValueError, TypeError)):
            bus.read_byte_data(0x68, bad)
        with pytest.raises((ValueError, TypeError)):
            bus.write_byte_data(0x68, bad, 0)
    assert bus.transactions == 0


def test_stuck_reads_remember_each_register_and_length_apart():
    # GIVEN reads of 4 and 2 bytes at 0x3B and of 2 bytes at 0x3C, then the bus stuck and the data changed
    bus, dev = make_bus()
    four, two, other = (bus.read_i2c_block_data(0x68, 0x3B, 4), bus.read_i2c_block_data(0x68, 0x3B, 2),
                        bus.read_i2c_block_data(0x68, 0x3C, 2))
    bus.set_stuck(0x68, True)
    for r in range(0x3B, 0x3F):
        dev.regs[r] = 0x5A
    # WHEN the same reads repeat  THEN each returns the bytes that read returned last, not another read's
    assert bus.read_i2c_block_data(0x68, 0x3B, 4) == four
    assert bus.read_i2c_block_data(0x68, 0x3B, 2) == two
    assert bus.read_i2c_block_data(0x68, 0x3C, 2) == other
    # AND a read never made before reads the device
    assert bus.read_i2c_block_data(0x68, 0x3D, 2) == [0x5A, 0x5A]
