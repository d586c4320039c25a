"""One SITL harness: `SitlMavlink` (the MAVLink tests' vehicle) flies through `Sitl.run` with the endpoint attached
as `Sitl.attach_mavlink` does, so it gets what `flightstack sitl` gets: the run-on after a disarm in the air, the
summary, the garbage collector frozen in real time, the links through the world's relays. And the `sitl` command
plots after the flight (the simulator hands back the log path and never draws)."""

from __future__ import annotations

import ast
import gc
import signal
import socket
import threading
from pathlib import Path

import pytest

import flightstack.mavlink  # noqa: F401  (sets MAVLINK20 before pymavlink.mavutil is used)
from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission
from flightstack.tools.cli import build_parser, main
from flightstack.tools.cli_common import config_from_args
from sim.sitl import Sitl
from sim.sitl_command import run_sitl
from sim.sitl_mavlink import HARNESS_STOP, GcsClient, SitlMavlink

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"


def test_a_harness_stop_in_the_air_is_followed_to_the_ground_and_summarised():
    # GIVEN the MAVLink harness flying the hover mission in lockstep, a ground station on its link
    gcs = GcsClient()
    harness = SitlMavlink(load_config(QUAD), [f"udpout:127.0.0.1:{gcs.port}"], mission=builtin_mission("hover"),
                          realtime=False, seed=1)
    plant, stack = harness.sitl.world.plant, harness.stack
    up = threading.Event()
    hold = threading.Event()  # the loops wait at 0.9 m until the test thread has asked for the stop

    def at_1m(task) -> None:
        if stack.armed and plant.position_m[2] > 0.9 and not up.is_set():
            up.set()
            hold.wait(10.0)

    harness.sitl.hooks.append(at_1m)
    harness.start()
    try:
        assert up.wait(30.0), "the hover never reached 0.9 m"
        # WHEN the harness is stopped with the vehicle 0.9 m up
        harness.sitl.request_stop(HARNESS_STOP)
        hold.set()
        harness.stop()
        # THEN the heartbeats reached the ground station through the world's relay (a gcs-loss fault can cut it)
        gcs.wait_type("HEARTBEAT", timeout_s=5.0)
        (relay,) = harness.sitl.world.link_relays
        assert relay.target == ("127.0.0.1", gcs.port) and relay.forwarded > 0
    finally:
        hold.set()
        gcs.close()
    # AND the world ran on until the vehicle hit the ground, and the summary says how the flight ended
    s = harness.summary
    assert s is not None and harness.error is None
    assert s["stop"]["reason"] == HARNESS_STOP and not s["stopped_by_signal"]
    (d,) = s["disarmed_in_air"]
    assert d["how"] == "by the stop" and d["height_m"] > 0.85 and "impact_speed_mps" in d
    assert s["run_on_s"] > 0.3 and plant.on_ground
    assert s["outputs_at_exit_us"] == pytest.approx([1000.0] * 4, abs=0.7)


def test_the_real_time_harness_freezes_the_collector_while_it_flies_and_restores_it():
    # GIVEN the real-time harness (the MAVLink tests' default) WHEN its loops run THEN the garbage collector is
    # frozen and disabled, as for `flightstack sitl` and `flightstack run` (a full collection is an overrun);
    # after stop() it is enabled again with nothing left frozen
    gcs = GcsClient()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    harness = SitlMavlink(load_config(QUAD), [f"udpout:127.0.0.1:{gcs.port}"])
    running = threading.Event()
    harness.sitl.hooks.append(lambda task: running.set())
    harness.start()
    try:
        assert running.wait(20.0), harness.error
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        gcs.wait_type("HEARTBEAT", timeout_s=5.0)
    finally:
        harness.stop()
        gcs.close()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert harness.summary["stop"]["reason"] == HARNESS_STOP


@pytest.fixture
def keep_signal_handlers():
    """The `sitl` command installs SIGINT/SIGTERM handlers for its flight: put pytest's back afterwards."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, handler in saved.items():
        signal.signal(s, handler)


def test_sitl_plots_in_the_command_after_the_flight(tmp_path, capsys, keep_signal_handlers):
    pytest.importorskip("matplotlib")
    argv = ["sitl", "--config", str(QUAD), "--lockstep", "--mission", "hover", "--duration", "1", "--quiet",
            "--mocap-port", "0", "--log", str(tmp_path / "log"), "--plot", str(tmp_path / "flight.png")]
    # GIVEN --log and --plot WHEN the simulator's run_sitl alone flies THEN it hands back the log, draws nothing
    args = build_parser().parse_args(argv)
    out = run_sitl(args, config_from_args(args))
    assert out.code == 0 and out.error is None and out.cfg is not None
    assert Path(f"{out.log_path}.json").exists() and not (tmp_path / "flight.png").exists()
    capsys.readouterr()
    # WHEN the command runs THEN the PNG is drawn from that log, after the flight's summary
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert (tmp_path / "flight.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert text.index("flight log:") < text.index(f"plot: {tmp_path / 'flight.png'}")


def _private_flight_code_names(path: Path) -> list[str]:
    """`from flightstack... import _x` and `obj._x` (obj not self/cls) in one source file. The attribute rule
    cannot tell whose object obj is, so it also holds the simulator's own modules to their public names."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in ("flightstack", "drivers"):
            found += [f"{path.name}:{node.lineno}: import {a.name}" for a in node.names if a.name.startswith("_")]
        elif (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
              and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))):
            found.append(f"{path.name}:{node.lineno}: {ast.unparse(node)}")
    return found


def test_the_simulator_uses_only_public_names_of_the_flight_code():
    # The simulator drives the flight code as any user of it would: a private name it reached into could change
    # under it without notice (the runtime is being reshaped behind a public API).
    found = [hit for p in sorted((ROOT / "sim").rglob("*.py")) for hit in _private_flight_code_names(p)]
    assert found == []


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_a_failure_after_the_start_up_leaves_the_outputs_disarmed_and_the_process_as_it_was(tmp_path):
    # GIVEN a real-time SITL (the collector is frozen for the loops) whose log directory cannot be made
    blocker = tmp_path / "log"
    blocker.write_text("a file, not a directory")
    port = _free_port()
    sitl = Sitl(load_config(QUAD), builtin_mission("hover"), lockstep=False, mocap_port=port, log_dir=blocker)
    # WHEN the run fails after the stack started (IMU calibrated, sockets open) and before the loops ran
    with pytest.raises(FileExistsError):
        sitl.run()
    # THEN the motors hold the disarmed pulse, the collector is back on with nothing frozen, the mocap port is
    # free again (the stack's and the world's sockets closed), and the stop is recorded as an error
    world = sitl.world
    pulses = world.pca.pulses_us(world.t_ns * 1e-9 + 0.01)
    assert [pulses[c] for c in world.channels] == pytest.approx([1000.0] * 4, abs=0.7)
    assert gc.isenabled() and gc.get_freeze_count() == 0
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind(("127.0.0.1", port))
    finally:
        probe.close()
    assert sitl.stop_state["reason"] == "error: FileExistsError" and not sitl.stop_state["armed"]


def test_sitl_refuses_a_log_path_that_is_a_file(tmp_path, capsys, keep_signal_handlers):
    blocker = tmp_path / "log"
    blocker.write_text("")
    rc = main(["sitl", "--config", str(QUAD), "--lockstep", "--duration", "1", "--quiet", "--mocap-port", "0",
               "--log", str(blocker)])
    err = capsys.readouterr().err
    assert rc == 2 and err.strip() == f"error: --log: expected a directory, found a file: {blocker}"
