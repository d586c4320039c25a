"""Flight log: record layout, round trip, crash (SIGKILL) behaviour, torn records, and the real FlightStack."""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from flightstack.io.flightlog import (
    FlightLogWriter,
    LogError,
    attitude_columns,
    base_path,
    load_events,
    load_log,
    position_columns,
    read_header,
    run_metadata,
    stream_dtype,
)
from flightstack.messages import AttitudeSetpoint, AttitudeTick, AxisTrace, Pose, PositionSetpoint, PositionTick, Snapshot

ATT_DT, POS_DT = 1.0 / 200.0, 1.0 / 120.0  # section IV: attitude loop 200 Hz, position loop 120 Hz


def _axis(base: float) -> AxisTrace:
    return AxisTrace(eps=base + 0.1, s=base + 0.2, s_int=base + 0.3, s_dot=base + 0.4, u=base + 0.5)


def fake_stack(k: int, n_motors: int = 4) -> tuple[Snapshot, SimpleNamespace, SimpleNamespace]:
    """A snapshot whose every value is distinct and a function of k (tick number), so a column read back
    identifies the field it came from; and the two loops' tasks (lateness, compute)."""
    t_att, t_pos = k * ATT_DT, k * POS_DT
    f = float(k)
    sp_att = AttitudeSetpoint(t_pos, f + 0.07, f + 0.08, f + 0.09, f + 9.81)
    pose = None if k == 0 else Pose(t_pos - 0.004, t_pos, k, (f + 0.15, f + 0.16, f + 0.17), (1, 0, 0, 0))
    att = AttitudeTick(
        t_s=t_att, euler_rad=(f + 0.01, f + 0.02, f + 0.03), body_rates_rads=(f + 0.04, f + 0.05, f + 0.06),
        q_wxyz=(1.0, 0.0, 0.0, 0.0), setpoint=sp_att, axes=(_axis(f + 10), _axis(f + 20), _axis(f + 30)),
        u=(f + 0.11, f + 0.12, f + 0.13, f + 0.14), thrust_n=tuple(f + 1.0 + i for i in range(n_motors)),
        pulses_us=tuple(1000.0 + f + i for i in range(n_motors)), saturated=k % 3 == 0,
        accel_mps2=(0.0, 0.0, 9.81), gyro_rads=(0.0, 0.0, 0.0), imu_consecutive_failures=0, imu_failures=0,
        attitude_source=2)
    pos = PositionTick(
        t_s=t_pos, pose_position_m=(math.nan,) * 3 if pose is None else pose.position_m,
        pose_age_s=math.nan if pose is None else t_pos - pose.t_s, position_m=(0.0, 0.0, 0.0),
        velocity_mps=(f + 0.18, f + 0.19, f + 0.21),
        setpoint=PositionSetpoint((f + 0.22, f + 0.23, f + 0.24), (f + 0.25, f + 0.26, f + 0.27), yaw_rad=0.5),
        axes=(_axis(f + 40), _axis(f + 50), _axis(f + 60)), virtual_u_mps2=(f + 0.28, f + 0.29, f + 0.31),
        u1_mps2=sp_att.u1_mps2, tilt_limited=True, thrust_limited=False, phase="hold")
    snap = Snapshot("attitude", t_att, k % 2 == 1, 3, 2, att, pos)
    att_task = SimpleNamespace(last_lateness_us=f + 0.5, last_compute_us=f + 0.6)
    pos_task = SimpleNamespace(last_lateness_us=f + 0.7, last_compute_us=f + 0.8)
    return snap, att_task, pos_task


