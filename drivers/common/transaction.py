"""One transaction engine for the serial request/reply clients (HerkuleX, micro-servo,
rolling base, total station).

A client owns its codec and its port; this engine owns what happens between a request
going out and its reply coming back:

- **Arbitration.** :class:`ChainArbiter` is a lock whose waiters are served by priority,
  then FIFO: on a half-duplex chain an emergency frame is the next thing on the wire,
  at most one attempt (``timeout_s + guard_s``) late. The lock is taken per attempt, so
  a priority request also jumps between another request's retries.
- **The pending reply.** Each attempt registers a matcher before its bytes go out; the
  client's receive side hands every decoded reply to :meth:`Transactor.offer`. The
  attempt waits under ``asyncio.timeout(timeout_s)`` and removes itself in ``finally``.
- **Retries.** Only requests the client declares idempotent are retried (a jog or a
  drive set-point is not: it would restart a profile or arrive stale).
- **Late replies.** A reply that matches nothing pending is counted
  (:attr:`Transactor.late_replies`), published as a ``late_reply`` event and dropped.
  It is never taken as the answer of the next request:

  * where the protocol carries a sequence number (micro-servo ``seq``, rolling-base
    ``seq``, GeoCOM's transaction id) every attempt gets a new one and the matcher
    includes it, so a late reply cannot match a later attempt (``guard_s = 0``);
  * where it does not (HerkuleX: a reply names only the servo, the command and, for
    reads, the register), an attempt that timed out, or was cancelled while waiting,
    leaves its matcher behind as *stale* for ``guard_s`` after its deadline. Before the
    next attempt that expects a reply goes out, the engine waits until every stale
    matcher is consumed by its late reply or has expired (the post-timeout drain); a
    reply that matches a stale matcher is the late one (the servo answers in order)
    and is dropped. A reply later than ``timeout_s + guard_s`` after its request cannot
    be told from the next answer: ``guard_s`` is sized for that (see each client).

- **When silence becomes a fault (the one rule).** A *miss* is an attempt that got no
  matching reply within its timeout. The link is declared **silent** (a
  ``link_silent`` event, :attr:`Transactor.silent`) when there have been at least
  ``SilenceRule.misses`` = **3** consecutive misses spanning at least
  ``SilenceRule.span_s`` = **0.3 s** (from the first missed attempt going out to the
  last one's deadline). Any matched reply resets the count (``link_resumed``). So a
  single late or lost reply is never a fault; an error the device itself reports
  (a NAK, a status error, a refused command) is the client's to raise at once.
  An idempotent request is retried (at least ``retries`` times) until it is answered
  or the rule holds, so a timeout raised from an idempotent request means exactly
  "the link is silent by the rule" (corrupted replies are retried ``retries`` times:
  the device answered). While silent, each request is a single probe attempt (a dead
  chain does not hold the line for 0.3 s per request); one answer ends the silence.
  A non-idempotent request that misses raises the client's timeout after one
  attempt: one miss, which the caller may absorb (the next set-point follows anyway).
- **Budgets.** :meth:`Transactor.worst_case_s` is the longest one request can take
  once it holds the line. Each attempt is at most ``timeout_s + guard_s`` (a drain,
  then the wait), so an idempotent request takes at most
  ``max(max(1 + retries, misses) × (timeout_s + guard_s), guard_s + span_s + timeout_s
  + guard_s)``: 0.35 s for the micro-servo chain and the rolling base (50 ms, no
  guard), 0.45 s for HerkuleX (50 ms + 50 ms guard); a non-idempotent one
  ``timeout_s + guard_s``. Outer deadlines are derived from it (requests queued per
  call × worst case), never chosen shorter.
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import math
from collections.abc import AsyncIterator, Callable, Hashable
from dataclasses import dataclass, field
from typing import Any, Generic, Literal, TypeVar

from drivers.common.errors import DeviceTimeout, NotConnected
from drivers.common.sink import EventLimiter, Publish, RawFrame, discard
from drivers.common.transport import SerialLink

R = TypeVar("R")
T = TypeVar("T")
Severity = Literal["debug", "info", "warning", "error"]


class _Expired(Exception):
    """An attempt's deadline passed before its reply (set on its future by the timer)."""


