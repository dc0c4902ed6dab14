"""Repeated device events are summarised, not flooded: at most one per kind per second."""

from __future__ import annotations

from drivers.common.sink import DeviceEvent, EventLimiter, RawFrame
from drivers.herkulex.client import HerkulexBus


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_repeats_are_counted_and_the_next_event_carries_the_count() -> None:
    out: list[tuple[str, object]] = []
    clock = Clock()
    limit = EventLimiter(lambda t, m: out.append((t, m)), "herkulex", 1.0, clock)
    for i in range(500):
        clock.t = i * 0.001  # 500 in half a second
        limit("garbage", f"chunk {i}", "debug")
    limit("bad_checksum", "a different kind goes through", "warning")
    assert [m.kind for _, m in out if isinstance(m, DeviceEvent)] == ["garbage", "bad_checksum"]
    assert limit.suppressed == 499
    clock.t = 1.2
    limit("garbage", "chunk 500", "debug")
    last = out[-1][1]
    assert isinstance(last, DeviceEvent)
    assert last.detail == "chunk 500 (+499 more in 1.2 s)" and out[-1][0] == "herkulex/event"


def test_garbage_on_the_herkulex_line_is_recorded_raw_but_summarised_as_events() -> None:
    published: list[tuple[str, object]] = []
    bus = HerkulexBus("/dev/null", publish=lambda t, m: published.append((t, m)))
    noise = bytes(range(1, 200))  # no 0xFF 0xFF header anywhere: all garbage
    for _ in range(2000):
        bus._on_data(noise)
    raw = [m for t, m in published if t == "herkulex/raw" and isinstance(m, RawFrame)]
    events = [m for t, m in published if t == "herkulex/event"]
    assert len(raw) >= 2000  # every skipped byte is still in the recording
    assert 1 <= len(events) <= 3  # was one event per chunk: 2000
