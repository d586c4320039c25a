"""Configuration can never crash, hang or endanger the stack.

A table of bad configurations (files that are not YAML, YAML that is hostile, every kind of wrong value) walks
through `flightstack check-config` in-process; each must end in exit 2 within 2 s with a message that names the
file and the key (or the line), and never a traceback. A few go through `flightstack sitl` / `flightstack run` as
subprocesses. Then the loader's bounds one by one, and the start-up failures the configuration cannot catch.
"""

from __future__ import annotations

import contextlib
import copy
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from flightstack import config as C
from flightstack.tools.cli import main

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"
QUAD_TEXT = QUAD.read_text(encoding="utf-8")
QUAD_DATA = yaml.load(QUAD_TEXT, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
CASE_TIME_LIMIT_S = 2.0


@contextlib.contextmanager
def deadline(seconds: float):
    """Fail (instead of hanging the suite) if the block takes longer than `seconds` of wall time."""

    def expired(signum, frame):
        raise TimeoutError(f"took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


# ------------------------------------------------------------------------------------------------ case builders
# Each builder gets the case's folder and returns (check-config arguments, the file the message must name).

Builder = Callable[[Path], tuple[list[str], Path]]


def text(content: str | bytes, name: str = "bad.yaml") -> Builder:
    """A file with exactly this content (the whole configuration)."""

    def build(d: Path) -> tuple[list[str], Path]:
        p = d / name
        p.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
        return [str(p)], p

    return build


def sub(old: str, new: str, count: int = 1) -> Builder:
    """quad.yaml with one textual substitution (keeps YAML's own spelling of values: .nan, 1e999, 0x68)."""
    assert QUAD_TEXT.count(old) >= count, old
    return text(QUAD_TEXT.replace(old, new, count))


def setting(path: str, value) -> Builder:
    """quad.yaml with the key at `path` (dots; [i] for list items) set to `value`."""

    def build(d: Path) -> tuple[list[str], Path]:
        data = copy.deepcopy(QUAD_DATA)
        _set(data, path, value)
        p = d / "bad.yaml"
        p.write_text(yaml.dump(data, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), sort_keys=False))
        return [str(p)], p

    return build


def _set(data, path: str, value) -> None:
    keys: list = []
    for part in path.split("."):
        name, _, rest = part.partition("[")
        keys.append(name)
        if rest:
            keys.append(int(rest.rstrip("]")))
    node = data
    for k in keys[:-1]:
        node = node[k]
    if value is DELETE:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value


DELETE = object()


def overlay(doc: str, name: str = "tweak.yaml") -> Builder:
    """The good quad.yaml (copied beside) plus an overlay with this text: the message must name the overlay."""

    def build(d: Path) -> tuple[list[str], Path]:
        base = d / "quad.yaml"
        base.write_text(QUAD_TEXT)
        p = d / name
        p.write_text(doc)
        return [str(base), str(p)], p

    return build


def params_overlay(content: str | bytes) -> Builder:
    """The good quad.yaml with the parameter overlay a ground station would have saved next to it."""

    def build(d: Path) -> tuple[list[str], Path]:
        base = d / "quad.yaml"
        base.write_text(QUAD_TEXT)
        p = d / "params.yaml"  # mavlink.params_overlay: params.yaml, relative to the first file
        p.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
        return [str(base)], p

    return build


def special(make: Callable[[Path], Path], *, as_params: bool = False) -> Builder:
    """A path that is not a regular file (FIFO, directory, device, missing): as the config, or as the parameter
    overlay."""

    def build(d: Path) -> tuple[list[str], Path]:
        if as_params:
            base = d / "quad.yaml"
            base.write_text(QUAD_TEXT)
            target = d / "params.yaml"
            make(target)
            return [str(base)], target
        p = make(d / "bad.yaml")
        return [str(p)], p

    return build


def fifo(p: Path) -> Path:
    os.mkfifo(p)  # opening it for reading would block until a writer comes: must be refused before
    return p


def directory(p: Path) -> Path:
    p.mkdir()
    return p


def key_file(content: str | None, mode: int = 0o600, kind: str = "file") -> Builder:
    """quad.yaml with mavlink.signing_key_file naming a key file next to it (content None: missing)."""

    def build(d: Path) -> tuple[list[str], Path]:
        base = d / "quad.yaml"
        base.write_text(QUAD_TEXT.replace('signing_key_file: ""', "signing_key_file: vehicle.key"))
        key = d / "vehicle.key"
        if kind == "fifo":
            os.mkfifo(key, 0o600)
        elif content is not None:
            key.write_text(content)
            key.chmod(mode)
        return [str(base)], base

    return build


def motors(n: int) -> list[dict]:
    import math

    return [{"position_m": [round(0.275 * math.cos(2 * math.pi * i / n), 6),
                            round(0.275 * math.sin(2 * math.pi * i / n), 6)],
             "spin": "ccw" if i % 2 == 0 else "cw", "channel": i} for i in range(n)]


def deep(levels: int) -> str:
    return "vehicle:\n  name: " + "[" * levels + "]" * levels + "\n"


ALIAS_BOMB = "\n".join(
    ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    + ["vehicle: {name: *a8}"]) + "\n"

GARBAGE = random.Random(11).randbytes(4096)
KEY = "ab" * 32

# ------------------------------------------------------------------------------------------------- the table
# (id, builder, fragments that must appear in the message: the key, or "line" for what is wrong before any key)

CASES: list[tuple[str, Builder, tuple[str, ...]]] = [
    # --- not a configuration file at all
    ("empty file", text(""), ("<top>", "empty")),
    ("comments only", text("# nothing here\n"), ("<top>",)),
    ("top-level list", text("- vehicle\n- output\n"), ("<top>", "list")),
    ("top-level scalar", text("42\n"), ("<top>",)),
    ("UTF-16 with BOM", text(QUAD_TEXT.encode("utf-16")), ("UTF-16",)),
    ("UTF-16 without BOM", text(QUAD_TEXT.encode("utf-16-le")), ("line 1", "NUL")),
    ("UTF-32", text(QUAD_TEXT.encode("utf-32")), ("UTF-32",)),
    ("latin-1 text", text(QUAD_TEXT.replace("paper-quad", "quadricoptère").encode("latin-1", errors="replace")), ("line", "UTF-8")),
    ("binary garbage", text(GARBAGE), ("line",)),
    ("control character", text(QUAD_TEXT.replace("paper-quad", "paper\x07quad")), ("line", "U+0007")),
    ("syntax error", text("vehicle:\n  mass_kg: [1.2\n"), ("line",)),
    ("tab indentation", text("vehicle:\n\tmass_kg: 1.2\n"), ("line",)),
    ("two documents", text(QUAD_TEXT + "---\n" + QUAD_TEXT), ("line",)),
    ("undefined alias", text("vehicle: *nowhere\n"), ("line",)),
    ("python tag", text("vehicle: !!python/object/apply:os.system [true]\n"), ("line",)),
    ("unknown tag", text("vehicle: !secret 1\n"), ("line",)),
    ("!!int on words", sub("mass_kg: 1.2", "mass_kg: !!int heavy"), ("line",)),
    ("!!float on words", sub("mass_kg: 1.2", "mass_kg: !!float heavy"), ("line",)),
    ("bad timestamp", sub("name: paper-quad", "name: 2001-13-45"), ("line",)),
    ("!!bool maybe", sub("name: paper-quad", "name: !!bool maybe"), ("line",)),
    ("unhashable key", text("vehicle: {[1, 2]: 3}\n"), ("line",)),
    ("400-digit integer", sub("mass_kg: 1.2", "mass_kg: " + "9" * 400), ("line", "400 characters")),
    ("5000-deep nesting", text(deep(5000)), ("line", "nested deeper")),
    ("alias bomb", text(ALIAS_BOMB), ("line", "alias")),
    ("recursive alias", text("vehicle: &v {name: *v}\n"), ("line", "recursive")),
    ("duplicate key", sub("  mass_kg: 1.2", "  mass_kg: 1.2\n  mass_kg: 12.0"), ("duplicate key mass_kg", "lines")),
    ("duplicate top-level key", text(QUAD_TEXT + "\nvehicle: {}\n"), ("duplicate key vehicle",)),
    ("oversized file", text(QUAD_TEXT + "#" * (C.MAX_FILE_BYTES + 1)), ("bytes",)),
    ("a FIFO", special(fifo), ("FIFO",)),
    ("a directory", special(directory), ("directory",)),
    ("a character device", lambda d: (["/dev/null"], Path("/dev/null")), ("character device",)),
    ("a missing file", lambda d: ([str(d / "nope.yaml")], d / "nope.yaml"), ("cannot read",)),
    # --- unknown and missing keys at every level
    ("unknown top-level key", sub("vehicle:", "vehicel:"), ("vehicel", "unknown key")),
    ("integer key", text(QUAD_TEXT + "\n1: one\n"), ("1", "unknown key")),
    ("unknown vehicle key", sub("  mass_kg: 1.2", "  mas_kg: 1.2"), ("vehicle.mas_kg",)),
    ("unknown gain", sub("roll:  {kp1: 6.0,", "roll:  {kp3: 6.0,"), ("control.attitude.ftsmc.roll.kp3",)),
    ("unknown motor key", sub("spin: ccw, channel: 0}", "spin: ccw, chanel: 0}"), ("vehicle.motors[0]",)),
    ("unknown prearm key", sub("    max_gyro_rads: 0.1", "    max_gyro_rad: 0.1"), ("safety.prearm.max_gyro_rad",)),
    ("unknown gust key", setting("sim.disturbance.gusts", [{"start_s": 1, "duration_s": 1, "wind_mps": [1, 0, 0],
                                                           "strength": 3}]), ("sim.disturbance.gusts[0].strength",)),
    ("missing section", setting("loops", DELETE), ("loops", "required")),
    ("missing key", setting("output.pulse_max_us", DELETE), ("output.pulse_max_us", "required")),
    # --- wrong types
    ("string for a number", setting("vehicle.mass_kg", "heavy"), ("vehicle.mass_kg", "a number")),
    ("bool for a number", setting("vehicle.mass_kg", True), ("vehicle.mass_kg",)),
    ("list for a number", setting("vehicle.mass_kg", [1.2]), ("vehicle.mass_kg",)),
    ("mapping for a number", setting("vehicle.mass_kg", {"kg": 1.2}), ("vehicle.mass_kg",)),
    ("null for a number", sub("mass_kg: 1.2", "mass_kg: ~"), ("vehicle.mass_kg",)),
    ("quoted number", setting("loops.attitude_hz", "200"), ("loops.attitude_hz",)),
    ("float for an integer", setting("imu.dlpf_cfg", 2.0), ("imu.dlpf_cfg", "integer")),
    ("bool for an integer", setting("imu.calibration_samples", True), ("imu.calibration_samples",)),
    ("float for an enumerated integer", setting("imu.gyro_fs_dps", 2000.0), ("imu.gyro_fs_dps",)),
    ("integer outside an enumeration", setting("imu.accel_fs_g", 3), ("imu.accel_fs_g",)),
    ("unknown controller", setting("control.attitude.controller", "lqr"), ("control.attitude.controller",)),
    ("number for a choice", setting("control.position.controller", 1), ("control.position.controller",)),
    ("unknown axes", setting("mocap.axes", "enu"), ("mocap.axes",)),
    ("unknown spin", setting("vehicle.motors[2].spin", "left"), ("vehicle.motors[2].spin",)),
    ("number for a string", setting("vehicle.name", 12), ("vehicle.name", "string")),
    ("empty name", setting("vehicle.name", ""), ("vehicle.name",)),
    ("multi-line string", setting("vehicle.name", "paper\nquad"), ("vehicle.name", "control characters")),
    ("huge string", setting("vehicle.name", "q" * 5000), ("vehicle.name",)),
    ("empty params_overlay", setting("mavlink.params_overlay", ""), ("mavlink.params_overlay",)),
    ("integers for booleans", setting("sim.disturbance.random_force_axes", [1, 1, 0]),
     ("sim.disturbance.random_force_axes[0]",)),
    ("mapping for a list", setting("sim.disturbance.gusts", {"start_s": 1}), ("sim.disturbance.gusts", "a list")),
    ("incomplete item in a list", setting("sim.disturbance.gusts", [{"start_s": 1}]),
     ("sim.disturbance.gusts[0].duration_s",)),
    ("number inside a list of mappings", setting("sim.disturbance.gusts", [5]), ("sim.disturbance.gusts[0]",)),
    ("string inside a list of integers", setting("mavlink.gcs_system_ids", [255, "qgc"]),
     ("mavlink.gcs_system_ids[1]",)),
    ("scalar for a list", setting("mavlink.gcs_system_ids", 255), ("mavlink.gcs_system_ids",)),
    ("string for a list", setting("mocap.allowlist", "127.0.0.1"), ("mocap.allowlist",)),
    ("huge list", setting("mavlink.gcs_system_ids", [255] * 300), ("mavlink.gcs_system_ids", "at most")),
    # --- lists of the wrong length
    ("inertia of 2", setting("vehicle.inertia_kgm2", [0.05, 0.05]), ("vehicle.inertia_kgm2", "3 items")),
    ("drag of 7", setting("vehicle.drag_per_s", [0.25] * 7), ("vehicle.drag_per_s", "6 items")),
    ("motor position of 1", setting("vehicle.motors[0].position_m", [0.275]), ("vehicle.motors[0].position_m",)),
    ("geofence of 4", setting("safety.geofence_max_m", [4, 4, 3, 1]), ("safety.geofence_max_m",)),
    ("no motors", setting("vehicle.motors", []), ("vehicle.motors",)),
    ("3 motors", setting("vehicle.motors", motors(3)), ("vehicle.motors",)),
    ("9 motors", setting("vehicle.motors", motors(9)), ("vehicle.motors", "4 to 8")),
    # --- NaN and infinities in every form YAML allows
    (".nan", sub("kp: 1.0  ", "kp: .nan  "), ("estimator.kp", "finite")),
    (".NaN", sub("geofence_min_m: [-4.0,", "geofence_min_m: [.NaN,"), ("safety.geofence_min_m[0]", "finite")),
    (".inf", sub("mass_kg: 1.2", "mass_kg: .inf"), ("vehicle.mass_kg", "finite")),
    ("-.inf", sub("com_roll_z: 12.28", "com_roll_z: -.inf"), ("sim.plant.com_roll_z", "finite")),
    (".Inf in a list", sub("inertia_kgm2: [0.054241,", "inertia_kgm2: [.Inf,"), ("vehicle.inertia_kgm2[0]",)),
    ("1e999", sub("roll:  {kp1: 6.0,", "roll:  {kp1: 1e999,"), ("control.attitude.ftsmc.roll.kp1", "finite")),
    ("-1e999", sub("home_alt_m: 488.0", "home_alt_m: -1e999"), ("mavlink.home_alt_m", "finite")),
    ("nan inside a gust", sub("gusts: []", "gusts: [{start_s: 1, duration_s: 1, wind_mps: [.nan, 0, 0]}]"),
     ("sim.disturbance.gusts[0].wind_mps[0]",)),
    # --- physical ranges (the attacks first)
    ("mass 1e-300", setting("vehicle.mass_kg", 1e-300), ("vehicle.mass_kg", ">= 0.05")),
    ("mass 21 kg", setting("vehicle.mass_kg", 21.0), ("vehicle.mass_kg", "<= 20")),
    ("inertia 1e-300", setting("vehicle.inertia_kgm2", [1e-300, 0.054241, 0.108481]), ("vehicle.inertia_kgm2[0]",)),
    ("inertia breaks the triangle", setting("vehicle.inertia_kgm2", [0.05, 0.05, 0.5]),
     ("vehicle.inertia_kgm2[2]", "sum of the other two")),
    ("yaw moment 1e300", setting("vehicle.yaw_moment_m", 1e300), ("vehicle.yaw_moment_m", "<= 1")),
    ("thrust 1e300", setting("vehicle.thrust_max_n", 1e300), ("vehicle.thrust_max_n", "<= 500")),
    ("thrust below the weight", setting("vehicle.thrust_max_n", 2.0), ("vehicle.thrust_max_n", "weight")),
    ("negative drag", setting("vehicle.drag_per_s", [-0.1, 0.25, 0.25, 0, 0, 0]), ("vehicle.drag_per_s[0]",)),
    ("motor arm 3 m", setting("vehicle.motors[0].position_m", [3.0, 0.0]), ("vehicle.motors[0].position_m[0]",)),
    ("motor at the centre", setting("vehicle.motors[0].position_m", [0.001, 0.0]),
     ("vehicle.motors[0].position_m", "from the centre")),
    ("estimator kp 1e308", setting("estimator.kp", 1e308), ("estimator.kp", "<= 10")),
    ("estimator kp 0", setting("estimator.kp", 0.0), ("estimator.kp", ">= 0.01")),
    ("estimator ki 1e300", setting("estimator.ki", 1e300), ("estimator.ki",)),
    ("gain above 1000", setting("control.position.ftsmc.x.kp2", 5000.0), ("control.position.ftsmc.x.kp2", "<= 1000")),
    ("vanishing band", setting("control.position.ftsmc.x.band", 1e-300), ("control.position.ftsmc.x.band",)),
    ("ASMC phi 1e-9", setting("control.attitude.asmc.roll.phi", 1e-9), ("control.attitude.asmc.roll.phi",)),
    ("exponent above 1", setting("control.attitude.ftsmc.roll.beta", 1.5), ("control.attitude.ftsmc.roll.beta", "<= 1")),
    ("cutoff above Nyquist", setting("control.attitude.derivative_cutoff_hz", 150.0),
     ("control.attitude.derivative_cutoff_hz", "half")),
    ("u1_max beyond the motors", setting("control.position.u1_max_mps2", 19.0), ("control.position.u1_max_mps2",)),
    ("disarmed = pulse_min = 1899", text(QUAD_TEXT.replace("pulse_min_us: 1100.0", "pulse_min_us: 1899.0")
                                         .replace("disarmed_pulse_us: 1000.0", "disarmed_pulse_us: 1899.0")),
     ("output.disarmed_pulse_us", "< 1100", "output.pulse_min_us")),
    ("disarmed at the hard limit", sub("disarmed_pulse_us: 1000.0", "disarmed_pulse_us: 1100.0"),
     ("output.disarmed_pulse_us", "< 1100")),
    ("disarmed 0", sub("disarmed_pulse_us: 1000.0", "disarmed_pulse_us: 0"), ("output.disarmed_pulse_us",)),
    ("disarmed above pulse_min", text(QUAD_TEXT.replace("pulse_min_us: 1100.0", "pulse_min_us: 1000.0")
                                      .replace("disarmed_pulse_us: 1000.0", "disarmed_pulse_us: 1050.0")),
     ("output.disarmed_pulse_us", "pulse_min_us")),
    ("pulse_max 1500", sub("pulse_max_us: 1900.0", "pulse_max_us: 1500.0"), ("output.pulse_max_us", ">= 1600")),
    ("pulse span 300", text(QUAD_TEXT.replace("pulse_min_us: 1100.0", "pulse_min_us: 1350.0")
                            .replace("pulse_max_us: 1900.0", "pulse_max_us: 1650.0")),
     ("output.pulse_max_us", "400")),
    ("PWM rate 40 Hz", sub("pwm_rate_hz: 400.0", "pwm_rate_hz: 40.0"), ("output.pwm_rate_hz", ">= 50")),
    ("geofence ±1e300", text(QUAD_TEXT.replace("[-4.0, -4.0, -1.0]", "[-1e300, -1e300, -1e300]")
                             .replace("[4.0, 4.0, 3.0]", "[1e300, 1e300, 1e300]")),
     ("safety.geofence_min_m[0]", ">= -100")),
    ("geofence 100 m high", sub("geofence_max_m: [4.0, 4.0, 3.0]", "geofence_max_m: [4.0, 4.0, 100.0]"),
     ("safety.geofence_max_m[2]", "<= 50")),
    ("geofence inside out", sub("geofence_max_m: [4.0, 4.0, 3.0]", "geofence_max_m: [-5.0, 4.0, 3.0]"),
     ("safety.geofence_min_m[0]", "below")),
    ("geofence beside the take-off point", sub("geofence_min_m: [-4.0,", "geofence_min_m: [1.0,"),
     ("safety.geofence_min_m[0]", "take-off")),
    ("geofence floor above the ground", sub("-4.0, -4.0, -1.0]", "-4.0, -4.0, 0.0]"),
     ("safety.geofence_min_m[2]", "take-off")),
    ("attitude rate 333 Hz", sub("attitude_hz: 200.0", "attitude_hz: 333.0"), ("loops.attitude_hz", "MPU-9250")),
    ("attitude rate 40 Hz", sub("attitude_hz: 200.0", "attitude_hz: 40.0"), ("loops.attitude_hz",)),
    ("position faster than attitude", sub("position_hz: 120.0", "position_hz: 250.0"), ("loops.position_hz",)),
    ("DLPF 0", sub("dlpf_cfg: 2", "dlpf_cfg: 0"), ("imu.dlpf_cfg", ">= 1")),
    ("IMU address 0x40", sub("address: 0x68", "address: 0x40"), ("imu.address",)),
    ("PCA9685 on the IMU's address", sub("address: 0x40", "address: 0x68"), ("pwm.address", "IMU")),
    ("chips on two buses", sub("pwm:                               # PCA9685 (0x40 with A5..A0 low); internal oscillator 25 MHz nominal\n  bus: 1",
                               "pwm:\n  bus: 2"), ("pwm.bus",)),
    ("mocap port 70000", setting("mocap.port", 70000), ("mocap.port", "<= 65535")),
    ("mocap timeout 1e300", setting("mocap.timeout_s", 1e300), ("mocap.timeout_s", "<= 1")),
    ("bind address not an IP", setting("mocap.bind_address", "not-an-ip"), ("mocap.bind_address", "IPv4")),
    ("bind address 999.1.1.1", setting("mocap.bind_address", "999.1.1.1"), ("mocap.bind_address",)),
    ("bind address a host name", setting("mocap.bind_address", "localhost"), ("mocap.bind_address",)),
    ("empty allowlist", setting("mocap.allowlist", []), ("mocap.allowlist", "at least one")),
    ("allowlist host name", setting("mocap.allowlist", ["mocap.lab"]), ("mocap.allowlist[0]",)),
    ("link garbage", setting("mavlink.links", ["garbage"]), ("mavlink.links[0]",)),
    ("link without a port", setting("mavlink.links", ["udpout:127.0.0.1"]), ("mavlink.links[0]",)),
    ("link with a host name", setting("mavlink.links", ["udpout:localhost:14550"]), ("mavlink.links[0]", "IPv4")),
    ("link port 99999", setting("mavlink.links", ["udpout:127.0.0.1:99999"]), ("mavlink.links[0]", "port")),
    ("link port 0 to send to", setting("mavlink.links", ["udpout:127.0.0.1:0"]), ("mavlink.links[0]", "port")),
    ("link tcp client", setting("mavlink.links", ["tcp:127.0.0.1:5760"]), ("mavlink.links[0]", "tcpin")),
    ("link serial device", setting("mavlink.links", ["/dev/ttyUSB0"]), ("mavlink.links[0]", "serial")),
    ("link URL slashes", setting("mavlink.links", ["udpin://0.0.0.0:14550"]), ("mavlink.links[0]",)),
    ("link to 0.0.0.0", setting("mavlink.links", ["udpout:0.0.0.0:14550"]), ("mavlink.links[0]", "destination")),
    ("link empty string", setting("mavlink.links", [""]), ("mavlink.links[0]",)),
    ("link number", setting("mavlink.links", [14550]), ("mavlink.links[0]", "string")),
    ("link twice", setting("mavlink.links", ["udpout:127.0.0.1:14550"] * 2), ("mavlink.links[1]", "once")),
    ("link on the mocap port", setting("mavlink.links", ["udpin:0.0.0.0:14580"]), ("mavlink.links[0]", "mocap")),
    ("17 links", setting("mavlink.links", [f"udpout:127.0.0.1:{14550 + i}" for i in range(17)]),
     ("mavlink.links", "at most 16")),
    ("signing key missing", key_file(None), ("mavlink.signing_key_file", "No such file")),
    ("signing key 0644", key_file(KEY, 0o644), ("mavlink.signing_key_file", "chmod 600")),
    ("signing key not hex", key_file("z" * 64), ("mavlink.signing_key_file", "hexadecimal")),
    ("signing key a FIFO", key_file(None, kind="fifo"), ("mavlink.signing_key_file", "regular")),
    ("sim step 1e-9", setting("sim.step_s", 1e-9), ("sim.step_s",)),
    ("random force every 1e-9 s", setting("sim.disturbance.random_force_period_s", 1e-9),
     ("sim.disturbance.random_force_period_s",)),
    ("a billion calibration samples", setting("imu.calibration_samples", 10**9), ("imu.calibration_samples",)),
    ("link hold 1e300", setting("safety.link_hold_s", 1e300), ("safety.link_hold_s",)),
    ("IMU failures 100000", setting("safety.imu_max_consecutive_failures", 100000),
     ("safety.imu_max_consecutive_failures",)),
    ("negative seed", setting("sim.seed", -1), ("sim.seed",)),
    ("gyro bias 1 rad/s", setting("sim.imu.gyro_bias_rads", [1.0, 0.0, 0.0]), ("sim.imu.gyro_bias_rads[0]",)),
    # --- overlays: the message names the file that set the value
    ("bad value in an overlay", overlay("control:\n  attitude:\n    ftsmc:\n      pitch: {kd: x}\n"),
     ("control.attitude.ftsmc.pitch.kd",)),
    ("overlay breaks a cross-key rule", overlay("output: {disarmed_pulse_us: 1050.0, pulse_min_us: 1000.0}\n"),
     ("output.disarmed_pulse_us",)),
    ("overlay of garbage", overlay(GARBAGE.decode("latin-1")), ("line",)),
    ("overlay top-level list", overlay("- 1\n"), ("<top>",)),
    ("parameter overlay of binary garbage", params_overlay(GARBAGE), ("line",)),
    ("parameter overlay with a bad value", params_overlay("estimator: {kp: 1.0e+308}\n"), ("estimator.kp",)),
    ("parameter overlay a directory", special(directory, as_params=True), ("directory", "mavlink.params_overlay")),
    ("parameter overlay a FIFO", special(fifo, as_params=True), ("FIFO",)),
]


def test_the_table_is_large_and_every_id_unique():
    ids = [c[0] for c in CASES]
    assert len(ids) >= 94 and len(set(ids)) == len(ids)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name, build, fragments", CASES, ids=[c[0] for c in CASES])
def test_bad_configuration_is_one_clear_error_and_exit_2(tmp_path, capsys, name, build, fragments):
    """GIVEN a bad configuration WHEN `flightstack check-config` reads it THEN exit 2 within 2 s, the message names
    the file and the key (or the line), and no traceback."""
    files, named = build(tmp_path)
    t0 = time.monotonic()
    with deadline(10.0):
        rc = main(["check-config", *files])
    elapsed = time.monotonic() - t0
    out, err = capsys.readouterr()
    assert rc == 2, out + err
    assert "Traceback" not in err
    assert elapsed < CASE_TIME_LIMIT_S, f"{elapsed:.2f} s"
    lines = [line.strip() for line in err.splitlines()[1:]]
    assert lines and err.splitlines()[0].startswith("configuration error")
    # one line names both the file and the key (or the line) of the problem
    assert any(str(named) in line and fragments[0] in line for line in lines), err
    for fragment in fragments[1:]:
        assert fragment in err, err


# --------------------------------------------------------------------------------- through `sitl` and `run`

SUBPROCESS_CASES = [
    ("sitl", "alias bomb", text(ALIAS_BOMB), "alias"),
    ("sitl", "a FIFO", special(fifo), "FIFO"),
    ("sitl", "disarmed = pulse_min = 1899", text(QUAD_TEXT.replace("pulse_min_us: 1100.0", "pulse_min_us: 1899.0")
                                                 .replace("disarmed_pulse_us: 1000.0", "disarmed_pulse_us: 1899.0")),
     "output.disarmed_pulse_us"),
    ("sitl", "signing key 0644", key_file(KEY, 0o644), "mavlink.signing_key_file"),
    ("run", "bind address not an IP", setting("mocap.bind_address", "not-an-ip"), "mocap.bind_address"),
    ("run", "UTF-16", text(QUAD_TEXT.encode("utf-16")), "UTF-16"),
]


@pytest.mark.parametrize("command, name, build, fragment", SUBPROCESS_CASES, ids=[f"{c[0]}: {c[1]}" for c in
                                                                                  SUBPROCESS_CASES])
def test_sitl_and_run_refuse_a_bad_configuration_with_exit_2(tmp_path, command, name, build, fragment):
    files, named = build(tmp_path)
    argv = [sys.executable, "-m", "flightstack", command]
    for f in files:
        argv += ["--config", f]
    if command == "sitl":
        argv += ["--lockstep", "--duration", "1", "--mocap-port", "0", "--quiet"]
    t0 = time.monotonic()
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    # interpreter start-up and imports take ~1 s here; anything near the timeout would be a hang
    assert time.monotonic() - t0 < 10.0
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert any(str(named) in line and fragment in line for line in proc.stderr.splitlines()), proc.stderr


# ------------------------------------------------------------------------------------------- loader bounds


def test_anchors_and_merge_keys_in_moderation_are_fine(tmp_path):
    """GIVEN gains written once and reused with an alias and a merge key THEN the file loads as if spelled out."""
    doc = QUAD_TEXT.replace("roll:  {kp1: 6.0, alpha: 1.0, kp2: 10.0, ki: 0.5, kd: 0.2, beta: 0.9, band: 0.0}",
                            "roll:  &att {kp1: 6.0, alpha: 1.0, kp2: 10.0, ki: 0.5, kd: 0.2, beta: 0.9, band: 0.0}")
    doc = doc.replace("pitch: {kp1: 6.0, alpha: 1.0, kp2: 10.0, ki: 0.5, kd: 0.2, beta: 0.9, band: 0.0}",
                      "pitch: *att")
    doc = doc.replace("yaw:   {kp1: 6.0, alpha: 1.0, kp2: 10.0, ki: 0.5, kd: 0.2, beta: 0.9, band: 0.0}",
                      "yaw:   {<<: *att, kp2: 8.0}")  # a merge key, overridden beside it: not a duplicate
    p = tmp_path / "anchors.yaml"
    p.write_text(doc)
    cfg = C.load_config(p)
    assert cfg.control.attitude.ftsmc.pitch == cfg.control.attitude.ftsmc.roll
    assert cfg.control.attitude.ftsmc.yaw.kp2 == 8.0 and cfg.control.attitude.ftsmc.yaw.kp1 == 6.0


def test_alias_bomb_is_refused_at_the_first_alias_past_the_cap():
    """GIVEN 10^9 expanded nodes in 600 bytes THEN refused in well under a second (it took 4.5 s before)."""
    t0 = time.monotonic()
    with pytest.raises(C.ConfigError, match="alias bomb"):
        C.parse_yaml(ALIAS_BOMB, "bomb.yaml")
    assert time.monotonic() - t0 < 0.5


def test_node_cap_counts_what_aliases_expand_to():
    """A list of 30 aliases to a 1000-node list is 30 000 nodes, over MAX_NODES although the text is short."""
    base = "a: &a [" + ", ".join(["1"] * 999) + "]\n"
    assert C.parse_yaml(base + "b: [" + ", ".join(["*a"] * 5) + "]\n", "ok.yaml")["b"][4][998] == 1
    with pytest.raises(C.ConfigError, match=f"more than {C.MAX_NODES} nodes"):
        C.parse_yaml(base + "b: [" + ", ".join(["*a"] * 30) + "]\n", "big.yaml")


def test_depth_cap_edge():
    ok = "a: " + "[" * (C.MAX_DEPTH - 1) + "]" * (C.MAX_DEPTH - 1) + "\n"
    C.parse_yaml(ok, "ok.yaml")
    with pytest.raises(C.ConfigError, match="nested deeper"):
        C.parse_yaml("a: " + "[" * C.MAX_DEPTH + "]" * C.MAX_DEPTH + "\n", "deep.yaml")


def test_integer_length_cap_edge():
    assert C.parse_yaml("a: " + "9" * C.MAX_INT_CHARS + "\n", "ok.yaml")["a"] == int("9" * C.MAX_INT_CHARS)
    with pytest.raises(C.ConfigError, match=f"integer of {C.MAX_INT_CHARS + 1} characters"):
        C.parse_yaml("a: " + "9" * (C.MAX_INT_CHARS + 1) + "\n", "long.yaml")


def test_duplicate_keys_name_both_lines():
    with pytest.raises(C.ConfigError) as ei:
        C.parse_yaml("a: 1\nb:\n  c: 2\n  d: 3\n  c: 4\n", "dup.yaml")
    (line,) = ei.value.problems
    assert line.startswith("dup.yaml: line 5") and "duplicate key c (lines 3 and 5)" in line


def test_a_fifo_is_refused_without_being_opened(tmp_path):
    """GIVEN a FIFO nobody writes to WHEN read as configuration THEN refused at once (opening it would block)."""
    p = tmp_path / "pipe.yaml"
    os.mkfifo(p)
    with deadline(5.0), pytest.raises(C.ConfigError, match="FIFO"):
        C.read_yaml(p)


def test_utf8_byte_order_mark_is_accepted(tmp_path):
    p = tmp_path / "bom.yaml"
    p.write_bytes(b"\xef\xbb\xbf" + QUAD_TEXT.encode("utf-8"))
    assert C.load_config(p).vehicle.name == "paper-quad"


def test_problem_lines_are_single_lines(tmp_path):
    """A key with a newline or control characters in it is shown by its repr: each problem stays one line."""
    p = tmp_path / "keys.yaml"
    p.write_text(QUAD_TEXT + '\n"bad\\nkey\\u0007": 1\n')
    with pytest.raises(C.ConfigError) as ei:
        C.load_config(p)
    assert any("'bad\\nkey\\x07'" in line for line in ei.value.problems)
    assert all("\n" not in line for line in ei.value.problems)


def test_a_signing_key_fifo_does_not_block_load_key(tmp_path):
    from flightstack.mavlink.signing import KeyFileError, load_key

    p = tmp_path / "k.key"
    os.mkfifo(p, 0o600)
    with deadline(5.0), pytest.raises(KeyFileError, match="regular"):
        load_key(p)


# ------------------------------------------------------------------------------- one layering for everyone


def _vehicle_dir(tmp_path: Path) -> Path:
    base = tmp_path / "quad.yaml"
    base.write_text(QUAD_TEXT)
    return base


def test_check_config_reads_the_parameter_overlay_and_says_so(tmp_path, capsys):
    """GIVEN a ground station saved params.yaml next to the config WHEN check-config THEN it is loaded (as the
    runtime would), named, and its value is the one that counts."""
    base = _vehicle_dir(tmp_path)
    assert main(["check-config", str(base)]) == 0
    assert "none yet at" in capsys.readouterr().out
    (tmp_path / "params.yaml").write_text("control:\n  attitude:\n    ftsmc:\n      roll: {kp2: 12.0}\n")
    assert main(["check-config", str(base)]) == 0
    out = capsys.readouterr().out
    assert f"{tmp_path / 'params.yaml'} (loaded)" in out and str(tmp_path / "params.yaml") in out.splitlines()[0]
    cfg = C.load_layered([base])
    assert cfg.control.attitude.ftsmc.roll.kp2 == 12.0 and cfg.sources[-1] == str(tmp_path / "params.yaml")


def test_every_command_layers_the_same_way(tmp_path):
    """The command line loads the configuration of every subcommand with load_layered (config_from_args) and hands
    it down; the overlay path is the one the parameter store writes."""
    import argparse

    from flightstack.tools.cli_common import config_from_args
    from flightstack.mavlink.params import load_config_with_overlay, overlay_path_for

    base = _vehicle_dir(tmp_path)
    opt = tmp_path / "tuned.yaml"
    opt.write_text("estimator: {kp: 0.5}\n")
    (tmp_path / "params.yaml").write_text("estimator: {ki: 0.07}\n")
    args = argparse.Namespace(config=[str(base)], optional_config=[str(opt), str(tmp_path / "absent.yaml")])
    cfg = config_from_args(args)
    assert (cfg.estimator.kp, cfg.estimator.ki) == (0.5, 0.07)
    assert cfg.sources == (str(base), str(opt), str(tmp_path / "params.yaml"))
    assert load_config_with_overlay([base]).estimator.ki == 0.07
    assert overlay_path_for(cfg) == C.params_overlay_path(cfg)


def _subcommands(parser):
    """(name, subparser) of every subcommand of the `flightstack` parser, nested ones (gains reach-time) too."""
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield name, sub
                yield from ((f"{name} {n}", s) for n, s in _subcommands(sub))


def test_every_subcommand_with_a_config_option_is_handed_the_layered_config(tmp_path, monkeypatch):
    """GIVEN every subcommand that has --config WHEN run through the command line with a base, an optional
    overlay and a saved parameter overlay THEN its function receives the one Config load_layered builds (it never
    loads the configuration itself), and it has --optional-config too."""
    import argparse

    from flightstack.tools.cli import build_parser
    from flightstack.tools.cli_common import run_command

    base = _vehicle_dir(tmp_path)
    opt = tmp_path / "tuned.yaml"
    opt.write_text("estimator: {kp: 0.5}\n")
    (tmp_path / "params.yaml").write_text("estimator: {ki: 0.07}\n")
    expected = C.load_layered([base], optional=[str(opt)])
    with_config = []
    for name, sub in _subcommands(build_parser()):
        dests = {o: a.dest for a in sub._actions for o in a.option_strings}
        if "--config" not in dests or name in ("plot", "replay"):  # their base is the configuration stored in the log
            continue
        with_config.append(name)
        assert (dests["--config"], dests.get("--optional-config")) == ("config", "optional_config"), name
        assert sub.get_default("with_config") is True, name
        seen = []
        args = argparse.Namespace(config=[str(base)], optional_config=[str(opt)], with_config=True,
                                  func=lambda a, cfg: seen.append(cfg) or 0)
        assert run_command(args) == 0 and seen == [expected], name
        assert seen[0].sources == expected.sources, name
    assert {"sitl", "run", "bench", "gains reach-time", "experiment", "tune", "selftest",
            "esc-calibrate"} <= set(with_config)


def test_an_overlay_given_twice_is_loaded_once(tmp_path):
    base = _vehicle_dir(tmp_path)
    params = tmp_path / "params.yaml"
    params.write_text("estimator: {ki: 0.07}\n")
    cfg = C.load_layered([base, params], optional=[params])
    assert cfg.sources == (str(base), str(params))


def test_the_parameter_overlay_problem_names_the_overlay_file(tmp_path, capsys):
    base = _vehicle_dir(tmp_path)
    (tmp_path / "params.yaml").write_text("output: {disarmed_pulse_us: 1899.0}\n")
    assert main(["check-config", str(base)]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'params.yaml'}: output.disarmed_pulse_us" in err


# -------------------------------------------------------------------- start-up failures the files cannot show


def _free_udp_port() -> tuple[socket.socket, int]:
    """A bound UDP socket (without SO_REUSEADDR): its port is in use until it is closed."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s, s.getsockname()[1]


@pytest.fixture
def sitl_instances(monkeypatch):
    """sim.sitl.Sitl replaced by a subclass that keeps the instances the command builds (the test reads the
    emulated PWM afterwards)."""
    import sim.sitl as S

    made = []

    class Recording(S.Sitl):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            made.append(self)

    monkeypatch.setattr(S, "Sitl", Recording)
    return made


def _disarmed_outputs(sitl) -> list[float]:
    world = sitl.world
    pulses = world.pca.pulses_us(world.t_ns * 1e-9 + 0.01)  # what the chip outputs from the next period on
    return [round(pulses[c], 1) for c in world.channels]


def test_sitl_bind_address_not_on_this_host_is_exit_2_with_outputs_disarmed(tmp_path, capsys, sitl_instances):
    """GIVEN mocap.bind_address 192.0.2.1 (TEST-NET: an IP address, but not this host's) WHEN sitl starts THEN one
    line naming mocap.bind_address, exit 2, and the PWM (opened before the socket) at the disarmed pulse."""
    base = tmp_path / "quad.yaml"
    base.write_text(QUAD_TEXT.replace("bind_address: 127.0.0.1", "bind_address: 192.0.2.1"))
    with deadline(20.0):
        rc = main(["sitl", "--config", str(base), "--lockstep", "--duration", "2", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "mocap.bind_address" in err and "192.0.2.1" in err
    (sitl,) = sitl_instances
    assert sitl.stack.hw.pwm.is_open  # it was opened first ...
    assert _disarmed_outputs(sitl) == pytest.approx([1000.0] * 4, abs=1.0)  # ... and left disarmed


def test_sitl_mocap_port_in_use_is_exit_1(tmp_path, capsys, sitl_instances):
    blocker, port = _free_udp_port()
    try:
        with deadline(20.0):
            rc = main(["sitl", "--config", str(QUAD), "--lockstep", "--duration", "2", "--quiet",
                       "--mocap-port", str(port)])
    finally:
        blocker.close()
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "Traceback" not in err and "mocap.port" in err and "in use" in err
    assert _disarmed_outputs(sitl_instances[0]) == pytest.approx([1000.0] * 4, abs=1.0)


def test_mavlink_link_port_in_use_is_exit_1(tmp_path, capsys):
    blocker, port = _free_udp_port()
    try:
        with deadline(20.0):
            rc = main(["sitl", "--config", str(QUAD), "--lockstep", "--duration", "1", "--quiet",
                       "--mocap-port", "0", "--mavlink", f"udpin:127.0.0.1:{port}"])
    finally:
        blocker.close()
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err, err
    assert f"udpin:127.0.0.1:{port}" in err and "in use" in err


@pytest.mark.parametrize("option, value, fragment", [
    ("--mavlink", "tcp:127.0.0.1:5760", "--mavlink"),
    ("--mavlink", "udpout:localhost:14550", "IPv4"),
    ("--mocap-port", "70000", "--mocap-port"),
    ("--seed", "-1", "--seed"),
    ("--duration", "nan", "--duration"),
])
def test_sitl_command_line_values_are_checked_too(capsys, option, value, fragment):
    rc = main(["sitl", "--config", str(QUAD), "--lockstep", "--duration", "1", "--quiet", "--mocap-port", "0",
               option, value])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and fragment in err, err


def test_sitl_world_too_violent_to_calibrate_is_exit_2(tmp_path, capsys, sitl_instances):
    """GIVEN simulated gyro noise no still vehicle has THEN the IMU calibration refuses, the command says which
    keys make the simulated vehicle move, exit 2, outputs disarmed."""
    base = tmp_path / "quad.yaml"
    base.write_text(QUAD_TEXT.replace("gyro_noise_rads: 0.005", "gyro_noise_rads: 0.5"))
    with deadline(20.0):
        rc = main(["sitl", "--config", str(base), "--lockstep", "--duration", "1", "--quiet", "--mocap-port", "0"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err, err
    assert "not still" in err and "sim.imu" in err
    assert _disarmed_outputs(sitl_instances[0]) == pytest.approx([1000.0] * 4, abs=1.0)


def test_run_bind_failure_is_one_line_and_leaves_the_outputs_disarmed(tmp_path, capsys, monkeypatch):
    """`flightstack run` on an emulated bus and the world's clock (injected where smbus2 and the real clock would
    be): the mocap bind fails after the PWM opened -> exit 2, one line, PCA9685 at the disarmed pulse."""
    import drivers.bus
    import flightstack.runtime.clock
    from sim.world.lockstep import SimClock
    from sim.world.world import World

    base = tmp_path / "quad.yaml"
    base.write_text(QUAD_TEXT.replace("bind_address: 127.0.0.1", "bind_address: 192.0.2.1")
                    .replace('links: ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540"]', "links: []"))
    world = World(C.load_config(base), 1)
    monkeypatch.setattr(drivers.bus, "open_smbus", lambda bus: world.bus)
    monkeypatch.setattr(flightstack.runtime.clock, "RealClock", lambda spin_us=0.0: SimClock(world, realtime=False))
    with deadline(20.0):
        rc = main(["run", "--config", str(base)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err and "mocap.bind_address" in err
    assert [line for line in err.splitlines() if line.startswith("error:")] == [err.strip().splitlines()[-1]]
    pulses = world.pca.pulses_us(world.t_ns * 1e-9 + 0.01)
    assert [pulses[c] for c in world.channels] == pytest.approx([1000.0] * 4, abs=1.0)


@pytest.mark.parametrize("argv", [
    ["gains", "reach-time", "--loop", "attitude", "--axis", "roll", "--error-deg", "30"],
    ["bench", "control"],
    ["experiment", "all"],
    ["tune", "--loop", "attitude", "--budget", "1"],
    ["selftest"],
    ["esc-calibrate", "--dry-run"],
    ["sitl", "--lockstep"],
    ["run"],
], ids=lambda a: a[0])
def test_every_command_that_reads_configuration_exits_2(tmp_path, capsys, argv):
    """GIVEN the attack overlay (disarmed pulse 1899 µs) WHEN any command loads it THEN exit 2 naming the overlay and
    the key, before any hardware, world or search is touched."""
    over = tmp_path / "attack.yaml"
    over.write_text("output: {pulse_min_us: 1899.0, disarmed_pulse_us: 1899.0}\n")
    with deadline(10.0):
        rc = main([*argv, "--config", str(QUAD), "--config", str(over)])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert f"{over}: output.disarmed_pulse_us: expected < 1100" in err
