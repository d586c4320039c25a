"""The SITL keeps bounded memory over long flights: the recorder streams what the summary needs into accumulators
and keeps only a ring of raw rows (it used to keep every row: ~0.25 MB per simulated second, 481 MB after 45
minutes of an idle `--mission gcs`). Measured as the process's resident set (RSS) after a warm-up."""

from __future__ import annotations

import gc
import os
import socket
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.setpoints.missions import Hold, Land, Mission, Takeoff
from sim.sitl import DEFAULT_MAX_ROWS, Recorder, Sitl

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"

pytestmark = pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="needs Linux /proc for RSS")


def rss_mb() -> float:
    gc.collect()
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class RssProbe:
    """A SITL hook: RSS at the first position tick after warm_s (simulated) and at the last one."""

    def __init__(self, sitl: Sitl, warm_s: float):
        self.sitl, self.warm_s = sitl, warm_s
        self.at_warm: float | None = None
        self.last_check_s = 0.0
        self.peak_after_warm = 0.0

    def __call__(self, task) -> None:
        t = self.sitl.world.t_ns * 1e-9
        if task is not self.sitl.stack.loop_tasks[1]:
            return
        if self.at_warm is None and t >= self.warm_s:
            self.at_warm = rss_mb()
        elif self.at_warm is not None and t - self.last_check_s >= 10.0:  # every 10 s simulated
            self.last_check_s = t
            self.peak_after_warm = max(self.peak_after_warm, rss_mb())

    @property
    def growth_mb(self) -> float:
        assert self.at_warm is not None
        return max(self.peak_after_warm, rss_mb()) - self.at_warm


def long_hold(hold_s: float) -> Mission:
    return Mission(f"hold-{hold_s:g}s", [Takeoff(1.0, 0.5), Hold(hold_s), Land(0.4)])


def test_a_long_hover_does_not_grow_memory():
    # GIVEN a hover of 70 s simulated with a 10 s ring of raw rows (so the ring is full after the warm-up)
    # WHEN it flies THEN RSS grows less than 3 MB between 25 s and the end (the unbounded recorder grew ~0.25 MB per
    # simulated second: ~13 MB here), and the summary still has every figure.
    sitl = Sitl(load_config(QUAD), long_hold(70.0), seed=1)
    sitl.recorder = Recorder(max_rows=2000)
    probe = RssProbe(sitl, warm_s=25.0)
    sitl.hooks.append(probe)
    s = sitl.run(timeout_s=200.0)
    assert s["ok"], s
    assert probe.growth_mb < 3.0, f"RSS grew {probe.growth_mb:.1f} MB after the warm-up"
    assert len(sitl.recorder.att_rows) == 2000 and s["loops"]["attitude"]["ticks"] > 14_000
    assert s["tracking_error"]["hold"]["mean_m"] < 0.05 and "estimator_rms_deg" in s


@pytest.mark.slow
def test_ten_minutes_of_hover_and_of_an_idle_ground_station_session_stay_bounded(tmp_path):
    # GIVEN the default recorder (60 s ring) WHEN a 600 s hold is flown THEN RSS grows < 5 MB after 120 s (the old
    # recorder: ~120 MB over those 480 s).
    sitl = Sitl(load_config(QUAD), long_hold(600.0), seed=2)
    probe = RssProbe(sitl, warm_s=120.0)
    sitl.hooks.append(probe)
    s = sitl.run(timeout_s=900.0)
    assert s["ok"], s
    assert len(sitl.recorder.att_rows) == DEFAULT_MAX_ROWS
    assert probe.growth_mb < 5.0, f"RSS grew {probe.growth_mb:.1f} MB after the warm-up"
    # GIVEN a ground-station session (the MAVLink endpoint streaming telemetry to a silent ground station) WHEN
    # it idles on the ground for 600 s THEN the same bound holds.
    from flightstack.setpoints.ground_station import GcsMission

    cfg = load_config(QUAD)
    gcs = Sitl(cfg, GcsMission.from_config(cfg), seed=3)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    endpoint = gcs.attach_mavlink([f"udpout:127.0.0.1:{sink.getsockname()[1]}"],
                                  overlay_path=tmp_path / "params.yaml")
    probe = RssProbe(gcs, warm_s=120.0)
    gcs.hooks.append(probe)
    try:
        g = gcs.run(duration_s=600.0)
    finally:
        endpoint.close()
        sink.close()
        for relay in gcs.world.link_relays:
            relay.close()
    assert not g["crashed"] and g["stopped_at_duration"]
    assert probe.growth_mb < 5.0, f"RSS grew {probe.growth_mb:.1f} MB after the warm-up (gcs session)"
