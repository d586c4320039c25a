"""QGroundControl `.plan` files: read the mission's items (`read_plan`), as a client uploads them (`PlanItem.raw`),
or flown directly as a scripted mission (`plan_mission`: `flightstack sitl --mission FILE.plan`).

The file (QGC's plan format, version 1): a JSON object with `fileType` "Plan", `mission` {`version` 2,
`plannedHomePosition` [lat, lon, alt AMSL], `items` [...]}, `geoFence` and `rallyPoints` (read, not used: the
vehicle's own geofence applies). Each SimpleItem has `command`, `frame`, `autoContinue` and `params` [p1..p4, lat,
lon, alt] with `null` for NaN (unset). ComplexItems (survey, corridor and structure scans) are expanded by QGC only at
upload: a file holding one is refused with its index (upload it from QGC, which sends the expanded items).

Frames as QGC writes them: 3 altitude above home, 0 AMSL, 2 (MAV_FRAME_MISSION) for DO_ items, whose x/y are sent
raw. Global positions are converted through the vehicle's fixed home (mavlink.home_lat_deg / lon / alt: the local
origin), not the plan's planned home: QGC sends no home item to a GENERIC vehicle either. A plan planned far from
that home is refused by the fence check, naming the item. Item by item the conversion and checks are those of an
upload (`mission_items.ItemConverter`, `GcsMission.check_item`): a plan that flies from the file flies the same when
uploaded.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flightstack.mavlink import mavlink as M
from flightstack.mavlink.common import GLOBAL_FRAMES
from flightstack.mavlink.mission_items import MAX_MISSION_ITEMS, ItemConverter
from flightstack.setpoints.ground_station import INSTANT_COMMANDS, GcsMission, MissionItem
from flightstack.setpoints.missions import GoTo, Hold, Land, Mission, MissionError, Phase, Takeoff


class PlanError(MissionError):
    """A plan file that cannot be read or flown: one line naming the file, the item and why."""


@dataclass(frozen=True)
class PlanItem:
    """One SimpleItem: MAVLink's frame, command, p1..p4 (NaN: unset), x/y (deg in global frames, raw otherwise), z
    (m), autocontinue."""

    frame: int
    command: int
    params: tuple[float, float, float, float]
    x: float
    y: float
    z: float
    autocontinue: bool = True

    def raw(self) -> tuple:
        """The item as MISSION_ITEM_INT carries it: (frame, command, p1..p4, x, y, z), x/y as integers (1e-7 deg in
        global frames; raw in MAV_FRAME_MISSION, as QGC sends them; 1e-4 m in local frames)."""
        scale = 1e7 if self.frame in GLOBAL_FRAMES else (1.0 if self.frame == M.MAV_FRAME_MISSION else 1e4)
        x = int(round(self.x * scale)) if math.isfinite(self.x) else 0
        y = int(round(self.y * scale)) if math.isfinite(self.y) else 0
        return (self.frame, self.command, *self.params, x, y, self.z)


#: A plan file's size limit [bytes]: MAX_MISSION_ITEMS pretty-printed items with room to spare.
MAX_PLAN_BYTES = 4 * 1024 * 1024


def _num(v: Any, where: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PlanError(f"{where}: expected a number or null, found {v!r}")
    return float(v)


def read_plan(path: str | Path) -> tuple[list[PlanItem], tuple[float, float, float] | None]:
    """The plan's items in order and its planned home (lat, lon, alt AMSL; None if absent). PlanError if the file
    is not a QGC plan, or an item is complex or malformed."""
    from flightstack.config.errors import ConfigError
    from flightstack.config.reading import read_regular_file

    p = Path(path)
    try:  # a regular file of bounded size: a FIFO or /dev/zero behind the name must not hang the command
        doc = json.loads(read_regular_file(p, MAX_PLAN_BYTES, "QGroundControl .plan file").decode("utf-8"))
    except ConfigError as exc:
        raise PlanError("; ".join(exc.problems)) from None
    except (ValueError, RecursionError) as exc:  # not UTF-8 / not JSON / nested deeper than the decoder recurses
        raise PlanError(f"{p}: cannot read the plan ({type(exc).__name__}: {str(exc)[:120]})") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanError(f"{p}: fileType: expected \"Plan\" (a QGroundControl plan), found "
                        f"{doc.get('fileType') if isinstance(doc, dict) else type(doc).__name__!r}")
    mission = doc.get("mission")
    items = mission.get("items") if isinstance(mission, dict) else None
    if not isinstance(items, list) or not items:
        raise PlanError(f"{p}: mission.items: expected a non-empty list, found {str(items)[:80]}")
    if len(items) > MAX_MISSION_ITEMS:
        raise PlanError(f"{p}: mission.items: {len(items)} items, more than the {MAX_MISSION_ITEMS} the vehicle holds")
    home = mission.get("plannedHomePosition")
    planned = None
    if isinstance(home, list) and len(home) == 3:
        planned = tuple(_num(v, f"{p}: mission.plannedHomePosition") for v in home)
    out: list[PlanItem] = []
    for i, it in enumerate(items):
        where = f"{p}: mission.items[{i}]"
        if not isinstance(it, dict):
            raise PlanError(f"{where}: expected an item object, found {it!r}")
        if it.get("type") == "ComplexItem":
            raise PlanError(f"{where}: a {it.get('complexItemType', 'complex')} item: QGroundControl expands it "
                            "only when it uploads the plan (upload it from QGC instead)")
        params = it.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise PlanError(f"{where}.params: expected 7 numbers or nulls, found {params!r}")
        cmd, frame = it.get("command"), it.get("frame")
        if not isinstance(cmd, int) or not isinstance(frame, int):
            raise PlanError(f"{where}: command and frame: expected integers, found {cmd!r}, {frame!r}")
        v = [_num(x, f"{where}.params") for x in params]
        out.append(PlanItem(frame, cmd, (v[0], v[1], v[2], v[3]), v[4], v[5], v[6], bool(it.get("autoContinue", True))))
    return out, planned  # type: ignore[return-value]


def mission_items(items: list[PlanItem], home: tuple[float, float, float], gcs: GcsMission,
                  where: str) -> list[MissionItem]:
    """The plan's items as the vehicle flies them (the upload's conversion and checks); PlanError naming the item."""
    conv = ItemConverter(home, gcs.check_item)
    out = []
    for i, it in enumerate(items):
        raw = it.raw()
        item, _, reason = conv.convert(raw[:2] + (0, int(it.autocontinue)) + raw[2:])
        if item is None:
            raise PlanError(f"{where}: mission.items[{i}] (command {it.command}, frame {it.frame}): {reason}")
        out.append(item)
    return out


def plan_mission(path: str | Path, cfg: Any) -> Mission:
    """A plan file flown as a scripted mission (it arms at its take-off item and ends landed): take-off, waypoints
    (their holds), delays and speed changes as a ground-station upload flies them; a return flies home at its height
    and lands; a plan that does not end with a landing lands where it ends (as a YAML mission does)."""
    items, _planned = read_plan(path)
    m = cfg.mavlink
    home = (float(m.home_lat_deg), float(m.home_lon_deg), float(m.home_alt_m))
    gcs = GcsMission.from_config(cfg)
    flown = mission_items(items, home, gcs, str(path))
    gcs.items = flown  # for leg_speed_mps: the same speed rule as an uploaded mission
    phases: list[Phase] = []
    pos: list[float] = [0.0, 0.0, 0.0]
    for i, item in enumerate(flown):
        if item.command in INSTANT_COMMANDS:
            continue
        if item.command == "takeoff":
            alt = item.altitude_m if item.altitude_m is not None and item.altitude_m > 0 else gcs.limits.takeoff_altitude_m
            phases.append(Takeoff(alt, gcs.limits.takeoff_speed_mps))
            pos[2] = alt
        elif item.command == "waypoint":
            pos = [pos[k] if item.position_m[k] is None else float(item.position_m[k]) for k in range(3)]
            phases.append(GoTo((pos[0], pos[1], pos[2]), gcs.leg_speed_mps(i), gcs.limits.acceptance_radius_m,
                               yaw_rad=item.yaw_rad))
            if item.hold_s > 0.0:
                phases.append(Hold(item.hold_s))
        elif item.command == "delay":
            phases.append(Hold(item.hold_s))
        elif item.command == "rtl":
            phases += [GoTo((0.0, 0.0, pos[2]), gcs.limits.cruise_speed_mps, gcs.limits.acceptance_radius_m),
                       Land(gcs.limits.land_speed_mps)]
            break
        else:  # land: where the vehicle is
            phases.append(Land(gcs.limits.land_speed_mps))
            break
    if not any(isinstance(ph, Takeoff) for ph in phases):
        raise PlanError(f"{path}: the plan has no take-off item before its first waypoint (the vehicle starts "
                        "on the ground)")
    if not isinstance(phases[0], Takeoff):
        raise PlanError(f"{path}: the first item that flies must be the take-off, found {phases[0].name}")
    if not isinstance(phases[-1], Land):
        phases.append(Land(gcs.limits.land_speed_mps))
    return Mission(Path(path).stem, phases)
