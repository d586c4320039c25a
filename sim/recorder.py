"""The SITL recorder: the truth of the simulated world beside what the stack saw, after every tick, in bounded
memory (`Recorder`), and the exact running sum its means are made of (`ExactSum`). `sim.sitl.Sitl` feeds it; the
stack never sees it."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from flightstack.rotation import quat_to_euler, wrap_pi
from flightstack.runtime.scheduler import Task
from flightstack.runtime.vehicle import Vehicle
from sim.world.world import World

ATT_COLUMNS = ("t", "armed", "x", "y", "z", "roll", "pitch", "yaw", "est_roll", "est_pitch", "est_yaw",
               "sp_roll", "sp_pitch", "sp_yaw", "u1", "u2", "u3", "u4", "saturated")
POS_COLUMNS = ("t", "phase", "x", "y", "z", "vx", "vy", "vz", "sp_x", "sp_y", "sp_z", "mocap_x", "mocap_y",
               "mocap_z")


#: Raw rows the default recorder keeps per loop: the last 60 s of the 200 Hz attitude loop (100 s of the 120 Hz
#: position loop); about 15 MB. The summary does not need them (it streams into accumulators).
DEFAULT_MAX_ROWS = 12_000


#: Binary places of the exact sum's fixed point: every finite float is a whole multiple of 2**-1074.
_SCALE_BITS = 1074


class ExactSum:
    """A running float sum without rounding error: a mean over a 45-minute flight is the same number as the
    correctly rounded mean of the whole array (math.fsum) would be, in a few words of state.

    Each finite value is added exactly to an integer in units of 2**-1074 (the finest float spacing), and `mean`
    divides that integer correctly rounded (Python's int / int rounds correctly, as fsum does); a fraction of
    Shewchuk's partials' per-value work (~0.9 µs against ~1.8 µs here). Non-finite values add as floats do
    (an inf stays inf, inf - inf and a NaN give NaN)."""

    __slots__ = ("total", "nonfinite", "n")

    def __init__(self) -> None:
        self.total = 0  # the exact sum of the finite values, in units of 2**-1074
        self.nonfinite = 0.0  # the sum of the non-finite values (0.0 while there are none)
        self.n = 0

    def add(self, x: float) -> None:
        self.n += 1
        try:
            num, den = x.as_integer_ratio()  # den is a power of two, at most 2**1074
        except (OverflowError, ValueError):  # inf, nan
            self.nonfinite += x
            return
        self.total += num << (_SCALE_BITS + 1 - den.bit_length())

    def sum(self) -> float:
        """The correctly rounded sum (as math.fsum of every value added)."""
        if self.nonfinite != 0.0 or self.nonfinite != self.nonfinite:
            return self.nonfinite
        return self.total / (1 << _SCALE_BITS)

    def mean(self) -> float:
        return self.sum() / self.n if self.n else math.nan


class _Track:
    """Tracking error |p - p_sp| (m) during one phase: exact sum, max, count."""

    __slots__ = ("sum", "max")

    def __init__(self) -> None:
        self.sum = ExactSum()
        self.max = 0.0


class Recorder:
    """Truth beside the stack's view after every tick, in bounded memory.

    What the summary needs is streamed into running accumulators: the tracking error per phase (exact sum, max),
    the airborne estimator error (exact sums of squares) and the largest airborne tilt. The raw rows (ATT_COLUMNS,
    POS_COLUMNS, pulses) are kept for `arrays()` in rings of the last `max_rows` ticks of each loop; `max_rows=None`
    keeps every row (short runs that want whole arrays: the experiments). The full record of a long flight goes to
    the flight log (`--log`).
    """

    def __init__(self, max_rows: int | None = DEFAULT_MAX_ROWS):
        self.max_rows = max_rows
        self.att_rows: deque[tuple] = deque(maxlen=max_rows)
        self.pos_rows: deque[tuple] = deque(maxlen=max_rows)
        self.pulse_rows: deque[tuple] = deque(maxlen=max_rows)
        self.phases: dict[str, int] = {}
        self.phase_changes: deque[tuple[str, float]] = deque(maxlen=1000)  # (phase, t_s) at each change
        self.ticks = {"attitude": 0, "position": 0}
        self.tracking: dict[str, _Track] = {}  # by phase name, in the order the phases were first seen
        self.est_sq = (ExactSum(), ExactSum())  # airborne (est - true)² of roll and pitch, deg²
        self.max_tilt: tuple[float, float] | None = None  # (roll, pitch) of the largest airborne tilt, rad
        self._max_tilt_h = -1.0
        self._phase = ""

    def phase_id(self, name: str) -> int:
        return self.phases.setdefault(name, len(self.phases))

    def on_tick(self, task: Task, stack: Vehicle, world: World) -> None:
        """After each tick: the truth from the world beside the vehicle's snapshot (nothing else of the stack)."""
        plant = world.plant
        t = world.t_ns * 1e-9
        snap = stack.snapshot
        if snap.loop == "attitude":
            self.ticks["attitude"] += 1
            a = snap.attitude
            roll, pitch, yaw = quat_to_euler(plant.q_wxyz)
            er, ep, ey = a.euler_rad
            sp = a.setpoint
            u = a.u
            x, y, z = plant.position_m
            armed = snap.armed
            self.att_rows.append((t, float(armed), x, y, z, roll, pitch, yaw, er, ep, ey, sp.roll_rad,
                                  sp.pitch_rad, sp.yaw_rad, u[0], u[1], u[2], u[3], float(a.saturated)))
            self.pulse_rows.append(a.pulses_us)
            # Airborne samples only: at touchdown the ground, not the controller, moves the vehicle.
            if armed and z > 0.05:
                e_roll = math.degrees(wrap_pi(er - roll))
                e_pitch = math.degrees(ep - pitch)
                self.est_sq[0].add(e_roll * e_roll)
                self.est_sq[1].add(e_pitch * e_pitch)
                h = math.hypot(roll, pitch)
                if h > self._max_tilt_h:
                    self._max_tilt_h = h
                    self.max_tilt = (roll, pitch)
        else:
            self.ticks["position"] += 1
            ps = snap.position
            x, y, z = plant.position_m
            vx, vy, vz = plant.velocity_mps
            sp = ps.setpoint.position_m
            m = ps.position_m
            phase = ps.phase
            if phase != self._phase:
                self._phase = phase
                self.phase_changes.append((phase, t))
            self.pos_rows.append((t, float(self.phase_id(phase)), x, y, z, vx, vy, vz, sp[0], sp[1],
                                  sp[2], m[0], m[1], m[2]))
            dx, dy, dz = x - sp[0], y - sp[1], z - sp[2]
            err = math.sqrt(dx * dx + dy * dy + dz * dz)
            track = self.tracking.get(phase)
            if track is None:
                track = self.tracking[phase] = _Track()
            track.sum.add(err)
            if err > track.max:
                track.max = err

    def tracking_error(self, phases: tuple[str, ...] = ("circle", "hold", "goto", "step")) -> dict[str, dict]:
        """Mean and max tracking error (m) during each of these phases that was flown."""
        return {name: {"mean_m": round(tr.sum.mean(), 4), "max_m": round(tr.max, 4)}
                for name, tr in self.tracking.items() if name in phases and tr.sum.n}

    def estimator_rms_deg(self) -> dict[str, float] | None:
        """RMS of the estimator's roll and pitch error (deg) over the airborne attitude ticks; None if none."""
        r, p = self.est_sq
        if not r.n:
            return None
        return {"roll": round(math.sqrt(r.mean()), 3), "pitch": round(math.sqrt(p.mean()), 3)}

    def max_tilt_deg(self) -> float | None:
        if self.max_tilt is None:
            return None
        return round(float(np.degrees(np.hypot(*self.max_tilt))), 2)

    def arrays(self) -> dict[str, np.ndarray]:
        """The rows held (all of them with max_rows=None, else the last max_rows per loop) as arrays."""
        att = np.array(self.att_rows, dtype=float).reshape(-1, len(ATT_COLUMNS))
        pos = np.array(self.pos_rows, dtype=float).reshape(-1, len(POS_COLUMNS))
        out = {f"att_{c}": att[:, i] for i, c in enumerate(ATT_COLUMNS)}
        out.update({f"pos_{c}": pos[:, i] for i, c in enumerate(POS_COLUMNS)})
        out["att_pulses_us"] = np.array(self.pulse_rows, dtype=float)
        return out
