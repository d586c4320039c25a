"""Flight logs a lab keeps: events in the log, names never overwritten, one log per arming with rotation, and the
export to ULog (read back with pyulog, the community's reader) and CSV through `flightstack log`."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from flightstack.config import default_config_path, load_config
from flightstack.config.params_table import build_table, get_path
from flightstack.io.flightlog import FlightLogWriter, load_events, load_log, read_header
from flightstack.io.logdir import ArmedLogger, list_logs, next_flight_base, rotate, unique_base
from flightstack.tools.cli import main

pyulog = pytest.importorskip("pyulog")


@pytest.fixture(scope="module")
def failsafe_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A lockstep hover that loses the mocap for good at 6 s: hold, then the blind descent, then the disarm on
    touchdown. The SITL's own flight log (with the truth columns) of that flight; returns its base path."""
    from flightstack.setpoints.missions import builtin_mission
    from sim.sitl import Sitl
    from sim.world.faults import parse_fault

    cfg = load_config([default_config_path()])
    d = tmp_path_factory.mktemp("logs")
    sitl = Sitl(cfg, builtin_mission("hover"), seed=3, faults=[parse_fault("mocap-loss@6")], log_dir=d)
    summary = sitl.run()
    assert summary["failsafe_landed"], summary["failsafes"]
    return sitl.flight_log.base


def test_the_flight_log_holds_the_events_and_failsafe_transitions_with_their_times(failsafe_flight: Path) -> None:
    events = load_events(failsafe_flight)
    texts = [text for _, text in events]
    assert "armed" in texts
    fs = [(t, text) for t, text in events if text.startswith("FAILSAFE")]
    assert [text.split(":")[0] for _, text in fs] == ["FAILSAFE mocap gap", "FAILSAFE mocap lost"]
    assert any(text.startswith("disarmed (failsafe") for text in texts)
    # the times are the stack clock of the rows: the failsafe code column changes at the logged transition
    att = load_log(failsafe_flight)["attitude"]
    first_code = att["t"][np.argmax(att["failsafe"] > 0)]
    assert first_code == pytest.approx(fs[0][0], abs=0.01)
    assert [t for t, _ in events] == sorted(t for t, _ in events)


def test_every_column_has_a_unit_including_the_truth(failsafe_flight: Path) -> None:
    header = read_header(failsafe_flight)
    for stream in ("attitude", "position"):
        s = header["streams"][stream]
        missing = [c for c, u in zip(s["columns"], s["units"]) if not u]
        assert missing == [], (stream, missing)
    att = header["streams"]["attitude"]
    assert dict(zip(att["columns"], att["units"]))["true_roll"] == "rad"


