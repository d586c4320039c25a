"""Rules of the configuration that involve more than one key, or more than a range, and the objects the runtime
builds from it, built once here so that anything they refuse is a problem naming the key.

Each rule reports through `Report` (key, expected, found, involves): `involves` names the other keys of the rule,
so the loader can name the file that made them disagree.
"""

from __future__ import annotations

import ipaddress
import math
import re
from collections.abc import Sequence
from typing import Any, Protocol

from drivers import pca9685_registers as pca
from drivers.mpu9250_registers import ACCEL_DLPF_BW_HZ
from flightstack.config.errors import describe, short
from flightstack.config.schema import (IMU_RATES_HZ, LINK_SCHEMES, MAX_LINKS, MAX_MOTORS, MIN_ARM_M, MIN_BAND,
                                       PULSE_SPAN_MIN_US, TAKEOFF_BOX_MAX_M, TAKEOFF_BOX_MIN_M, Config)


class Report(Protocol):
    def __call__(self, path: str, expected: str, found: str, involves: Sequence[str] = ()) -> None: ...


def check_semantics(cfg: Config, report: Report) -> None:
    """Every rule between keys (each function below is one part of the configuration)."""
    for check in (_check_outputs, _check_pwm_rate, _check_vehicle, _check_motors, _check_lift, _check_loops,
                  _check_pairing, _check_bands, _check_thrust_range, _check_buses, _check_mocap, _check_geofence, _check_safety,
                  _check_mavlink):
        check(cfg, report)


# ------------------------------------------------------------------------------------ outputs and vehicle


def _check_outputs(cfg: Config, report: Report) -> None:
    """SAFETY: what the motors can be told. The disarmed pulse is below zero throttle; the span is wide enough."""
    out = cfg.output
    if out.disarmed_pulse_us > out.pulse_min_us:
        report("output.disarmed_pulse_us", f"<= output.pulse_min_us ({out.pulse_min_us:g}): the disarmed pulse "
               f"must be below zero throttle", f"{out.disarmed_pulse_us:g}", involves=("output.pulse_min_us",))
    span = out.pulse_max_us - out.pulse_min_us
    if span < PULSE_SPAN_MIN_US:
        report("output.pulse_max_us", f"at least {PULSE_SPAN_MIN_US:g} µs above output.pulse_min_us "
               f"({out.pulse_min_us:g})", f"{out.pulse_max_us:g} (a span of {span:g} µs)",
               involves=("output.pulse_min_us",))


def _check_pwm_rate(cfg: Config, report: Report) -> None:
    """A rate the PCA9685 makes (PRE_SCALE in range) whose period holds the longest pulse."""
    out, osc = cfg.output, cfg.pwm.oscillator_hz
    prescale = pca.prescale_for(out.pwm_rate_hz, osc)
    if not pca.PRE_SCALE_MIN <= prescale <= pca.PRE_SCALE_MAX:
        report("output.pwm_rate_hz", f"a rate the PCA9685 makes at pwm.oscillator_hz {osc:g} "
               f"(PRE_SCALE {pca.PRE_SCALE_MIN}..{pca.PRE_SCALE_MAX})",
               f"{out.pwm_rate_hz:g} Hz (PRE_SCALE {prescale})", involves=("pwm.oscillator_hz",))
        return
    period_us = 1e6 / pca.frequency_for(prescale, osc)
    if out.pulse_max_us >= period_us:
        report("output.pwm_rate_hz", f"a PWM period longer than pulse_max_us ({out.pulse_max_us:g} µs)",
               f"{out.pwm_rate_hz:g} Hz (period {period_us:.0f} µs)", involves=("output.pulse_max_us",))


