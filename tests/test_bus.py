from __future__ import annotations

import asyncio
from dataclasses import dataclass

from pipebotd.bus import Bus, BusDrops, Message


class State(Message):
    x: float


@dataclass(frozen=True)
class Raw:
    data_hex: str


async def test_publish_reaches_matching_subscribers_and_listeners() -> None:
    bus = Bus()
    seen: list[str] = []
    bus.add_listener(lambda env: seen.append(env.topic))
    with bus.subscribe("base/*") as sub, bus.subscribe("arm/state") as arm:
        bus.publish("base/telemetry", State(x=1.0))
        bus.publish("arm/state", Raw("00ff"))
        env = await sub.get(timeout_s=1)
        assert env.topic == "base/telemetry" and env.message == State(x=1.0)
        assert (await arm.get(timeout_s=1)).message == Raw("00ff")
        assert sub.get_nowait() is None
    assert seen == ["base/telemetry", "arm/state"]


async def test_slow_subscriber_drops_oldest_and_is_counted() -> None:
    bus = Bus()
    fast_seen = 0

    async def fast() -> None:
        nonlocal fast_seen
        with bus.subscribe("s", maxsize=1000, name="fast") as sub:
            while fast_seen < 100:
                await sub.get(timeout_s=1)
                fast_seen += 1

    with bus.subscribe("s", maxsize=10, name="slow") as slow:
        task = asyncio.create_task(fast())
        await asyncio.sleep(0)  # one loop turn, not time: fast() is waiting on its queue
        for i in range(100):
            bus.publish("s", State(x=float(i)))
        await asyncio.wait_for(task, 2)
        kept = [slow.get_nowait() for _ in range(10)]
        assert [e.message.x for e in kept if e] == [float(i) for i in range(90, 100)]
    assert fast_seen == 100
    assert bus.drops_per_topic["s"] == 90
    assert bus.drops_per_subscriber == {"slow": 90}
    with bus.subscribe("bus/drops") as drops:
        report = bus.report_drops()
        assert isinstance(report, BusDrops) and report.total == 90
        assert (await drops.get(timeout_s=1)).message.per_topic == {"s": 90}
        assert bus.report_drops() is None  # nothing new


async def test_routes_follow_subscriptions_coming_and_going() -> None:
    """Each topic's subscribers are matched once and cached: the cache must follow changes."""
    bus = Bus()
    bus.publish("base/state", 1)
    late = bus.subscribe("base/*", maxsize=4)
    bus.publish("base/state", 2)
    other = bus.subscribe("base/state", maxsize=4)
    bus.publish("base/state", 3)
    late.close()
    bus.publish("base/state", 4)
    got_late = [e.message for e in iter(late.get_nowait, None)]
    got_other = [e.message for e in iter(other.get_nowait, None)]
    assert got_late == [2, 3]
    assert got_other == [3, 4]
