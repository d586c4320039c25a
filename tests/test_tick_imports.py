"""No module is imported inside a tick: a lazy import in the loops costs one tick tens of milliseconds on a Pi (an
overrun, and the loop-overrun failsafe counts them). np.median imported numpy.ma on its first call, which came in
the position tick that first evaluated the mocap delay (flightstack/estimate/latency.py).

Flown in a fresh interpreter (an import another test made in this process would hide one)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_FLY = r"""
import json, sys
from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission
from sim.sitl import Sitl

sitl = Sitl(load_config([sys.argv[1]]), builtin_mission("demo"), lockstep=True, mocap_port=0)
vehicle = sitl.stack
state = {"tick": None}
imported = []

def hook(event, args):
    if event == "import" and state["tick"] is not None and args[0] not in sys.modules:
        imported.append([state["tick"], args[0]])

for task in vehicle.loop_tasks:
    def timed(now_ns, tick=task.tick, name=task.name):
        state["tick"] = name
        try:
            tick(now_ns)
        finally:
            state["tick"] = None
    task.tick = timed
sys.addaudithook(hook)
summary = sitl.run(duration_s=float(sys.argv[2]))
ticks = {name: loop["ticks"] for name, loop in summary["loops"].items()}
print(json.dumps({"imported": imported, "ticks": ticks,
                  "latency_estimates": vehicle.latency.estimates}))
"""


def test_the_ticks_of_a_demo_flight_import_nothing() -> None:
    out = subprocess.run([sys.executable, "-c", _FLY, str(ROOT / "config" / "quad.yaml"), "12"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120, check=True)
    result = json.loads(out.stdout.splitlines()[-1])
    assert result["ticks"]["attitude"] > 2000 and result["ticks"]["position"] > 1000
    assert result["latency_estimates"] > 0  # the delay search (where the lazy import was) ran in the ticks
    assert result["imported"] == []
