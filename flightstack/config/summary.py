"""One line that says what a configuration flies (printed by `flightstack check-config` and at start-up)."""

from __future__ import annotations

from flightstack.config.schema import Config


def summary(cfg: Config) -> str:
    """Vehicle, motors, mass and thrust; the controller and rate of each loop; the mocap port and axes."""
    v = cfg.vehicle
    att, pos = cfg.control.attitude, cfg.control.position
    return (
        f"{v.name}: {len(v.motors)} motors, {v.mass_kg:g} kg, thrust 0–{v.thrust_max_n:g} N per motor; "
        f"attitude {att.controller} at {cfg.loops.attitude_hz:g} Hz, position {pos.controller} at "
        f"{cfg.loops.position_hz:g} Hz; mocap UDP {cfg.mocap.port} ({cfg.mocap.axes})"
    )