def _check_vehicle(cfg: Config, report: Report) -> None:
    """A name, and a rigid body's inertia (the triangle inequality)."""
    v = cfg.vehicle
    if not v.name or len(v.name) > 64:
        report("vehicle.name", "a name of 1 to 64 characters", describe(v.name))
    ixx, iyy, izz = v.inertia_kgm2
    for i, (mine, a, c) in enumerate(((ixx, iyy, izz), (iyy, ixx, izz), (izz, ixx, iyy))):
        if mine > (a + c) * (1.0 + 1e-3):
            report(f"vehicle.inertia_kgm2[{i}]", f"at most the sum of the other two principal moments "
                   f"({a + c:.6g}: no rigid body has more)", f"{mine:g}")


def _check_motors(cfg: Config, report: Report) -> None:
    """4 to MAX_MOTORS motors on distinct, contiguous channels, away from the centre, with a rank-4 (3a)."""
    from flightstack.actuate.allocation import MotorGeometry, effectiveness_rank

    motors = cfg.vehicle.motors
    if not 4 <= len(motors) <= MAX_MOTORS:
        report("vehicle.motors", f"4 to {MAX_MOTORS} motors (the allocation needs 4; one PCA9685 block write "
               f"holds {MAX_MOTORS})", f"{len(motors)}")
        return
    channels = [m.channel for m in motors]
    if len(set(channels)) != len(channels):
        report("vehicle.motors", "a distinct PCA9685 channel for each motor", f"channels {channels}")
    elif sorted(channels) != list(range(min(channels), min(channels) + len(channels))):
        report("vehicle.motors", "contiguous PCA9685 channels (one block write per tick)", f"channels {channels}")
    for i, m in enumerate(motors):
        if math.hypot(*m.position_m) < MIN_ARM_M:
            report(f"vehicle.motors[{i}].position_m", f"a motor at least {MIN_ARM_M:g} m from the centre",
                   f"{list(m.position_m)}")
    rank = effectiveness_rank([MotorGeometry(position_m=m.position_m, spin=m.spin_sign) for m in motors])
    if rank < 4:
        report("vehicle.motors", "a motor geometry whose effectiveness matrix (3a) has rank 4", f"rank {rank}")


def _check_lift(cfg: Config, report: Report) -> None:
    """The motors together lift more than the weight."""
    v = cfg.vehicle
    n, hover = len(v.motors), v.mass_kg * v.gravity_mps2
    if n * v.thrust_max_n <= hover:
        report("vehicle.thrust_max_n", f"total thrust above the weight ({hover:.2f} N)", f"{n} x {v.thrust_max_n:g} N",
               involves=("vehicle.mass_kg", "vehicle.motors"))


# -------------------------------------------------------------------------------------- loops and control


def _check_loops(cfg: Config, report: Report) -> None:
    """An attitude rate the MPU-9250 samples at, a position loop no faster, filters below Nyquist."""
    loops, att, pos = cfg.loops, cfg.control.attitude, cfg.control.position
    if loops.attitude_hz not in IMU_RATES_HZ:
        report("loops.attitude_hz", f"a rate the MPU-9250 samples at, 1 kHz/(1 + SMPLRT_DIV) in whole Hz: one "
               f"of {[int(r) for r in IMU_RATES_HZ]}", f"{loops.attitude_hz:g} Hz")
    if loops.position_hz > loops.attitude_hz:
        report("loops.position_hz", f"<= loops.attitude_hz ({loops.attitude_hz:g})", f"{loops.position_hz:g}",
               involves=("loops.attitude_hz",))
    for key, cutoff, rate, rate_key in (
            ("control.attitude.derivative_cutoff_hz", att.derivative_cutoff_hz, loops.attitude_hz,
             "loops.attitude_hz"),
            ("control.position.derivative_cutoff_hz", pos.derivative_cutoff_hz, loops.position_hz,
             "loops.position_hz"),
            ("estimator.mocap_accel_cutoff_hz", cfg.estimator.mocap_accel_cutoff_hz, loops.position_hz,
             "loops.position_hz")):
        if cutoff > rate / 2.0:
            report(key, f"<= half of {rate_key} ({rate / 2.0:g} Hz, the Nyquist rate of the loop it runs in)",
                   f"{cutoff:g} Hz", involves=(rate_key,))