def _expire(future: asyncio.Future[Any]) -> None:
    if not future.done():
        future.set_exception(_Expired())


class ChainArbiter:
    """A lock for a half-duplex chain whose waiters are served by priority, then FIFO."""

    def __init__(self) -> None:
        self._busy = False
        self._waiters: list[tuple[int, int, asyncio.Future[None]]] = []
        self._seq = itertools.count()

    @property
    def busy(self) -> bool:
        return self._busy

    @property
    def waiting(self) -> int:
        """Callers queued for the line (a cancelled one may linger until its turn)."""
        return sum(1 for _, _, fut in self._waiters if not fut.done())

    async def acquire(self, priority: bool = False) -> None:
        if not self._busy and not self._waiters:
            self._busy = True
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._waiters, (0 if priority else 1, next(self._seq), fut))
        try:
            await fut
        except asyncio.CancelledError:
            if fut.done() and not fut.cancelled():
                self.release()  # handed over just as we were cancelled: pass it on
            raise

    def release(self) -> None:
        while self._waiters:
            _, _, fut = heapq.heappop(self._waiters)
            if not fut.done():
                fut.set_result(None)
                return
        self._busy = False

    @contextlib.asynccontextmanager
    async def hold(self, priority: bool = False) -> AsyncIterator[None]:
        await self.acquire(priority)
        try:
            yield
        finally:
            self.release()


@dataclass(frozen=True, slots=True)
class SilenceRule:
    """When consecutive misses become a silent link: ``misses`` of them over ``span_s``."""

    misses: int = 3
    span_s: float = 0.3


@dataclass
class SilenceTracker:
    """Applies a :class:`SilenceRule` to the misses and answers of one link (pure)."""

    rule: SilenceRule = field(default_factory=SilenceRule)
    consecutive: int = 0
    first_miss_s: float = 0.0
    silent: bool = False

    def miss(self, sent_s: float, now_s: float) -> bool:
        """Record an attempt sent at ``sent_s`` that timed out at ``now_s``; True when the
        link has just become silent."""
        if self.consecutive == 0:
            self.first_miss_s = sent_s
        self.consecutive += 1
        if (
            not self.silent
            and self.consecutive >= self.rule.misses
            and now_s - self.first_miss_s >= self.rule.span_s - 1e-9
        ):
            self.silent = True
            return True
        return False

    def answered(self) -> bool:
        """Record a matched reply; True when it ends a silence."""
        was = self.silent
        self.consecutive = 0
        self.silent = False
        return was


@dataclass(frozen=True, slots=True)
class Attempt(Generic[R]):
    """One attempt's bytes and how to recognise its reply (built afresh per attempt)."""

    data: bytes
    matches: Callable[[R], bool | None] | None = None
    """``None``: no reply will come (a broadcast, or an ACK policy that sends none). The
    matcher answers True for the reply that completes the attempt, False for one that is
    not its own, and None for one of its own that does not complete it yet (a request
    several boards answer in turn, micro-servo SYNC_READ): that one is consumed, neither
    an answer nor a late reply."""
    key: Hashable = None
    """What a corrupted frame can still name (servo ID, transaction id), for ``fail``; a
    frozenset for an attempt several boards answer (any of them fails it)."""
    note: str = ""
    """Published with the tx :class:`RawFrame`."""
    hold_s: float = 0.0
    """With no reply: keep the line this long after the write (boards executing a broadcast)."""
    after_write: Callable[[], None] | None = None
    """Run once the bytes are written (a client tracking its own register writes)."""


