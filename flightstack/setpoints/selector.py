"""Which setpoint source flies: the user's (a mission, the ground station), or a landing that a failsafe or a
supervisor started, and back.

- A failsafe asking for LAND sets the user's source aside and lands on the position loop at
  `safety.blind_descent_mps` (once per failsafe).
- `request_landing(reason)` does the same for a supervisor that must end a flight without disarming in the air
  (the SITL's time-out, `--duration`).
- Once that landing is down and disarmed, a source that `resumes_after_failsafe` (the ground station) is given the
  vehicle back, listening for its next command; a scripted mission ends there.

Pure: the action and the arming state in, the active source out.
"""

from __future__ import annotations

from flightstack.setpoints.missions import Land, Mission
from flightstack.setpoints.source import SetpointSource
from flightstack.supervise.failsafe import Action


class SetpointSelector:
    __slots__ = ("user", "active", "land_speed_mps", "landing", "_set_aside")

    def __init__(self, source: SetpointSource, land_speed_mps: float):
        self.user = source  # the source the vehicle was started with
        self.active: SetpointSource = source
        self.land_speed_mps = land_speed_mps
        self.landing = False  # a failsafe or supervisor landing is flying
        self._set_aside: SetpointSource | None = None

    def on_action(self, action: Action, armed: bool) -> None:
        """Switch the setpoint source when a failsafe asks for a landing (once), and back after it (see above)."""
        if action == Action.LAND and not self.landing:
            self._land("failsafe-land")
        elif self.landing and self.active.finished and not armed and self._resumes():
            # Landed and disarmed by the failsafe: a vehicle flown from a ground station stays up and listening
            # (the GCS sees the failsafe in STATUSTEXT and may fly again once it clears); a scripted mission ends.
            self.active = self._set_aside  # type: ignore[assignment]
            self.landing = False

    def request_landing(self) -> bool:
        """Land now (False, and nothing done, if a landing already flies)."""
        if self.landing:
            return False
        self._land("land")
        return True

    @property
    def finished(self) -> bool:
        """The flight is over: the active source is done and nothing takes the vehicle back."""
        return self.active.finished and not (self.landing and self._resumes())

    def _land(self, name: str) -> None:
        self.landing = True
        self._set_aside = self.active
        self.active = Mission(name, [Land(self.land_speed_mps)], preflight=False)

    def _resumes(self) -> bool:
        return self._set_aside is not None and self._set_aside.resumes_after_failsafe
