"""The cases of the experiments: one SITL flight of the unmodified stack each, with one controller in one
world, flying one manoeuvre; how each builds its configuration and its mission, and what it returns.

A case is a small frozen dataclass (hashable), so a case shared by several scenarios (the nominal roll steps
of `roll-nominal` and `roll-com`) flies once. The constants below are the choices the paper leaves open; the
package docstring (sim/experiments/__init__.py) says why each has its value.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from flightstack.config import Config, GustConfig, SimDisturbanceConfig, SimPlantConfig
from flightstack.control.gains import PidGains
from flightstack.control.kinds import CONTROLLER_KINDS
from flightstack.setpoints.missions import (
    AttitudeSine,
    AttitudeStep,
    Circle,
    GoTo,
    Hold,
    Mission,
    Phase,
    Step,
    Takeoff,
)

CONTROLLERS = CONTROLLER_KINDS  # the experiments fly every kind the stack has
ALTITUDE_M = 1.0
TAKEOFF_MPS = 1.0
ROLL_STEP_DEG = -30.0  # Figs. 5a, 7a: initial attitude [-30 0 0] deg, desired [0 0 0]
HOLD_KP1, HOLD_KP2, HOLD_KI = 5.0, 12.0, 20.0
ROLL_LEAD_S = 1.5  # held at -30 deg this long before the level command (the fixture PID settles in ~1 s)
ROLL_AFTER_S = 5.0  # observed after the level command
POS_STEP_M = 0.5  # Table 3 position step (x)
POS_AFTER_S = 10.0  # the PID creeps back into the 1 cm band late
# Fig. 6b rate-noise variance 0.22 (rad/s)^2 in the samples the stack reads: sqrt(0.22 / 1.406), the emulated chip
# drawing sigma * sqrt(5) per 1 kHz internal sample through its 92 Hz DLPF (k = 1 - exp(-2 pi 92 / 1000) = 0.439:
# output variance 5 sigma^2 k / (2 - k) = 1.406 sigma^2); see the package docstring
NOISE_GYRO_RADS = 0.396
NOISE_HOLD_S = 8.0
WIND_FORCE_N = 12.0  # Fig. 6c: random disturbance bounded by 12 N
WIND_HOLD_S = 20.0
GUST_MPS = 5.0  # Fig. 9
GUST_DURATION_S = 4.0
GUST_LEAD_S = 2.0  # calm hold before the gust
GUST_AFTER_S = 3.0
SINE_AMPLITUDE_DEG = 10.0  # ASSUMPTION: Fig. 8's amplitude is not legible in the text
SINE_HZ = 2.0
SINE_S = 4.0
CIRCLE_RADIUS_M = 0.5  # Fig. 10
CIRCLE_HZ = 0.33
CIRCLE_TURNS = 3.0
HOVER_S = 6.0  # the output-noise window of the windless hover (after a 1 s settling hold)
# The -30 deg hold before the roll step is flown by this stiff P-PID (a test fixture, not a controller under
# test): its integral on the angle (K_P1 K_I) removes the centre-of-mass torque's offset within ~1 s, so every
# controller starts the level command from -30 deg at rest.
HOLD_PID = PidGains(kp1=HOLD_KP1, kp2=HOLD_KP2, ki=HOLD_KI, kd=0.0)
ATTITUDE_GEOFENCE_M = 200.0  # geofence half-width for the attitude scenarios (they drift sideways)
# Fig. 7: beta sweep (1.5 is outside the loader's (0, 1]: built with dataclasses.replace)
BETAS = (0.5, 0.9, 1.5)


# -------------------------------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class Case:
    """One SITL flight.

    mission: 'roll-step' | 'roll-hold' | 'roll-sine' (attitude loop varied) | 'pos-step' | 'hold' | 'circle'
             (position loop varied) | 'hover' (both loops: the windless hover of the output-noise rows).
    controller: 'ftsmc' | 'pid' | 'asmc' for the varied loop (both loops for 'hover').
    com: True = the base configuration's centre-of-mass offsets (Table 1), False = h = 0.
    beta: roll/pitch beta (e) of the attitude FTSMC, None = the configuration's.
    noise: the Fig. 6b gyro noise (NOISE_GYRO_RADS) instead of the configuration's, from arming on.
    wind: 'none' | 'random' (Fig. 6c) | 'gust' (Fig. 9).
    """

    mission: str
    controller: str
    com: bool = False
    beta: float | None = None
    noise: bool = False
    wind: str = "none"

    @property
    def loop(self) -> str:
        """The loop the case varies: 'attitude', 'position' or 'both' (the hover)."""
        if self.mission == "hover":
            return "both"
        return "attitude" if self.mission.startswith("roll") else "position"

    @property
    def label(self) -> str:
        """The 'controller' column of the results."""
        return self.controller if self.beta is None else f"{self.controller} beta={self.beta:g}"

    def describe(self) -> str:
        bits = [self.mission, self.label, "high CoM" if self.com else "h=0"]
        if self.noise:
            bits.append("noise")
        if self.wind != "none":
            bits.append(self.wind)
        return " / ".join(bits)


@dataclass
class CaseResult:
    """Metrics of one flight (SI units, keys as in the result rows) and a short trace for the plots."""

    case: Case
    seed: int
    metrics: dict[str, float]
    trace: dict[str, list[float]] = field(default_factory=dict)
    crashed: bool = False
    note: str = ""
    wall_s: float = 0.0


Results = dict[tuple[Case, int], CaseResult]  # {(case, seed): its result}


# ---------------------------------------------------------------------------------------- configurations


def case_config(base: Config, case: Case) -> Config:
    """The configuration of one case: base with the controller, world and disturbances of the case.

    The beta sweep's beta = 1.5 is refused by the YAML loader (0 < beta <= 1, the finite-time condition of
    (15)); FtsmcGains itself accepts any beta > 0, so it is set here with dataclasses.replace."""
    cfg = _with_controller(base, case)
    sim = dataclasses.replace(
        base.sim, plant=_plant(base.sim.plant, case), disturbance=_disturbance(base, case)
    )
    if not case.com:  # what the stack knows of the vehicle follows the world (its reach-time bound's delta)
        cfg = dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle, com_torque_rads2=(0.0, 0.0, 0.0, 0.0)))
    cfg = dataclasses.replace(cfg, sim=sim)
    if not case.com:  # what the stack knows of the vehicle follows the world (its reach-time bound's delta)
        cfg = dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle, com_torque_rads2=(0.0, 0.0, 0.0, 0.0)))
    if case.loop == "attitude":
        cfg = _wide_geofence(cfg)
    return cfg


def _with_controller(base: Config, case: Case) -> Config:
    """base with the case's controller on the varied loop and, for the beta sweep, its roll/pitch beta."""
    att, pos = base.control.attitude, base.control.position
    if case.loop in ("attitude", "both"):
        att = dataclasses.replace(att, controller=case.controller)
    if case.loop in ("position", "both"):
        pos = dataclasses.replace(pos, controller=case.controller)
    if case.beta is not None:
        ftsmc = att.ftsmc
        att = dataclasses.replace(att, ftsmc=dataclasses.replace(
            ftsmc, roll=dataclasses.replace(ftsmc.roll, beta=case.beta),
            pitch=dataclasses.replace(ftsmc.pitch, beta=case.beta)))
    return dataclasses.replace(base, control=dataclasses.replace(base.control, attitude=att, position=pos))


