"""`flightstack replay`: a SITL flight's recorded raw inputs (BASE.inputs.bin) fed back through the unmodified stack
reproduce every tick's outputs bit for bit; a changed configuration changes them where expected."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import pytest

from flightstack.config.loader import load_docs, read_yaml
from flightstack.io.inputs import MAGIC, RecordingError, load_inputs
from flightstack.setpoints.missions import builtin_mission
from flightstack.tools.cli import main
from flightstack.tools.replay_cli import replay
from sim.sitl import Sitl
from sim.world.faults import parse_fault

ROOT = Path(__file__).resolve().parents[1]
NATNET = {"mocap": {"source": "natnet", "axes": "yup"}, "sim": {"mocap": {"protocol": "natnet", "axes": "yup"}}}


def _fly(tmp_path: Path, mission: str = "hover", overlay: dict | None = None, faults=(), duration_s=None,
         seed: int = 1) -> tuple[Path, dict]:
    base = ROOT / "config" / "quad.yaml"
    cfg = load_docs([(base, read_yaml(base))] + ([("overlay", overlay)] if overlay else []))
    sitl = Sitl(cfg, builtin_mission(mission), seed=seed, faults=[parse_fault(f) for f in faults],
                log_dir=tmp_path)
    s = sitl.run(duration_s=duration_s, timeout_s=120.0)
    return Path(str(sitl.flight_log.base) + ".inputs.bin"), s


def _replay(path: Path, *overlays: dict):
    rec = load_inputs(path)
    cfg = load_docs([("recorded", rec.header["config"])] + [(f"overlay{i}", o) for i, o in enumerate(overlays)])
    cmp, stack = replay(rec, cfg)
    return rec, cmp, stack


@pytest.mark.parametrize("case", ["demo", "hover-duration-i2c-nack-natnet"])
def test_replay_of_a_sitl_flight_is_bit_identical(tmp_path, case):
    """The demo mission (take-off, hold, go-to, land: it ends by itself), and a NatNet hover stopped by --duration
    (the SITL's landing command is replayed) with I2C NACKs on the IMU (recorded failed reads)."""
    if case == "demo":
        path, s = _fly(tmp_path, "demo")
        assert s["ok"], s
    else:
        path, s = _fly(tmp_path, "hover", NATNET, faults=("i2c-nack@5:0.02",), duration_s=5.0)
        assert s["imu"]["failures"] > 0 and s["stopped_at_duration"]
    rec, cmp, stack = _replay(path)
    assert len(rec.ticks) > 2000 and rec.reads and rec.mocap
    assert cmp.k == len(rec.ticks)
    assert cmp.differing == 0, cmp.first
    assert stack.report().mocap_counters.accepted == s["mocap"]["accepted"]
    if case != "demo":
        assert rec.commands == [(rec.commands[0][0], "request_landing", "--duration reached")]


def test_replay_with_changed_gains_differs_where_expected(tmp_path):
    path, _ = _fly(tmp_path, "hover", duration_s=4.0)
    # attitude gains: the attitude loop's outputs change from the first armed tick on, the estimate does not.
    # kp1 80 saturates the replayed motors within the 4 s hover; 60 did on the hover flown with the
    # 2.5 Hz velocity observer without a bias state and no longer does on the one flown with the shipped observer
    _, att, _ = _replay(path, {"control": {"attitude": {"ftsmc": {"roll": {"kp1": 80.0}}}}})
    assert att.differing > 0 and att.first[1] == "attitude" and att.first[2].startswith(("u", "axes"))
    assert "attitude.euler_rad" not in att.max_diff and "attitude.q_wxyz" not in att.max_diff  # open loop
    assert att.max_diff["attitude.pulses_us"] > 10.0
    assert att.saturated_first["replayed"] is not None
    assert (att.saturated_first["recorded"] is None or
            att.saturated_first["replayed"] < att.saturated_first["recorded"])
    # a position gain only: the position loop diverges first
    _, pos, _ = _replay(path, {"control": {"position": {"ftsmc": {"x": {"kp1": 3.0}}}}})
    assert pos.differing > 0 and pos.first[1] == "position"


def test_replay_command_line(tmp_path, capsys):
    path, _ = _fly(tmp_path, "hover", duration_s=4.0)
    base = str(path)[: -len(".inputs.bin")]
    assert main(["replay", base, "--check"]) == 0
    assert "identical: every tick's outputs bit for bit" in capsys.readouterr().out
    overlay = tmp_path / "gains.yaml"
    overlay.write_text("control:\n  attitude:\n    ftsmc:\n      roll:\n        kp1: 60.0\n")
    assert main(["replay", base, "--config", str(overlay), "--check"]) == 3
    out = capsys.readouterr().out
    assert "different:" in out and "allocation first saturated" in out
    assert main(["replay", str(tmp_path / "nothing")]) == 1
    assert "no inputs recording" in capsys.readouterr().err
    cut = tmp_path / "cut.inputs.bin"
    cut.write_bytes(path.read_bytes()[:-7])
    assert main(["replay", str(cut)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "truncated record" in err and len(err.splitlines()) == 1


def test_a_file_that_is_not_a_recording_is_refused(tmp_path):
    p = tmp_path / "x.inputs.bin"
    p.write_bytes(b"hello")
    with pytest.raises(RecordingError, match="not an inputs recording"):
        load_inputs(p)


def _with_header(raw: bytes) -> bytes:
    return MAGIC + struct.pack("<I", len(raw)) + raw


@pytest.mark.parametrize("make, fragment", [
    (lambda p: os.mkfifo(p), "it is a FIFO"),  # reading it blocked `flightstack replay` for ever
    (lambda p: p.symlink_to("/dev/zero"), "it is a character device"),
    (lambda p: p.write_bytes(_with_header(b"[" * 100_000 + b"]" * 100_000)), "header at byte"),  # a traceback
    (lambda p: p.write_bytes(_with_header(b"[1, 2]")), "recorded configuration"),  # KeyError in replay
    (lambda p: p.write_bytes(_with_header(b'{"config": 3}')), "recorded configuration"),
])
def test_a_hostile_recording_is_one_clear_error(tmp_path, make, fragment):
    p = tmp_path / "x.inputs.bin"
    make(p)
    with pytest.raises(RecordingError, match=fragment) as exc:
        load_inputs(p)
    assert "\n" not in str(exc.value)
