"""Missions planned in a ground station fly unchanged (issue 15): the items QGroundControl and MAVSDK's mission
plugin put in plans, uploaded by a real pymavlink client in lockstep SITL (sim/world/scripted_gcs.py), and a QGC
`.plan` file flown directly (`flightstack sitl --mission FILE.plan`). Speeds and positions are measured on the
simulated truth or on the setpoint the vehicle flew; progress on what the vehicle sent (MISSION_ITEM_REACHED,
MISSION_CURRENT)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.mavlink import frames
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.mission_items import MAX_MISSION_ITEMS
from flightstack.mavlink.plan import MAX_PLAN_BYTES, PlanError, plan_mission, read_plan
from flightstack.setpoints.ground_station import GcsMission
from sim.sitl import Sitl
from sim.world.scripted_gcs import ScriptedGcs

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"
PLAN = ROOT / "tests" / "data" / "qgc_square.plan"
NAN = math.nan
HOME = (47.397742, 8.545594, 488.0)  # config/quad.yaml mavlink.home_*


def _e7(north: float, west: float) -> tuple[int, int]:
    lat, lon, _ = frames.global_from_local((north, west, 0.0), *HOME)
    return int(round(lat * 1e7)), int(round(lon * 1e7))


class GcsFlight:
    """`--mission gcs` in lockstep with a scripted ground station (255) beating at 2 Hz. `log`: per position tick
    (t, setpoint x, y, z, setpoint speed, mission_current, true x, y, z)."""

    def __init__(self):
        self.cfg = load_config(QUAD)
        self.mission = GcsMission.from_config(self.cfg)
        self.sitl = Sitl(self.cfg, self.mission, seed=1)
        self.gcs, self.endpoint = ScriptedGcs.connected(self.sitl, self.cfg)
        self.log: list[tuple] = []
        self.sitl.hooks.append(self._record)

    def _record(self, task) -> None:
        st = self.sitl.stack
        if task is not st.loop_tasks[1]:
            return
        sp = st.snapshot.position.setpoint
        self.log.append((st.now_s(), *sp.position_m, math.hypot(*sp.velocity_mps), self.mission.mission_current,
                         *self.sitl.world.plant.position_m))

    def run(self, until_s: float) -> dict:
        try:
            return self.sitl.run(duration_s=until_s - 2.3)
        finally:
            self.endpoint.close()
            self.gcs.close()

    def top_speed(self, seq: int) -> float:
        """The highest setpoint speed while item `seq` was the current one (m/s)."""
        return max(r[4] for r in self.log if r[5] == seq)


def _soft(s: dict) -> None:
    assert not s["crashed"], s["crash_reason"]
    assert s["landed"] and not s["armed_at_end"]
    for td in s["touchdowns"]:
        assert td["speed_mps"] < 0.8 and td["tilt_deg"] < 10.0, td


def test_a_mavsdk_mission_with_speeds_delay_and_gimbal_items_uploads_flies_completes_and_downloads():
    """MAVSDK's mission plugin (convert_to_int_items): per waypoint a NAV_WAYPOINT in frame 6 (hold 0, acceptance
    1 m, yaw NaN), a DO_CHANGE_SPEED (178, frame 2, p1 1, p2 m/s, p3 -1, z NaN) after it; a NAV_DELAY for a loiter
    time; gimbal items; no home item. The upload used to be refused at item 1 (command 178, frame 2)."""
    lat1, lon1 = _e7(0.6, 0.0)
    lat2, lon2 = _e7(0.6, 0.6)
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [
        (M.MAV_FRAME_MISSION, 1001, -2, -2, -1, -1, 0, 0, NAN),  # first gimbal use (MAVSDK: "take control")
        (rel, M.MAV_CMD_NAV_WAYPOINT, 0.0, 1.0, 0.0, NAN, lat1, lon1, 1.0),
        (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.25, -1.0, 0.0, 0, 0, NAN),
        (rel, M.MAV_CMD_NAV_WAYPOINT, 0.0, 1.0, 0.0, NAN, lat2, lon2, 1.0),
        (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.25, -1.0, 0.0, 0, 0, NAN),
        (M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_DELAY, 1.5, -1.0, -1.0, -1.0, 0, 0, NAN),
        (M.MAV_FRAME_MISSION, 1001, -3, -3, -1, -1, 0, 0, NAN),  # gimbal release at the end
    ]
    f = GcsFlight()
    f.gcs.at(2.5, lambda g, t: g.upload_mission(items))
    f.gcs.at(3.0, lambda g, t: g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    f.gcs.at(3.2, lambda g, t: g.command(M.MAV_CMD_NAV_TAKEOFF, *([NAN] * 6), 1.0))
    f.gcs.at(7.5, lambda g, t: g.set_mode("mission"))  # MAVSDK start_mission: DO_SET_MODE(.., 4, 4)
    f.gcs.at(18.0, lambda g, t: g.download_mission())
    f.gcs.at(19.0, lambda g, t: g.set_mode("land"))
    s = f.run(until_s=26.0)
    assert [r for _, r in f.gcs.mission_acks][0] == M.MAV_MISSION_ACCEPTED
    assert f.gcs.text_containing("mission: items 0 (1001), 6 (1001)")
    assert f.gcs.results(M.MAV_CMD_DO_SET_MODE)[0] == M.MAV_RESULT_ACCEPTED
    assert f.gcs.reached[:7] == [0, 1, 2, 3, 4, 5, 6]  # every item reached, in order, the last one included
    t_done = next(t for t, seq, total, state in f.gcs.mission_currents if state == M.MISSION_STATE_COMPLETE)
    assert t_done < 18.0 and all(total == 7 for t, _, total, _ in f.gcs.mission_currents if t > 2.6)
    # the first leg at the cruise speed, the second at the DO_CHANGE_SPEED that follows the first waypoint
    assert f.top_speed(1) == pytest.approx(f.mission.limits.cruise_speed_mps, abs=1e-6)
    assert f.top_speed(3) == pytest.approx(0.25, abs=1e-6)
    at2 = [r for r in f.log if r[5] == 5]  # the delay: held at the second waypoint
    assert at2 and at2[-1][0] - at2[0][0] >= 1.5 - 0.01
    assert math.dist(at2[-1][6:9], (0.6, 0.6, 1.0)) < 0.1
    got = f.gcs.downloaded
    assert got is not None and [(m.command, m.frame, m.x, m.y) for m in got] == [
        (it[1], it[0], it[6], it[7]) for it in items]
    _soft(s)


def test_a_qgc_plan_file_uploaded_by_pymavlink_flies_from_the_ground_and_reads_complete():
    items, planned = read_plan(PLAN)
    assert planned == pytest.approx(HOME)
    f = GcsFlight()
    f.gcs.at(2.5, lambda g, t: g.upload_mission([it.raw() for it in items]))
    f.gcs.at(3.0, lambda g, t: g.set_mode("mission"))  # on the ground: item 0 is a speed, the take-off follows
    f.gcs.at(3.2, lambda g, t: g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    s = f.run(until_s=24.0)
    assert [r for _, r in f.gcs.mission_acks][0] == M.MAV_MISSION_ACCEPTED
    assert f.gcs.results(M.MAV_CMD_COMPONENT_ARM_DISARM) == [M.MAV_RESULT_ACCEPTED]
    assert f.gcs.reached == list(range(len(items)))
    assert f.gcs.mission_currents[-1][3] == M.MISSION_STATE_COMPLETE
    assert f.top_speed(2) == pytest.approx(0.4, abs=1e-6)  # QGC's mission-start speed
    assert f.top_speed(4) == pytest.approx(0.25, abs=1e-6)
    top = max(r[8] for r in f.log)
    assert 1.1 < top < 1.3  # the loiter point's 1.2 m above home
    _soft(s)
    assert math.hypot(*f.sitl.world.plant.position_m[:2]) < 0.15  # returned home (RTL) before landing


def test_items_that_cannot_be_skipped_refuse_the_upload_with_the_item_and_why():
    f = GcsFlight()
    jump = [(M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, 0, 0, 1.0),
            (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_JUMP, 1, 3, 0, 0, 0, 0, 0)]
    stall = [(M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, 0, 0, 1.0),
             (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.0, -1, 0, 0, 0, NAN)]
    f.gcs.at(2.5, lambda g, t: g.upload_mission(jump))
    f.gcs.at(3.0, lambda g, t: g.upload_mission(stall))
    f.run(until_s=3.5)
    assert [r for _, r in f.gcs.mission_acks] == [M.MAV_MISSION_UNSUPPORTED, M.MAV_MISSION_INVALID_PARAM2]
    assert f.gcs.text_containing("item 1 (command 177")
    assert f.gcs.text_containing("item 1 (command 178")
    assert f.mission.items == []  # nothing of either was kept


def test_the_plan_file_flies_directly_and_its_legs_keep_their_speeds():
    cfg = load_config(QUAD)
    mission = plan_mission(PLAN, cfg)
    assert [p.name for p in mission.phases] == ["preflight", "takeoff", "goto", "goto", "hold", "goto", "land"]
    assert [p.speed for p in mission.phases if p.name == "goto"][:2] == [0.4, 0.25]
    sitl = Sitl(cfg, mission, seed=1)
    s = sitl.run(timeout_s=60.0)
    assert s["ok"] and s["stop"]["reason"] == "mission finished"
    _soft(s)


def test_sitl_command_flies_a_plan_file(tmp_path):
    out = subprocess.run([sys.executable, "-m", "flightstack", "sitl", "--lockstep", "--config", str(QUAD),
                          "--mission", str(PLAN), "--mocap-port", "0", "--quiet"], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "mission qgc_square (seed 1): OK" in out.stdout


@pytest.mark.parametrize("edit, fragment", [
    (lambda d: d["mission"]["items"].append({"type": "ComplexItem", "complexItemType": "survey"}),
     "items[7]: a survey item"),
    (lambda d: d.update(fileType="Mission"), 'fileType: expected "Plan"'),
    (lambda d: d["mission"]["items"][2]["params"].__setitem__(4, "47.3"), "items[2].params: expected a number"),
    (lambda d: d["mission"]["items"][2]["params"].__setitem__(4, 47.5), "outside the fence"),
])
def test_a_bad_plan_file_is_one_clear_error(tmp_path, edit, fragment):
    doc = json.loads(PLAN.read_text())
    edit(doc)
    path = tmp_path / "bad.plan"
    path.write_text(json.dumps(doc))
    with pytest.raises(PlanError, match=None) as exc:
        plan_mission(path, load_config(QUAD))
    assert fragment in str(exc.value) and str(path) in str(exc.value)
    out = subprocess.run([sys.executable, "-m", "flightstack", "sitl", "--lockstep", "--config", str(QUAD),
                          "--mission", str(path), "--mocap-port", "0"], capture_output=True, text=True, timeout=60,
                         cwd=tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr and fragment in out.stderr


@pytest.mark.parametrize("make, fragment", [
    (lambda p: os.mkfifo(p), "not a regular file (it is a FIFO"),  # reading it blocked the command for ever
    (lambda p: p.symlink_to("/dev/zero"), "not a regular file (it is a character device"),  # read without end
    (lambda p: p.write_text("[" * 100_000 + "]" * 100_000), "cannot read the plan (RecursionError"),  # a traceback
    (lambda p: p.write_text(" " * (MAX_PLAN_BYTES + 1)), "more than the"),
    (lambda p: p.write_bytes(b'{"fileType": "Plan", "mission": \xff}'), "cannot read the plan"),
])
def test_a_hostile_plan_file_is_refused_at_once(tmp_path, make, fragment):
    path = tmp_path / "hostile.plan"
    make(path)
    with pytest.raises(PlanError) as exc:
        read_plan(path)
    assert fragment in str(exc.value) and "\n" not in str(exc.value)


def test_a_plan_with_more_items_than_the_vehicle_holds_is_refused(tmp_path):
    doc = json.loads(PLAN.read_text())
    item = doc["mission"]["items"][2]
    doc["mission"]["items"] += [dict(item, doJumpId=1000 + i) for i in range(MAX_MISSION_ITEMS)]
    path = tmp_path / "long.plan"
    path.write_text(json.dumps(doc))
    with pytest.raises(PlanError, match=f"more than the {MAX_MISSION_ITEMS} the vehicle holds"):
        read_plan(path)