def _plant(plant: SimPlantConfig, case: Case) -> SimPlantConfig:
    """The base vehicle (Table 1's high centre of mass) or, for com=False, h = 0 (as config/nominal.yaml)."""
    if case.com:
        return plant
    return dataclasses.replace(plant, com_roll_z=0.0, com_roll_y=0.0, com_pitch_z=0.0, com_pitch_x=0.0)


def _disturbance(base: Config, case: Case) -> SimDisturbanceConfig:
    """The random wind of Fig. 6c or the gust of Fig. 9 on top of the base configuration's disturbances.

    The random wind is Fig. 6c's bound (WIND_FORCE_N, horizontal) with the base configuration's spectrum
    (sim.disturbance.random_force_period_s and random_force_shape), so an overlay sweeps it."""
    dist = base.sim.disturbance
    if case.wind == "random":
        return dataclasses.replace(dist, random_force_max_n=WIND_FORCE_N, random_force_axes=(True, True, False))
    if case.wind == "gust":
        wind = (GUST_MPS, 0.0, 0.0)
        gust = GustConfig(start_s=gust_start_s(base), duration_s=GUST_DURATION_S, wind_mps=wind)
        return dataclasses.replace(dist, gusts=(gust,))
    return dist


def _wide_geofence(cfg: Config) -> Config:
    """The attitude manoeuvres drift sideways (the position loop holds the altitude only): a -30 deg roll held
    for a second leaves the vehicle at ~5 m/s. The paper's attitude tests are not bounded by a room, so the
    geofence failsafe is moved out of the way; every other failsafe stays armed."""
    safety = getattr(cfg, "safety", None)
    if safety is None or not hasattr(safety, "geofence_min_m"):
        return cfg
    far = ATTITUDE_GEOFENCE_M
    safety = dataclasses.replace(safety, geofence_min_m=(-far, -far, -1.0), geofence_max_m=(far, far, 50.0))
    return dataclasses.replace(cfg, safety=safety)


def fixture_config(cfg: Config) -> Config:
    """cfg with the attitude loop flown by the HOLD_PID fixture: the configuration the roll step takes off
    and holds -30 deg with, before the case's controller takes over at the level command (recording.py)."""
    att = cfg.control.attitude
    fixture = dataclasses.replace(att.pid, roll=HOLD_PID, pitch=HOLD_PID)
    att = dataclasses.replace(att, controller="pid", pid=fixture)
    return dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, attitude=att))