def expected_attitude(k: int, n_motors: int = 4) -> dict[str, float]:
    s, task, _ = fake_stack(k, n_motors)
    a = s.attitude
    sp = a.setpoint
    out = {"t": a.t_s, "armed": float(s.armed), "failsafe": 3.0, "roll": a.euler_rad[0],
           "pitch": a.euler_rad[1], "yaw": a.euler_rad[2], "p": a.body_rates_rads[0], "q": a.body_rates_rads[1],
           "r": a.body_rates_rads[2], "sp_roll": sp.roll_rad, "sp_pitch": sp.pitch_rad,
           "sp_yaw": sp.yaw_rad, "sp_u1": sp.u1_mps2, "u1": a.u[0], "u2": a.u[1],
           "u3": a.u[2], "u4": a.u[3], "saturated": float(a.saturated), "lateness_us": task.last_lateness_us,
           "compute_us": task.last_compute_us}
    for name, ax in zip(("roll", "pitch", "yaw"), a.axes):
        out.update({f"eps_{name}": ax.eps, f"s_{name}": ax.s, f"s_int_{name}": ax.s_int, f"s_dot_{name}": ax.s_dot})
    out.update({"u2_cmd": a.axes[0].u, "u3_cmd": a.axes[1].u, "u4_cmd": a.axes[2].u})
    for i in range(n_motors):
        out[f"thrust{i}"] = a.thrust_n[i]
        out[f"pulse{i}_us"] = a.pulses_us[i]
    return out


def expected_position(k: int) -> dict[str, float]:
    s, _, task = fake_stack(k)
    ps = s.position
    sp = ps.setpoint
    out = {"t": ps.t_s, "armed": float(s.armed),
           "vx": ps.velocity_mps[0], "vy": ps.velocity_mps[1], "vz": ps.velocity_mps[2],
           "sp_x": sp.position_m[0], "sp_y": sp.position_m[1], "sp_z": sp.position_m[2],
           "sp_vx": sp.velocity_mps[0], "sp_vy": sp.velocity_mps[1], "sp_vz": sp.velocity_mps[2], "sp_yaw": 0.5,
           "ux": ps.virtual_u_mps2[0], "uy": ps.virtual_u_mps2[1], "uz": ps.virtual_u_mps2[2],
           "u1": ps.u1_mps2, "tilt_limited": 1.0, "thrust_limited": 0.0,
           "lateness_us": task.last_lateness_us, "compute_us": task.last_compute_us}
    if k != 0:
        out.update({"x": ps.pose_position_m[0], "y": ps.pose_position_m[1], "z": ps.pose_position_m[2],
                    "pose_age": ps.pose_age_s})
    for name, ax in zip(("x", "y", "z"), ps.axes):
        out.update({f"eps_{name}": ax.eps, f"s_{name}": ax.s, f"s_int_{name}": ax.s_int, f"s_dot_{name}": ax.s_dot})
    return out


def write_ticks(w: FlightLogWriter, t_end_s: float, n_motors: int = 4) -> tuple[int, int]:
    """Interleave attitude (200 Hz) and position (120 Hz) rows in time order, as the scheduler does, up to t_end;
    the one extra attitude column (if any) gets 2 k."""
    ka = kp = 0
    while min(ka * ATT_DT, kp * POS_DT) <= t_end_s:
        if kp * POS_DT <= ka * ATT_DT:
            s, _, task = fake_stack(kp, n_motors)
            w.position_row(s, task)
            kp += 1
        else:
            s, task, _ = fake_stack(ka, n_motors)
            w.attitude_row(s, task, extra=(ka * 2.0,) if w.n_extra["attitude"] else ())
            ka += 1
    return ka, kp


