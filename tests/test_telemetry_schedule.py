"""The telemetry stream schedule (flightstack/mavlink/telemetry.py): a tick with nothing due sends nothing and
skips the stream table; a changed schedule is seen at the next tick; the absolute schedule is kept."""

from __future__ import annotations

from types import SimpleNamespace

from flightstack.mavlink.links import StreamSchedule
from flightstack.mavlink.telemetry import Telemetry


class _Links:
    def __init__(self) -> None:
        self.links = [SimpleNamespace(streams=StreamSchedule())]
        self.sent: list[tuple[float, list[str]]] = []
        self.now = 0.0

    def send_many(self, link, msgs) -> None:
        self.sent.append((self.now, list(msgs)))


def _telemetry() -> tuple[Telemetry, _Links]:
    links = _Links()
    builder = SimpleNamespace(t_boot_s=0.0, streams={1: lambda now: f"A@{now:.3f}", 2: lambda now: f"B@{now:.3f}"})
    tel = Telemetry(links, None, builder, default_interval={1: 0.1, 2: None}, min_stream_interval_s=0.01,
                    max_stream_sends_per_tick=4)
    tel.start(0.0)
    return tel, links


def _tick(tel: Telemetry, links: _Links, now: float) -> None:
    links.now = now
    tel.new_tick()
    tel.streams(links.links[0], now)


def test_a_stream_goes_out_on_its_absolute_schedule_and_nothing_between():
    tel, links = _telemetry()
    for k in range(0, 40):  # 120 Hz position ticks for a third of a second
        _tick(tel, links, k / 120)
    assert [msgs for _, msgs in links.sent] == [["A@0.000"], ["A@0.100"], ["A@0.200"], ["A@0.308"]]  # 0.1 + 0.1 + 0.1 > 36 / 120
    assert links.links[0].streams.next_due_s > 0.3  # between sends the next due time is known: ticks skip


def test_a_stream_switched_on_between_ticks_goes_out_at_the_next_tick():
    tel, links = _telemetry()
    _tick(tel, links, 0.0)
    _tick(tel, links, 0.01)  # nothing due: skipped
    assert len(links.sent) == 1
    tel.set_interval(links.links[0], 2, 50_000.0, 0.015)  # stream 2 on at 20 Hz
    _tick(tel, links, 0.02)
    assert links.sent[-1] == (0.02, ["B@0.020"])
    _tick(tel, links, 0.05)
    assert len(links.sent) == 2  # B next due at 0.065, A at 0.1
    _tick(tel, links, 0.07)
    assert links.sent[-1] == (0.07, ["B@0.070"])
