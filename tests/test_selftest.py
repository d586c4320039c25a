"""`flightstack selftest` on the emulated bus with the real clock, and the verdict rules on chosen numbers."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pytest

from drivers import mpu9250_registers as R
from flightstack.runtime.clock import RealClock
from flightstack.config import load_config
from flightstack.tools.deploy_cli import EXIT_FAIL, cmd_selftest
from flightstack.tools.selftest import FAIL, PASS, WARN, DeviceCheck, SelftestReport, judge, selftest
from sim.world.i2c import EmulatedBus
from sim.world.mpu9250_sim import Mpu9250Sim
from sim.world.pca9685_sim import Pca9685Sim

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"


@pytest.fixture(scope="module")
def cfg():
    return load_config([str(QUAD)])


class SamplingImu:
    """The emulated MPU-9250 with a world that is always one output sample ahead: before each burst read the chip
    gets the internal samples (1 kHz, at rest, level) up to its next output instant after the previous one and
    after now, so each read sees a new sample, as a chip sampling at the loop rate would."""

    def __init__(self, mpu: Mpu9250Sim, g: float):
        self.mpu, self.g = mpu, g
        self._ms = 0  # the last internal sample's time [ms]

    def read(self, reg: int, n: int) -> list[int]:
        if reg == R.INT_STATUS and n == R.BURST_LENGTH:
            step = self.mpu.decimation
            start = max(self._ms, int(time.monotonic() * 1000.0))
            out_ms = (start // step + 1) * step  # the next output instant (a multiple of the output period)
            for ms in range(max(self._ms + 1, out_ms - step + 1), out_ms + 1):
                self.mpu.sample(ms * 1e-3, (0.0, 0.0, self.g), (0.0, 0.0, 0.0))
            self._ms = out_ms
        return self.mpu.read(reg, n)

    def write(self, reg: int, data: list[int]) -> None:
        self.mpu.write(reg, data)


def make_bus(cfg, imu: bool = True, pca: bool = True):
    bus = EmulatedBus()
    mpu = Mpu9250Sim(now_s=time.monotonic, rng=np.random.default_rng(1))
    chip = Pca9685Sim(now_s=time.monotonic)
    if imu:
        bus.attach(cfg.imu.address, SamplingImu(mpu, cfg.vehicle.gravity_mps2))
    if pca:
        bus.attach(cfg.pwm.address, chip)
    return bus, mpu, chip


def test_healthy_emulated_bus_passes_device_checks_and_measures_the_loop(cfg):
    bus, _, chip = make_bus(cfg)
    seconds = 0.3
    rep = selftest(bus, cfg, RealClock(), seconds)
    # GIVEN both chips answer THEN no device reason; timing reasons are allowed (a shared CI machine can stall
    # for tens of ms; the verdict rules for timing are tested on fixed numbers with judge() below)
    timing = ("lateness", "overran")
    assert [r for r in rep.reasons if not any(k in r for k in timing)] == [], rep.reasons
    assert not any("address" in r or "WHO_AM_I" in r or "failed" in r for r in rep.reasons)
    assert [d.present for d in rep.devices] == [True, True]
    assert rep.who_am_i == 0x71 and rep.part == "MPU-9250"  # register map: WHO_AM_I 0x71
    assert rep.pca_mode1 == 0x11  # datasheet: MODE1 power-on value (SLEEP | ALLCALL)
    r = rep.imu_read_us
    assert 0.0 < r["p50_us"] <= r["p99_us"] <= r["max_us"] and r["n"] == 200
    lp = rep.loop
    assert abs(lp["deadlines"] - seconds * cfg.loops.attitude_hz) <= 1
    assert lp["ticks"] + lp["skipped_deadlines"] == lp["deadlines"]
    assert lp["read_failures"] == 0 and lp["write_failures"] == 0 and lp["data_ready_frac"] == 1.0
    # THEN the PCA9685 runs at the configured rate and every motor output ends at the disarmed pulse
    assert chip.prescale == 14  # 400 Hz at 25 MHz -> PRE_SCALE round(25e6 / (4096 * 400)) - 1 = 14
    out = chip.pulses_us(chip.next_period_start_s(time.monotonic()) + 1e-6)
    for m in cfg.vehicle.motors:
        assert out[m.channel] == pytest.approx(cfg.output.disarmed_pulse_us, abs=chip.period_s * 1e6 / 4096)
    assert "selftest:" in rep.format()


def test_missing_pca9685_fails_naming_its_address(cfg):
    bus, _, _ = make_bus(cfg, pca=False)
    rep = selftest(bus, cfg, RealClock(), 0.3)
    assert rep.verdict == FAIL
    assert any("PCA9685" in r and "0x40" in r and "121" in r for r in rep.reasons)  # EREMOTEIO = NACK
    assert rep.loop is None and rep.imu_read_us is not None  # the IMU was still measured


def test_missing_imu_fails_naming_its_address(cfg):
    bus, _, _ = make_bus(cfg, imu=False)
    rep = selftest(bus, cfg, RealClock(), 0.3)
    assert rep.verdict == FAIL and any("MPU-9250" in r and "0x68" in r for r in rep.reasons)


def test_wrong_who_am_i_fails(cfg):
    bus, mpu, _ = make_bus(cfg)
    mpu.set_who_am_i(0x12)
    rep = selftest(bus, cfg, RealClock(), 0.3)
    assert rep.verdict == FAIL and any("0x12" in r for r in rep.reasons)


def _report(read_us=400.0, write_us=400.0, p99=200.0, mx=900.0, overruns=0, ready=1.0, fails=0):
    loop = {"ticks": 1000, "overruns": overruns, "read_failures": fails, "write_failures": 0,
            "errors_by_errno": {"EREMOTEIO": fails} if fails else {}, "data_ready_frac": ready,
            "lateness_us": {"p50_us": 80.0, "p99_us": p99, "p999_us": mx, "max_us": mx},
            "work_us": {"p99_us": read_us + write_us}}
    return SelftestReport(rate_hz=200.0, seconds=5.0,
                          devices=[DeviceCheck("MPU-9250", 0x68, True, 0x71), DeviceCheck("PCA9685", 0x40, True, 0xA0)],
                          who_am_i=0x71, imu_read_us={"p50_us": read_us, "p99_us": read_us},
                          pwm_write_us={"p50_us": write_us, "p99_us": write_us}, loop=loop)


def test_judge_pass_on_400khz_numbers():
    # 15 B read 0.41 ms + 16 B write 0.41 ms at 400 kHz (30 + 9 N bits a read, 20 + 9 N a write) with a quiet loop: PASS
    assert judge(_report(read_us=450.0, write_us=450.0)) == (PASS, [])


def test_judge_slow_read_warns_about_100khz_and_the_pi3_core_clock():
    verdict, reasons = judge(_report(read_us=1700.0, write_us=400.0))  # 1.65 ms = 100 kHz wire time of the 165-bit read
    assert verdict == WARN
    assert any("100 kHz" in r and "core" in r and "i2c_arm_baudrate=400000" in r for r in reasons)


def test_judge_io_that_fills_the_period_fails():
    # 62.5 kHz (a Pi 3 asked for 100 kHz): read + write 5.26 ms of wire time > the 5 ms period
    verdict, reasons = judge(_report(read_us=2640.0, write_us=2620.0))
    assert verdict == FAIL and any("period" in r for r in reasons)


@pytest.mark.parametrize("kw, verdict, word", [
    ({"overruns": 50}, FAIL, "overran"), ({"overruns": 3}, WARN, "overran"),
    ({"p99": 2000.0}, WARN, "SCHED_FIFO"), ({"mx": 3000.0}, WARN, "worst"),
    ({"ready": 0.2}, WARN, "new IMU sample"), ({"fails": 100}, FAIL, "EREMOTEIO"), ({"fails": 1}, WARN, "failed"),
])
def test_judge_loop_rules(kw, verdict, word):
    v, reasons = judge(_report(**kw))
    assert v == verdict and any(word in r for r in reasons)


def test_cli_handler_json_and_exit_code(cfg, capsys):
    # GIVEN the handler with an injected bus without a PCA9685 WHEN run THEN exit 1 and a JSON report
    bus, _, _ = make_bus(cfg, pca=False)
    args = argparse.Namespace(config=[str(QUAD)], seconds=0.1, fifo_priority=0, json=True)
    assert cmd_selftest(args, cfg, bus=bus, clock=RealClock()) == EXIT_FAIL
    out = json.loads(capsys.readouterr().out)
    assert out["verdict"] == FAIL and out["realtime"] == "not attempted"
