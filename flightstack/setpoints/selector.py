"""Which setpoint source flies: the user's (a mission, the ground station), or a landing that a failsafe or a
supervisor started, and back.

- A failsafe asking for LAND sets the user's source aside and lands on the position loop at
  `safety.blind_descent_mps` (once per failsafe).
- `request_landing(reason)` does the same for a supervisor that must end a flight without disarming in the air
  (the SITL's time-out, `--duration`).
- Once that landing is down and disarmed, a source that `resumes_after_failsafe` (the ground station) is given the
  vehicle back, listening for its next command; a scripted mission ends there.
- Pilot authority: a ground station may take over a scripted mission at any moment (`take_over`), as PX4 and
  ArduPilot let a pilot take over any autonomous flight. The mission is set aside where it is; `resume` gives it
  the vehicle back in the air (it continues from its interrupted phase: `Mission.resume`). A taken-over flight that
  lands and disarms is over (`finished`, `pilot_landed`): a scripted mission does not restart from the ground.
  Nothing takes over a failsafe's or supervisor's landing: while one flies, `can_take_over` is False.

Pure: the action and the arming state in, the active source out.
"""

from __future__ import annotations

from flightstack.messages import PositionSetpoint
from flightstack.setpoints.missions import Land, Mission, Phase, VehicleView
from flightstack.setpoints.source import SetpointSource
from flightstack.supervise.failsafe import Action


_LAND = Action.LAND  # a module name for the per-tick check (Action.LAND goes through the enum class, ~0.1 µs)

class SetpointSelector:
    __slots__ = ("user", "active", "land_speed_mps", "landing", "_set_aside", "scripted", "pilot", "_pilot_armed",
                 "pilot_landed", "takeovers")

    def __init__(self, source: SetpointSource, land_speed_mps: float):
        self.user = source  # the source the vehicle was started with
        self.active: SetpointSource = source
        self.land_speed_mps = land_speed_mps
        self.landing = False  # a failsafe or supervisor landing is flying
        self._set_aside: SetpointSource | None = None
        self.scripted: Mission | None = None  # the scripted mission a ground station took over (set aside)
        self.pilot: SetpointSource | None = None  # the ground-station source that took it over
        self._pilot_armed = False  # the vehicle was armed while the pilot flew it
        self.pilot_landed = False  # a taken-over flight landed and disarmed: the flight is over
        self.takeovers = 0

    def on_action(self, action: Action, armed: bool) -> None:
        """Switch the setpoint source when a failsafe asks for a landing (once), and back after it (see above)."""
        if action == _LAND and not self.landing:
            self._land("failsafe-land")
        elif self.landing and self.active.finished and not armed and self._resumes():
            # Landed and disarmed by the failsafe: a vehicle flown from a ground station stays up and listening
            # (the GCS sees the failsafe in STATUSTEXT and may fly again once it clears); a scripted mission ends.
            self.active = self._set_aside  # type: ignore[assignment]
            self.landing = False
        if self.pilot is not None and self.scripted is not None and not self.landing:
            if armed:
                self._pilot_armed = True
            elif self._pilot_armed:  # the pilot (or a failsafe after a take-over) landed it: the flight is over
                self.pilot_landed = True

    def can_take_over(self, source: SetpointSource) -> bool:
        """`source` (a ground station) may take the vehicle now: a scripted mission flies (not a landing a failsafe
        or supervisor started, not `source` itself, and the flight is not over)."""
        return (not self.landing and self.active is not source and isinstance(self.active, Mission)
                and not self.active.finished and not self.pilot_landed)

    def take_over(self, source: SetpointSource, armed: bool) -> bool:
        """The ground station `source` flies from now on; the scripted mission is set aside where it is (False,
        and nothing done, unless `can_take_over`)."""
        if not self.can_take_over(source):
            return False
        self.scripted = self.active  # type: ignore[assignment]
        self.pilot = source
        self.active = source
        self._pilot_armed = armed
        self.takeovers += 1
        return True

    def can_resume(self, source: SetpointSource) -> str:
        """'' if the mission `source` took over can be given back now, else why not (one line)."""
        if self.scripted is None or self.active is not source:
            return "no scripted mission to resume"
        if self.landing or self.pilot_landed:
            return f"mission '{self.scripted.name}' cannot resume: the flight is over"
        return self.scripted.can_resume()

    def resume(self, source: SetpointSource, t_s: float, view: VehicleView, last: PositionSetpoint,
               lead: list[Phase]) -> str:
        """Give the vehicle back to the scripted mission `source` took over: it continues from its interrupted
        phase, starting at `last` (the pilot's last setpoint) after the phases in `lead` (a brake, if that
        setpoint moves). Returns '' or why not."""
        reason = self.can_resume(source)
        if reason:
            return reason
        mission = self.scripted
        assert mission is not None
        mission.resume(t_s, view, last, lead)
        self.active = mission
        self.scripted = None
        self.pilot = None
        return ""

    def request_landing(self) -> bool:
        """Land now (False, and nothing done, if a landing already flies)."""
        if self.landing:
            return False
        self._land("land")
        return True

    @property
    def finished(self) -> bool:
        """The flight is over: the active source is done and nothing takes the vehicle back."""
        return self.pilot_landed or (self.active.finished and not (self.landing and self._resumes()))

    def _land(self, name: str) -> None:
        self.landing = True
        self._set_aside = self.active
        self.active = Mission(name, [Land(self.land_speed_mps)], preflight=False)

    def _resumes(self) -> bool:
        return self._set_aside is not None and self._set_aside.resumes_after_failsafe