def test_ulog_export_loads_in_pyulog_with_topics_units_events_and_parameters(failsafe_flight: Path,
                                                                             tmp_path: Path, capsys) -> None:
    out = tmp_path / "flight.ulg"
    assert main(["log", "export", str(failsafe_flight) + ".json", "--ulog", "--out", str(out)]) == 0
    assert "ulog:" in capsys.readouterr().out
    ulog = pyulog.ULog(str(out))  # pyulog prints "File corruption detected" and drops data on a malformed file
    log = load_log(failsafe_flight)
    header = read_header(failsafe_flight)
    topics = {d.name: d for d in ulog.data_list}
    assert {"attitude", "position", "vehicle_attitude", "vehicle_local_position", "actuator_outputs",
            "vehicle_status"} <= set(topics)
    att, pos = topics["attitude"].data, topics["position"].data
    assert len(att["timestamp"]) == len(log["attitude"]) and len(pos["timestamp"]) == len(log["position"])
    # every column under its name, exactly (double); time in microseconds from the first record
    np.testing.assert_array_equal(att["roll"], log["attitude"]["roll"])
    np.testing.assert_array_equal(att["true_roll"], log["attitude"]["true_roll"])
    dt_us = np.diff(att["timestamp"].astype(np.int64))
    assert np.median(dt_us) == 5000  # the 200 Hz attitude loop
    t0 = min(log["attitude"]["t"][0], log["position"]["t"][0], load_events(failsafe_flight)[0][0])
    assert pos["timestamp"][-1] == round((log["position"]["t"][-1] - t0) * 1e6)
    # PX4 frames: NED position (the log is NWU), so z is minus the logged height
    seen = ~np.isnan(log["position"]["z"])
    np.testing.assert_allclose(topics["vehicle_local_position"].data["z"][seen], -log["position"]["z"][seen],
                               rtol=1e-6)
    assert set(topics["vehicle_status"].data["arming_state"]) == {1, 2}
    # units: one information message per topic
    units = dict(item.split(":") for item in ulog.msg_info_dict["units.attitude"].split(";"))
    assert units["roll"] == "rad" and units["pulse0_us"] == "us" and units["thrust0"] == "N"
    assert ulog.msg_info_dict["sys_name"] == "flightstack"
    # the configuration: the MAVLink parameter table as ULog parameters, and all of it as JSON
    cfg_dict = header["meta"]["config"]
    table = build_table(cfg_dict)
    assert len(ulog.initial_parameters) == len(table)
    kp1 = next(p for p in table if p.path == ("control", "attitude", "ftsmc", "roll", "kp1"))
    assert ulog.initial_parameters[kp1.name] == pytest.approx(get_path(cfg_dict, kp1.path))
    assert json.loads(ulog.msg_info_dict["flightstack_config"]) == cfg_dict
    # the events as logged strings, the failsafes at WARNING
    msgs = [(m.log_level_str(), m.message) for m in ulog.logged_messages]
    assert ("INFO", "armed") in msgs
    assert [lvl for lvl, text in msgs if text.startswith("FAILSAFE")] == ["WARNING", "WARNING"]