def gust_start_s(cfg: Config) -> float:
    """Absolute simulated time of the gust onset: after preflight (gyro calibration + WaitReady), take-off and
    GUST_LEAD_S of calm hold. The measured window starts at the gust, whatever the exact phase times are."""
    calib_s = cfg.imu.calibration_samples / cfg.loops.attitude_hz
    return calib_s + 1.5 + ALTITUDE_M / TAKEOFF_MPS + 2.5 + GUST_LEAD_S


# ----------------------------------------------------------------------------------------------- missions


class Measure(Hold):
    """A hold whose samples are the measurement window (its own phase name in the recorder)."""

    def __init__(self, duration_s: float):
        super().__init__(duration_s)
        self.name = "measure"


class HoldUntil(Hold):
    """Hold until the absolute simulated time `until_s` [s]."""

    def __init__(self, until_s: float):
        super().__init__(0.0)
        self.until_s = until_s

    def done(self, t_s: float, view: Any) -> bool:
        return t_s >= self.until_s


def case_mission(case: Case, gust_at_s: float | None = None) -> Mission:
    """The mission of one case: take-off, a short settling hold, the manoeuvre. No landing (the run ends when
    the mission does; nothing is measured on the way down). gust_at_s: the gust onset [s of simulated time]
    the gust case holds until (build_mission passes the configuration's)."""
    up = [Takeoff(ALTITUDE_M, TAKEOFF_MPS), Hold(1.0)]
    m = case.mission
    if m == "roll-step":
        return Mission(m, up + [AttitudeStep(ROLL_STEP_DEG, 0.0, ROLL_LEAD_S, ROLL_AFTER_S)])
    if m == "roll-hold":
        return Mission(m, up + [AttitudeStep(0.0, 0.0, 0.0, NOISE_HOLD_S)])
    if m == "roll-sine":
        return Mission(m, up + [AttitudeSine(SINE_AMPLITUDE_DEG, SINE_HZ, SINE_S)])
    if m == "pos-step":
        return Mission(m, up + [Hold(1.0), Step((POS_STEP_M, 0.0, 0.0), POS_AFTER_S)])
    if m == "hold" and case.wind == "gust":
        # Hold until the gust (its onset is at an absolute time), then measure it and its aftermath.
        until = -1.0 if gust_at_s is None else gust_at_s
        return Mission(m, up + [HoldUntil(until), Measure(GUST_DURATION_S + GUST_AFTER_S)])
    if m == "hold":
        return Mission(m, up + [Hold(1.0), Measure(WIND_HOLD_S)])
    if m == "hover":
        return Mission(m, up + [Hold(1.0), Measure(HOVER_S)])
    if m == "circle":
        circle = Circle(CIRCLE_RADIUS_M, CIRCLE_HZ, CIRCLE_TURNS, center_m=(0.0, 0.0, ALTITUDE_M))
        return Mission(m, up + [GoTo((CIRCLE_RADIUS_M, 0.0, ALTITUDE_M), 0.5), Hold(1.0), circle])
    raise ValueError(f"unknown case mission {m!r}")


def build_mission(case: Case, cfg: Config) -> Mission:
    """The case's mission for its configuration cfg (the gust case holds until cfg's gust onset)."""
    gusts = cfg.sim.disturbance.gusts
    gust_at = gusts[0].start_s if case.wind == "gust" and gusts else None
    return case_mission(case, gust_at)


def phase_of(mission: Mission, cls: type, name: str | None = None) -> Phase:
    """The first phase of mission of class cls (and of that name, if given); LookupError if there is none."""
    for p in mission.phases:
        if isinstance(p, cls) and (name is None or p.name == name):
            return p
    raise LookupError(f"no {cls.__name__} phase")


def flown_phase(mission: Mission, cls: type, name: str | None = None) -> Phase:
    """`phase_of` for a flown mission: LookupError also if the flight ended before the phase began (a crash or a
    failsafe landing: the phase has no start time), which the runner reports as the case's note."""
    p = phase_of(mission, cls, name)
    if not hasattr(p, "t0"):
        raise LookupError(f"the flight ended before its {p.name or cls.__name__} phase")
    return p


def duration_guess(case: Case) -> float:
    """About how long the case's manoeuvre flies [s]: the pool starts the longest flights first."""
    return {
        "roll-step": ROLL_LEAD_S + ROLL_AFTER_S,
        "roll-hold": NOISE_HOLD_S,
        "roll-sine": SINE_S,
        "pos-step": 1.0 + POS_AFTER_S,
        "hold": WIND_HOLD_S if case.wind == "random" else 12.0,
        "hover": HOVER_S,
        "circle": 3.0 + CIRCLE_TURNS / CIRCLE_HZ,
    }[case.mission]
