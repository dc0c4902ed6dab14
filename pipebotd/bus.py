"""The message bus: typed messages, publish/subscribe by topic, bounded queues.

Messages are pydantic models or frozen dataclasses (drivers use dataclasses so
they need no pydantic); either has a JSON Schema through pydantic, which the
recorder writes beside every channel.

``publish`` never blocks and never awaits: each subscriber has its own bounded
queue, and a full queue drops its *oldest* message (state topics want the
newest). Every drop is counted per topic and per subscriber and reported on the
``bus/drops`` topic by :meth:`Bus.run_drop_reporter`. Listeners (the recorder)
are called synchronously for every message and must not block.
"""

from __future__ import annotations

import asyncio
import fnmatch
import time
from collections import Counter
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from pipebotd.message import Message

__all__ = ["Bus", "BusDrops", "Envelope", "Listener", "Message", "Subscription"]


class Envelope(NamedTuple):
    """One published message with its log time (ns since the epoch) and bus sequence number."""

    topic: str
    message: Any
    log_time_ns: int
    seq: int


class BusDrops(Message):
    """Messages dropped since the start of the run, per topic (cumulative)."""

    total: int
    per_topic: dict[str, int]
    per_subscriber: dict[str, int]


Listener = Callable[[Envelope], None]
_tuple_new = tuple.__new__


@dataclass(eq=False)
class Subscription:
    """A bounded queue of envelopes matching ``pattern`` (fnmatch syntax, e.g. ``base/*``)."""

    bus: Bus
    pattern: str
    name: str
    maxsize: int
    queue: asyncio.Queue[Envelope] = field(init=False)
    dropped: int = 0

    def __post_init__(self) -> None:
        self.queue = asyncio.Queue(self.maxsize)

    def matches(self, topic: str) -> bool:
        return topic == self.pattern or fnmatch.fnmatchcase(topic, self.pattern)

    async def get(self, timeout_s: float | None = None) -> Envelope:
        if timeout_s is None:
            return await self.queue.get()
        async with asyncio.timeout(timeout_s):
            return await self.queue.get()

    def get_nowait(self) -> Envelope | None:
        try:
            return self.queue.get_nowait()
        except asyncio.QueueEmpty:
            return None

    def close(self) -> None:
        self.bus._unsubscribe(self)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __aiter__(self) -> AsyncIterator[Envelope]:
        return self._iter()

    async def _iter(self) -> AsyncIterator[Envelope]:
        while True:
            yield await self.queue.get()


class Bus:
    def __init__(self, clock_ns: Callable[[], int] = time.time_ns) -> None:
        self._subs: list[Subscription] = []
        self._listeners: list[Listener] = []
        self._clock_ns = clock_ns
        self._seq = 0
        self.published: Counter[str] = Counter()
        self.drops_per_topic: Counter[str] = Counter()
        self.drops_per_subscriber: Counter[str] = Counter()
        self._reported_drops = 0
        self.last: dict[str, Envelope] = {}
        self._routes: dict[str, list[Subscription]] = {}
        """The subscriptions each topic goes to; cleared whenever one comes or goes."""

    # -- publishing -------------------------------------------------------------
    def publish(self, topic: str, message: object, log_time_ns: int | None = None) -> None:
        # About a thousand calls a second in a mission (every frame on the arm's chains is
        # recorded): kept to dict and tuple operations. The envelope is built with
        # tuple.__new__ (the NamedTuple's own __new__ is one more Python call).
        self._seq = seq = self._seq + 1
        env = _tuple_new(Envelope, (topic, message, log_time_ns or self._clock_ns(), seq))
        self.published[topic] += 1
        self.last[topic] = env
        for listener in self._listeners:
            listener(env)
        subs = self._routes.get(topic)
        if subs is None:  # matched once per topic, not per message (fnmatch is not cheap)
            subs = self._routes[topic] = [sub for sub in self._subs if sub.matches(topic)]
        if not subs:
            return  # most topics: only the recorder (a listener) takes them
        for sub in subs:
            q = sub.queue
            if q.full():
                q.get_nowait()
                sub.dropped += 1
                self.drops_per_topic[topic] += 1
                self.drops_per_subscriber[sub.name] += 1
            q.put_nowait(env)

    # -- subscribing ------------------------------------------------------------
    def subscribe(self, pattern: str, maxsize: int = 256, name: str | None = None) -> Subscription:
        if maxsize <= 0:
            raise ValueError("subscriber queues are bounded: maxsize must be > 0")
        sub = Subscription(self, pattern, name or pattern, maxsize)
        self._subs.append(sub)
        self._routes.clear()
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        if sub in self._subs:
            self._subs.remove(sub)
            self._routes.clear()

    def add_listener(self, listener: Listener) -> None:
        self._listeners.append(listener)

    def remove_listener(self, listener: Listener) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)

    # -- drops ------------------------------------------------------------------
    @property
    def total_drops(self) -> int:
        return sum(self.drops_per_topic.values())

    def report_drops(self, *, force: bool = False) -> BusDrops | None:
        """Publish ``bus/drops`` if anything was dropped since the last report."""
        total = self.total_drops
        if total == self._reported_drops and not force:
            return None
        self._reported_drops = total
        msg = BusDrops(
            total=total,
            per_topic=dict(self.drops_per_topic),
            per_subscriber=dict(self.drops_per_subscriber),
        )
        self.publish("bus/drops", msg)
        return msg

    async def run_drop_reporter(self, period_s: float = 1.0) -> None:
        while True:
            await asyncio.sleep(period_s)
            self.report_drops()
