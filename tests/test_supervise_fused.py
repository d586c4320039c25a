"""The attitude tick's fused supervisor checks against the separate checks they replace: the same decisions.

`FailsafeMonitor.check_flight` is `check_attitude` (with the tilt of `attitude_source` and `tilt_between`),
`check_overruns` and `check_sliding` written out in one call (flightstack/supervise/failsafe.py). Random episodes
(tip-overs, estimate-vs-mocap divergence, overrun bursts, sliding excursions, IMU and mocap failures that move the
attitude source) drive two monitors, one each way; after every tick their states, actions, trust, history, events
and detectors must be equal."""

from __future__ import annotations

import math
import random

import pytest

from flightstack.config import default_config_path, load_config
from flightstack.control.gains import FtsmcGains
from flightstack.rotation import euler_to_quat, tilt_between, tilt_of
from flightstack.runtime.build import safety_params
from flightstack.supervise.failsafe import Failsafe, FailsafeMonitor, Source, sliding_checks

CFG = load_config([default_config_path()])
GAINS = [FtsmcGains(kp1=6.0, alpha=1.0, kp2=10.0, ki=0.5, kd=0.2, beta=0.9)] * 2


def _monitor() -> tuple[FailsafeMonitor, list[str]]:
    said: list[str] = []
    p = safety_params(CFG)
    return FailsafeMonitor(p, sliding_checks(GAINS, p), on_event=said.append), said


def _separate(m: FailsafeMonitor, t: float, est_q, mocap_q, innovation: float, new_overruns: int, sliding) -> None:
    """What `Supervisor.flight` called before the checks were fused."""
    source = m.attitude_source
    if source == Source.NONE:
        tilt = 0.0
    else:
        tilt = tilt_of(mocap_q) if source == Source.MOCAP and mocap_q is not None else tilt_of(est_q)
    m.check_attitude(t, tilt, tilt_between(est_q, mocap_q) if mocap_q is not None else None, innovation)
    m.check_overruns(t, new_overruns)
    if sliding:
        m.check_sliding(t, sliding)


def _state(m: FailsafeMonitor, said: list[str]) -> tuple:
    dets = tuple((d.deadline_s, d.s0, d.unbounded, d.bound_s) for d in m.sliding)
    return (m.state, m.action, int(m.distrusted), dict(m.active), list(m.history), list(said), m._tip.since,
            m._diverged.since, tuple(m._overrun_times), dets)


