"""Mode names for QGroundControl through the standard-modes protocol (issue 15), played as QGC's connect sequence
does it by a real pymavlink client in lockstep SITL: REQUEST_MESSAGE(AUTOPILOT_VERSION), then REQUEST_MESSAGE(
AVAILABLE_MODES, 1), then mode_index + 1 after each reply until number_modes; CURRENT_MODE on every change; a mode
switched with MAV_CMD_DO_SET_STANDARD_MODE. HEARTBEAT's custom_mode must equal the active mode's custom_mode."""

from __future__ import annotations

import math
from pathlib import Path

from flightstack.config import load_config
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.common import custom_mode
from flightstack.mavlink.endpoint import attach_endpoint
from flightstack.setpoints.ground_station import GcsMission
from flightstack.setpoints.missions import load_mission
from sim.sitl import Sitl
from sim.world.scripted_gcs import ScriptedGcs

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"
NAN = math.nan


def _session(mission):
    cfg = load_config(QUAD)
    sitl = Sitl(cfg, mission, seed=1)
    g = ScriptedGcs()
    ep = attach_endpoint(sitl.stack, cfg, links=[f"udpout:127.0.0.1:{g.port}"], overlay_path=None,
                         param_worker="inline")
    sitl.hooks.append(ep.on_tick)
    g.attach(sitl, ep)
    g.collect("AVAILABLE_MODES", "CURRENT_MODE", "HEARTBEAT")
    g.heartbeat_every(0.5)

    def script(gg: ScriptedGcs, t: float) -> None:
        modes = gg.collected["AVAILABLE_MODES"]
        if modes and modes[-1][1].mode_index < modes[-1][1].number_modes and len(modes) == modes[-1][1].mode_index \
                and not getattr(gg, "_asked", 0) == modes[-1][1].mode_index + 1:
            gg._asked = modes[-1][1].mode_index + 1  # QGC: the next index after each reply
            gg.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AVAILABLE_MODES, gg._asked)
    g.every_tick(script)
    g.at(2.5, lambda gg, t: gg.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    g.at(2.6, lambda gg, t: gg.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AVAILABLE_MODES, 1))
    return sitl, g, ep


def test_qgc_connect_sequence_sees_every_mode_name_and_switches_with_set_standard_mode():
    sitl, g, ep = _session(GcsMission.from_config(load_config(QUAD)))
    g.at(3.0, lambda gg, t: gg.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    g.at(3.2, lambda gg, t: gg.command(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_TAKEOFF))
    g.at(7.0, lambda gg, t: gg.command(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_LAND))
    g.at(7.5, lambda gg, t: gg.command(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_ORBIT))
    try:
        s = sitl.run(duration_s=9.0)
    finally:
        ep.close()
        g.close()
    modes = [m for _, m in g.collected["AVAILABLE_MODES"]]
    n = modes[0].number_modes
    assert [m.mode_index for m in modes] == list(range(1, n + 1)) and n == 6
    assert all(m.number_modes == n for m in modes)
    by_std = {m.standard_mode: m for m in modes if m.standard_mode}
    assert set(by_std) == {M.MAV_STANDARD_MODE_POSITION_HOLD, M.MAV_STANDARD_MODE_MISSION,
                           M.MAV_STANDARD_MODE_TAKEOFF, M.MAV_STANDARD_MODE_LAND}
    named = {m.mode_name: m for m in modes if not m.standard_mode}
    assert set(named) == {"Return", "Offboard"}
    assert named["Offboard"].properties & M.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE
    assert len({m.custom_mode for m in modes}) == n  # QGC keys its map by custom_mode
    assert by_std[M.MAV_STANDARD_MODE_POSITION_HOLD].custom_mode == custom_mode("hold")
    assert g.results(M.MAV_CMD_REQUEST_MESSAGE)[:2] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]
    assert g.results(M.MAV_CMD_DO_SET_STANDARD_MODE) == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED,
                                                        M.MAV_RESULT_FAILED]
    changes = [(t, m.standard_mode, m.custom_mode) for t, m in g.collected["CURRENT_MODE"]]
    stds = [std for _, std, _ in changes]
    assert M.MAV_STANDARD_MODE_TAKEOFF in stds and M.MAV_STANDARD_MODE_LAND in stds
    t_takeoff = next(t for t, std, _ in changes if std == M.MAV_STANDARD_MODE_TAKEOFF)
    assert 3.2 <= t_takeoff < 3.25  # on the change, not at the next 0.5 Hz sample
    # HEARTBEAT carries the custom_mode AVAILABLE_MODES gave the active mode
    hb_modes = {m.custom_mode for t, m in g.collected["HEARTBEAT"] if m.get_srcSystem() == 1 and 4.0 < t < 7.0}
    assert hb_modes <= {by_std[M.MAV_STANDARD_MODE_TAKEOFF].custom_mode, custom_mode("hold")}
    assert not s["crashed"] and s["landed"]


def test_a_scripted_mission_reports_mission_then_the_pilots_mode():
    sitl, g, ep = _session(load_mission("demo"))
    g.at(9.0, lambda gg, t: gg.command(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_POSITION_HOLD))
    g.at(10.0, lambda gg, t: gg.command(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_LAND))
    try:
        s = sitl.run(timeout_s=60.0)
    finally:
        ep.close()
        g.close()
    stds = [m.standard_mode for t, m in g.collected["CURRENT_MODE"]]
    assert stds[0] == M.MAV_STANDARD_MODE_MISSION
    assert [x for i, x in enumerate(stds) if i == 0 or x != stds[i - 1]][:3] == [
        M.MAV_STANDARD_MODE_MISSION, M.MAV_STANDARD_MODE_POSITION_HOLD, M.MAV_STANDARD_MODE_LAND]
    assert s["pilot_landed"]
