"""Safety: pre-arm checks and the failsafe state machine (pure logic: numbers in, decisions out).

Every failure the stack can see leads to a stated action. The monitor keeps the set of active failsafe kinds and
recomputes the action from all of them at every check (PX4's way: level-triggered, the worst wins, and when one
clears the next worst shows), so two faults at once compose instead of the last one overwriting the first.

**Actions**, in the total order the resolution uses (the strongest wins):

NONE < HOLD < LAND < BLIND_DESCENT < DISARM

- HOLD: hold position on the position loop (a short mocap gap ridden through on the velocity observer; a lost GCS
  link before its hold time runs out).
- LAND: land on the position loop (geofence, sustained loop overruns, sliding-variable fault, loss of control
  authority, IMU failure or estimator divergence with mocap to fly on, GCS link lost after the hold time).
- BLIND_DESCENT: no position (mocap lost, not trusted, or its poses too late to fly on): level attitude, descend at a set rate on the
  accelerometer-integrated vertical speed; disarm on touchdown (thrust below hover and the accelerometer at 1 g).
- DISARM: motors to the disarmed pulse now (tip-over, kill switch, or no attitude source left to fly on).

**Sources and trust.** Each failsafe kind names the sources it declares bad; a bad source stays bad until the vehicle
is disarmed on the ground (`reset`), and no action is ever flown on a bad source:

| failsafe | action it asks for | declares bad |
|---|---|---|
| MOCAP_GAP (pose older than `mocap_fresh_s`, up to the ride-through) | HOLD (clears when poses return) | — |
| MOCAP_LOST (no pose beyond the ride-through) | BLIND_DESCENT | MOCAP |
| MOCAP_INCONSISTENT (positions the accelerometer cannot explain, or an attitude jump no vehicle can make) | BLIND_DESCENT | MOCAP |
| MOCAP_LATENCY (pose delay above `mocap_latency_max_s` for MOCAP_LATENCY_HOLD_S; or the estimate pulled off the mocap attitude while it is) | BLIND_DESCENT; LAND if the estimate is already not trusted | MOCAP; none if the estimate is already not trusted |
| IMU_FAILED (I2C failures, stuck or non-finite data) | LAND | IMU, ESTIMATE |
| ESTIMATOR_DIVERGED (estimate far from the mocap attitude, mocap consistent) | LAND | ESTIMATE |
| AUTHORITY_LOST (commanded vs measured angular acceleration while saturated) | LAND, yaw released | ACTUATORS |
| GEOFENCE, LOOP_OVERRUN, SLIDING_FAULT | LAND | — |
| LINK_LOST | HOLD, LAND after `link_hold_s` (HOLD clears when the link returns) | — |
| TIPOVER, KILL | DISARM | — |
| OUTPUT_FAILED (PWM writes failing in a row) | DISARM (the disarmed pulse is written on every tick it can be) | ACTUATORS |

What each action needs: HOLD and LAND need a position (MOCAP trusted) and an attitude (ESTIMATE trusted, or MOCAP
trusted with a fresh pose); BLIND_DESCENT needs the IMU and the ESTIMATE; DISARM needs nothing. When the action
asked for cannot run on the trusted sources, the next stronger one that can is flown (LAND -> BLIND_DESCENT ->
DISARM); a DISARM reached this way is reported as NO_ATTITUDE ("no trusted attitude source left"), the least
damage when nothing can tell the vehicle which way is up (a multirotor with a wrong attitude flies itself into the
ground with its motors on). The attitude loop flies on the estimate while it is trusted, else on the mocap
attitude; touchdown detection uses only what the action trusts (the position loop's height on LAND, the
accelerometer in the blind descent).

MOCAP_LATENCY descends blind rather than landing on the position loop because the position loop cannot fly on
late poses: a 4 ms -> 150 ms step mid-hover landed by LAND on the late poses crashes at 300 ms (2.3 m/s) where the
blind descent lands at 0.43-0.45 m/s from every step of 60-300 ms (lockstep SITL, seed 1; README "Failsafes").
Like every landing it latches: a delay that falls back under the limit is said, and the descent goes on. With the
estimate already not trusted (flying on the mocap attitude) the late mocap is the last attitude source: it lands on
it (a gyro drifting 1 rad/s, then an 80 ms delay: 0.95 m/s; distrusting mocap there disarmed at 0.9 m, 4.1 m/s).

Every transition is reported through `on_event(text)` (log + STATUSTEXT) and recorded in `history`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Callable

from flightstack.control.gains import FtsmcGains, com_reach_bound
from flightstack.messages import Quat
from flightstack.rotation import tilt_between as _tilt_between


class Action(IntEnum):
    NONE = 0
    HOLD = 1
    LAND = 2
    BLIND_DESCENT = 3
    DISARM = 4


class Failsafe(IntEnum):
    """Failsafe kinds; the value is what the flight log records (0 = none)."""

    NONE = 0
    MOCAP_GAP = 1
    MOCAP_LOST = 2
    IMU_FAILED = 3
    ESTIMATOR_DIVERGED = 4
    GEOFENCE = 5
    LOOP_OVERRUN = 6
    SLIDING_FAULT = 7
    LINK_LOST = 8
    TIPOVER = 9
    KILL = 10
    MOCAP_INCONSISTENT = 11
    AUTHORITY_LOST = 12
    NO_ATTITUDE = 13  # the action asked for cannot run on the trusted sources: disarm (see the module docstring)
    OUTPUT_FAILED = 14  # the PWM writes keep failing: the outputs are not what the loop commands
    MOCAP_LATENCY = 15  # the poses arrive too late for the position loop (safety.mocap_latency_max_s)


class Source(IntFlag):
    """What the vehicle can trust. IMU: gyro and accelerometer samples; ESTIMATE: the attitude estimator's output;
    MOCAP: mocap poses (position and attitude); ACTUATORS: full control authority of the motors."""

    NONE = 0
    IMU = 1
    ESTIMATE = 2
    MOCAP = 4
    ACTUATORS = 8


ALL_SOURCES = Source.IMU | Source.ESTIMATE | Source.MOCAP | Source.ACTUATORS
#: The sources the estimate-vs-mocap comparison needs, as a plain int (an IntFlag `|` or `&` builds an enum
#: member through Python code, ~1 µs here and ~10 µs on a Pi, several per tick): see _AND.
_ATTITUDE_INPUTS = int(Source.ESTIMATE | Source.MOCAP | Source.IMU)
#: The per-tick trust checks (here, in the supervisor and in the vehicle's ticks), in one place: int's own `&` on
#: Source values (the same bits as Source.__and__, without building an enum member) and the sources as plain-int
#: module names (a global is one lookup; Source.X goes through the enum class, ~0.1 µs here). `not
#: bits_and(monitor.distrusted, IMU_BIT)` is `monitor.trusts(Source.IMU)` without the call.
bits_and = int.__and__
IMU_BIT, ESTIMATE_BIT, MOCAP_BIT, ACTUATORS_BIT = (int(Source.IMU), int(Source.ESTIMATE), int(Source.MOCAP),
                                                   int(Source.ACTUATORS))
_AND, _ESTIMATE, _MOCAP, _ACTUATORS = bits_and, ESTIMATE_BIT, MOCAP_BIT, ACTUATORS_BIT
#: the members `attitude_source` returns
_SRC_NONE, _SRC_ESTIMATE, _SRC_MOCAP = Source.NONE, Source.ESTIMATE, Source.MOCAP
_LATE = Failsafe.MOCAP_LATENCY  # (checked every position tick)
_acos = math.acos

#: failsafe kind -> (the action it asks for, the sources it declares bad)
POLICY: dict[Failsafe, tuple[Action, Source]] = {
    Failsafe.MOCAP_GAP: (Action.HOLD, Source.NONE),
    Failsafe.MOCAP_LOST: (Action.BLIND_DESCENT, Source.MOCAP),
    Failsafe.MOCAP_INCONSISTENT: (Action.BLIND_DESCENT, Source.MOCAP),
    Failsafe.IMU_FAILED: (Action.LAND, Source.IMU | Source.ESTIMATE),
    Failsafe.ESTIMATOR_DIVERGED: (Action.LAND, Source.ESTIMATE),
    Failsafe.AUTHORITY_LOST: (Action.LAND, Source.ACTUATORS),
    Failsafe.GEOFENCE: (Action.LAND, Source.NONE),
    Failsafe.LOOP_OVERRUN: (Action.LAND, Source.NONE),
    Failsafe.SLIDING_FAULT: (Action.LAND, Source.NONE),
    Failsafe.LINK_LOST: (Action.HOLD, Source.NONE),  # LAND once lost for link_hold_s
    Failsafe.TIPOVER: (Action.DISARM, Source.NONE),
    Failsafe.KILL: (Action.DISARM, Source.NONE),
    Failsafe.NO_ATTITUDE: (Action.DISARM, Source.NONE),
    Failsafe.OUTPUT_FAILED: (Action.DISARM, Source.ACTUATORS),
    Failsafe.MOCAP_LATENCY: (Action.BLIND_DESCENT, Source.MOCAP),
}

#: failsafe transitions kept in `FailsafeMonitor.history` (the oldest go first; a flight has a handful)
HISTORY_MAX = 1000

#: the pose delay must stay above safety.mocap_latency_max_s this long (s) before MOCAP_LATENCY (a stamped delay is
#: already the floor of 0.1-0.2 s of poses, flightstack/estimate/latency.py: a burst of late poses is not a delay)
MOCAP_LATENCY_HOLD_S = 0.2
#: the mocap heading's disagreement with the gyro must last this long (s): one outlier frame's heading, taken back by
#: the next pose, is not a rigid body that turned (supervise/heading.py)
MOCAP_HEADING_HOLD_S = 0.05

#: failsafes that end by themselves when their condition clears (all others latch until disarmed on the ground)
CLEARS_BY_ITSELF = frozenset({Failsafe.MOCAP_GAP, Failsafe.LINK_LOST})


@dataclass(frozen=True)
class SafetyParams:
    """Thresholds (SI), one per key of the YAML's `safety:` section (`mocap_fresh_s` is `mocap.timeout_s`): built by
    `flightstack.runtime.build.safety_params`, so the schema (flightstack/config/schema.py) holds the only
    defaults and ranges. `sliding_trigger`/`sliding_band` are |s| in rad/s (attitude); `mocap_max_rate_rads` is
    the attitude change between consecutive poses above which they are inconsistent."""

    mocap_fresh_s: float
    mocap_ride_through_s: float
    blind_descent_mps: float
    imu_max_consecutive_failures: int
    imu_stuck_samples: int
    tipover_tilt_rad: float
    tipover_time_s: float
    geofence_min_m: tuple[float, float, float]
    geofence_max_m: tuple[float, float, float]
    overrun_window_s: float
    overrun_max_per_window: int
    estimator_divergence_rad: float
    estimator_divergence_time_s: float
    sliding_trigger: float
    sliding_band: float
    sliding_slack_s: float
    link_hold_s: float
    mocap_innovation_m: float
    mocap_innovation_time_s: float
    mocap_max_rate_rads: float
    mocap_latency_max_s: float = 0.05
    # the mocap heading's accumulated disagreement with the gyro above which mocap is blamed (rad; supervise/heading.py)
    mocap_heading_error_rad: float = math.radians(10.0)
    # The reach-time bound's CoM torque (not under `safety:`: vehicle.com_torque_rads2 and the position loop's tilt
    # limit): ((m g h_z / Ixx, m g h_y / Ixx), (m g h_z / Iyy, m g h_x / Iyy)) [rad/s^2] for roll and pitch.
    sliding_com_rads2: tuple[tuple[float, float], ...] = ()
    sliding_tilt_max_rad: float = 0.0


class Detector:
    """Condition that must hold continuously for `hold_s` before it fires."""

    __slots__ = ("hold_s", "since")

    def __init__(self, hold_s: float):
        self.hold_s = hold_s
        self.since: float | None = None

    def update(self, condition: bool, t_s: float) -> bool:
        if not condition:
            self.since = None
            return False
        if self.since is None:
            self.since = t_s
        return t_s - self.since >= self.hold_s

    def reset(self) -> None:
        self.since = None


class SlidingHealth:
    """The paper's reach-time bound (15) as a fault detector for one finite-time axis.

    When |s| rises above `trigger`, the bound T(s0) of (15) says when |s| must be back in the band; if it is not
    back by T + slack, the axis has lost authority (actuator loss, saturation, model mismatch). The bound is
    `com_reach_bound` (flightstack/control/gains.py), the one `gains reach-time --delta auto` prints: delta from
    the vehicle's CoM torque `com` = (m g h_z / I, m g h_y / I) [rad/s^2] (19), and the reaching condition (21)
    over |tilt| <= tilt_max_rad (the position loop's tilt limit).

    Where the bound cannot hold for an onset (|s0| at or below the floor of (21): the CoM torque can hold s
    there whatever the reaching law does; or delta unbounded), no deadline is set for it: a deadline the theory
    does not give would land a healthy vehicle on a heavy centre of mass. The onset is counted in `unbounded`
    and told once per flight by the monitor (event log, STATUSTEXT); loss of authority there is the authority
    monitor's and the tip-over's to catch. With Table 2's gains and Table 1's CoM the floor is 0.65 rad/s (roll,
    30 deg tilt limit), below the shipped trigger of 1 rad/s: every onset is covered."""

    __slots__ = ("gains", "trigger", "band", "slack_s", "deadline_s", "s0", "bound_s", "com", "tilt_max_rad",
                 "unbounded", "reason")

    def __init__(self, gains: FtsmcGains, trigger: float, band: float, slack_s: float,
                 com: tuple[float, float] = (0.0, 0.0), tilt_max_rad: float = 0.0):
        self.gains, self.trigger, self.band, self.slack_s = gains, trigger, band, slack_s
        self.com, self.tilt_max_rad = com, tilt_max_rad
        self.deadline_s: float | None = None
        self.s0 = 0.0
        self.bound_s = math.inf
        self.unbounded = 0  # onsets the bound could not be set for
        self.reason = ""  # why, for the last of them

    def _arm(self, a: float, t_s: float) -> None:
        self.s0 = a
        b = com_reach_bound(self.gains, a, self.com[0], self.com[1], self.tilt_max_rad)
        self.bound_s = b.time_s
        if b.holds:
            self.deadline_s = t_s + b.time_s + self.slack_s
        else:
            self.deadline_s = None
            self.unbounded += 1
            self.reason = b.reason

    def update(self, s: float, t_s: float) -> bool:
        a = abs(s)
        if self.deadline_s is None:
            if a > self.trigger and a > self.s0:
                self._arm(a, t_s)
            elif a < self.band:
                self.s0 = 0.0  # back in the band: the next excursion is a new onset
            return False
        if a < self.band:
            self.deadline_s = None
            self.s0 = 0.0
            return False
        if a > self.s0:  # a bigger disturbance: the bound restarts from it
            self._arm(a, t_s)
            if self.deadline_s is None:
                return False
        return t_s > self.deadline_s

    def reset(self) -> None:
        self.deadline_s = None
        self.s0 = 0.0


def sliding_checks(gains: Sequence[FtsmcGains], p: SafetyParams) -> list[SlidingHealth]:
    """One SlidingHealth per finite-time axis flying (roll, pitch), with its CoM coefficients of p.sliding_com_rads2
    ((0, 0) past their end) and the tilt envelope p.sliding_tilt_max_rad."""
    com = p.sliding_com_rads2
    return [SlidingHealth(g, p.sliding_trigger, p.sliding_band, p.sliding_slack_s,
                          com[i] if i < len(com) else (0.0, 0.0), p.sliding_tilt_max_rad)
            for i, g in enumerate(gains)]


@dataclass(frozen=True)
class AuthorityParams:
    """Loss-of-authority detector (SI). residual_rads2: |commanded - measured| roll/pitch angular acceleration that
    counts as unexplained (at least); time_s: how long it must coincide with saturation; filter_hz: the low-pass
    applied to both sides (second order); noise_factor, noise_window_s: the threshold rises to noise_factor x the
    residual's RMS over noise_window_s; motor_time_constant_s: the motors' first-order lag applied to the command (thrust follows the pulse with
    this lag, so the measured response does too)."""

    residual_rads2: float = 9.0
    time_s: float = 0.1
    filter_hz: float = 5.0
    motor_time_constant_s: float = 0.03
    noise_factor: float = 3.0
    noise_window_s: float = 2.0


class AuthorityMonitor:
    """Loss of control authority: the angular acceleration the allocation says it commands against the one the gyro
    measures, while the allocation (or the attitude controller's output limit) is saturated.

    The command is the allocator's *achieved* (U2, U3) [rad/s^2] passed through the motors' first-order lag; the
    measurement is the backward difference of the body rates. Both go through the same second-order low-pass (two
    first-order stages at `filter_hz`: a derivative of gyro noise needs the second order), so the filter delay
    cancels in their difference, the residual r. A motor that lost thrust, a broken prop or a torque the motors
    cannot match shows as a residual that persists while the controller is already at its limit; a weaker motor that
    the integrators compensate (a residual without saturation) is flown on. The threshold is the larger of
    `residual_rads2` and `noise_factor` times the residual's own RMS (averaged over `noise_window_s`, frozen while
    the condition holds), so a vibrating vehicle does not trip it. The condition must accumulate `time_s` (a leaky
    timer: it drains at the rate it fills, so a flickering saturation flag does not reset it).

    Measured in SITL (hover, seed 1; see the README's failsafe section for the sweep): a motor at 50 % gives
    |r| ~ 14 rad/s^2 within 0.15 s of onset and saturates; fault-free flights stay far below the threshold while
    saturated.

    `motor_columns` are the allocation's (roll, pitch) effectiveness per motor [rad/s^2 per N]; they name the
    motor whose thrust deficit best explains the residual, for the log."""

    __slots__ = ("p", "motor_columns", "_lag", "_lp", "_prev_w", "_primed", "_score", "_ms", "residual",
                 "threshold", "_filter_tau_s")

    def __init__(self, params: AuthorityParams, motor_columns: Sequence[tuple[float, float]] = ()):
        self.p = params
        self._filter_tau_s = 1.0 / (2.0 * math.pi * params.filter_hz)  # of the low-pass (s), once, not per tick
        self.motor_columns = tuple(motor_columns)
        self.reset()

    def reset(self) -> None:
        self._lag = [0.0, 0.0]
        self._lp = [0.0] * 8  # two stages x (command roll, pitch, rate roll, pitch)
        self._prev_w = [0.0, 0.0]
        self._primed = False
        self._score = 0.0
        self._ms = 0.0  # mean square of the residual
        self.residual = (0.0, 0.0)
        self.threshold = self.p.residual_rads2

    def update(self, u_roll: float, u_pitch: float, rate_x: float, rate_y: float, saturated: bool,
               dt: float) -> bool:
        """One attitude tick: achieved U2, U3 [rad/s^2], body rates [rad/s], saturation, dt [s]. True = lost."""
        if not dt > 0.0:
            return False
        p = self.p
        lag, lp = self._lag, self._lp
        km = dt / (p.motor_time_constant_s + dt)
        kf = dt / (self._filter_tau_s + dt)
        # the state in locals, stored back once: the same updates (x += k (u - x)) without a subscript per term
        l0, l1 = lag
        l0 += km * (u_roll - l0)
        l1 += km * (u_pitch - l1)
        lag[0], lag[1] = l0, l1
        if self._primed:
            ax = (rate_x - self._prev_w[0]) / dt
            ay = (rate_y - self._prev_w[1]) / dt
        else:
            ax = ay = 0.0
            self._primed = True
            lp[0] = lp[4] = l0
            lp[1] = lp[5] = l1
        self._prev_w[0], self._prev_w[1] = rate_x, rate_y
        # two first-order stages on (command roll, pitch, rate roll, pitch), written out (every attitude tick)
        c0, c1, a0, a1, c4, c5, a6, a7 = lp
        c0 += kf * (l0 - c0)
        c4 += kf * (c0 - c4)
        c1 += kf * (l1 - c1)
        c5 += kf * (c1 - c5)
        a0 += kf * (ax - a0)
        a6 += kf * (a0 - a6)
        a1 += kf * (ay - a1)
        a7 += kf * (a1 - a7)
        lp[:] = (c0, c1, a0, a1, c4, c5, a6, a7)
        rx, ry = c4 - a6, c5 - a7
        self.residual = (rx, ry)
        r2 = rx * rx + ry * ry
        # max()/min() written as the comparisons they make (the first argument wins a tie or a NaN)
        floor, noisy = p.residual_rads2, p.noise_factor * math.sqrt(self._ms)
        thr = noisy if noisy > floor else floor
        self.threshold = thr
        if saturated and r2 > thr * thr:
            self._score += dt
        else:
            drained = self._score - dt
            self._score = drained if drained > 0.0 else 0.0
            w = dt / p.noise_window_s
            self._ms += (w if w < 1.0 else 1.0) * (r2 - self._ms)
        return self._score >= p.time_s

    def suspect_motor(self) -> int | None:
        """The motor (index) whose thrust deficit best explains the residual, or None."""
        rx, ry = self.residual
        best, best_i = 0.0, None
        for i, (cx, cy) in enumerate(self.motor_columns):
            n2 = cx * cx + cy * cy
            if n2 > 0.0:
                deficit = (cx * rx + cy * ry) / n2  # N of thrust missing on motor i, least squares
                if deficit > best:
                    best, best_i = deficit, i
        return best_i


class _LateState:
    """The monitor's MOCAP_LATENCY state: the hold over the limit, the last delay checked (s) and whether it was
    followed by the sender's stamps, and whether a delay back under the limit was said."""

    __slots__ = ("above", "latency_s", "stamped", "back_said")

    def __init__(self) -> None:
        self.above = Detector(MOCAP_LATENCY_HOLD_S)
        self.reset()

    def reset(self) -> None:
        self.above.reset()
        self.latency_s = math.nan
        self.stamped = False
        self.back_said = False


_ESCALATION = (Action.HOLD, Action.LAND, Action.BLIND_DESCENT, Action.DISARM)


class FailsafeMonitor:
    """Explicit failsafe states and transitions, composed by the trust table of the module docstring. The runtime
    calls the `check_*` methods from its ticks and applies `action` with the attitude from `attitude_source`;
    `reset()` when disarmed on the ground."""

    def __init__(self, params: SafetyParams, sliding: list[SlidingHealth] | None = None,
                 on_event: Callable[[str], None] | None = None):
        self.p = params
        self.sliding = sliding or []
        self.say = on_event if on_event is not None else (lambda text: None)
        self.state = Failsafe.NONE  # the kind that decides the action flown now
        self.action = Action.NONE
        self.active: dict[Failsafe, Action] = {}  # kind -> the action it asks for now
        self.distrusted = Source.NONE
        self.history: deque[tuple[float, str, str]] = deque(maxlen=HISTORY_MAX)  # (t, failsafe, action)
        self._mocap_fresh = True
        self._tip = Detector(params.tipover_time_s)
        self._diverged = Detector(params.estimator_divergence_time_s)
        self._innovation = Detector(params.mocap_innovation_time_s)
        self._heading = Detector(MOCAP_HEADING_HOLD_S)
        self._overrun_times: deque[float] = deque()
        self._link_lost_since: float | None = None
        self._late = _LateState()

    # ------------------------------------------------------------------------------------------------ trust

    @property
    def trusted(self) -> Source:
        return ALL_SOURCES & ~self.distrusted

    def trusts(self, source: Source) -> bool:
        return not _AND(self.distrusted, source)

    @property
    def attitude_source(self) -> Source:
        """What the attitude loop flies on now: Source.ESTIMATE while it is trusted, else Source.MOCAP (the mocap
        attitude, trusted and fresh), else Source.NONE (nothing: the resolution disarms)."""
        d = self.distrusted
        if not _AND(d, _ESTIMATE):
            return _SRC_ESTIMATE
        if not _AND(d, _MOCAP) and self._mocap_fresh:
            return _SRC_MOCAP
        return _SRC_NONE

    @property
    def attitude_from_mocap(self) -> bool:
        d = self.distrusted
        return bool(_AND(d, _ESTIMATE)) and not _AND(d, _MOCAP) and self._mocap_fresh

    @property
    def yaw_released(self) -> bool:
        """Control authority lost: the allocation gives yaw up so that roll, pitch and thrust keep every motor."""
        return bool(_AND(self.distrusted, _ACTUATORS))

    def _can_run(self, action: Action) -> bool:
        d = self.distrusted
        if action in (Action.HOLD, Action.LAND):
            attitude = not d & Source.ESTIMATE or (not d & Source.MOCAP and self._mocap_fresh)
            return not d & Source.MOCAP and attitude
        if action == Action.BLIND_DESCENT:
            return not d & (Source.IMU | Source.ESTIMATE)
        return True

    # ------------------------------------------------------------------------------------------ transitions

    def _enter(self, kind: Failsafe, t_s: float, detail: str, action: Action | None = None,
               bad: Source | None = None) -> None:
        """Activate (or update) a failsafe kind and recompute the action from every active kind (`action`, `bad`:
        instead of the kind's POLICY entry)."""
        want, declared = POLICY[kind]
        if action is not None:
            want = action
        if bad is None:
            bad = declared
        new = kind not in self.active or self.active[kind] != want
        self.active[kind] = want
        newly_bad = bad & ~self.distrusted
        self.distrusted |= bad
        if new or newly_bad:
            self._resolve(t_s, kind, detail)

    def _clear(self, kind: Failsafe, t_s: float, text: str) -> None:
        if kind in self.active:
            del self.active[kind]
            self.say(text)
            self._resolve(t_s, None, "")

    def _resolve(self, t_s: float, cause: Failsafe | None, detail: str) -> None:
        if not self.active:  # the last self-clearing failsafe ended (said by the caller; history keeps entries)
            self.state, self.action = Failsafe.NONE, Action.NONE
            return
        kind = max(self.active, key=lambda k: (self.active[k], k == cause))
        want = self.active[kind]
        action = next(a for a in _ESCALATION if a >= want and self._can_run(a))
        if action > want:
            bad = ", ".join(s.name.lower() for s in Source if s and self.distrusted & s) or "none"
            detail = (f"{kind.name.lower().replace('_', ' ')} asks for {want.name.lower().replace('_', ' ')}, "
                      f"which cannot run on the trusted sources (not trusted: {bad})"
                      + (f"; {detail}" if detail else ""))
            if action == Action.DISARM:
                kind = Failsafe.NO_ATTITUDE
                self.active[kind] = action  # latched: a disarm in the air is not undone
        changed = (kind, action) != (self.state, self.action)
        self.state, self.action = kind, action
        if changed or (cause is not None and kind != Failsafe.NO_ATTITUDE):
            shown = cause if cause is not None and kind != Failsafe.NO_ATTITUDE else kind
            self.history.append((t_s, shown.name, action.name))
            self.say(f"FAILSAFE {shown.name.lower().replace('_', ' ')}: {action.name.lower().replace('_', ' ')}"
                     + (f" ({detail})" if detail else ""))

    def reset(self) -> None:
        """Disarmed on the ground: clear everything but the record."""
        if self.state != Failsafe.NONE:
            self.say("failsafe cleared")
        self.state, self.action = Failsafe.NONE, Action.NONE
        self.active.clear()
        self.distrusted = Source.NONE
        self._mocap_fresh = True
        self._tip.reset()
        self._diverged.reset()
        self._innovation.reset()
        self._heading.reset()
        self._overrun_times.clear()
        self._link_lost_since = None
        self._late.reset()
        for s in self.sliding:
            s.reset()

    def kill(self, t_s: float) -> None:
        self._enter(Failsafe.KILL, t_s, "kill switch")

    # ----------------------------------------------------------------------------------------------- checks

    def check_mocap(self, t_s: float, age_s: float) -> None:
        fresh = age_s <= self.p.mocap_fresh_s
        if fresh != self._mocap_fresh:
            self._mocap_fresh = fresh
            if self.active and not self.distrusted & Source.MOCAP:
                self._resolve(t_s, None, "")  # flying on the mocap attitude depends on fresh poses
        if fresh:
            if self.active:  # (the common tick: nothing active, nothing to clear)
                self._clear(Failsafe.MOCAP_GAP, t_s, "mocap back: failsafe cleared")
            return
        if age_s <= self.p.mocap_ride_through_s:
            if Failsafe.MOCAP_GAP not in self.active and not self.distrusted & Source.MOCAP:
                self._enter(Failsafe.MOCAP_GAP, t_s, f"no pose for {age_s * 1000:.0f} ms: riding through")
            return
        self._enter(Failsafe.MOCAP_LOST, t_s, f"no pose for {age_s:.2f} s")

    def check_imu(self, t_s: float, consecutive_failures: int, same_samples: int, finite: bool,
                  mocap_fresh: bool = True) -> None:
        reason = None
        if consecutive_failures >= self.p.imu_max_consecutive_failures:
            reason = f"{consecutive_failures} consecutive failed or implausible reads (I2C errors, glitches)"
        elif same_samples >= self.p.imu_stuck_samples:
            reason = f"data stuck for {same_samples} samples"
        elif not finite:
            reason = "non-finite data"
        if reason is not None and Failsafe.IMU_FAILED not in self.active:
            self._mocap_fresh = self._mocap_fresh and mocap_fresh
            on_mocap = not self.distrusted & Source.MOCAP and self._mocap_fresh
            self._enter(Failsafe.IMU_FAILED, t_s,
                        reason + ("; flying on the mocap attitude" if on_mocap else "; no mocap attitude either"))

    def check_attitude(self, t_s: float, tilt_rad: float, est_vs_mocap_rad: float | None,
                       mocap_innovation_m: float = 0.0) -> None:
        """Tip-over, and the estimate disagreeing with the mocap attitude. Which one is wrong? Mocap positions
        that the accelerometer cannot explain, or poses arriving later than `mocap_latency_max_s` (the last delay
        `check_latency` was given, before its hold ran out), blame mocap (descend blind on the estimator); otherwise the
        estimator is blamed and the attitude loop flies on the mocap attitude while landing. Once either is
        distrusted there is nothing left to compare."""
        if self._tip.update(tilt_rad > self.p.tipover_tilt_rad, t_s):
            self._enter(Failsafe.TIPOVER, t_s, f"tilt {math.degrees(tilt_rad):.0f} deg")
        if est_vs_mocap_rad is None or _AND(self.distrusted, _ATTITUDE_INPUTS):
            self._diverged.reset()
            return
        if self._diverged.update(est_vs_mocap_rad > self.p.estimator_divergence_rad, t_s):
            self._blame_divergence(t_s, est_vs_mocap_rad, mocap_innovation_m)

    def _blame_divergence(self, t_s: float, est_vs_mocap_rad: float, mocap_innovation_m: float) -> None:
        detail = f"estimate {math.degrees(est_vs_mocap_rad):.0f} deg from mocap"
        if self._late.latency_s > self.p.mocap_latency_max_s:  # late poses pulled the estimate: mocap blamed
            self._enter_late(t_s, "; " + detail)
        elif mocap_innovation_m > 0.5 * self.p.mocap_innovation_m:
            self._enter(Failsafe.MOCAP_INCONSISTENT, t_s, detail + f", mocap {mocap_innovation_m:.2f} m from "
                                                                   "the inertial prediction: mocap blamed")
        else:
            self._enter(Failsafe.ESTIMATOR_DIVERGED, t_s, detail + ": flying on the mocap attitude")

    def check_flight(self, t_s: float, estimate_q: Quat, mocap_q: Quat | None, mocap_innovation_m: float,
                     new_overruns: int, sliding_s: Sequence[float]) -> None:
        """One armed attitude tick's `check_attitude` (the tilt of the attitude the loop flies on, `attitude_source`:
        rotation.py `tilt_of`; the estimate against the mocap attitude, `tilt_between`), `check_overruns` and
        `check_sliding`, in one call: the same expressions and decisions, the detectors' common tick (nothing held,
        nothing over its threshold) written out. It runs 200 times a second (ten times the cost on a Pi), and the
        six calls and two detector updates it replaces were most of the supervisor's share of the tick."""
        d, p = self.distrusted, self.p
        if not _AND(d, _ESTIMATE):
            q: Quat | None = estimate_q
        elif not _AND(d, _MOCAP) and self._mocap_fresh:
            q = mocap_q if mocap_q is not None else estimate_q
        else:
            q = None  # nothing to measure the tilt with; the monitor is disarming anyway
        if q is None:
            tilt = 0.0
        else:
            x, y = q[1], q[2]
            c = 1.0 - 2.0 * (x * x + y * y)
            c = c if c < 1.0 else 1.0
            tilt = _acos(c if c > -1.0 else -1.0)
        between = None if mocap_q is None else _tilt_between(estimate_q, mocap_q)
        tip = self._tip  # Detector.update written out
        if tilt > p.tipover_tilt_rad:
            if tip.since is None:
                tip.since = t_s
            if t_s - tip.since >= tip.hold_s:
                self._enter(Failsafe.TIPOVER, t_s, f"tilt {math.degrees(tilt):.0f} deg")
        else:
            tip.since = None
        div = self._diverged
        if between is None or _AND(self.distrusted, _ATTITUDE_INPUTS) or not between > p.estimator_divergence_rad:
            div.since = None
        elif div.update(True, t_s):
            self._blame_divergence(t_s, between, mocap_innovation_m)
        if new_overruns or self._overrun_times:
            self.check_overruns(t_s, new_overruns)
        for det, s in zip(self.sliding, sliding_s):
            a = abs(s)
            if det.deadline_s is None and not a > det.trigger:  # SlidingHealth.update's common tick
                if a < det.band:
                    det.s0 = 0.0
            else:
                self._check_slide(det, s, t_s)

    def check_mocap_consistency(self, t_s: float, innovation_m: float) -> None:
        """Mocap positions that the accelerometer cannot explain (a wrong axis mapping, a swapped rigid body):
        stop trusting mocap and descend blind."""
        if self._innovation.update(innovation_m > self.p.mocap_innovation_m, t_s):
            self._enter(Failsafe.MOCAP_INCONSISTENT, t_s,
                        f"mocap {innovation_m:.2f} m from the inertial prediction: check the axis mapping")

    def check_mocap_rate(self, t_s: float, rate_rads: float) -> None:
        """The mocap attitude turned between two consecutive poses faster than any vehicle can (a changed axis
        convention, a swapped rigid body): mocap is not trusted, whether or not the IMU is there to compare."""
        if rate_rads > self.p.mocap_max_rate_rads:
            self._enter(Failsafe.MOCAP_INCONSISTENT, t_s,
                        f"mocap attitude jumped at {rate_rads:.0f} rad/s between poses: check the axis mapping")

    def check_mocap_heading(self, t_s: float, disagreement_rad: float, noise_floor_rad: float = 0.0) -> None:
        """The mocap heading turned away from the gyro's by more than `mocap_heading_error_rad` (accumulated with
        a 10 s memory, supervise/heading.py) for MOCAP_HEADING_HOLD_S: a heading the vehicle did not fly (a wrong or
        re-defined rigid body). noise_floor_rad: the limit is at least this (the gyro noise's own random walk).
        Mocap is blamed: the estimator's yaw, pulled towards it, is what the position loop turns its tilt by."""
        lim = self.p.mocap_heading_error_rad
        if self._heading.update(abs(disagreement_rad) > (lim if lim > noise_floor_rad else noise_floor_rad), t_s):
            self._enter(Failsafe.MOCAP_INCONSISTENT, t_s,
                        f"mocap heading {math.degrees(disagreement_rad):+.0f} deg off the gyro's: mocap blamed "
                        "(a wrong or re-defined rigid body?)")

    def check_authority(self, t_s: float, lost: bool, detail: str = "") -> None:
        if lost:
            self._enter(Failsafe.AUTHORITY_LOST, t_s, detail or "commanded and measured angular acceleration "
                                                                 "disagree while saturated")

    def check_latency(self, t_s: float, latency_s: float, stamped: bool) -> None:
        """The pose delay in flight (s; NaN: not known): above `mocap_latency_max_s` for MOCAP_LATENCY_HOLD_S the
        position loop flies on poses too late for it. Latched like every landing (PX4 does not un-trigger a land):
        a delay that falls back under the limit is said once, and the descent goes on."""
        late = self._late
        late.latency_s, late.stamped = latency_s, stamped
        over = latency_s > self.p.mocap_latency_max_s  # NaN compares False
        if self.active and _LATE in self.active:  # (the common tick: nothing active)
            if not over and latency_s == latency_s and not late.back_said:
                late.back_said = True
                self.say(f"mocap latency back to {latency_s * 1e3:.0f} ms: the failsafe descent goes on")
            return
        above = late.above
        if (over or above.since is not None) and above.update(over, t_s):  # the common tick: neither
            self._enter_late(t_s, "")

    def _enter_late(self, t_s: float, detail: str) -> None:
        latency_s, stamped = self._late.latency_s, self._late.stamped
        how = "by the poses' sender stamps" if stamped else "against the gyro"
        text = (f"mocap latency {latency_s * 1e3:.0f} ms ({how}) above safety.mocap_latency_max_s "
                f"({self.p.mocap_latency_max_s * 1e3:.0f} ms){detail}")
        if _AND(self.distrusted, _ESTIMATE):
            # Already flying on the mocap attitude (the estimate is not trusted): taking mocap away too would leave
            # no attitude (NO_ATTITUDE: motors off in the air). The late mocap is the least bad source left: land
            # on it, now, with the degraded tilt limit.
            self._enter(Failsafe.MOCAP_LATENCY, t_s, text + ": landing on the late mocap (the estimate is not "
                        "trusted either)", Action.LAND, Source.NONE)
            return
        self._enter(Failsafe.MOCAP_LATENCY, t_s, text + ": descending without mocap")

    def check_geofence(self, t_s: float, position_m: tuple[float, float, float]) -> None:
        lo, hi = self.p.geofence_min_m, self.p.geofence_max_m
        x, y, z = position_m
        if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]:  # inside (every position tick)
            return
        for i in range(3):
            if not lo[i] <= position_m[i] <= hi[i]:
                self._enter(Failsafe.GEOFENCE, t_s, f"{'xyz'[i]} = {position_m[i]:.2f} m outside "
                                                    f"[{lo[i]:g}, {hi[i]:g}]")
                return

    def check_overruns(self, t_s: float, new_overruns: int) -> None:
        times = self._overrun_times
        if not new_overruns and not times:  # the common tick: nothing to count, nothing to age out
            return
        for _ in range(new_overruns):
            times.append(t_s)
        w = self.p.overrun_window_s
        while times and times[0] < t_s - w:
            times.popleft()
        if len(times) > self.p.overrun_max_per_window:
            self._enter(Failsafe.LOOP_OVERRUN, t_s, f"{len(times)} overruns in {w:g} s")

    def check_sliding(self, t_s: float, s_values: tuple[float, ...]) -> None:
        for det, s in zip(self.sliding, s_values):
            self._check_slide(det, s, t_s)

    def _check_slide(self, det: SlidingHealth, s: float, t_s: float) -> None:
        told = det.unbounded
        fired = det.update(s, t_s)
        if det.unbounded != told and told == 0:  # the first onset the bound cannot cover: said once
            self.say(f"sliding check: no reach-time bound for |s| = {abs(s):.2f}: {det.reason}")
        if fired:
            self._enter(Failsafe.SLIDING_FAULT, t_s,
                        f"|s| = {abs(s):.2f} not in band {t_s - det.deadline_s + det.bound_s + det.slack_s:.2f} s"
                        f" after onset; bound (15) {det.bound_s:.2f} s")
            det.reset()

    def check_output(self, t_s: float, consecutive_failures: int) -> None:
        """The PWM writes failed `consecutive_failures` times in a row: the motors hold whatever the PCA9685 last
        latched, which the loops no longer control."""
        self._enter(Failsafe.OUTPUT_FAILED, t_s, f"{consecutive_failures} PWM writes failed in a row")

    def set_sliding_gains(self, gains: Sequence[FtsmcGains]) -> None:
        """The reach-time bound (15) of the finite-time gains that fly now (roll, pitch); [] when the attitude
        controller flying is not the finite-time one."""
        self.sliding = sliding_checks(gains, self.p)

    def check_link(self, t_s: float, lost: bool) -> None:
        if not lost:
            if self.active.get(Failsafe.LINK_LOST) == Action.HOLD:
                self._clear(Failsafe.LINK_LOST, t_s, "link back: failsafe cleared")
            self._link_lost_since = None
            return
        if self._link_lost_since is None:
            self._link_lost_since = t_s
        lost_s = t_s - self._link_lost_since
        self._enter(Failsafe.LINK_LOST, t_s, f"lost for {lost_s:.1f} s",
                    Action.LAND if lost_s >= self.p.link_hold_s else Action.HOLD)


def tilt_from_accel(accel: tuple[float, float, float]) -> float:
    """Tilt (rad) implied by a specific-force reading at rest."""
    ax, ay, az = accel
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if n == 0.0:
        return math.pi
    return math.acos(max(-1.0, min(1.0, az / n)))


@dataclass(frozen=True)
class PreArmLimits:
    max_tilt_rad: float = math.radians(10.0)
    max_gyro_rads: float = 0.1
    max_estimator_error_rad: float = math.radians(3.0)
    max_mocap_age_s: float = 0.05
    min_mocap_rate_hz: float = 50.0
    max_mocap_tilt_error_rad: float = math.radians(5.0)
    max_mocap_yaw_rate_error_rads: float = 0.2
    max_lateness_p99_us: float = 2000.0
    max_mocap_latency_s: float = 0.1


def prearm_failures(lim: PreArmLimits, *, imu_ok: bool, gyro_calibrated: bool, accel: tuple[float, float, float],
                    gyro: tuple[float, float, float], est_tilt_rad: float, mocap_age_s: float,
                    mocap_rate_hz: float, mocap_tilt_rad: float | None, mocap_yaw_rate_rads: float | None,
                    lateness_p99_us: float, overruns_recent: int, failsafe: Failsafe,
                    inside_geofence: bool, mocap_latency_s: float = math.nan,
                    mocap_stamped_latency_s: float = math.nan) -> list[str]:
    """Every reason the vehicle must not arm now, in words a pilot reads (empty list: clear to arm).

    mocap_latency_s: the pose delay measured against the gyro (NaN: no motion yet); mocap_stamped_latency_s: the
    delay followed by the poses' sender stamps (estimate/latency.py StampLatency; NaN: the source stamps nothing),
    which sees a delay that grew on a still vehicle (a congested link, the backlog of a stalled process) that the
    in-flight check (MOCAP_LATENCY) would otherwise meet at the first armed tick."""
    out = []
    if not imu_ok:
        out.append("IMU not healthy")
    if not gyro_calibrated:
        out.append("gyro not calibrated")
    accel_tilt = tilt_from_accel(accel)
    if abs(est_tilt_rad - accel_tilt) > lim.max_estimator_error_rad:
        out.append(f"estimator not converged ({math.degrees(abs(est_tilt_rad - accel_tilt)):.1f} deg from "
                   "the accelerometer)")
    if mocap_age_s > lim.max_mocap_age_s:
        out.append("no fresh mocap pose" if math.isinf(mocap_age_s) else
                   f"mocap pose {mocap_age_s * 1000:.0f} ms old")
    elif mocap_rate_hz < lim.min_mocap_rate_hz:
        out.append(f"mocap rate {mocap_rate_hz:.0f} Hz < {lim.min_mocap_rate_hz:.0f} Hz")
    if mocap_tilt_rad is not None and abs(mocap_tilt_rad - accel_tilt) > lim.max_mocap_tilt_error_rad:
        out.append(f"mocap tilt {math.degrees(mocap_tilt_rad):.0f} deg disagrees with the accelerometer "
                   f"({math.degrees(accel_tilt):.0f} deg): check the mocap axis mapping")
    gz = gyro[2]
    if mocap_yaw_rate_rads is not None and abs(mocap_yaw_rate_rads - gz) > lim.max_mocap_yaw_rate_error_rads:
        out.append(f"mocap yaw rate {mocap_yaw_rate_rads:+.2f} rad/s disagrees with the gyro ({gz:+.2f}): "
                   "check the mocap axis mapping")
    if lateness_p99_us > lim.max_lateness_p99_us or overruns_recent > 0:
        out.append(f"loop timing: p99 lateness {lateness_p99_us:.0f} µs, {overruns_recent} overruns")
    gnorm = math.sqrt(gyro[0] ** 2 + gyro[1] ** 2 + gyro[2] ** 2)
    if gnorm > lim.max_gyro_rads or accel_tilt > lim.max_tilt_rad:
        out.append(f"vehicle not still and level (tilt {math.degrees(accel_tilt):.0f} deg, "
                   f"rate {gnorm:.2f} rad/s)")
    if failsafe != Failsafe.NONE:
        out.append(f"in failsafe {failsafe.name.lower()}")
    if not inside_geofence:
        out.append("outside the geofence")
    if mocap_latency_s > lim.max_mocap_latency_s:  # NaN (not yet measured: no motion so far) compares False
        out.append(f"mocap latency {mocap_latency_s * 1e3:.0f} ms (measured against the gyro) above "
                   f"safety.prearm.max_mocap_latency_s ({lim.max_mocap_latency_s * 1e3:.0f} ms): shorten the mocap "
                   "link (wired, less processing), then turn the vehicle by hand for a few seconds to re-measure")
    elif mocap_stamped_latency_s > lim.max_mocap_latency_s:
        out.append(f"mocap latency {mocap_stamped_latency_s * 1e3:.0f} ms (by the poses' sender stamps) above "
                   f"safety.prearm.max_mocap_latency_s ({lim.max_mocap_latency_s * 1e3:.0f} ms)")
    return out
