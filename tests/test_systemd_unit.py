"""systemd/flightstack.service and its ExecStopPost, `python -m flightstack.tools.safe_stop`."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from drivers import pca9685_registers as P
from drivers.pca9685 import Pca9685
from flightstack.config import load_config
from flightstack.tools.install import render_unit
from flightstack.runtime.realtime import DEFAULT_FIFO_PRIORITY
from flightstack.tools.safe_stop import load_config_for_stop, safe_stop
from flightstack.runtime.sdnotify import SdNotifier
from sim.world.i2c import EmulatedBus
from sim.world.pca9685_sim import Pca9685Sim

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "flightstack.service"
QUAD = ROOT / "config" / "quad.yaml"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze not installed (Debian: apt-get install "
                                                            "systemd); .ci/run installs it")


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """section -> key -> every value given (unit files may repeat keys)."""
    out: dict[str, dict[str, list[str]]] = {}
    section = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            out.setdefault(section, {})
            continue
        key, _, value = line.partition("=")
        out[section].setdefault(key, []).append(value)
    return out


def verify(tmp_path: Path, text: str) -> subprocess.CompletedProcess:
    path = tmp_path / "flightstack.service"
    path.write_text(text)
    return subprocess.run([ANALYZE, "verify", str(path)], check=False, capture_output=True, text=True,
                          timeout=60)


def with_existing_binaries(text: str) -> str:
    """ExecStart/ExecStopPost pointing at /bin/true: verify fails when an executable is missing."""
    lines = []
    for line in text.splitlines():
        if line.startswith("ExecStart="):
            line = "ExecStart=/bin/true"
        elif line.startswith("ExecStopPost="):
            line = "ExecStopPost=/bin/true"
        lines.append(line)
    return "\n".join(lines) + "\n"


@needs_analyze
def test_systemd_analyze_verify_is_silent(tmp_path):
    # systemd-analyze verify exits 0 for unknown keys and bad values (it only warns), so ANY output on stderr is a
    # failure
    p = verify(tmp_path, with_existing_binaries(UNIT.read_text()))
    assert p.returncode == 0 and p.stderr == "", p.stderr


@needs_analyze
def test_the_unit_install_writes_verifies_too(tmp_path):
    # what `flightstack install` writes: absolute executables (here /bin/true and this interpreter)
    text = render_unit(UNIT.read_text(), "flightstack", "/bin/true", sys.executable)
    p = verify(tmp_path, text)
    assert p.returncode == 0 and p.stderr == "", p.stderr


@needs_analyze
def test_the_verify_check_would_catch_a_misplaced_key(tmp_path):
    # StartLimitIntervalSec= belongs in [Unit]: in [Service] systemd ignores it and only warns
    text = with_existing_binaries(UNIT.read_text()).replace("[Service]\n", "[Service]\nStartLimitIntervalSec=10\n")
    p = verify(tmp_path, text)
    assert p.returncode == 0 and "StartLimitIntervalSec" in p.stderr


def test_required_settings():
    u = parse_unit(UNIT.read_text())
    s = u["Service"]

    def one(key: str) -> str:
        assert len(s[key]) == 1, key
        return s[key][0]

    assert (one("Type"), one("NotifyAccess"), one("WatchdogSec"), one("Restart")) == ("notify", "main", "1s", "no")
    assert (one("KillSignal"), one("User"), one("DevicePolicy"), one("DeviceAllow")) == (
        "SIGINT", "flightstack", "closed", "/dev/i2c-1 rw")
    assert "i2c" in one("SupplementaryGroups").split()
    assert (one("ProtectSystem"), one("StateDirectory"), one("LogsDirectory")) == ("strict", "flightstack",
                                                                                  "flightstack")
    assert one("LimitMEMLOCK") == "infinity"
    assert int(one("LimitRTPRIO")) >= DEFAULT_FIFO_PRIORITY  # else SCHED_FIFO 80 is refused with EPERM (RLIMIT_RTPRIO)
    configs = "--config /etc/flightstack/quad.yaml --config /var/lib/flightstack/params.yaml"
    # the tuned overlay may not exist yet: `run` takes it as --optional-config; safe_stop skips missing files
    assert one("ExecStart") == ("/usr/bin/env flightstack run --config /etc/flightstack/quad.yaml "
                                "--optional-config /var/lib/flightstack/params.yaml --log /var/log/flightstack")
    # logging on: the flight logs go into the LogsDirectory the unit creates (writable under ProtectSystem=strict)
    assert one("LogsDirectory") == "flightstack"
    assert one("ExecStopPost").endswith(f"-m flightstack.tools.safe_stop {configs}")  # the same configuration
    assert "modprobe@i2c_dev.service" in u["Unit"]["After"][0] and "modprobe@i2c_dev.service" in u["Unit"]["Wants"][0]
    assert u["Install"]["WantedBy"] == ["multi-user.target"]


def test_none_of_the_options_that_break_i2c_or_realtime():
    # Hardening that breaks the daemon: these refuse SCHED_FIFO, hide /dev/i2c-1, make /sys read-only, drop sched_* syscalls,
    # or forbid the W+X memory ctypes may need
    s = parse_unit(UNIT.read_text())["Service"]
    for key in ("RestrictRealtime", "PrivateDevices", "ProtectKernelTunables", "MemoryDenyWriteExecute"):
        assert key not in s, key
    for value in s.get("SystemCallFilter", []):
        assert "~" not in value and "@resources" not in value.replace("@system-service", "")


def test_watchdog_interval_from_the_unit():
    # WatchdogSec=1s -> WATCHDOG_USEC=1000000 -> ping every 0.5 s: 100 ticks of the 200 Hz loop
    usec = int(parse_unit(UNIT.read_text())["Service"]["WatchdogSec"][0].removesuffix("s")) * 1_000_000
    n = SdNotifier("/run/systemd/notify", usec)
    assert n.watchdog_interval_s == 0.5


# ----------------------------------------------------------------------------------------------- safe_stop


@pytest.fixture(scope="module")
def cfg():
    return load_config([str(QUAD)])


class Chip:
    def __init__(self, cfg):
        self.t = 0.0
        self.bus = EmulatedBus()
        self.sim = Pca9685Sim(now_s=lambda: self.t)
        self.bus.attach(cfg.pwm.address, self.sim)
        self.channels = [m.channel for m in cfg.vehicle.motors]

    def sleep(self, s: float) -> None:
        self.t += s

    def outputs(self) -> list[float]:
        self.t = self.sim.next_period_start_s(self.t) + 1e-6  # past the latch at the next period boundary
        return list(self.sim.pulses_us(self.t))

    def flying(self, cfg, pulse_us: float) -> Pca9685:
        pwm = Pca9685(self.bus, cfg.pwm.address, sleep_s=self.sleep, channels=self.channels,
                      pwm_rate_hz=cfg.output.pwm_rate_hz, disarmed_pulse_us=cfg.output.disarmed_pulse_us)
        pwm.open()
        pwm.write_pulses([pulse_us] * len(self.channels))
        return pwm


def _assert_disarmed(chip: Chip, cfg) -> list[float]:
    out = chip.outputs()
    lsb = 1e6 / chip.sim.frequency_hz / 4096  # one count
    for c in chip.channels:
        assert out[c] == pytest.approx(cfg.output.disarmed_pulse_us, abs=lsb)
    return out


def test_safe_stop_after_a_crash_at_flight_thrust(cfg):
    # GIVEN the flight process died with the motors at 1700 µs and a servo on channel 8 at 1500 µs
    chip = Chip(cfg)
    chip.flying(cfg, 1700.0)
    chip.bus.write_i2c_block_data(cfg.pwm.address, P.led_on_l(8), [0, 0, 0x6E, 0x02])  # 622 counts ≈ 1528 µs
    servo = chip.outputs()[8]
    assert chip.outputs()[chip.channels[0]] == pytest.approx(1700.0, abs=1.0)
    # WHEN ExecStopPost runs
    res = safe_stop(chip.bus, cfg, sleep_s=chip.sleep)
    # THEN every motor output carries the disarmed pulse, in one block write, and other channels are untouched
    assert res.ok and res.method == "block"
    out = _assert_disarmed(chip, cfg)
    assert out[8] == servo


def test_safe_stop_reinitialises_a_chip_that_was_power_cycled(cfg):
    # GIVEN a brown-out: the PCA9685 is back at its power-on state (asleep, prescale 0x1E)
    chip = Chip(cfg)
    chip.flying(cfg, 1700.0)
    chip.sim.power_on()
    res = safe_stop(chip.bus, cfg, sleep_s=chip.sleep)
    assert res.ok and res.method == "reopen"
    assert chip.sim.prescale == 14  # 400 Hz at 25 MHz: the counts are right again
    _assert_disarmed(chip, cfg)


def test_safe_stop_retries_a_glitchy_bus(cfg):
    chip = Chip(cfg)
    chip.flying(cfg, 1700.0)
    chip.bus.inject_nack(cfg.pwm.address, 2)  # errno 121 twice
    assert safe_stop(chip.bus, cfg, sleep_s=chip.sleep).ok
    _assert_disarmed(chip, cfg)


def test_safe_stop_without_the_chip_reports_instead_of_raising(cfg):
    bus = EmulatedBus()
    res = safe_stop(bus, cfg, sleep_s=lambda s: None)
    assert not res.ok and res.method == "failed" and "0x40" in res.message


def test_safe_stop_config_tolerates_a_missing_overlay_and_a_broken_file(tmp_path):
    notes: list[str] = []
    missing = str(tmp_path / "params.yaml")
    cfg = load_config_for_stop([str(QUAD), missing], notes.append)
    assert cfg.output.disarmed_pulse_us == 1000.0 and any("does not exist" in n for n in notes)
    broken = tmp_path / "broken.yaml"
    broken.write_text("output: {disarmed_pulse_us: banana}\n")
    notes.clear()
    cfg = load_config_for_stop([str(QUAD), str(broken)], notes.append)
    assert cfg.output.disarmed_pulse_us == 1000.0 and any("packaged default" in n for n in notes)


@pytest.mark.skipif(Path("/dev/i2c-1").exists(), reason="this machine has an I2C bus: would write to it")
def test_module_runs_as_execstoppost_does_and_fails_loudly_without_a_bus():
    p = subprocess.run([sys.executable, "-m", "flightstack.tools.safe_stop", "--config", str(QUAD), "--config",
                        "/nonexistent/params.yaml"], check=False, capture_output=True, text=True, timeout=60)
    assert p.returncode == 1 and "safe_stop:" in p.stderr and "skipped" in p.stderr