def test_every_column_holds_the_attribute_it_names(tmp_path: Path) -> None:
    """GIVEN a writer for 6 motors and rows from a stack whose attributes all differ
    WHEN the log is closed and loaded
    THEN each named column holds exactly the attribute it documents, for every row (pack order == column order)."""
    n = 6
    with FlightLogWriter(tmp_path / "run", n, extra_attitude_columns=(("truth_x", "m"),)) as w:
        ka, kp = write_ticks(w, 1.3, n)
    log = load_log(tmp_path / "run.json")
    att, pos = log["attitude"], log["position"]
    assert len(att) == ka and len(pos) == kp
    assert att.dtype.names == tuple(c for c, _ in attitude_columns(n, ("truth_x",)))
    for k in (0, 1, 7, ka - 1):
        for name, value in expected_attitude(k, n).items():
            assert att[name][k] == value, (k, name)
        assert att["truth_x"][k] == 2.0 * k
    for k in (0, 1, 7, kp - 1):
        for name, value in expected_position(k).items():
            assert pos[name][k] == value, (k, name)
    # before the first mocap pose the position columns are NaN, not zeros
    assert math.isnan(pos["x"][0]) and math.isnan(pos["pose_age"][0])
    assert set(expected_position(1)) | {"x", "y", "z", "pose_age"} == set(pos.dtype.names)


def test_header_documents_columns_units_and_loads_with_one_numpy_call(tmp_path: Path) -> None:
    """GIVEN a closed log
    THEN its header lists columns and units per stream, and one numpy.fromfile call with the documented dtype
    reads a stream back."""
    with FlightLogWriter(tmp_path / "run.json", 4, metadata={"seed": 7}) as w:
        write_ticks(w, 0.2)
    header = read_header(tmp_path / "run")
    assert header["format"] == "flightstack-log" and header["version"] == 1 and header["meta"] == {"seed": 7}
    for stream, cols in (("attitude", attitude_columns(4)), ("position", position_columns())):
        s = header["streams"][stream]
        assert s["columns"] == [c for c, _ in cols] and s["units"] == [u for _, u in cols]
        assert s["record_bytes"] == 8 * len(cols)
        raw = np.fromfile(tmp_path / s["file"], dtype=np.dtype([(c, "<f8") for c in s["columns"]]))
        assert raw.tobytes() == load_log(tmp_path / "run")[stream].tobytes()  # bit for bit (NaNs too)
    assert stream_dtype(header, "attitude").itemsize == 8 * len(attitude_columns(4))
    assert base_path(tmp_path / "run.attitude.bin") == tmp_path / "run"


def test_torn_last_record_is_dropped(tmp_path: Path) -> None:
    """GIVEN a log whose attitude stream ends in half a record (the process died inside a write)
    THEN load_log returns the complete records before it, unchanged."""
    with FlightLogWriter(tmp_path / "run", 4) as w:
        ka, _ = write_ticks(w, 0.5)
    with open(tmp_path / "run.attitude.bin", "ab") as f:
        f.write(b"\x01" * 37)
    att = load_log(tmp_path / "run")["attitude"]
    assert len(att) == ka
    assert att["t"][-1] == (ka - 1) * ATT_DT


def test_row_with_wrong_number_of_extras_is_refused(tmp_path: Path) -> None:
    """GIVEN a writer with one extra attitude column
    WHEN a row comes with no extra value
    THEN it is refused rather than shifting every later column."""
    w = FlightLogWriter(tmp_path / "run", 4, extra_attitude_columns=("a",)).open()
    s, task, _ = fake_stack(1)
    with pytest.raises(struct.error):
        w.attitude_row(s, task, extra=())
    w.close()


def test_rows_are_handed_to_the_os_every_flush_period(tmp_path: Path) -> None:
    """GIVEN flush_period_s = 0.5
    WHEN rows are written, file sizes observed after each row
    THEN the on-disk data never lags the newest row by more than 0.5 s plus one tick, and is buffered in between
    (fewer writes than rows)."""
    w = FlightLogWriter(tmp_path / "run", 4, flush_period_s=0.5).open()
    size = w.columns["attitude"].__len__() * 8
    worst = 0.0
    for k in range(600):  # 3 s at 200 Hz
        s, task, _ = fake_stack(k)
        w.attitude_row(s, task)
        on_disk = os.path.getsize(tmp_path / "run.attitude.bin") // size
        lag = k * ATT_DT - ((on_disk - 1) * ATT_DT if on_disk else -math.inf)
        worst = max(worst, lag)
    assert worst <= 0.5 + ATT_DT + 1e-9
    assert w.flushes < 20
    w.close()