#: (attitude kind, position kind) pairs that do not hold a hover, with what was measured: windless lockstep SITL
#: hover at 1 m, seed 1, Table 2 gains, true roll std over 6 s of the hold (high CoM / h = 0). Every other pairing
#: holds it within 0.13 deg on both vehicles. The P-PID attitude loop of Table 2 is the slowest inner loop (its
#: 2 Hz amplitude ratio is 0.79 against the finite-time's 0.85) and the finite-time and adaptive position loops
#: are the stiffest outer loops near zero error: the cascade oscillates at ~0.6 Hz.
UNFLYABLE_PAIRS = {
    ("pid", "ftsmc"): "a windless hover oscillates at ~0.6 Hz (true roll std 14.5 deg with the high CoM, 3.4 deg "
                      "with h = 0)",
    ("pid", "asmc"): "a windless hover with the high CoM oscillates (true roll std 1.7 deg)",
}


def _check_pairing(cfg: Config, report: Report) -> None:
    """The attitude controller and the position controller make a cascade that holds a hover."""
    att, pos = cfg.control.attitude.controller, cfg.control.position.controller
    why = UNFLYABLE_PAIRS.get((att, pos))
    if why is not None:
        report("control.attitude.controller", f"a controller that holds a hover under control.position.controller "
               f"{pos} (ftsmc or asmc; or pid in both loops): with {att} {why}", att,
               involves=("control.position.controller",))


def _check_bands(cfg: Config, report: Report) -> None:
    """The finite-time band B of every axis: > 0 when alpha < 1, and 0 or at least MIN_BAND."""
    for loop, gains, axes in (("control.attitude.ftsmc", cfg.control.attitude.ftsmc, ("roll", "pitch", "yaw")),
                              ("control.position.ftsmc", cfg.control.position.ftsmc, ("x", "y", "z"))):
        for axis, g in zip(axes, gains.axes):
            if g.alpha < 1.0 and g.band <= 0.0:
                report(f"{loop}.{axis}.band", "band > 0 when alpha < 1 (p' of (4b) is singular at 0)",
                       f"{g.band:g} with alpha {g.alpha:g}", involves=(f"{loop}.{axis}.alpha",))
            elif 0.0 < g.band < MIN_BAND:
                report(f"{loop}.{axis}.band", f"0 or at least {MIN_BAND:g} ((4a) evaluates B^(b-3) inside the "
                       f"band)", f"{g.band:g}")


def _check_thrust_range(cfg: Config, report: Report) -> None:
    """The collective thrust range of the position loop: min < max, above g, within what the motors give."""
    v, pos = cfg.vehicle, cfg.control.position
    if pos.u1_min_mps2 >= pos.u1_max_mps2:
        report("control.position.u1_min_mps2", f"< u1_max_mps2 ({pos.u1_max_mps2:g})", f"{pos.u1_min_mps2:g}",
               involves=("control.position.u1_max_mps2",))
    u1_top = len(v.motors) * v.thrust_max_n / v.mass_kg
    if pos.u1_max_mps2 > u1_top:
        report("control.position.u1_max_mps2", f"<= n·thrust_max/m = {u1_top:.3g}", f"{pos.u1_max_mps2:g}",
               involves=("vehicle.thrust_max_n", "vehicle.mass_kg", "vehicle.motors"))
    if pos.u1_max_mps2 <= v.gravity_mps2:
        report("control.position.u1_max_mps2", f"> g ({v.gravity_mps2:g}) so the vehicle can climb",
               f"{pos.u1_max_mps2:g}", involves=("vehicle.gravity_mps2",))


# ------------------------------------------------------------------------------- sensors, safety, links


