"""`--fault` arguments: every number finite and in its kind's range, refused before the flight in one line; and
an exception inside the simulated world (not the flight code) ends the flight with one line and the summary,
even when the world cannot run on to rest."""

from __future__ import annotations

import pytest

from flightstack.tools.cli import main
from sim.world.faults import ARG_RANGES, Fault, FaultSpecError, parse_fault


@pytest.mark.parametrize("spec", [
    "torque@3:1:nan", "torque@3:1:1e6", "wind-gust@3:1:1e300", "mocap-jump@3:1:1e308", "mocap-jump@3:1:inf",
    "motor-efficiency@3::-1", "motor-efficiency@3::1.5", "gyro-bias@3:1:-inf", "loop-stall@3::1e9",
    "mocap-spin@3:1:nan", "mocap-restart@3::-1", "mocap-delay@3::6000",
    "mocap-loss@nan", "mocap-loss@inf", "mocap-loss@3:nan", "mocap-loss@3:inf", "mocap-loss@1e12",
    "mocap-loss@3:1:7", "i2c-nack@3:1:x",
])
def test_a_fault_number_out_of_its_range_is_refused(spec: str) -> None:
    with pytest.raises(FaultSpecError, match="--fault"):
        parse_fault(spec)


@pytest.mark.parametrize("kind", sorted(ARG_RANGES))
def test_each_kinds_range_ends_are_accepted(kind: str) -> None:
    low, high, _ = ARG_RANGES[kind]
    for value in (low, high):
        assert float(parse_fault(f"{kind}@3:1:{value!r}").arg) == value


def test_the_command_refuses_a_nan_fault_in_one_line_before_flying(capsys) -> None:
    rc = main(["sitl", "--lockstep", "--mission", "hover", "--fault", "torque@3:1:nan", "--mocap-port", "0"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "torque" in err and "-100 to 100" in err


@pytest.fixture
def nan_world(monkeypatch):
    """sim.sitl.Sitl flying a NaN torque (a fault built directly, past the parser, as a program may): the plant's
    state turns NaN and the emulated MPU-9250 raises, in flight and again when the world would run on."""
    import sim.sitl as S

    class NanTorque(S.Sitl):
        def __init__(self, *a, **kw):
            kw["faults"] = [Fault("torque", 4.0, 1.0, "nan")]
            super().__init__(*a, **kw)

    monkeypatch.setattr(S, "Sitl", NanTorque)


def test_an_exception_in_the_world_is_one_line_and_the_summary_not_a_traceback(capsys, nan_world) -> None:
    rc = main(["sitl", "--lockstep", "--mission", "hover", "--duration", "6", "--mocap-port", "0"])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err, captured.err
    assert rc == 1
    assert "exception in the simulated world (ValueError: NaN reached the MPU-9250 model" in captured.err
    assert "could not run on to rest" in captured.err
    assert "FAILED (error in the simulated world)" in captured.out
