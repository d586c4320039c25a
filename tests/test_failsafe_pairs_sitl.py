"""Two faults at once, flown in lockstep SITL (hover at 1 m, the second fault 0.5 s after the first).

For every ordered pair of fault kinds (and a few triples) the vehicle ends disarmed, and where a safe action exists
it lands without a crash (the plant's rule: touchdown under 2 m/s and 60 deg). Where the two faults leave no
trusted attitude (the IMU or the estimate gone, and mocap gone) the stack disarms at once and says why
(NO_ATTITUDE): that is the least damage, motors off, rather than flying a wrong attitude into the ground.

Known limits, measured and kept visible here rather than hidden (README, failsafe section):
- a gyro that drifts *after* mocap is lost (mocap-loss / mocap-axes, then gyro-bias): nothing left can see it —
  the accelerometer of a multirotor reads thrust, not gravity — and the blind descent flies the wrong attitude;
- the IMU lost, then the flight process frozen for 200 ms (i2c-nack / imu-stuck, then loop-stall): the attitude
  loop, flying on mocap alone, does not recover from the open-loop interval in 1 m;
- a motor at 50 % and a 5 m/s gust, in either order: the landing touches down at the crash limit (gust first:
  2.28 m/s);
- the IMU lost, then the mocap poses 100 ms late (i2c-nack, then mocap-delay): the landing on the late mocap attitude
  alone tips over at touchdown (1.3 m/s, 103 deg);
- the mocap poses late, then a motor at 50 % (mocap-delay, then motor-efficiency): the blind descent touches down at
  2.04 m/s.

A PCA9685 that refuses writes (pwm-nack) is OUTPUT_FAILED -> DISARM whatever else happens: the chip keeps its last
pulses, so the disarmed pulse is written until it acknowledges one (README "Safety"); from 1 m that is a fall, and
the pairs with it are held to the disarm and the disarmed pulse at exit, not to a soft landing.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission
from sim.world.faults import parse_fault
from sim.sitl import Sitl

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("mocap-loss", "mocap-axes", "i2c-nack", "imu-stuck", "gyro-bias", "motor-efficiency", "wind-gust",
         "torque", "loop-stall")
#: every kind `--fault` offers (sim/world/faults.py): the slow matrix flies every ordered pair of them
ALL_KINDS = KINDS + ("mocap-jump", "mocap-spin", "mocap-flip", "mocap-restart", "mocap-delay", "pwm-nack", "gcs-loss", "imu-glitch")
#: faults after which mocap is blamed (not trusted any more)
MOCAP_BLAMED = ("mocap-loss", "mocap-axes", "mocap-jump", "mocap-spin", "mocap-delay")
# the IMU (or the estimate) gone first, then mocap blamed: a spin needs the gyro to be seen and is landed on, a late
# mocap is landed on by design (README, MOCAP_LATENCY); mocap blamed first, then the IMU gone
# (a flipped frame too: with no trusted estimate to tell an outlier from a lasting flip, every jump distrusts mocap)
NO_ATTITUDE = {(a, b) for a in ("i2c-nack", "imu-stuck", "gyro-bias")
               for b in ("mocap-loss", "mocap-axes", "mocap-jump", "mocap-flip")}
NO_ATTITUDE |= {(b, a) for a in ("i2c-nack", "imu-stuck") for b in MOCAP_BLAMED}
KNOWN_LIMITS = {(m, "gyro-bias") for m in MOCAP_BLAMED} | {
    ("i2c-nack", "loop-stall"), ("imu-stuck", "loop-stall"), ("motor-efficiency", "wind-gust"),
    ("wind-gust", "motor-efficiency"), ("i2c-nack", "mocap-delay"), ("mocap-delay", "motor-efficiency")}
# The cases: each must now end in the right state.
NAMED = [("mocap-axes", "i2c-nack"), ("gyro-bias", "mocap-loss"), ("i2c-nack", "mocap-axes"),
         ("mocap-loss", "torque"), ("gyro-bias", "torque")]


def fly(*faults: str, seed: int = 1):
    cfg = load_config([ROOT / "config" / "quad.yaml"])
    specs = [parse_fault(f"{kind}@{6.0 + 0.5 * i}") if "@" not in kind else parse_fault(kind)
             for i, kind in enumerate(faults)]
    sitl = Sitl(cfg, builtin_mission("hover"), seed=seed, faults=specs)
    return sitl, sitl.run(timeout_s=60.0)


def check(pair: tuple[str, ...], s: dict) -> None:
    kinds = [f["failsafe"] for f in s["failsafes"]]
    if tuple(pair[:2]) in KNOWN_LIMITS:  # the run may end at the impact (armed then): the exit path's pulse only
        assert max(s["outputs_at_exit_us"]) <= 1000.5, (pair, kinds)
        return
    assert not s["armed_at_end"], (pair, kinds)
    if "pwm-nack" in pair:  # the module docstring: disarmed (the chip that refuses every write keeps its pulses)
        assert "OUTPUT_FAILED" in kinds and any(f["action"] == "DISARM" for f in s["failsafes"]), (pair, kinds)
        return
    if not kinds:  # disturbances the loops rode out: the mission itself must have ended well
        assert s["ok"], (pair, s["touchdowns"])
        return
    if tuple(pair[:2]) in NO_ATTITUDE:
        assert kinds[-1] == "NO_ATTITUDE" and s["failsafes"][-1]["action"] == "DISARM", (pair, kinds)
        assert max(s["outputs_at_exit_us"]) <= 1000.5
        return
    assert not s["crashed"], (pair, kinds, s["crash_reason"], s["touchdowns"])
    assert "NO_ATTITUDE" not in kinds, (pair, kinds)
    assert s["touchdowns"] and s["touchdowns"][0]["speed_mps"] < 2.0, (pair, s["touchdowns"])


@pytest.mark.parametrize("pair", NAMED, ids="+".join)
def test_named_fault_pairs_end_in_the_right_state(pair):
    _, s = fly(*pair)
    check(pair, s)


def test_a_motor_at_half_thrust_is_caught_within_0_3_s_and_lands_softly():
    _, s = fly("motor-efficiency@6::0.5")
    onset = next(f["t_s"] for f in s["faults"] if f["event"] == "motor-efficiency started")
    lost = next(f for f in s["failsafes"] if f["failsafe"] == "AUTHORITY_LOST")
    assert lost["action"] == "LAND" and lost["t_s"] - onset <= 0.3
    assert not s["crashed"] and s["touchdowns"][0]["speed_mps"] < 1.0


def test_a_motor_at_30_percent_does_the_least_damage_and_says_why():
    sitl, s = fly("motor-efficiency@6::0.3")
    onset = next(f["t_s"] for f in s["faults"] if f["event"] == "motor-efficiency started")
    lost = next(f for f in s["failsafes"] if f["failsafe"] == "AUTHORITY_LOST")
    assert lost["t_s"] - onset <= 0.3
    # landing with yaw released beats both flying on (3.05 m/s, 31 deg before this detector) and cutting the
    # motors at 1 m (a 4.4 m/s fall); the log names the weak motor. The touchdown speed of a spinning vehicle on
    # three good motors scatters with the seed around 1.9 m/s (seeds 1-3: 2.05, 1.67, 2.02 m/s with the
    # mocap-attitude estimator; 1.92, 1.68, 2.13 before it), so the claim is on the mean of three seeds.
    speeds = [s["touchdowns"][0]["speed_mps"]] + [fly("motor-efficiency@6::0.3", seed=k)[1]["touchdowns"][0]["speed_mps"]
                                                  for k in (2, 3)]
    assert max(speeds) < 3.05 and sum(speeds) / 3 < 2.0, speeds
    said = " ".join(sitl.messages)
    assert "authority lost" in said and "motor 1 weakest" in said and "yaw released" in said


@pytest.mark.parametrize("pair", [("mocap-spin", "wind-gust"), ("torque", "mocap-spin"), ("mocap-spin", "i2c-nack")],
                         ids="+".join)
def test_a_mocap_heading_spin_with_a_second_fault_ends_in_the_right_state(pair):
    # before the in-flight heading check each of these hit the ground at 3-6 m/s (the divergence check blamed the
    # estimate and landed on the spinning mocap attitude); the third is NO_ATTITUDE: motors off, said why
    _, s = fly(*pair)
    check(pair, s)
    assert s["failsafes"][0]["failsafe"] == "MOCAP_INCONSISTENT"


@pytest.mark.slow
@pytest.mark.parametrize("pair", list(itertools.permutations(ALL_KINDS, 2)), ids="+".join)
def test_every_ordered_pair_of_faults(pair):
    _, s = fly(*pair)
    check(pair, s)


@pytest.mark.slow
@pytest.mark.parametrize("triple", [("i2c-nack", "mocap-loss", "motor-efficiency"),
                                    ("mocap-loss", "torque", "wind-gust"),
                                    ("gyro-bias", "torque", "motor-efficiency"),
                                    ("motor-efficiency", "mocap-loss", "wind-gust")], ids="+".join)
def test_triples_that_matter(triple):
    _, s = fly(*triple)
    check(triple, s)