def test_rows_are_refused_before_open_and_after_close(tmp_path: Path) -> None:
    """GIVEN a writer not yet opened, then opened and closed (twice: close is idempotent)
    THEN a row is refused with ValueError each time instead of vanishing into a buffer that is never written."""
    w = FlightLogWriter(tmp_path / "run", 4)
    s, att_task, pos_task = fake_stack(1)
    with pytest.raises(ValueError):
        w.attitude_row(s, att_task)
    w.open()
    w.attitude_row(s, att_task)
    w.close()
    w.close()
    for call in (lambda: w.attitude_row(s, att_task), lambda: w.position_row(s, pos_task),
                 lambda: w.write("position", [0.0] * len(w.columns["position"])), w.flush):
        with pytest.raises(ValueError):
            call()
    assert len(load_log(tmp_path / "run")["attitude"]) == 1


def test_invalid_parameters() -> None:
    with pytest.raises(ValueError):
        FlightLogWriter("x", 4, flush_period_s=2.0)  # a crash could lose more than 1 s
    with pytest.raises(ValueError):
        FlightLogWriter("x", 0)
    with pytest.raises(ValueError):
        FlightLogWriter("x", 4, extra_attitude_columns=("roll",))  # duplicates an existing column


# ------------------------------------------------------------------------------------------------------- crash


def _child(base: str, t_end_s: float) -> None:
    """Child process of the SIGKILL test: writes ticks up to t_end_s, reports, then waits to be killed."""
    w = FlightLogWriter(base, 4, extra_attitude_columns=("k2",)).open()
    ka, kp = write_ticks(w, t_end_s)
    print(f"{(ka - 1) * ATT_DT!r} {(kp - 1) * POS_DT!r}", flush=True)
    sys.stdin.readline()  # never returns in the test: the parent kills us first (and keeps stdin open)


def test_sigkill_loses_at_most_the_last_second(tmp_path: Path) -> None:
    """GIVEN a process writing ticks that reports >= 2 s of rows generated and is then SIGKILLed
    WHEN the log is read back
    THEN both streams are intact from the first tick and reach within 1 s of the last generated row."""
    base = str(tmp_path / "crash")
    here = str(Path(__file__).resolve().parent)
    code = f"import sys; sys.path.insert(0, {here!r}); import test_flightlog as t; t._child({base!r}, 2.3)"
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        t_att_last, t_pos_last = (float(v) for v in line.split())
        assert t_att_last >= 2.0 and t_pos_last >= 2.0
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdin.close()
        proc.stdout.close()
    log = load_log(base)
    att, pos = log["attitude"], log["position"]
    assert att["t"][-1] >= t_att_last - 1.0
    assert pos["t"][-1] >= t_pos_last - 1.0
    for k in range(len(att)):  # intact: every flushed row is the one generated
        if k % 25 == 0 or k == len(att) - 1:
            for name, value in expected_attitude(k).items():
                assert att[name][k] == value, (k, name)
    assert np.array_equal(att["k2"], 2.0 * np.arange(len(att)))
    assert np.array_equal(pos["t"], np.arange(len(pos)) * POS_DT)


# ---------------------------------------------------------------------------------------- with the real stack