def test_csv_export_has_units_in_the_header_and_every_row(failsafe_flight: Path, tmp_path: Path) -> None:
    assert main(["log", "export", str(failsafe_flight), "--csv", "--out", str(tmp_path)]) == 0
    with open(tmp_path / f"{failsafe_flight.name}.attitude.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0][:4] == ["t [s]", "armed [bool]", "failsafe [code]", "roll [rad]"]
    log = load_log(failsafe_flight)["attitude"]
    assert len(rows) - 1 == len(log)
    assert float(rows[10][3]) == log["roll"][9]
    events = (tmp_path / f"{failsafe_flight.name}.events.csv").read_text()
    assert "FAILSAFE mocap lost" in events


def test_log_info_and_list(failsafe_flight: Path, capsys) -> None:
    assert main(["log", "info", str(failsafe_flight), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert len(info["arming"]) == 1 and info["arming"][0]["disarmed_s"] is not None
    assert [f["text"].split(":")[0] for f in info["failsafes"]] == ["FAILSAFE mocap gap", "FAILSAFE mocap lost"]
    assert info["seed"] == 3 and info["mission"] == "hover" and info["duration_s"] > 5.0
    assert info["parameters"]["ATT_R_KP1"] == read_header(failsafe_flight)["meta"]["config"]["control"][
        "attitude"]["ftsmc"]["roll"]["kp1"]
    assert main(["log", "info", str(failsafe_flight)]) == 0
    text = capsys.readouterr().out
    assert "failsafes: 2" in text and "armed at" in text and f"parameters: {len(info['parameters'])}" in text
    assert main(["log", "info", str(failsafe_flight), "--params"]) == 0
    assert "ATT_R_KP1" in capsys.readouterr().out
    assert main(["log", "list", str(failsafe_flight.parent)]) == 0
    text = capsys.readouterr().out
    assert failsafe_flight.name in text and "yes" in text


def test_two_sitl_runs_never_overwrite_each_other(tmp_path: Path) -> None:
    from flightstack.setpoints.missions import builtin_mission
    from sim.sitl import Sitl

    cfg = load_config([default_config_path()])
    bases = []
    for _ in range(2):  # same mission, same seed, same second
        sitl = Sitl(cfg, builtin_mission("hover"), seed=1, log_dir=tmp_path)
        sitl.run(duration_s=0.2)
        bases.append(sitl.flight_log.base)
    assert bases[0] != bases[1]
    assert all(b.name.startswith("sitl-hover-seed1-") for b in bases)
    assert all(len(load_log(b)["attitude"]) > 0 for b in bases)
    # the name is claimed with O_EXCL: a writer on an existing name refuses instead of truncating
    with pytest.raises(FileExistsError):
        FlightLogWriter(bases[0], cfg.n_motors, exclusive=True).open()


class _Events:
    """An EventLog stand-in: (t, text) events and `since`."""

    def __init__(self) -> None:
        self.items: list[tuple[float, str]] = []

    def since(self, seen: int) -> tuple[int, list[tuple[float, str]]]:
        return len(self.items), self.items[seen:]


def _snapshots(armed_spans: list[tuple[float, float]], t_end: float):
    """(snapshot, task) at 200 Hz (attitude) from the fake vehicle of test_flightlog, armed inside the spans."""
    from test_flightlog import fake_stack

    k = 0
    while k * 0.005 < t_end:
        snap, att_task, _ = fake_stack(k)
        t = k * 0.005
        armed = any(a <= t < b for a, b in armed_spans)
        yield snap._replace(armed=armed, t_s=t, attitude=snap.attitude._replace(t_s=t)), att_task
        k += 1


def test_one_log_per_arming_with_its_events_and_rotation_by_total_size(tmp_path: Path) -> None:
    ev = _Events()
    logger = ArmedLogger(tmp_path, 4, ev, {"mission": "gcs"}, max_total_bytes=10**9, linger_s=0.5)
    ev.items.append((0.1, "loops running"))
    was_armed = False
    for snap, task in _snapshots([(1.0, 2.0), (4.0, 5.0)], 7.0):
        if snap.armed != was_armed:  # as the Vehicle says it, in the tick that arms or disarms
            ev.items.append((snap.t_s, "armed" if snap.armed else "disarmed"))
            was_armed = snap.armed
        logger.on_tick(snap, task)
    logger.close()
    assert len(logger.logs) == 2
    first, second = logger.logs
    assert first.name.startswith("flight-0001-") and second.name.startswith("flight-0002-")
    a1, a2 = load_log(first)["attitude"], load_log(second)["attitude"]
    # from the arming to linger_s after the disarm, at every tick
    assert a1["t"][0] == pytest.approx(1.0) and a1["t"][-1] == pytest.approx(2.5)
    assert a2["t"][0] == pytest.approx(4.0) and a2["t"][-1] == pytest.approx(5.5)
    # the first log has the events since start, the second only its own: nothing twice, nothing lost
    e1, e2 = [x for _, x in load_events(first)], [x for _, x in load_events(second)]
    assert e1 == ["loops running", "armed", "disarmed"] and e2 == ["armed", "disarmed"]
    assert read_header(first)["meta"]["start_utc"].endswith("Z")
    # a third logger in the same directory continues the numbering: never an overwrite
    assert next_flight_base(tmp_path).name.startswith("flight-0003-")
    # rotation: a budget below the two logs deletes the older, never the newest
    size_newest = list_logs(tmp_path)[-1].size_bytes
    deleted = rotate(tmp_path, size_newest)
    assert deleted == [first]
    assert [e.base for e in list_logs(tmp_path)] == [second]
    assert rotate(tmp_path, 0) == []  # the newest log stays, whatever the budget


def test_unique_base_counts_up_within_one_second(tmp_path: Path) -> None:
    a = unique_base(tmp_path, "x", now_s=0.0)
    a.with_name(a.name + ".json").write_text("{}")
    b = unique_base(tmp_path, "x", now_s=0.0)
    assert a.name == "x-19700101-000000" and b.name == "x-19700101-000000-2"


def test_run_logs_by_default_and_the_directory_comes_from_systemd(monkeypatch, tmp_path: Path) -> None:
    from flightstack.io.logdir import default_log_dir
    from flightstack.tools.cli import build_parser

    args = build_parser().parse_args(["run"])
    assert not args.no_log and args.log is None  # None = the default directory, not "off"
    monkeypatch.setenv("LOGS_DIRECTORY", str(tmp_path / "var-log-flightstack"))
    assert default_log_dir() == tmp_path / "var-log-flightstack"
    monkeypatch.delenv("LOGS_DIRECTORY")
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    d = default_log_dir()
    assert d in (Path("/var/log/flightstack"), tmp_path / "flightstack" / "logs")


def test_armed_logger_on_a_real_vehicle_writes_one_log_with_its_events(tmp_path: Path) -> None:
    # `flightstack run`'s logger (flightstack/tools/run.py wires it the same way: on_tick after every tick, the
    # vehicle's EventLog as the event source) on the unmodified Vehicle flying the hover mission in lockstep SITL
    from flightstack.io.flightlog import run_metadata
    from flightstack.setpoints.missions import builtin_mission
    from sim.sitl import Sitl

    cfg = load_config([default_config_path()])
    sitl = Sitl(cfg, builtin_mission("hover"), seed=2)
    logger = ArmedLogger(tmp_path, cfg.n_motors, sitl.stack.event, run_metadata(cfg, mission="hover"),
                         say=sitl.stack.event)
    sitl.hooks.append(lambda task: logger.on_tick(sitl.stack.snapshot, task))
    summary = sitl.run()
    logger.close()
    assert summary["ok"]
    assert len(logger.logs) == 1 and logger.logs[0].name.startswith("flight-0001-")
    log = load_log(logger.logs[0])
    att = log["attitude"]
    assert att["armed"][0] == 1.0  # from the arming tick ...
    texts = [text for _, text in load_events(logger.logs[0])]
    assert "armed" in texts and any(t.startswith("disarmed") for t in texts)
    assert any(t.startswith("gyro bias calibrated") for t in texts)  # ... with the events since start
    # the ULog of it loads
    out = tmp_path / "f.ulg"
    assert main(["log", "export", str(logger.logs[0]), "--ulog", "--out", str(out)]) == 0
    assert len(pyulog.ULog(str(out)).get_dataset("attitude").data["timestamp"]) == len(att)


def test_run_creates_its_logs_directory_before_touching_the_bus(tmp_path: Path, monkeypatch, capsys) -> None:
    import drivers.bus
    from drivers.bus import BusUnavailableError

    def no_bus(n: int):
        raise BusUnavailableError("/dev/i2c-1 does not exist")

    monkeypatch.setattr(drivers.bus, "open_smbus", no_bus)
    monkeypatch.setenv("LOGS_DIRECTORY", str(tmp_path / "logs"))
    assert main(["run", "--config", str(default_config_path())]) == 1
    assert "/dev/i2c-1 does not exist" in capsys.readouterr().err
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert main(["run", "--config", str(default_config_path()), "--log", str(blocked / "logs")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: logs directory") and "--no-log" in err


def test_px4_attitude_is_the_frd_body_in_ned() -> None:
    # NWU/FLU -> NED/FRD is a rotation by pi about x on both sides: roll unchanged, pitch and yaw change sign
    from flightstack.io.ulog import _quaternion_ned

    roll, pitch, yaw = np.array([0.3]), np.array([-0.2]), np.array([0.25])
    w, x, y, z = _quaternion_ned(roll, pitch, yaw)[0]
    r = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    p = math.asin(2 * (w * y - z * x))
    ya = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert (r, p, ya) == pytest.approx((0.3, 0.2, -0.25))
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0)
