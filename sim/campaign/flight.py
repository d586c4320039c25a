"""One run of a campaign: one lockstep SITL flight of the unmodified stack through `sim.sitl.Sitl`, reduced to a
flat record of metrics measured on the true state of the simulated world.

`fly(job)` is what every executor calls (a top-level function of picklable arguments, so a process pool and a
Dask worker on another machine run the same code). It never raises for a flight: an exception in the flight code
or a configuration a random draw made invalid is the record's ``error``, and the campaign goes on.

The record: ``run_id``, ``cell_id``, ``seed``, ``params`` ({key: value}), ``metrics`` (flat; see `METRICS_DOC`),
``error`` (None or one line), and ``timing`` (the wall clock: seconds, loop compute p99, worker; the only part
that differs between two flights of the same run, so the comparison of executors leaves it out).
"""

from __future__ import annotations

import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim.campaign.spec import apply_faults, apply_params
from sim.campaign.sweep import Run
from sim.sitl import Recorder

#: The metrics of a record (units in the names; booleans count as rates in the aggregation).
METRICS_DOC = {
    "ok": "the mission flown and landed under control, no failsafe ended it",
    "mission_failed": "not ok",
    "crashed": "the plant hit the ground too fast or too tilted",
    "failsafe_fired": "any failsafe fired",
    "failsafes": "failsafes fired (count)",
    "failsafe_kinds": "the kinds fired, comma-separated",
    "track_<phase>_mean_m / _max_m": "|position - setpoint| during each phase flown (hold, goto, circle, step)",
    "est_rms_roll_deg / est_rms_pitch_deg": "the attitude estimator's airborne RMS error",
    "max_tilt_deg": "the largest airborne tilt",
    "touchdown_speed_mps / touchdown_tilt_deg": "the last ground contact",
    "settling_s / overshoot_pct": "the first position step (2 % band, true x), if the mission has one",
    "reach_s / reach_bound_s / reach_violation": "time for the sliding variable s_x of the step to fall within "
                                                 "5 % of s0, the finite-time bound (15) for it (ftsmc only) and "
                                                 "whether the measured time exceeded the bound",
    "att_ticks / pos_ticks / att_overruns / pos_overruns": "loop figures (lockstep: overruns are simulated stalls)",
    "sim_time_s / stop_reason": "how long and how the run ended",
}


@dataclass(frozen=True)
class Job:
    """What a worker needs to fly one run, independent of this machine's files."""

    base_doc: dict[str, Any]
    base_sources: tuple[str, ...]
    mission: str
    mission_doc: Any
    duration_s: float | None
    timeout_s: float
    fixed: dict[str, Any]
    faults: tuple[str, ...]
    run: Run
    log_dir: str | None = None


class CampaignRecorder(Recorder):
    """The SITL recorder plus the reach of the first position step: s_x at its start (s0) and the first time
    |s_x| <= 5 % |s0| (the state reaches the sliding manifold)."""

    def __init__(self) -> None:
        super().__init__()
        self.step_t0: float | None = None
        self.step_s0 = math.nan
        self.reach_s = math.inf

    def on_tick(self, task: Any, stack: Any, world: Any) -> None:
        super().on_tick(task, stack, world)
        snap = stack.snapshot
        if snap.loop != "position" or snap.position.phase != "step":
            return
        s = snap.position.axes[0].s
        if self.step_t0 is None:
            self.step_t0, self.step_s0 = snap.t_s, s
        elif math.isinf(self.reach_s) and abs(s) <= 0.05 * abs(self.step_s0):
            self.reach_s = snap.t_s - self.step_t0


def _mission(job: Job) -> Any:
    from flightstack.setpoints.missions import load_mission

    if job.mission_doc is None:
        return load_mission(job.mission)
    import tempfile

    import yaml

    with tempfile.TemporaryDirectory() as d:  # the file's contents travelled with the job; its name is the stem
        path = Path(d) / Path(job.mission).name
        path.write_text(yaml.safe_dump(job.mission_doc))
        return load_mission(str(path))


def fly(job: Job) -> dict[str, Any]:
    """Fly the job's run and return its record (never raises for a flight)."""
    return fly_with_summary(job)[0]


