"""The simulated world: the nonlinear plant, the emulated I2C bus with the MPU-9250 and PCA9685, and the mocap
emitter, advanced together in simulated time.

The world owns its own time (integer ns). `advance_to(t_ns)` integrates the plant exactly to t_ns and then
handles whatever happens at that instant: an IMU internal sample, a mocap capture or send, a PWM period boundary
where new pulse widths latch. `next_event_ns()` says when the next such instant is, so the simulated clock can stop
there and the plant is seen at every event's own time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from flightstack.config import Config
from flightstack.rotation import euler_to_quat
from sim.world.disturbances import DisturbanceParams, Gust
from sim.world.i2c import EmulatedBus
from sim.world.mocap_emitter import MocapEmitter
from sim.world.natnet_emitter import NatNetEmitter
from sim.world.mpu9250_sim import Mpu9250Sim
from sim.world.pca9685_sim import Pca9685Sim
from sim.world.plant import Plant, PlantParams

NS = 1_000_000_000
_NEVER = 1 << 62


def plant_params_from_config(cfg: Config) -> PlantParams:
    v, p, o = cfg.vehicle, cfg.sim.plant, cfg.output
    n = len(v.motors)
    return PlantParams(
        mass_kg=v.mass_kg, gravity_mps2=v.gravity_mps2, inertia_kgm2=v.inertia_kgm2,
        rotor_inertia_kgm2=p.rotor_inertia_kgm2,
        motor_xy_m=tuple(m.position_m for m in v.motors), motor_spin=tuple(m.spin_sign for m in v.motors),
        yaw_moment_m=v.yaw_moment_m, thrust_max_n=v.thrust_max_n, motor_time_constant_s=p.motor_time_constant_s,
        rotor_thrust_coeff=p.thrust_coeff, pulse_min_us=o.pulse_min_us, pulse_max_us=o.pulse_max_us,
        thrust_expo=o.thrust_expo, thrust_scale=tuple(1.0 + p.thrust_error for _ in range(n)),
        motor_efficiency=tuple(1.0 for _ in range(n)), drag_per_s=p.drag_per_s[:3], rot_drag_per_s=p.drag_per_s[3:],
        com_roll_z=p.com_roll_z, com_roll_y=p.com_roll_y, com_pitch_z=p.com_pitch_z, com_pitch_x=p.com_pitch_x,
        step_s=cfg.sim.step_s, crash_speed_mps=cfg.sim.ground.crash_speed_mps,
        crash_tilt_rad=cfg.sim.ground.crash_tilt_rad)


def disturbances_from_config(cfg: Config) -> DisturbanceParams:
    d = cfg.sim.disturbance
    return DisturbanceParams(
        wind_mps=d.wind_mps, gusts=tuple(Gust(g.start_s, g.duration_s, g.wind_mps) for g in d.gusts),
        random_force_max_n=d.random_force_max_n, random_force_period_s=d.random_force_period_s,
        random_force_axes=d.random_force_axes, random_force_shape=d.random_force_shape,
        torque_nm=d.torque_nm)


@dataclass(frozen=True)
class InitialState:
    """Where the vehicle starts: on the ground at the origin by default."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    motor_thrust_n: float | None = None