@dataclass
class _Pending(Generic[R]):
    matches: Callable[[R], bool | None]
    key: Hashable
    future: asyncio.Future[R]


@dataclass
class _Stale(Generic[R]):
    matches: Callable[[R], bool | None]
    until_s: float


class Transactor(Generic[R]):
    """The request/reply engine of one serial client (``R``: the client's decoded reply)."""

    def __init__(
        self,
        device: str,
        write: Callable[[bytes], None],
        connected: Callable[[], bool],
        *,
        publish: Publish = discard,
        timeout_s: float,
        retries: int,
        guard_s: float = 0.0,
        rule: SilenceRule | None = None,
        timeout_error: Callable[[str], Exception] = DeviceTimeout,
        not_connected: Callable[[str], Exception] = NotConnected,
        retry_on: tuple[type[BaseException], ...] = (),
        on_miss: Callable[[], None] | None = None,
    ) -> None:
        self.device = device
        self._write = write
        self._connected = connected
        self.publish = publish
        self._events = EventLimiter(publish, device)
        self.timeout_s = timeout_s
        self.retries = retries
        self.guard_s = guard_s
        self.health = SilenceTracker(rule or SilenceRule())
        self._timeout_error = timeout_error
        self._not_connected = not_connected
        self.retry_on: tuple[type[BaseException], ...] = (DeviceTimeout, *retry_on)
        self._on_miss = on_miss
        """Called at each miss (a client drops a half-received frame)."""
        self.arbiter = ChainArbiter()
        self._pending: list[_Pending[R]] = []
        self._stale: list[_Stale[R]] = []
        self._drained: asyncio.Event | None = None
        self.timeouts = 0
        self.retries_done = 0
        self.late_replies = 0
        self.answered = 0
        self._worst_case: dict[tuple[bool, float, int, float, SilenceRule], float] = {}

    @classmethod
    def on_link(
        cls,
        link: SerialLink,
        publish: Publish,
        timeout_s: float,
        retries: int,
        **options: Any,
    ) -> Transactor[R]:
        """The engine writing to ``link`` (and refusing while it is closed)."""
        return cls(
            link.name,
            link.write,
            lambda: link.connected,
            publish=publish,
            timeout_s=timeout_s,
            retries=retries,
            **options,
        )

    # ------------------------------------------------------------------ budgets
    @property
    def rule(self) -> SilenceRule:
        return self.health.rule

    @property
    def silent(self) -> bool:
        """The link is silent by the rule (until the next matched reply)."""
        return self.health.silent

    def max_attempts(
        self, idempotent: bool, timeout_s: float | None = None, retries: int | None = None
    ) -> int:
        """A cap that the rule reaches first: after that many misses of at least
        ``timeout_s`` each, both the count and the span of the rule hold."""
        if not idempotent:
            return 1
        timeout = self.timeout_s if timeout_s is None else timeout_s
        least = self.retries if retries is None else retries
        by_span = math.ceil(self.rule.span_s / timeout - 1e-9) + 1 if timeout > 0 else 1
        return max(1 + least, self.rule.misses, by_span)

    def worst_case_s(self, idempotent: bool = True, timeout_s: float | None = None) -> float:
        """The longest one request can take once it holds the line (an upper bound).

        Every attempt is at most a drain and a timeout (``timeout_s + guard_s``). A
        non-idempotent request makes one. An idempotent one stops at ``1 + retries``
        attempts on corrupted replies, or when the rule holds on misses: at the
        ``misses``-th miss, or at the first miss ending ``span_s`` after the first went
        out, which is at most one attempt past ``span_s`` (plus the first drain).
        """
        timeout = self.timeout_s if timeout_s is None else timeout_s
        key = (idempotent, timeout, self.retries, self.guard_s, self.rule)
        known = self._worst_case.get(key)  # (asked for every outer deadline: memoised)
        if known is not None:
            return known
        attempt_s = timeout + self.guard_s
        if not idempotent:
            worst = attempt_s
        else:
            by_count = max(1 + self.retries, self.rule.misses) * attempt_s
            by_span = self.guard_s + self.rule.span_s + attempt_s
            worst = min(max(by_count, by_span), self.max_attempts(True, timeout) * attempt_s)
        self._worst_case[key] = worst
        return worst

    # ------------------------------------------------------------- receive side
    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    def offer(self, reply: R) -> bool:
        """A decoded reply from the wire: True if it answered the pending attempt."""
        now = self._now()
        for i, stale in enumerate(self._stale):
            if stale.until_s >= now and stale.matches(reply) is not False:
                del self._stale[i]
                self._late(reply, "reply to an attempt that timed out")
                self._wake_drain()
                return False
        for p in self._pending:
            if p.future.done():
                continue
            m = p.matches(reply)
            if m:
                p.future.set_result(reply)
                return True
            if m is None:
                return True  # one of its replies, more to come
        self._late(reply, "no request waiting for it")
        return False

    def _late(self, reply: R, why: str) -> None:
        self.late_replies += 1
        self._event("late_reply", f"{why}: {reply}", "info")  # counted; one is no fault

    def fail(self, exc: BaseException, key: Hashable = None) -> None:
        """Fail the pending attempt at once (every one when ``key`` is None, else the one
        with that key): a corrupted reply naming it, or the port lost."""
        for p in self._pending:
            if not p.future.done() and (
                key is None or p.key == key or (isinstance(p.key, frozenset) and key in p.key)
            ):
                p.future.set_exception(exc)

    # ------------------------------------------------------------- transactions
    async def transact(
        self,
        make: Callable[[], Attempt[R]],
        decode: Callable[[R], T],
        *,
        what: str,
        idempotent: bool,
        priority: bool = False,
        exclusive: bool = True,
        timeout_s: float | None = None,
        retries: int | None = None,
    ) -> T | None:
        """Run one request: ``make()`` builds each attempt, ``decode`` checks and converts
        its reply (raising one of ``retry_on`` to have it retried). ``None`` when the
        attempt expects no reply. ``exclusive=False`` (a full-duplex link with sequence
        numbers) goes out without waiting for the line. ``retries`` overrides the
        engine's for this request (the least an idempotent request is retried)."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        least = self.retries if retries is None else retries
        attempt = 0
        while True:
            try:
                return await self._attempt(make, decode, what, priority, exclusive, timeout)
            except self.retry_on as exc:
                attempt += 1
                cap = self.max_attempts(idempotent, timeout, least)  # (only once one failed)
                if isinstance(exc, DeviceTimeout):
                    # a miss: retried until the rule holds (at once if the link was silent)
                    if self.silent or attempt >= cap:
                        raise
                elif attempt >= min(cap, 1 + least):
                    raise  # answered, but garbled: the device is there, retries as set
                self.retries_done += 1
                self._event("retry", f"{what} attempt {attempt + 1}: {exc}", "debug")

    async def _attempt(
        self,
        make: Callable[[], Attempt[R]],
        decode: Callable[[R], T],
        what: str,
        priority: bool,
        exclusive: bool,
        timeout_s: float,
    ) -> T | None:
        if exclusive:
            await self.arbiter.acquire(priority)
        try:
            if not self._connected():
                raise self._not_connected(f"{self.device}: port is not open")
            att = make()
            if att.matches is not None and self._stale:
                await self._drain()
            pending: _Pending[R] | None = None
            loop = asyncio.get_running_loop()
            if att.matches is not None:
                pending = _Pending(att.matches, att.key, loop.create_future())
                self._pending.append(pending)
            try:
                sent_s = loop.time()
                try:
                    self._write(att.data)
                except NotConnected as exc:
                    raise self._not_connected(str(exc)) from exc
                self.publish(
                    f"{self.device}/raw", RawFrame.of(self.device, "tx", att.data, att.note)
                )
                if att.after_write is not None:
                    att.after_write()
                if pending is None:
                    if att.hold_s > 0:
                        await asyncio.sleep(att.hold_s)
                    return None
                # The deadline is a timer that fails the future itself (one call_at, no
                # asyncio.timeout context: a few µs less per request at several hundred
                # requests a second). Whichever comes first, the reply or the timer,
                # settles the future: there is no race between them to sort out.
                timer = loop.call_at(sent_s + timeout_s, _expire, pending.future)
                try:
                    reply = await pending.future
                except _Expired:
                    self._missed(pending, sent_s, loop.time())
                    raise self._timeout_error(
                        f"{self.device}: no answer to {what} within {timeout_s * 1000:.0f} ms"
                    ) from None
                except asyncio.CancelledError:
                    fut = pending.future
                    # cancelled with the task awaiting it, or just after its timer fired:
                    # its reply may still come; keep it from answering the next attempt
                    if fut.cancelled() or (fut.done() and isinstance(fut.exception(), _Expired)):
                        self._make_stale(pending, sent_s + timeout_s)
                    raise
                finally:
                    timer.cancel()
            finally:
                if pending is not None:
                    self._pending.remove(pending)
            self.answered += 1
            if self.health.answered():
                self._event("link_resumed", f"{what} answered", "info")
            return decode(reply)
        finally:
            if exclusive:
                self.arbiter.release()

    def _missed(self, pending: _Pending[R], sent_s: float, now_s: float) -> None:
        self.timeouts += 1
        self._make_stale(pending, now_s)
        if self._on_miss is not None:
            self._on_miss()
        if self.health.miss(sent_s, now_s):
            h = self.health
            self._event(
                "link_silent",
                f"{h.consecutive} requests unanswered over {now_s - h.first_miss_s:.3f} s "
                f"(rule: {self.rule.misses} over {self.rule.span_s} s)",
                "error",
            )

    def _make_stale(self, pending: _Pending[R], deadline_s: float) -> None:
        if self.guard_s > 0:
            self._stale.append(_Stale(pending.matches, deadline_s + self.guard_s))

    async def _drain(self) -> None:
        """Wait until no stale matcher can still claim a reply (consumed or expired)."""
        try:
            while True:
                now = self._now()
                self._stale = [s for s in self._stale if s.until_s > now]
                if not self._stale:
                    return
                self._drained = asyncio.Event()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout_at(max(s.until_s for s in self._stale)):
                        await self._drained.wait()
        finally:
            self._drained = None

    def _wake_drain(self) -> None:
        if self._drained is not None:
            self._drained.set()  # _drain looks again at what is left

    def _event(self, kind: str, detail: str, severity: Severity) -> None:
        self._events(kind, detail, severity)


class TransactionClient:
    """A client on the engine: its settings and counters under the names the clients
    have always exposed (``bus.timeouts``, ``bus.late_replies``…)."""

    txn: Transactor[Any]

    @property
    def arbiter(self) -> ChainArbiter:
        return self.txn.arbiter

    @property
    def request_timeout_s(self) -> float:
        return self.txn.timeout_s

    @property
    def retries(self) -> int:
        return self.txn.retries

    @property
    def timeouts(self) -> int:
        return self.txn.timeouts

    @property
    def retries_done(self) -> int:
        return self.txn.retries_done

    @property
    def late_replies(self) -> int:
        return self.txn.late_replies

    @property
    def silent(self) -> bool:
        """The device is silent by the engine's rule (≥ 3 misses over ≥ 0.3 s)."""
        return self.txn.silent

    def worst_case_s(self, idempotent: bool = True) -> float:
        """The longest one request can hold the line (outer deadlines derive from it)."""
        return self.txn.worst_case_s(idempotent)


__all__ = [
    "Attempt",
    "ChainArbiter",
    "SilenceRule",
    "SilenceTracker",
    "TransactionClient",
    "Transactor",
]