def test_logs_a_real_flightstack_in_sitl(tmp_path: Path) -> None:
    """GIVEN the unmodified FlightStack flying the hover mission in lockstep SITL (2 s simulated)
    WHEN every tick is logged through on_tick
    THEN the attitude stream has one row per 5 ms tick and the position stream one per 1/120 s, the logged
    mocap z follows the truth, the pulses stay within the configured range, and the header's config rebuilds."""
    from flightstack.config import default_config_path, from_dict, load_config
    from flightstack.setpoints.missions import builtin_mission
    from flightstack.rotation import quat_to_euler
    from sim.sitl import Sitl

    cfg = load_config([default_config_path()])
    sitl = Sitl(cfg, builtin_mission("hover"), seed=3)
    stack, world = sitl.stack, sitl.world
    w = FlightLogWriter(tmp_path / "sitl", cfg.n_motors, extra_attitude_columns=("true_roll",),
                        extra_position_columns=("true_z",), metadata=run_metadata(cfg, seed=3, mission="hover"))
    w.open()
    stack.start()
    world.connect_mocap(stack.mocap.port)
    sitl.clock.attach(world.datagrams_sent, lambda: stack.mocap.counters.datagrams_read)
    t_end = world.t_ns * 1e-9 + 2.0

    def on_tick(task) -> None:
        if task is stack.loop_tasks[0]:
            w.attitude_row(stack.snapshot, task, (quat_to_euler(world.plant.q_wxyz)[0],))
        else:
            w.position_row(stack.snapshot, task, (world.plant.position_m[2],))

    try:
        stack.run(lambda: world.t_ns * 1e-9 >= t_end, on_tick)
    finally:
        world.close()
        w.close()
    log = load_log(tmp_path / "sitl.json")
    att, pos = log["attitude"], log["position"]
    assert abs(len(att) - 400) <= 2 and abs(len(pos) - 240) <= 2
    assert np.allclose(np.diff(att["t"]), ATT_DT, atol=1e-6)
    assert np.allclose(np.diff(pos["t"]), POS_DT, atol=1e-5)
    o = cfg.output
    assert np.all((att["pulse0_us"] >= o.disarmed_pulse_us) & (att["pulse0_us"] <= o.pulse_max_us))
    assert att["armed"].max() == 1.0  # the hover mission arms and climbs
    seen = ~np.isnan(pos["z"])
    assert seen.sum() > 200 and np.max(np.abs(pos["z"][seen] - pos["true_z"][seen])) < 0.05
    assert np.all(att["lateness_us"] >= 0.0)
    header = read_header(tmp_path / "sitl")
    assert from_dict(header["meta"]["config"]) == cfg
    json.dumps(header)  # no NaN or non-JSON values in the header


def _edit_header(tmp_path: Path, edit) -> Path:
    with FlightLogWriter(tmp_path / "run", 4) as w:
        write_ticks(w, 0.1)
    hp = tmp_path / "run.json"
    header = json.loads(hp.read_text())
    edit(header)
    hp.write_text(json.dumps(header))
    return tmp_path / "run"


@pytest.mark.parametrize("make, fragment", [
    (lambda hp: os.mkfifo(hp), "it is a FIFO"),  # reading it blocked `log info` for ever
    (lambda hp: hp.symlink_to("/dev/zero"), "it is a character device"),  # read without end
    (lambda hp: hp.write_text("[" * 100_000 + "]" * 100_000), "invalid JSON"),  # was a RecursionError traceback
])
def test_a_hostile_header_file_is_refused_at_once(tmp_path: Path, make, fragment) -> None:
    make(tmp_path / "run.json")
    with pytest.raises(LogError, match=fragment):
        read_header(tmp_path / "run")


@pytest.mark.parametrize("edit, fragment", [
    (lambda h: h["streams"]["attitude"].update(file="/dev/zero"), "streams.attitude.file"),
    (lambda h: h["streams"]["position"].update(file="../run.position.bin"), "streams.position.file"),
    (lambda h: h.update(events={"file": "/etc/passwd"}), "events.file"),
    (lambda h: h.update(events="run.events.jsonl"), "events: expected"),
])
def test_a_header_naming_files_elsewhere_is_refused(tmp_path: Path, edit, fragment) -> None:
    base = _edit_header(tmp_path, edit)
    with pytest.raises(LogError, match=fragment):
        read_header(base)


def test_an_events_file_that_is_a_fifo_is_refused(tmp_path: Path) -> None:
    base = _edit_header(tmp_path, lambda h: h.update(events={"file": "run.fifo"}))
    os.mkfifo(tmp_path / "run.fifo")
    with pytest.raises(LogError, match="run.fifo"):
        load_events(base)
