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
    # 0.1 + 0.1 + 0.1 is 0.30000000000000004 > 36 / 120: due within _DUE_TOLERANCE_S, so sent at that tick, not
    # one tick (8 ms) late
    assert [msgs for _, msgs in links.sent] == [["A@0.000"], ["A@0.100"], ["A@0.200"], ["A@0.300"]]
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


def _default_schedule(cap: int) -> tuple[Telemetry, _Links]:
    """The default streams (DEFAULT_STREAMS_HZ, MISSION_CURRENT on) with builders that name the stream and time."""
    from flightstack.mavlink.telemetry import default_intervals

    links = _Links()
    intervals = default_intervals(None, mission_current=True)
    streams = {mid: (lambda now, m=mid: SimpleNamespace(mid=m, t=now)) for mid in intervals}
    builder = SimpleNamespace(t_boot_s=0.0, streams=streams)
    tel = Telemetry(links, None, builder, default_interval=intervals, min_stream_interval_s=0.02,
                    max_stream_sends_per_tick=cap)
    return tel, links


def test_the_default_streams_keep_their_rates_and_share_datagrams_on_the_50_ms_grid():
    """10 simulated s of 120 Hz position ticks, started at an instant that is not a grid point, at the endpoint's
    default cap of 3 per tick: every stream sends exactly rate x 10 s messages (its long-run rate), each at most 4
    ticks after its absolute schedule (start + k / rate: the 1 s points' ~13 messages take 5 ticks), and the
    streams due together share datagrams: 38 a second for ~99 messages (the schedule whose first sends were spread
    7 ms apart took ~44 for ~113); at a cap of 8, 21."""
    from flightstack.mavlink.telemetry import DEFAULT_STREAMS_HZ

    tel, links = _default_schedule(cap=3)
    t0_tick = 37  # the link opens at tick 37 (0.308 s)
    tel.start(t0_tick / 120)
    for k in range(t0_tick, t0_tick + 1200):
        _tick(tel, links, k / 120)
    t0 = t0_tick / 120
    sent: dict[int, list[float]] = {}
    for now, msgs in links.sent:
        assert 1 <= len(msgs) <= 3
        for msg in msgs:
            assert msg.t <= now  # built when due (a spilled one waits in the queue)
            sent.setdefault(msg.mid, []).append(now)
    for mid, (name, hz) in DEFAULT_STREAMS_HZ.items():
        times = sent.get(mid, [])
        assert len(times) == round(hz * 10.0), (name, len(times))
        for i, t in enumerate(times):  # on the absolute schedule, at most 4 ticks late (a 1 s point's spill)
            assert -1e-6 <= t - (t0 + i / hz) < 4 / 120 + 1e-6, (name, i, t)
    messages = sum(len(m) for _, m in links.sent)
    assert messages == sum(round(hz * 10.0) for _, hz in DEFAULT_STREAMS_HZ.values())
    assert len(links.sent) <= 38 * 10  # datagrams
    tel, links = _default_schedule(cap=8)
    tel.start(t0)
    for k in range(t0_tick, t0_tick + 1200):
        _tick(tel, links, k / 120)
    assert len(links.sent) <= 21 * 10 and sum(len(m) for _, m in links.sent) == messages


def test_the_cap_spreads_a_grid_points_burst_over_the_next_ticks_without_losing_a_message():
    """At the cap of 3 per tick the start's and the 1 s grid points' ~13 messages take several ticks; none is lost
    or repeated and each stream still sends rate x 10 s messages."""
    from flightstack.mavlink.telemetry import DEFAULT_STREAMS_HZ

    tel, links = _default_schedule(cap=3)
    tel.start(0.0)
    for k in range(1200):
        _tick(tel, links, k / 120)
    assert max(len(m) for _, m in links.sent) == 3
    counts: dict[int, int] = {}
    for _, msgs in links.sent:
        for msg in msgs:
            counts[msg.mid] = counts.get(msg.mid, 0) + 1
    assert counts == {mid: round(hz * 10.0) for mid, (_, hz) in DEFAULT_STREAMS_HZ.items() if hz > 0.0}


def test_every_encoder_the_builders_use_is_built_before_the_first_tick():
    """builders._ENCODED lists each message the builders encode (built in the constructor, not in the loops'
    first after-tick hooks): a builder that encodes a message missing from it would compile its encoder inside the
    control loop again. The source is read for `_enc.<name>` and `enc.<name>`."""
    import re
    from pathlib import Path

    from flightstack.mavlink import builders
    from flightstack.mavlink.fastpack import Encoders

    used = set(re.findall(r"\b_?enc\.([a-z0-9_]+)", Path(builders.__file__).read_text()))
    assert len(used) > 10 and used <= set(builders._ENCODED), sorted(used - set(builders._ENCODED))
    enc = Encoders()
    for name in builders._ENCODED:
        getattr(enc, name)
    assert set(vars(enc)) == set(builders._ENCODED)  # each a real message of the dialect, kept on the object
