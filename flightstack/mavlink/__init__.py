"""MAVLink 2 for the vehicle (pymavlink, development dialect: common plus the standard-modes messages AVAILABLE_MODES,
CURRENT_MODE and MAV_CMD_DO_SET_STANDARD_MODE, which pymavlink 2.4 ships only there): telemetry, commands,
parameters, missions, offboard.

pymavlink frames MAVLink 1 unless MAVLINK20 is set *before* `pymavlink.mavutil` is imported (without it: no
extension fields, no signing), and its default dialect is ardupilotmega; both are fixed here, first, for every
module of this package and for anything in the process that uses mavutil afterwards. The development dialect is a
superset of common (the same messages and CRCs), so a client on common reads everything but the standard-modes
messages, which it ignores.

Modules. `endpoint`: the MavlinkEndpoint (a facade: build, open, readers, on_tick, close) and `attach_endpoint`.
Its parts, none importing another in a loop: `common` (counters, the gate's access classes, NaN-means-unset
helpers, the PX4 mode encoding), `vehicle_view` (the one adapter through which the endpoint reads and acts on the
vehicle), `links` (connections, the read loop with its header pre-filter, sending, the .tlog), `gate` (the one
sender check and the dispatch), `telemetry` and `builders` (heartbeat, stream schedule, message builders),
`commands` (COMMAND_LONG/INT), `param_protocol`, `mission_protocol`, `offboard` (setpoint streams), `gcs_link`
(heartbeat loss, TIMESYNC, PING, FTP's NAK), `background` (the worker for validation and fsyncs). Underneath:
`frames` (every NED/FRD <-> NWU/FLU conversion), `params` (YAML <-> parameters, persistence), `signing`,
`sockfilter` (the kernel flood filter), `tlog` (.tlog writer), `worker` (the parameter worker process).
"""

from __future__ import annotations

import os
from typing import Any

os.environ["MAVLINK20"] = "1"
os.environ.setdefault("MAVLINK_DIALECT", "development")

__all__ = ["mavlink", "mavutil"]


def __getattr__(name: str) -> Any:
    """`mavlink` (the dialect module every part of this package encodes and decodes with, MAVLink 2 framing) and
    `mavutil`, imported at their first use: pymavlink's import and its dialect (~0.35 s of CPU here) are not paid
    by what needs none of it (the parameter worker process: `worker`, `params`, `signing`). The environment above
    is set at the package's import, so a pymavlink imported later by anyone frames MAVLink 2 in this dialect."""
    if name not in __all__:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from pymavlink import mavutil

    mavutil.set_dialect("development")  # in case mavutil was imported earlier with other settings
    globals().update(mavutil=mavutil, mavlink=mavutil.mavlink)
    return globals()[name]
