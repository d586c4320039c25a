"""The inputs recorder's packed tick records (`InputRecorder.snapshot`, `_Flattener`) and reads: the same bytes as
the generic path (`tick(loop, tick_outputs(tick_record(snapshot)))`), for every tick of a real flight and for a
record whose shape changed after its flattener was compiled."""

from __future__ import annotations

import struct
from pathlib import Path

from flightstack.config.loader import load_docs, read_yaml
from flightstack.io.inputs import InputRecorder, load_inputs, tick_outputs, tick_record
from flightstack.setpoints.missions import builtin_mission
from sim.sitl import Sitl

ROOT = Path(__file__).resolve().parents[1]


def _bytes(recorder: InputRecorder, record) -> bytes:
    recorder._buf.clear()
    record()
    return bytes(recorder._buf)


def _snapshots(seconds: float) -> list:
    base = ROOT / "config" / "quad.yaml"
    sitl = Sitl(load_docs([(base, read_yaml(base))]), builtin_mission("demo"), seed=1)
    snaps: list = []
    sitl.hooks.append(lambda task: snaps.append(sitl.stack.snapshot))
    sitl.run(duration_s=seconds, timeout_s=60.0)
    return snaps


def test_packed_tick_records_are_the_generic_bytes_on_every_tick_of_a_flight(tmp_path):
    snaps = _snapshots(4.0)  # the take-off: armed, the setpoints and the sliding variables move
    assert {s.loop for s in snaps} == {"attitude", "position"} and any(s.armed for s in snaps)
    fast, generic = InputRecorder(tmp_path / "a", {}), InputRecorder(tmp_path / "b", {})
    for snap in snaps:
        want = _bytes(generic, lambda: generic.tick(snap.loop, tick_outputs(tick_record(snap))))
        assert _bytes(fast, lambda: fast.snapshot(snap)) == want
    assert fast.ticks == generic.ticks == len(snaps) and fast.records == generic.records


def test_a_record_of_another_shape_takes_the_generic_path(tmp_path):
    snap = next(s for s in _snapshots(0.5) if s.loop == "attitude")
    rec = InputRecorder(tmp_path / "a", {})
    rec.snapshot(snap)  # compiles the attitude record's flattener (4 motors)
    for changed in (snap.attitude._replace(thrust_n=snap.attitude.thrust_n + (1.5,)),  # one motor more
                    snap.attitude._replace(pulses_us=()),  # a tuple emptied
                    snap.attitude._replace(imu_failures=(1, 2)),  # a number become a tuple
                    snap.attitude._replace(euler_rad=0.25)):  # a tuple become a number
        other = snap._replace(attitude=changed)
        want = _bytes(rec, lambda: rec.tick("attitude", tick_outputs(tick_record(other))))
        assert _bytes(rec, lambda: rec.snapshot(other)) == want


def test_reads_mocap_and_ticks_load_back(tmp_path):
    snap = next(s for s in _snapshots(0.5) if s.loop == "position")
    rec = InputRecorder(tmp_path / "r", {"config": {}})
    rec.open()
    rec.read(0x68, 0x3B, [1, 2, 255])
    rec.read(0x40, 0x06, None, 121)
    rec.mocap(2.25, memoryview(b"\xfd\x01pose"), ("10.0.0.7", 1511))
    rec.snapshot(snap)
    rec.close(1.5)
    loaded = load_inputs(rec.path)
    assert loaded.reads == [(0x68, 0x3B, bytes([1, 2, 255]), 0), (0x40, 0x06, None, 121)]
    (loop, values), = loaded.ticks
    want = tick_outputs(tick_record(snap))  # NaN before the first pose: compared as bytes
    assert loop == "position" and struct.pack(f"<{len(want)}d", *values) == struct.pack(f"<{len(want)}d", *want)
    assert loaded.mocap == [(2.25, b"\xfd\x01pose", ("10.0.0.7", 1511))]
    assert loaded.end_s == 1.5