def _check_buses(cfg: Config, report: Report) -> None:
    """One I2C bus for both chips (the runtime opens one), at two addresses."""
    if cfg.pwm.bus != cfg.imu.bus:
        report("pwm.bus", f"imu.bus ({cfg.imu.bus}): the runtime opens one I2C bus for both chips", f"{cfg.pwm.bus}",
               involves=("imu.bus",))
    elif cfg.imu.address == cfg.pwm.address:
        report("pwm.address", f"an address other than the IMU's on I2C bus {cfg.imu.bus} (0x{cfg.imu.address:02X})",
               f"0x{cfg.pwm.address:02X}", involves=("imu.address", "imu.bus", "pwm.bus"))


def _check_mocap(cfg: Config, report: Report) -> None:
    """IPv4 literals for the bind address and the senders (a host name would need DNS), one sender at least."""
    m = cfg.mocap
    reason = ipv4_problem(m.bind_address)
    if reason:
        report("mocap.bind_address", reason, describe(m.bind_address))
    if not m.allowlist:
        report("mocap.allowlist", "at least one sender address (an empty allowlist drops every pose)", "[]")
    for i, sender in enumerate(m.allowlist):
        reason = ipv4_problem(sender)
        if reason is None and ipaddress.IPv4Address(sender).is_unspecified:
            reason = "a sender address (0.0.0.0 never sends)"
        if reason:
            report(f"mocap.allowlist[{i}]", reason, describe(sender))
    if m.source == "natnet":
        _check_natnet(m, report)
    if cfg.sim.mocap.protocol == "natnet" and m.source != "natnet":
        report("sim.mocap.protocol", f"the protocol mocap.source receives ({m.source})", "natnet",
               involves=("mocap.source",))


def _check_natnet(m: Any, report: Report) -> None:
    """Motive's address is an IPv4 literal on the allowlist (else every frame is dropped), the group a multicast
    address, the rigid body named when it has no id."""
    n = m.natnet
    reason = ipv4_problem(n.server_address)
    if reason:
        report("mocap.natnet.server_address", reason, describe(n.server_address))
    elif n.server_address not in m.allowlist:
        report("mocap.natnet.server_address", f"an address in mocap.allowlist {list(m.allowlist)} (frames from "
               "anywhere else are dropped)", describe(n.server_address), involves=("mocap.allowlist",))
    if n.multicast and (ipv4_problem(n.multicast_group) or not ipaddress.IPv4Address(n.multicast_group).is_multicast):
        report("mocap.natnet.multicast_group", "an IPv4 multicast address (224.0.0.0/4), Motive's default "
               "239.255.42.99", describe(n.multicast_group), involves=("mocap.natnet.multicast",))
    if n.rigid_body_id == 0 and not n.rigid_body_name:
        report("mocap.natnet.rigid_body_name", "the rigid body's name in Motive (rigid_body_id is 0: pick by name)",
               "''", involves=("mocap.natnet.rigid_body_id",))


def _check_geofence(cfg: Config, report: Report) -> None:
    """The fence is a box that contains the take-off box around the origin (see SafetyConfig)."""
    sf = cfg.safety
    for i in range(3):
        lo, hi = sf.geofence_min_m[i], sf.geofence_max_m[i]
        if lo >= hi:
            report(f"safety.geofence_min_m[{i}]", f"below safety.geofence_max_m[{i}] ({hi:g}): the fence is a box",
                   f"{lo:g}", involves=("safety.geofence_max_m",))
            continue
        if lo > TAKEOFF_BOX_MIN_M[i]:
            report(f"safety.geofence_min_m[{i}]", f"<= {TAKEOFF_BOX_MIN_M[i]:g} so the fence contains the "
                   f"take-off box around the origin", f"{lo:g}")
        if hi < TAKEOFF_BOX_MAX_M[i]:
            report(f"safety.geofence_max_m[{i}]", f">= {TAKEOFF_BOX_MAX_M[i]:g} so the fence contains the "
                   f"take-off box around the origin", f"{hi:g}")


