"""The configuration cannot make the vehicle dangerous: output pulses and the geofence are bounded.

Attack 5: PWM_MIN_US = 1899 then PWM_DISARM_US = 1899 passed check-config; with ESCs calibrated to 1100-1900 µs
the "disarmed" vehicle climbed. Attack 9: the geofence could be widened to ±1e300. Both are now refused in the YAML,
over MAVLink, and the disarmed pulse is capped in the PCA9685 driver and in safe_stop whatever they are handed.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import yaml

from drivers.pca9685 import DISARMED_PULSE_MAX_US, Pca9685
from flightstack import config as C
from flightstack.tools.cli import main
from flightstack.mavlink.params import ParamStore, Rejection, ValidatedSet
from flightstack.tools.safe_stop import FALLBACK_PULSE_US, safe_stop
from sim.world.i2c import EmulatedBus
from sim.world.pca9685_sim import Pca9685Sim

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"


@pytest.fixture(scope="module")
def cfg() -> C.Config:
    return C.load_config(QUAD)


def write(tmp_path: Path, name: str, doc: dict) -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc))
    return p


# ---------------------------------------------------------------------------------------- the disarmed pulse


def test_attack_5_in_yaml_is_refused_naming_both_keys(tmp_path, capsys):
    """GIVEN an overlay that raises pulse_min_us and then the disarmed pulse to 1899 µs (a throttle command for ESCs
    calibrated to 1100-1900 µs) WHEN check-config THEN exit 2: the disarmed pulse is above the hard limit, and
    pulse_min_us above its range; both lines name the overlay."""
    over = write(tmp_path, "attack.yaml", {"output": {"pulse_min_us": 1899.0, "disarmed_pulse_us": 1899.0}})
    assert main(["check-config", str(QUAD), str(over)]) == 2
    err = capsys.readouterr().err
    assert f"{over}: output.disarmed_pulse_us: expected < 1100" in err
    assert f"{over}: output.pulse_min_us: expected <= 1400" in err


def test_attack_5_over_mavlink_is_refused(cfg):
    """The same two PARAM_SETs, in either order, are refused and change nothing."""
    store = ParamStore(cfg)
    for name in ("PWM_MIN_US", "PWM_DISARM_US"):
        result = store.set(name, 1899.0)
        assert isinstance(result, Rejection), name
    assert store.cfg.output.disarmed_pulse_us == 1000.0 and store.cfg.output.pulse_min_us == 1100.0
    # the output pulses are read-only over MAVLink: even a value inside the limits is refused
    assert isinstance(store.set("PWM_DISARM_US", 950.0), Rejection)


@pytest.mark.parametrize("pulse_min, disarmed, ok", [
    (1400.0, 1099.0, True),   # the highest disarmed pulse: below the hard limit, below pulse_min
    (1400.0, 1100.0, False),  # at the hard limit: refused although pulse_min would allow it
    (1000.0, 1000.0, True),   # ArduPilot's usual: disarmed = the calibration's low end
    (1000.0, 1001.0, False),  # above pulse_min
    (1100.0, 500.0, True),
    (1100.0, 499.0, False),
])
def test_disarmed_pulse_edges(cfg, pulse_min, disarmed, ok):
    data = C.config_to_dict(cfg)
    data["output"].update(pulse_min_us=pulse_min, disarmed_pulse_us=disarmed)
    if ok:
        assert C.from_dict(data).output.disarmed_pulse_us == disarmed
    else:
        with pytest.raises(C.ConfigError, match="output.disarmed_pulse_us"):
            C.from_dict(data)


@pytest.mark.parametrize("key, value, fragment", [
    ("pulse_min_us", 899.0, ">= 900"), ("pulse_min_us", 1401.0, "<= 1400"),
    ("pulse_max_us", 1599.0, ">= 1600"), ("pulse_max_us", 2101.0, "<= 2100"),
])
def test_pulse_ranges(cfg, key, value, fragment):
    data = C.config_to_dict(cfg)
    data["output"][key] = value
    with pytest.raises(C.ConfigError, match=fragment):
        C.from_dict(data)


def test_pulse_span_minimum(cfg):
    data = C.config_to_dict(cfg)
    data["output"].update(pulse_min_us=1300.0, pulse_max_us=1699.0)
    with pytest.raises(C.ConfigError, match="at least 400 µs above"):
        C.from_dict(data)
    data["output"]["pulse_max_us"] = 1700.0
    assert C.from_dict(data).output.pulse_max_us == 1700.0


def test_schema_and_driver_share_the_hard_limit():
    """The schema's bound on disarmed_pulse_us is the driver's constant (one number, stated in both docstrings)."""
    md = {f.name: f.metadata for f in dataclasses.fields(C.OutputConfig)}["disarmed_pulse_us"]
    assert md["hi"] == DISARMED_PULSE_MAX_US == 1100.0 and md["hi_open"]
    assert str(int(DISARMED_PULSE_MAX_US)) in C.OutputConfig.__doc__


def _driver(**kw) -> Pca9685:
    return Pca9685(EmulatedBus(), 0x40, sleep_s=lambda s: None, channels=(0, 1, 2, 3), **kw)


@pytest.mark.parametrize("pulse", [DISARMED_PULSE_MAX_US, 1899.0, math.nan, math.inf, 0.0, -5.0])
def test_driver_refuses_a_disarmed_pulse_at_or_above_the_hard_limit(pulse):
    """GIVEN any caller (a constructor argument, not the loader) THEN the driver cannot be built with a disarmed
    pulse that could spin an ESC, or one that is not a pulse."""
    with pytest.raises(ValueError, match="disarmed_pulse_us"):
        _driver(disarmed_pulse_us=pulse)


def test_driver_default_and_highest_disarmed_pulse():
    assert _driver().disarmed_pulse_us == 1000.0 < DISARMED_PULSE_MAX_US  # the constructor default
    assert _driver(disarmed_pulse_us=1099.9).disarmed_pulse_us == 1099.9


def test_flight_stack_cannot_be_built_with_a_hand_made_unsafe_pulse(cfg):
    """A Config built by hand (dataclasses.replace, not the loader) with 1899 µs: the stack's driver refuses it
    before anything is written to the chip."""
    from flightstack.setpoints.missions import load_mission
    from sim.sitl import Sitl

    bad = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, disarmed_pulse_us=1899.0))
    with pytest.raises(ValueError, match="disarmed_pulse_us"):
        Sitl(bad, load_mission("hover"), mocap_port=0)


class _Chip:
    """An emulated PCA9685 on an emulated bus with its own time."""

    def __init__(self, cfg: C.Config):
        self.t = 0.0
        self.bus = EmulatedBus()
        self.sim = Pca9685Sim(now_s=lambda: self.t)
        self.bus.attach(cfg.pwm.address, self.sim)
        self.channels = [m.channel for m in cfg.vehicle.motors]

    def sleep(self, s: float) -> None:
        self.t += s

    def motor_outputs(self) -> list[float]:
        self.t = self.sim.next_period_start_s(self.t) + 1e-6
        out = self.sim.pulses_us(self.t)
        return [out[c] for c in self.channels]


def test_safe_stop_never_writes_a_pulse_above_the_hard_limit(cfg):
    """GIVEN motors at flight thrust and a Config built by hand with a 1899 µs disarmed pulse WHEN safe_stop runs
    (ExecStopPost) THEN it writes FALLBACK_PULSE_US, not 1899, and says so; with a loaded Config it writes that."""
    chip = _Chip(cfg)
    pwm = Pca9685(chip.bus, cfg.pwm.address, sleep_s=chip.sleep, channels=chip.channels)
    pwm.open()
    pwm.write_pulses([1700.0] * 4)
    assert chip.motor_outputs() == pytest.approx([1700.0] * 4, abs=1.0)
    bad = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, disarmed_pulse_us=1899.0))
    res = safe_stop(chip.bus, bad, sleep_s=chip.sleep)
    assert res.ok and res.pulse_us == FALLBACK_PULSE_US < DISARMED_PULSE_MAX_US
    assert "refused" in res.message
    assert chip.motor_outputs() == pytest.approx([FALLBACK_PULSE_US] * 4, abs=1.0)
    good = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, disarmed_pulse_us=950.0))
    res = safe_stop(chip.bus, good, sleep_s=chip.sleep)
    assert res.ok and res.pulse_us == 950.0 and "refused" not in res.message
    assert chip.motor_outputs() == pytest.approx([950.0] * 4, abs=1.0)


# -------------------------------------------------------------------------------------------------- geofence


def test_attack_9_geofence_1e300_is_refused_in_yaml_and_over_mavlink(tmp_path, cfg, capsys):
    over = write(tmp_path, "fence.yaml", {"safety": {"geofence_min_m": [-1e300, -1e300, -1e300],
                                                     "geofence_max_m": [1e300, 1e300, 1e300]}})
    assert main(["check-config", str(QUAD), str(over)]) == 2
    err = capsys.readouterr().err
    for key in ("geofence_min_m[0]", "geofence_min_m[2]", "geofence_max_m[1]", "geofence_max_m[2]"):
        assert f"{over}: safety.{key}" in err
    store = ParamStore(cfg)
    for name in ("SAF_GF_MAX_X", "SAF_GF_MAX_Z"):
        assert isinstance(store.set(name, 1e30), Rejection)
    assert store.cfg.safety.geofence_max_m == (4.0, 4.0, 3.0)


@pytest.mark.parametrize("lo, hi, ok", [
    ((-100.0, -100.0, -5.0), (100.0, 100.0, 50.0), True),    # the largest fence: a lab (or a field) box
    ((-100.1, -4.0, -1.0), (4.0, 4.0, 3.0), False),
    ((-4.0, -4.0, -5.1), (4.0, 4.0, 3.0), False),
    ((-4.0, -4.0, -1.0), (4.0, 4.0, 50.1), False),
    ((-0.5, -0.5, -0.1), (0.5, 0.5, 0.5), True),             # the smallest: just the take-off box
    ((-0.4, -0.5, -0.1), (0.5, 0.5, 0.5), False),            # leaves out part of the take-off box
    ((-0.5, -0.5, -0.05), (0.5, 0.5, 0.5), False),           # the vehicle on the ground would be outside
    ((-0.5, -0.5, -0.1), (0.5, 0.5, 0.45), False),
    ((2.0, -4.0, -1.0), (1.0, 4.0, 3.0), False),             # min above max
])
def test_geofence_is_a_lab_sized_box_around_the_take_off_point(cfg, lo, hi, ok):
    data = C.config_to_dict(cfg)
    data["safety"].update(geofence_min_m=list(lo), geofence_max_m=list(hi))
    if ok:
        assert C.from_dict(data).safety.geofence_max_m == hi
    else:
        with pytest.raises(C.ConfigError, match=r"safety\.geofence_(min|max)_m"):
            C.from_dict(data)
