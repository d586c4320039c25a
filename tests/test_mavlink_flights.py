"""Longer flights through MAVLink (marked slow): GCS link loss into the safety monitor (hold, then the failsafe's
own landing, reported as AUTO.LAND / EMERGENCY, mode commands refused meanwhile), and an uploaded mission flown."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.common import custom_mode
from sim.sitl_mavlink import GcsClient, SitlMavlink, wait_ready

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"


@pytest.mark.slow
def test_lost_gcs_heartbeat_holds_then_lands_and_the_gcs_is_told(tmp_path):
    """GIVEN a GCS that sends heartbeats, arms and takes off WHEN its heartbeats stop for heartbeat_timeout_s
    (0.5 s here) THEN the vehicle holds (link-loss failsafe), after safety.link_hold_s (1 s here) it lands on the
    failsafe's own landing: the heartbeat says AUTO.LAND and MAV_STATE_EMERGENCY, a mode change is DENIED,
    and the vehicle ends on the ground, disarmed, not crashed."""
    cfg = load_config(QUAD)
    cfg = dataclasses.replace(cfg, mavlink=dataclasses.replace(cfg.mavlink, heartbeat_timeout_s=0.5),
                              safety=dataclasses.replace(cfg.safety, link_hold_s=1.0))
    g = GcsClient()
    sitl = SitlMavlink(cfg, [f"udpout:127.0.0.1:{g.port}"], overlay_path=tmp_path / "params.yaml")
    sitl.start()
    beating = True

    def heartbeat():
        if beating:
            g.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    try:
        g.wait_type("HEARTBEAT", timeout_s=15.0, every=heartbeat)
        wait_ready(g)
        assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert g.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), 1.0).result == M.MAV_RESULT_ACCEPTED
        g.wait_type("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, timeout_s=8.0,
                    every=heartbeat)
        beating = False
        t_lost = time.monotonic()
        hb = g.wait_type("HEARTBEAT", lambda m: m.system_status == M.MAV_STATE_EMERGENCY, timeout_s=6.0)
        assert time.monotonic() - t_lost >= 1.0  # heartbeat timeout + link hold before the landing
        assert hb.custom_mode == custom_mode("land")
        assert any("GCS heartbeat lost" in t for t in g.texts)
        assert sitl.stack.supervisor.monitor.state.name == "LINK_LOST" and sitl.stack.supervisor.monitor.action.name == "LAND"
        assert "link lost" in g.text_containing("FAILSAFE")
        ack = g.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 3)  # back to hold: refused while the failsafe lands
        assert ack.result == M.MAV_RESULT_DENIED
        deadline = time.monotonic() + 15.0
        while sitl.stack.armed or not sitl.sitl.world.plant.on_ground:
            assert time.monotonic() < deadline, "the failsafe landing did not finish"
            g.collect(0.2)
        assert not sitl.sitl.world.plant.crashed
    finally:
        sitl.stop()
        g.close()


@pytest.mark.slow
def test_an_uploaded_local_mission_is_flown_and_reported(tmp_path):
    """GIVEN a mission uploaded over MAVLink (take-off 1 m, waypoint 0.4 m north / 0.4 m east at 1 m in LOCAL_NED,
    land) WHEN armed and MISSION_START is sent THEN MISSION_ITEM_REACHED comes for 0, 1, 2 in order, the vehicle
    passes the waypoint (NWU truth y = -0.4: east is -y) and ends landed and disarmed there."""
    g = GcsClient()
    sitl = SitlMavlink(load_config(QUAD), [f"udpout:127.0.0.1:{g.port}"], overlay_path=tmp_path / "params.yaml")
    sitl.start()
    try:
        g.wait_type("HEARTBEAT", timeout_s=15.0)
        items = [(M.MAV_CMD_NAV_TAKEOFF, 0, 0, -1.0), (M.MAV_CMD_NAV_WAYPOINT, 4000, 4000, -1.0),
                 (M.MAV_CMD_NAV_LAND, 0, 0, 0.0)]
        g.mav.mission_count_send(1, 1, len(items), 0)
        for _ in items:
            req = g.wait_type("MISSION_REQUEST_INT")
            cmd, x, y, z = items[req.seq]
            g.mav.mission_item_int_send(1, 1, req.seq, M.MAV_FRAME_LOCAL_NED, cmd, 0, 1, 0, 0, 0, math.nan, x, y,
                                        z, 0)
        assert g.wait_type("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
        wait_ready(g)
        assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert g.command(M.MAV_CMD_MISSION_START, 0).result == M.MAV_RESULT_ACCEPTED
        g.wait_type("HEARTBEAT", lambda m: m.custom_mode == custom_mode("mission"))
        reached = []
        near_waypoint = False
        deadline = time.monotonic() + 30.0
        while len(reached) < 3:
            assert time.monotonic() < deadline, f"mission not finished, reached {reached}"
            m = g.wait(lambda m: m.get_type() in ("MISSION_ITEM_REACHED", "LOCAL_POSITION_NED"), 5.0)
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
            else:
                x, y, z = sitl.sitl.world.plant.position_m
                near_waypoint |= math.dist((x, y, z), (0.4, -0.4, 1.0)) < 0.1
        assert reached == [0, 1, 2] and near_waypoint
        g.wait_type("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=5.0)
        plant = sitl.sitl.world.plant
        assert plant.on_ground and not plant.crashed and math.dist(plant.position_m[:2], (0.4, -0.4)) < 0.1
    finally:
        sitl.stop()
        g.close()
