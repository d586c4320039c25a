"""What every setpoint source is: built-in missions and mission files (setpoints/missions.py), the ground station
(setpoints/ground_station.py) and the landings a failsafe or a supervisor starts (a `Mission` of one `Land`).

The runtime asks the active source, once per position tick, for the position setpoint (`update`), reads whether it
wants the vehicle armed (`want_armed`: True arm, False disarm, None no opinion), whether it commands the attitude
itself (`attitude_override`: roll, pitch, their rates [, U1 (NaN: the position loop keeps the altitude) [, the
roll and pitch accelerations, x_ddot_d of (18)]]), and whether it is done (`finished`). A source that
`resumes_after_failsafe` (the ground station) gets the vehicle back once a failsafe landing is down and disarmed;
a scripted mission ends there. A source reads the vehicle only through `VehicleView` (setpoints/missions.py): the
stack's own estimates, never the simulator's truth.
"""

from __future__ import annotations

from typing import Protocol, Sequence

from flightstack.messages import PositionSetpoint
from flightstack.setpoints.missions import VehicleView


class SetpointSource(Protocol):
    name: str
    finished: bool
    want_armed: bool | None
    resumes_after_failsafe: bool

    @property
    def phase(self) -> str: ...

    def update(self, t_s: float, view: VehicleView) -> PositionSetpoint: ...

    def attitude_override(self, t_s: float) -> Sequence[float] | None: ...