class World:
    def __init__(self, cfg: Config, seed: int, initial: InitialState = InitialState()):
        self.cfg = cfg
        root = np.random.default_rng(seed)
        rng_plant, rng_imu, rng_mocap = root.spawn(3)
        self.t_ns = 0
        self.plant = Plant(plant_params_from_config(cfg), rng_plant, position_m=initial.position_m,
                           q_wxyz=euler_to_quat(*initial.euler_rad), motor_thrust_n=initial.motor_thrust_n,
                           disturbances=disturbances_from_config(cfg))
        si = cfg.sim.imu
        from flightstack.rotation import mounting_matrix  # the same definition the stack's driver uses

        self.mpu = Mpu9250Sim(now_s=self.now_s, rng=rng_imu, accel_noise_mps2=si.accel_noise_mps2,
                              gyro_noise_rads=si.gyro_noise_rads, accel_bias_mps2=si.accel_bias_mps2,
                              gyro_bias_rads=si.gyro_bias_rads, mounting=mounting_matrix(cfg.imu.mounting_rpy_rad))
        self.pca = Pca9685Sim(now_s=self.now_s, oscillator_hz=cfg.pwm.oscillator_hz * (1.0 + cfg.sim.pwm.oscillator_error))
        self.bus = EmulatedBus()
        self.bus.attach(cfg.imu.address, self.mpu)
        self.bus.attach(cfg.pwm.address, self.pca)
        self.channels = tuple(m.channel for m in cfg.vehicle.motors)
        sm = cfg.sim.mocap
        self._mocap_args: dict[str, Any] = dict(rng=rng_mocap, rate_hz=sm.rate_hz, latency_s=sm.latency_s,
                                position_noise_m=sm.position_noise_m, attitude_noise_rad=sm.attitude_noise_rad,
                                dropout_prob=sm.dropout_prob, axes=sm.axes)
        self.emitter: MocapEmitter | None = None
        self._natnet: NatNetEmitter | None = None  # sim.mocap.protocol natnet: the emulated Motive, opened early
        self.link_relays: list = []  # world-side relays on the MAVLink links (sim/world/link_relay.py)
        self._next_imu_ns = 0
        self._mocap_next_s = math.inf
        self._pwm_next_ns = _NEVER
        self._pca_writes_seen = -1
        self._mocap_next_ns = _NEVER
        self._pulses: tuple[float, ...] = tuple(0.0 for _ in self.channels)

    # --------------------------------------------------------------------------------------------- time

    def now_s(self) -> float:
        return self.t_ns * 1e-9

    def open_natnet_server(self) -> int:
        """NatNet (`sim.mocap.protocol: natnet`): open the emulated Motive's command socket on an ephemeral
        loopback port before the stack is built, so that the stack can be pointed at it; returns the port. It
        answers the stack's CONNECT once `connect_mocap` has switched the cameras on."""
        from flightstack.io.natnet import parse_version

        sm, n = self.cfg.sim.mocap, self.cfg.mocap.natnet
        self._natnet = NatNetEmitter(version=parse_version(sm.natnet_version), rigid_body_id=n.rigid_body_id or 3,
                                     rigid_body_name=n.rigid_body_name or "quad", **self._mocap_args)
        self._natnet.open()
        return self._natnet.port

    def connect_mocap(self, port: int, host: str = "127.0.0.1", signing_key: bytes | None = None) -> MocapEmitter:
        """Start streaming poses to the stack's mocap port (the mocap system is switched on); with a key the
        bridge signs its MAVLink frames. NatNet: the server opened by `open_natnet_server` starts capturing and
        streams to the clients that CONNECT (port, host and key are not used: NatNet is not signed)."""
        start_s = math.ceil(self.t_ns * 1e-9 * self.cfg.sim.mocap.rate_hz) / self.cfg.sim.mocap.rate_hz
        if self._natnet is not None:
            self.emitter = self._natnet
            self._natnet.schedule_from(start_s)
        else:
            self.emitter = MocapEmitter((host, port), start_s=start_s, signing_key=signing_key, **self._mocap_args)
            self.emitter.open()
        self._set_mocap_next(self.emitter.next_event_s())
        return self.emitter

    def _set_mocap_next(self, t_s: float) -> None:
        self._mocap_next_s = t_s
        self._mocap_next_ns = _NEVER if t_s == math.inf else _to_ns(t_s)

    def datagrams_sent(self) -> int:
        return self.emitter.datagrams_sent if self.emitter is not None else 0

    def truth_pose(self) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        return self.plant.position_m, self.plant.q_wxyz

    def next_event_ns(self) -> int:
        a, b, c = self._next_imu_ns, self._pwm_next_ns, self._mocap_next_ns
        if b < a:
            a = b
        return c if c < a else a

    def advance_to(self, t_ns: int, until_sent: int = -1) -> None:
        """Integrate the plant to t_ns, then handle every event due at or before t_ns.

        until_sent >= 0: stop early, at the first instant after which more than until_sent mocap datagrams have
        been sent (every event of that instant handled; the plant is not integrated past it). The lockstep clock
        passes the count it has seen, so that it wakes once per datagram sent rather than once per event (the
        IMU samples and PWM latches in between need no socket service). The events and the plant's steps are
        the same either way."""
        if t_ns < self.t_ns:
            raise ValueError("the world cannot go back in time")
        if self.pca.writes != self._pca_writes_seen:
            self._pca_writes_seen = self.pca.writes
            self._schedule_pwm()
        while True:
            ev = self.next_event_ns()
            if until_sent >= 0 and ev > self.t_ns and self.datagrams_sent() > until_sent:
                return
            target = min(ev, t_ns)
            if target > self.t_ns:
                self.plant.advance_to(target * 1e-9)
                self.t_ns = target
            if ev > t_ns:
                return
            self._handle_events()

    def _handle_events(self) -> None:
        t_ns = self.t_ns
        t = t_ns * 1e-9
        if t_ns >= self._pwm_next_ns:
            self._apply_pwm(t)
            self._schedule_pwm()
        if t_ns >= self._next_imu_ns:
            plant = self.plant
            self.mpu.sample(t, plant.specific_force_body(), plant.omega_rads)
            # The chip samples at up to 8 kHz before it is configured; the world calls it at most at 1 kHz.
            period_ns = max(_to_ns(self.mpu.sample_period_s), 1_000_000)
            self._next_imu_ns = (t_ns // period_ns + 1) * period_ns
        emitter = self.emitter
        if t_ns >= self._mocap_next_ns and emitter is not None:  # a mocap event is scheduled only with one
            emitter.on_time(self._mocap_next_s, self.truth_pose)
            self._set_mocap_next(emitter.next_event_s())

    def _motor_pulses(self, t_s: float) -> tuple[float, ...]:
        pulses = self.pca.pulses_us(t_s)
        return tuple([pulses[c] for c in self.channels])  # a list first: no generator per call

    def _apply_pwm(self, t_s: float) -> None:
        motor = self._motor_pulses(t_s)
        if motor != self._pulses:
            self._pulses = motor
            self.plant.set_pulses(motor)

    def _schedule_pwm(self) -> None:
        """The PCA9685 latches new pulse widths at its next period boundary: make that instant an event if what
        it will output then differs from what the motors get now. The stack writes only between advances, so
        checking here, at the start of each advance, is exact."""
        t = self.t_ns * 1e-9
        nxt = self.pca.next_period_start_s(t)
        if nxt == math.inf:  # asleep: outputs off
            self._apply_pwm(t)
            self._pwm_next_ns = _NEVER
            return
        if self._motor_pulses(nxt) == self._pulses:
            self._pwm_next_ns = _NEVER
            return
        # The first whole ns at or after the boundary: rounded to the nearest ns, a boundary one float ulp above it
        # would be handled before the chip latches, and the event would repeat at the same instant forever.
        ns = _to_ns(nxt)
        while ns * 1e-9 < nxt:
            ns += 1
        self._pwm_next_ns = ns

    def run_on_until_rest(self, max_s: float = 120.0) -> float:
        """After the flight code has stopped: the plant alone, the motors at what the PCA9685 outputs (the
        disarmed pulse after the stack's shutdown, latched at the chip's period boundary), until the vehicle rests
        on the ground (at most max_s of simulated time). The mocap stream stops (nobody listens). Returns the
        simulated seconds it ran (0 if the vehicle was already down)."""
        self._set_mocap_next(math.inf)
        t0 = self.t_ns
        end = t0 + int(max_s * NS)
        while not self.plant.on_ground and self.t_ns < end:
            self.advance_to(min(self.t_ns + 10_000_000, end))  # 10 ms steps: the plant splits them finer
        return (self.t_ns - t0) * 1e-9

    def close(self) -> None:
        if self.emitter is not None:
            self.emitter.close()
        if self._natnet is not None:
            self._natnet.close()


def _to_ns(t_s: float) -> int:
    return int(round(t_s * NS))