def fly_with_summary(job: Job) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """(record, the SITL summary or None if the flight raised): `fly`, and `--replay`, which prints the summary."""
    from flightstack.config import ConfigError, from_dict
    from sim.sitl import Sitl
    from sim.world.faults import parse_fault

    run = job.run
    params = run.param_dict
    wall0 = time.perf_counter()
    record: dict[str, Any] = {"run_id": run.run_id, "cell_id": run.cell_id, "seed": run.seed, "params": params,
                              "metrics": {}, "error": None}
    summary = None
    try:
        doc = apply_params(apply_params(job.base_doc, job.fixed), params)
        cfg = from_dict(doc, {"": job.base_sources[0] if job.base_sources else "<campaign>"}, job.base_sources)
        faults = [parse_fault(s) for s in apply_faults(job.faults, params)]
        sitl = Sitl(cfg, _mission(job), seed=run.seed, lockstep=True, mocap_port=0, faults=faults,
                    log_dir=Path(job.log_dir) / run.run_id if job.log_dir else None)
        sitl.recorder = rec = CampaignRecorder()
        summary = sitl.run(duration_s=job.duration_s, timeout_s=job.timeout_s)
        record["metrics"] = metrics(cfg, summary, rec)
        loops = summary["loops"]
        compute = {f"{name[:3]}_compute_p99_us": st["compute"]["p99_us"] for name, st in loops.items()}
    except ConfigError as exc:
        record["error"] = "configuration: " + "; ".join(exc.problems)
        compute = {}
    except Exception as exc:  # noqa: BLE001 -- a flight's failure is the record's, the campaign goes on
        record["error"] = f"{type(exc).__name__}: {exc}"
        compute = {}
    record["timing"] = {"wall_s": round(time.perf_counter() - wall0, 3), **compute,
                        "worker": f"{socket.gethostname()}:{os.getpid()}"}
    return record, summary


def metrics(cfg: Any, s: dict[str, Any], rec: CampaignRecorder) -> dict[str, Any]:
    """The flat metrics of a flight from its summary and recorder (METRICS_DOC)."""
    m: dict[str, Any] = {"ok": bool(s["ok"]), "mission_failed": not s["ok"], "crashed": bool(s["crashed"])}
    kinds = [f["failsafe"] for f in s["failsafes"]]
    m.update(failsafe_fired=bool(kinds), failsafes=len(kinds), failsafe_kinds=",".join(dict.fromkeys(kinds)))
    for phase, e in s["tracking_error"].items():
        m[f"track_{phase}_mean_m"], m[f"track_{phase}_max_m"] = e["mean_m"], e["max_m"]
    if "estimator_rms_deg" in s:
        m["est_rms_roll_deg"] = s["estimator_rms_deg"]["roll"]
        m["est_rms_pitch_deg"] = s["estimator_rms_deg"]["pitch"]
        m["max_tilt_deg"] = s["max_tilt_deg"]
    if s["touchdowns"]:
        m["touchdown_speed_mps"] = s["touchdowns"][-1]["speed_mps"]
        m["touchdown_tilt_deg"] = s["touchdowns"][-1]["tilt_deg"]
    m.update(_step_metrics(cfg, rec))
    loops = s["loops"]
    for name, st in loops.items():
        m[f"{name[:3]}_ticks"], m[f"{name[:3]}_overruns"] = st["ticks"], st["overruns"]
    m["sim_time_s"], m["stop_reason"] = s["sim_time_s"], s["stop"]["reason"]
    return m


def _step_metrics(cfg: Any, rec: CampaignRecorder) -> dict[str, Any]:
    """Settling, overshoot and reach of the first position step, if the mission flew one."""
    if rec.step_t0 is None:
        return {}
    import numpy as np

    from flightstack.tools.metrics import overshoot_pct, settling_time

    arr = rec.arrays()
    t, phase = arr["pos_t"], arr["pos_phase"]
    sel = phase == rec.phases["step"]
    out: dict[str, Any] = {}
    if np.count_nonzero(sel) > 2:
        t_s, x, target = t[sel], arr["pos_x"][sel], float(arr["pos_sp_x"][sel][-1])
        x0 = float(x[0])
        if abs(target - x0) > 1e-6:
            out["settling_s"] = _finite(settling_time(t_s, x, target, initial=x0))
            out["overshoot_pct"] = round(overshoot_pct(t_s, x, target, initial=x0), 3)
    out["reach_s"] = _finite(rec.reach_s)
    if cfg.control.position.controller == "ftsmc" and rec.step_s0 == rec.step_s0:
        from flightstack.control.gains import reach_time_bound

        bound = reach_time_bound(cfg.control.position.ftsmc.x, rec.step_s0, 0.0)
        out["reach_bound_s"] = _finite(bound)
        out["reach_violation"] = bool(math.isfinite(bound) and rec.reach_s > bound)
    return out


def _finite(x: float) -> float | None:
    """JSON has no inf: a time that never came is None (the aggregation counts it as missing)."""
    return round(float(x), 4) if math.isfinite(x) else None