def _check_safety(cfg: Config, report: Report) -> None:
    """The sliding band inside its trigger; the mocap ride-through at least the mocap timeout."""
    sf, m = cfg.safety, cfg.mocap
    if sf.sliding_band >= sf.sliding_trigger:
        report("safety.sliding_band", f"< safety.sliding_trigger ({sf.sliding_trigger:g})", f"{sf.sliding_band:g}",
               involves=("safety.sliding_trigger",))
    gate = cfg.estimator.mocap_attitude_gate_rad
    if gate < sf.estimator_divergence_rad:
        report("estimator.mocap_attitude_gate_deg", f">= safety.estimator_divergence_deg "
               f"({math.degrees(sf.estimator_divergence_rad):g}): a drifting estimate must be caught before mocap is "
               "no longer fused", f"{math.degrees(gate):g}", involves=("safety.estimator_divergence_deg",))
    if sf.mocap_ride_through_s < m.timeout_s:
        report("safety.mocap_ride_through_s", f">= mocap.timeout_s ({m.timeout_s:g})",
               f"{sf.mocap_ride_through_s:g}", involves=("mocap.timeout_s",))


def _check_mavlink(cfg: Config, report: Report) -> None:
    """An overlay file name; links of the forms the endpoint opens without blocking, each once, off the mocap port."""
    mv, m = cfg.mavlink, cfg.mocap
    if not mv.params_overlay:
        report("mavlink.params_overlay", "a file name", "''")
    if len(mv.links) > MAX_LINKS:
        report("mavlink.links", f"at most {MAX_LINKS} links", f"{len(mv.links)}")
    for i, url in enumerate(mv.links):
        reason = link_url_problem(url)
        if reason:
            report(f"mavlink.links[{i}]", reason, describe(url))
            continue
        if url in mv.links[:i]:
            report(f"mavlink.links[{i}]", "each link once", f"{url!r} twice")
            continue
        scheme, _, rest = url.partition(":")
        host, _, port = rest.rpartition(":")
        if (LINK_SCHEMES[scheme] and scheme != "tcpin" and int(port) == m.port
                and (host == m.bind_address or "0.0.0.0" in (host, m.bind_address))):
            report(f"mavlink.links[{i}]", f"a port other than mocap.port ({m.port}) on {m.bind_address}", f"{url!r}",
                   involves=("mocap.port", "mocap.bind_address"))


def link_url_problem(url: str) -> str | None:
    """What a MAVLink link string should look like, if `url` is not a form the endpoint opens without blocking
    (see MavlinkConfig); None if it is."""
    forms = "udpout:IP:PORT, udpbcast:IP:PORT, udpin:IP:PORT, udp:IP:PORT or tcpin:IP:PORT with an IPv4 address"
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in LINK_SCHEMES:
        if scheme == "tcp":
            return f"{forms} (a tcp: client connects, and may block, at start-up: listen with tcpin: instead)"
        if url.startswith("/") or scheme.lower().startswith("com"):
            return f"{forms} (serial devices are not supported: opening one may block)"
        return forms
    host, sep, port = rest.rpartition(":")
    if not sep:
        return f"{scheme}:IP:PORT"
    try:
        address = ipaddress.IPv4Address(host)
    except ValueError:
        return (f"{scheme}:IP:PORT with an IPv4 address such as 127.0.0.1 (a host name would need DNS in the "
                f"control loop), not {short(host, 30)!r}")
    binds = LINK_SCHEMES[scheme]
    lo = 0 if binds else 1
    if not re.fullmatch(r"[0-9]{1,5}", port) or not lo <= int(port) <= 65535:
        return f"{scheme}:IP:PORT with a port in {lo}..65535{' (0: any free port)' if binds else ''}"
    if not binds and address.is_unspecified:
        return f"{scheme}:IP:PORT with a destination address (0.0.0.0 is not one)"
    return None


