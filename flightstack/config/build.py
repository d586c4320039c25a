"""The stage objects a configuration describes, built from it: the allocation, the thrust curve, the two
controllers, and the IMU mounting matrix. The runtime builds its stages with these, and the loader builds them
once when it checks a configuration (`checks.check_runtime_objects`), so whatever a constructor refuses is a
problem naming the key before the vehicle starts.

Only the schema and the stages are imported here (nothing of the runtime, the I/O or MAVLink).
"""

from __future__ import annotations

from flightstack.actuate.allocation import Allocator, MotorGeometry
from flightstack.actuate.thrust_curve import ThrustCurve
from flightstack.config.schema import Config
from flightstack.control.attitude import AttitudeController
from flightstack.control.position import PositionController
from flightstack.estimate.attitude import MahonyEstimator
from flightstack.rotation import mounting_matrix  # noqa: F401 (re-exported: the check builds the IMU's matrix)


def build_attitude_controller(cfg: Config) -> AttitudeController:
    """The attitude loop of `control.attitude` with the gains of the selected kind; the output limits are the
    torque limits over the inertias (rad/s²), the drag K4..K6 of (2)."""
    att, v = cfg.control.attitude, cfg.vehicle
    ixx, iyy, izz = v.inertia_kgm2
    gains = getattr(att, att.controller).axes
    limits = (att.torque_limit_nm / ixx, att.torque_limit_nm / iyy, att.yaw_torque_limit_nm / izz)
    return AttitudeController(att.controller, *gains, inertia_kgm2=v.inertia_kgm2, drag=v.drag_per_s[3:],
                              out_limit_rads2=limits, derivative_cutoff_hz=att.derivative_cutoff_hz,
                              derivative_order=att.derivative_filter_order, sdot_source=att.sdot_source)


def build_position_controller(cfg: Config) -> PositionController:
    """The position loop of `control.position` with the gains of the selected kind and the drag K1..K3 of (2)."""
    pos, v = cfg.control.position, cfg.vehicle
    gains = getattr(pos, pos.controller).axes
    a = pos.accel_limit_mps2
    return PositionController(pos.controller, *gains, gravity_mps2=v.gravity_mps2, drag=v.drag_per_s[:3],
                              max_tilt_rad=pos.max_tilt_rad, u1_min_mps2=pos.u1_min_mps2,
                              u1_max_mps2=pos.u1_max_mps2, accel_limit_mps2=(a, a, a),
                              derivative_cutoff_hz=pos.derivative_cutoff_hz,
                              derivative_order=pos.derivative_filter_order, sdot_source=pos.sdot_source)


def build_allocator(cfg: Config) -> Allocator:
    """The allocation (3a)/(3b) of the vehicle's motor geometry."""
    v = cfg.vehicle
    motors = [MotorGeometry(position_m=m.position_m, spin=m.spin_sign) for m in v.motors]
    return Allocator(motors, mass_kg=v.mass_kg, inertia_kgm2=v.inertia_kgm2, yaw_moment_m=v.yaw_moment_m,
                     thrust_max_n=v.thrust_max_n)


def build_thrust_curve(cfg: Config) -> ThrustCurve:
    """Thrust (N) <-> pulse (µs) of `output`."""
    o = cfg.output
    return ThrustCurve(thrust_max_n=cfg.vehicle.thrust_max_n, pulse_min_us=o.pulse_min_us,
                       pulse_max_us=o.pulse_max_us, disarmed_pulse_us=o.disarmed_pulse_us, expo=o.thrust_expo)


def build_ahrs(cfg: Config) -> MahonyEstimator:
    """The attitude filter of the estimator section (flightstack/estimate/attitude.py)."""
    e = cfg.estimator
    return MahonyEstimator(kp=e.kp, ki=e.ki, accel_gate_frac=e.accel_gate_frac, mocap_yaw_gain=e.mocap_yaw_gain,
                           gravity_mps2=cfg.vehicle.gravity_mps2, mocap_tilt_gain=e.mocap_tilt_gain,
                           accel_rate_ref_rads=e.accel_rate_ref_rads)