def _episode(rng: random.Random, steps: int, fault: str):
    """Noise everywhere, and one fault (`fault`) switched on and off in spells long enough to fire it."""
    roll = pitch = yaw = 0.0
    offset = slide = 0.0
    for i in range(steps):
        t = 10.0 + i * 0.005
        on = (i // 800) % 2 == 1  # the fault's spells: 4 s off, 4 s on (a held |s| fires after ~3.4 s)
        roll = (2.0 if on and fault == "tip" else 0.0) + rng.gauss(0.0, 0.02)
        offset = 0.8 if on and fault == "diverge" else 0.0
        slide = 3.0 if on and fault == "sliding" else 0.0
        pitch += rng.gauss(0.0, 0.01)
        yaw += rng.gauss(0.0, 0.01)
        est_q = euler_to_quat(roll, pitch, yaw)
        mocap_q = None if rng.random() < 0.1 else euler_to_quat(roll + offset, pitch, yaw)
        innovation = rng.choice((0.0, 0.01, 0.3))
        overruns = 1 if rng.random() < (0.2 if on and fault == "overrun" else 0.002) else 0
        sliding = (slide if slide else rng.gauss(0.0, 0.3), rng.gauss(0.0, 0.8))  # a held |s| past its bound
        imu_fail = fault == "imu" and rng.random() < 0.003
        gaps = fault in ("imu", "none")  # mocap gaps and losses (elsewhere they would end the episode early)
        mocap_age = rng.choice((0.01,) * 200 + (0.3, 2.0)) if gaps else 0.01
        yield t, est_q, mocap_q, innovation, overruns, sliding, imu_fail, mocap_age


FAULTS = ("tip", "diverge", "overrun", "sliding", "imu", "none")


@pytest.mark.parametrize("seed", range(12))
def test_check_flight_decides_as_the_separate_checks(seed: int) -> None:
    rng = random.Random(seed)
    fault = FAULTS[seed % len(FAULTS)]
    (a, said_a), (b, said_b) = _monitor(), _monitor()
    kinds: set[Failsafe] = set()
    for t, est_q, mocap_q, innovation, overruns, sliding, imu_fail, mocap_age in _episode(rng, 3200, fault):
        for m in (a, b):  # what else of the tick moves the attitude source
            m.check_mocap(t, mocap_age)
            if imu_fail:
                m.check_imu(t, 100, 0, True)
        _separate(a, t, est_q, mocap_q, innovation, overruns, sliding)
        b.check_flight(t, est_q, mocap_q, innovation, overruns, sliding)
        assert _state(a, said_a) == _state(b, said_b), t
        kinds.update(a.active)
    assert kinds, "the episode raised no failsafe: it tests nothing"  # (mocap gaps at least)


def test_episodes_reach_the_checks_they_stand_for() -> None:
    """Across the seeds, every check check_flight fuses raised its failsafe at least once."""
    seen: set[Failsafe] = set()
    for seed, fault in enumerate(FAULTS):
        rng = random.Random(seed)
        m, _ = _monitor()
        for t, est_q, mocap_q, innovation, overruns, sliding, imu_fail, mocap_age in _episode(rng, 3200, fault):
            m.check_mocap(t, mocap_age)
            if imu_fail:
                m.check_imu(t, 100, 0, True)
            m.check_flight(t, est_q, mocap_q, innovation, overruns, sliding)
            seen.update(kind for kind, _ in m.active.items())
            seen.update(Failsafe[name] for _, name, _ in m.history if name in Failsafe.__members__)
    for kind in (Failsafe.TIPOVER, Failsafe.LOOP_OVERRUN, Failsafe.SLIDING_FAULT):
        assert kind in seen, (kind, seen)
    assert {Failsafe.ESTIMATOR_DIVERGED, Failsafe.MOCAP_INCONSISTENT} & seen, seen


def _supervisor():
    from flightstack.config.build import build_allocator
    from flightstack.runtime.build import build_supervisor

    said: list[str] = []
    return build_supervisor(CFG, build_allocator(CFG), said.append), said


def _actuation_state(sup, said: list[str]) -> tuple:
    a, m = sup.authority, sup.monitor
    return (sup._output_failures, sup.degraded, m.state, m.action, int(m.distrusted), list(m.history), list(said),
            a._score, a._ms, a.residual, a.threshold, tuple(a._lp), tuple(a._lag))


@pytest.mark.parametrize("seed", range(6))
def test_actuation_is_output_then_the_authority_check(seed: int) -> None:
    """The vehicle's armed tick calls Supervisor.actuation where it called output and then, if the IMU and the
    actuators were still trusted, authority_check: the same supervisor after every tick, with failed PWM writes
    (OUTPUT_FAILED, which distrusts the actuators in the middle of the tick), saturation and loss of authority."""
    from flightstack.supervise.failsafe import ACTUATORS_BIT, IMU_BIT

    rng = random.Random(seed)
    (a, said_a), (b, said_b) = _supervisor(), _supervisor()
    both = IMU_BIT | ACTUATORS_BIT
    outcomes: set = set()
    for i in range(3000):
        t = 10.0 + i * 0.005
        failing = (i // 500) % 3 == 2 and seed % 2 == 0  # even seeds: spells of (mostly) failing writes
        write_ok = rng.random() > (0.95 if failing else 0.0)
        weak = (i // 400) % 2 == 1 and seed % 2 == 1  # odd seeds: spells of a weak motor (rates do not follow)
        u2, u3 = (30.0 if weak else 0.0) + rng.gauss(0.0, 5.0), rng.gauss(0.0, 5.0)
        achieved = (9.81, u2, u3, 0.0)
        body = (0.0, rng.gauss(0.0, 0.05), 0.0)
        saturated = weak or rng.random() < 0.2
        height = rng.choice((0.02,) + (1.0,) * 40)  # now and then on the ground (the check resets)
        # reference: output, then the trust test, then the authority check
        trusted = not (int(a.monitor.distrusted) & both)
        a.output(t, True, write_ok)
        if trusted and not (int(a.monitor.distrusted) & both):
            a.authority_check(t, achieved, u2, u3, saturated, body, height, 0.005)
        # the vehicle now: the trust test first, output + authority_check in one call
        if not (int(b.monitor.distrusted) & both):
            b.actuation(t, write_ok, achieved, u2, u3, saturated, body, height, 0.005)
        else:
            b.output(t, True, write_ok)
        assert _actuation_state(a, said_a) == _actuation_state(b, said_b), i
        outcomes.update(a.monitor.active)
    assert Failsafe.OUTPUT_FAILED in outcomes or Failsafe.AUTHORITY_LOST in outcomes, outcomes