def ipv4_problem(text: str) -> str | None:
    """What an address should be, if `text` is not an IPv4 literal; None if it is."""
    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        return "an IPv4 address such as 127.0.0.1 (a host name is not resolved)"
    return None


# ----------------------------------------------------------------------------------- the runtime's objects


def _no_sleep(seconds: float) -> None:
    """sleep_s of the drivers built by `check_runtime_objects`: their constructors never wait."""


def _zero_time() -> float:
    return 0.0


def check_runtime_objects(cfg: Config, report: Report) -> None:
    """Build, once, what the runtime builds from the configuration at start-up (`FlightStack.__init__`, with the
    builders of `flightstack.config.build` where there is one), without a
    bus or a socket: a constructor that refuses a value the ranges let through becomes a problem that names the
    section, instead of an exception when the vehicle starts."""
    import numpy as np

    for key, what, build in _runtime_builds(cfg):
        try:
            build()
        except (ValueError, TypeError, ZeroDivisionError, OverflowError, np.linalg.LinAlgError) as exc:
            report(key, f"values {what} accepts", str(exc))


def _runtime_builds(cfg: Config) -> tuple[tuple[str, str, Any], ...]:
    """(section, what, a function that builds it) for every object the runtime builds from `cfg`."""
    from drivers.mpu9250 import Mpu9250
    from drivers.pca9685 import Pca9685
    from flightstack.control.filters import FilteredDerivative
    from flightstack.estimate.velocity import VelocityObserver
    from flightstack.config import build as rt
    from flightstack.io.mocap import MocapReceiver

    e, m, g = cfg.estimator, cfg.mocap, cfg.vehicle.gravity_mps2
    return (
        ("vehicle", "the allocation (3b)", lambda: rt.build_allocator(cfg)),
        ("output", "the thrust curve", lambda: rt.build_thrust_curve(cfg)),
        ("control.attitude", "the attitude controller", lambda: rt.build_attitude_controller(cfg)),
        ("control.position", "the position controller", lambda: rt.build_position_controller(cfg)),
        ("estimator", "the attitude estimator", lambda: rt.build_ahrs(cfg)),
        ("estimator", "the velocity observer", lambda: (
            VelocityObserver(e.velocity_bandwidth_hz, g, damping=e.velocity_damping,
                             gate_m=cfg.safety.mocap_innovation_m, bias_tau_s=e.velocity_bias_tau_s,
                             bias_max_mps2=e.velocity_bias_max_mps2,
                             accel_lag_s=1.0 / (2.0 * math.pi * ACCEL_DLPF_BW_HZ[cfg.imu.accel_dlpf_cfg])
                             if e.velocity_accel_lag_compensation else 0.0),
            FilteredDerivative(e.mocap_accel_cutoff_hz))),
        ("output", "the PCA9685 driver", lambda: Pca9685(
            None, cfg.pwm.address, sleep_s=_no_sleep, channels=[mo.channel for mo in cfg.vehicle.motors],
            pwm_rate_hz=cfg.output.pwm_rate_hz, oscillator_hz=cfg.pwm.oscillator_hz,
            disarmed_pulse_us=cfg.output.disarmed_pulse_us)),
        ("imu", "the MPU-9250 driver", lambda: Mpu9250(
            None, cfg.imu.address, sleep_s=_no_sleep, now_s=_zero_time, dlpf_cfg=cfg.imu.dlpf_cfg,
            accel_dlpf_cfg=cfg.imu.accel_dlpf_cfg, gyro_fs_dps=cfg.imu.gyro_fs_dps, accel_fs_g=cfg.imu.accel_fs_g,
            sample_rate_hz=int(round(cfg.loops.attitude_hz)), mounting=rt.mounting_matrix(cfg.imu.mounting_rpy_rad))),
        ("mocap", "the mocap receiver", lambda: MocapReceiver(
            m.port, bind_address=m.bind_address, allowlist=m.allowlist, axes=m.axes,
            velocity_cutoff_hz=m.velocity_cutoff_hz)),
    )
