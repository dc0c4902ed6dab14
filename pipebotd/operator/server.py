"""The operator socket: a Unix-domain socket (mode 0660, the service's group) speaking JSON lines.

The daemon supplies an :class:`OperatorHandler` that implements the requests
(on top of the task manager) and a ``record(topic, msg)`` callable (the bus);
every request line and every reply goes to ``record`` on ``operator/request`` and
``operator/reply``. A request the handler refuses raises :class:`RequestRefused`;
it becomes an error reply, as do malformed and unknown requests. Nothing a client
sends can stop the server.

No client can lock the safety requests out (``abort``, ``pause``, ``return-home``):

- Each connection is rate-limited (a token bucket, ``rate_hz`` with a burst of
  ``burst``): a request over the limit gets an error reply without reaching the
  handler, except a safety request, which is always dispatched. Refusals have a
  bucket of their own (``flood_limit``, refilled at ``rate_hz``): a client that
  keeps sending faster than that is flooding, and is hung up on.
- The server yields to the event loop after every request, so a client
  pipelining thousands of lines cannot stall the loop (the 50 Hz control loops,
  the failsafe monitor) for longer than one request.
- Every write waits at most ``write_timeout_s`` for the client to read; a client
  that does not read its replies is dropped.
- When all ``max_connections`` slots are taken, a new connection first evicts a
  slow client (replies unread) or the one idle longest, if idle for at least
  ``evict_idle_s``. Failing that, it gets a reserved slot (``reserved`` of them,
  ``reserved_timeout_s`` to send one line) that serves one safety request and
  refuses anything else with "too many operator connections". ``pipebotctl``
  sends one request per connection, so its ``abort`` is always heard.

Use it inside the daemon's TaskGroup::

    server = OperatorServer(cfg.operator.socket, handler, bus.publish, group=cfg.operator.group)
    tg.create_task(server.run())
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import grp
import itertools
import json
import os
import socket
import stat
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, Self

import structlog

from pipebotd.operator.protocol import (
    MAX_LINE_BYTES,
    BaseTeleop,
    OperatorReplyRecord,
    OperatorRequestRecord,
    OperatorStatus,
    ProtocolError,
    Request,
    encode,
    parse_request,
)
from pipebotd.preflight import Check, blocking

log = structlog.get_logger(__name__)

Record = Callable[[str, object], None]

SAFETY_REQUESTS = frozenset({"abort", "pause", "return-home"})
"""Always dispatched: never rate-limited, served in a reserved slot when the server is full."""
TOO_MANY = "too many operator connections"


class RequestRefused(Exception):
    """The handler will not do this now; the message goes to the operator."""


class OperatorError(RuntimeError):
    """The socket cannot be served (another daemon holds it, the group does not exist, …)."""


class OperatorHandler(Protocol):
    """What the daemon implements. Each method returns a message for the operator or raises
    RequestRefused; it must return promptly (the server waits ``request_timeout_s``)."""

    async def status(self) -> OperatorStatus: ...

    async def start(self, overrides: Sequence[str] = ()) -> str: ...

    async def preflight(self) -> list[Check]: ...

    async def pause(self) -> str: ...

    async def resume(self) -> str: ...

    async def abort(self) -> str: ...

    async def return_home(self) -> str: ...

    async def base_teleop(self, teleop: BaseTeleop) -> str: ...


def _peer_uid(writer: asyncio.StreamWriter) -> int | None:
    sock = writer.get_extra_info("socket")
    so_peercred = getattr(socket, "SO_PEERCRED", None)
    if sock is None or so_peercred is None:
        return None
    try:
        creds = sock.getsockopt(socket.SOL_SOCKET, so_peercred, struct.calcsize("3i"))
    except OSError:
        return None
    _pid, uid, _gid = struct.unpack("3i", creds)
    return int(uid)


@dataclass(eq=False)
class _Client:
    """One connection's bookkeeping: what eviction and the rate limit look at."""

    conn: int
    writer: asyncio.StreamWriter
    tokens: float
    last_active: float = field(default_factory=time.monotonic)
    """When the last request arrived (or the connection, before any)."""
    busy: bool = False
    """A request is being answered (not idle)."""
    t_tokens: float = field(default_factory=time.monotonic)
    refusals: float = 0.0
    """Refusal allowance left (a second bucket, refilled at the request rate)."""

    def slow(self) -> bool:
        """Replies waiting in the transport: the client does not read them."""
        transport = self.writer.transport
        return transport is not None and transport.get_write_buffer_size() > 0

    def take_token(self, rate_hz: float, burst: float, flood_limit: float) -> bool | None:
        """True: serve; False: refuse (over the rate); None: hang up (flooding)."""
        now = time.monotonic()
        dt = now - self.t_tokens
        self.t_tokens = now
        self.tokens = min(burst, self.tokens + dt * rate_hz)
        self.refusals = min(flood_limit, self.refusals + dt * rate_hz)
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        self.refusals -= 1.0
        return False if self.refusals >= 0.0 else None

    def drop(self) -> None:
        """Hang up now; the connection's task ends by itself (its read sees EOF)."""
        transport = self.writer.transport
        if transport is not None and not transport.is_closing():
            transport.abort()


class OperatorServer:
    def __init__(
        self,
        path: Path | str,
        handler: OperatorHandler,
        record: Record,
        *,
        group: str | None = None,
        mode: int = 0o660,
        request_timeout_s: float = 5.0,
        max_connections: int = 8,
        idle_timeout_s: float = 60.0,
        write_timeout_s: float = 2.0,
        rate_hz: float = 20.0,
        burst: int = 20,
        flood_limit: int = 200,
        evict_idle_s: float = 2.0,
        reserved: int = 8,
        reserved_timeout_s: float = 2.0,
    ) -> None:
        self.path = Path(path)
        self.handler = handler
        self.record = record
        self.group = group
        self.mode = mode
        self.request_timeout_s = request_timeout_s
        self.max_connections = max_connections
        self.idle_timeout_s = idle_timeout_s
        self.write_timeout_s = write_timeout_s
        self.rate_hz = rate_hz
        self.burst = burst
        self.flood_limit = flood_limit
        self.evict_idle_s = evict_idle_s
        self.reserved = reserved
        self.reserved_timeout_s = reserved_timeout_s
        self._limits = (rate_hz, float(burst), float(flood_limit))
        self._server: asyncio.Server | None = None
        self._connections: set[asyncio.Task[None]] = set()
        self._clients: dict[asyncio.Task[None], _Client] = {}
        self._in_reserved = 0
        self._closing = False
        self._ids = itertools.count(1)
        self.requests = 0
        self.errors = 0
        self.refused_connections = 0
        self.rate_limited = 0
        self.evicted = 0
        """Connections hung up on to make room (slow or idle) or for flooding or not reading."""
        self.reserved_served = 0

    # ----------------------------------------------------------------- lifecycle

    def _take_over_path(self) -> None:
        """Remove a stale socket file left by a dead daemon; refuse if one is still listening."""
        try:
            st = self.path.lstat()
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise OperatorError(f"{self.path} exists and is not a socket")
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
            probe.settimeout(0.5)
            try:
                probe.connect(str(self.path))
            except OSError:
                self.path.unlink(missing_ok=True)
                return
        raise OperatorError(f"another daemon is serving {self.path}")

    async def start(self) -> None:
        self._closing = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._take_over_path()
        gid = -1
        if self.group:
            try:
                gid = grp.getgrnam(self.group).gr_gid
            except KeyError as exc:
                raise OperatorError(f"operator group {self.group!r} does not exist") from exc
        self._server = await asyncio.start_unix_server(
            self._serve_client, path=str(self.path), limit=MAX_LINE_BYTES
        )
        try:
            # Under the unit (Group=pipebot, RuntimeDirectory=) the socket is born with the
            # service's group: no chown, which its SystemCallFilter (~@privileged) forbids.
            if gid >= 0 and os.stat(self.path).st_gid != gid:
                os.chown(self.path, -1, gid)
            os.chmod(self.path, self.mode)
        except OSError as exc:
            await self.close()
            raise OperatorError(
                f"cannot set {self.path} to group {self.group!r}, mode {oct(self.mode)}: "
                f"{exc.strerror}"
            ) from exc
        log.info(
            "operator socket listening", path=str(self.path), group=self.group, mode=oct(self.mode)
        )

    async def close(self) -> None:
        self._closing = True
        if self._server is not None:
            self._server.close()
            self._server = None
        for task in list(self._connections):
            task.cancel()
        if self._connections:
            await asyncio.gather(*self._connections, return_exceptions=True)
        self.path.unlink(missing_ok=True)

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    async def run(self) -> None:
        """Serve until cancelled (a long-lived task of the daemon's TaskGroup)."""
        async with self:
            await asyncio.Event().wait()

    # ----------------------------------------------------------------- connections

    def _evict_one(self) -> bool:
        """Hang up on a slow client, else on the one idle longest (if idle long enough)."""
        now = time.monotonic()
        clients = list(self._clients.values())
        slow = [c for c in clients if c.slow()]
        idle = [c for c in clients if not c.busy and now - c.last_active >= self.evict_idle_s]
        victim = slow[0] if slow else min(idle, key=lambda c: c.last_active, default=None)
        if victim is None:
            return False
        self.evicted += 1
        log.warning(
            "operator connection dropped to make room",
            connection=victim.conn,
            why="not reading its replies" if victim in slow else "idle",
        )
        del self._clients[next(t for t, c in self._clients.items() if c is victim)]
        victim.drop()
        return True

    async def _serve_client(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        task = asyncio.current_task()
        assert task is not None
        conn = next(self._ids)
        uid = _peer_uid(writer)
        if len(self._clients) >= self.max_connections and not self._evict_one():
            await self._serve_reserved(reader, writer, conn, uid)
            return
        client = _Client(conn, writer, tokens=float(self.burst), refusals=float(self.flood_limit))
        self._connections.add(task)
        self._clients[task] = client
        try:
            while True:
                try:
                    async with asyncio.timeout(self.idle_timeout_s):
                        line = await reader.readline()
                except TimeoutError:
                    return  # an idle client must not hold one of the few slots for ever
                except (ValueError, asyncio.LimitOverrunError):
                    await self._refuse_long_line(writer, conn, uid)
                    return
                if not line:
                    return
                client.last_active = time.monotonic()
                client.busy = True
                try:
                    if not await self._one_line(writer, conn, uid, line, client):
                        return
                finally:
                    client.busy = False
                # A client pipelining requests must not hold the loop: one request per turn.
                await asyncio.sleep(0)
        except (ConnectionError, BrokenPipeError):
            return
        except asyncio.CancelledError:
            # close() cancels the connections. asyncio (3.11) asks a finished client task
            # for its exception, which raises for a cancelled one: end it normally instead.
            if self._closing:
                return
            raise
        finally:
            self._connections.discard(task)
            self._clients.pop(task, None)
            await self._close_writer(writer)

    async def _one_line(
        self,
        writer: asyncio.StreamWriter,
        conn: int,
        uid: int | None,
        line: bytes,
        client: _Client | None,
    ) -> bool:
        """Record, answer and reply to one line; False: hang up on this client."""
        text = line.decode("utf-8", errors="replace").rstrip("\r\n")
        if not text.strip():
            return True
        self._record(
            "operator/request",
            OperatorRequestRecord(connection=conn, peer_uid=uid, line=text),
        )
        verdict = True if client is None else client.take_token(*self._limits)
        if not verdict:
            name, reply = self._rate_limited(line)
            if name not in SAFETY_REQUESTS:
                if verdict is None:  # refused flood_limit times more than the rate refills
                    self.evicted += 1
                    log.warning("operator client flooding: dropped", connection=conn)
                    return False
                return await self._reply(writer, conn, name, reply)
        name, reply = await self._answer(line)
        return await self._reply(writer, conn, name, reply)

    def _rate_limited(self, line: bytes) -> tuple[str | None, dict[str, Any]]:
        try:
            req = parse_request(line)
        except ProtocolError as exc:
            self.errors += 1
            return None, {"id": _id_of(line), "ok": False, "error": str(exc)}
        if req.request in SAFETY_REQUESTS:
            return req.request, {}
        self.rate_limited += 1
        self.errors += 1
        return req.request, {
            "id": req.id,
            "ok": False,
            "error": f"rate limit: at most {self.rate_hz:g} requests/s per connection",
        }

    async def _serve_reserved(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, conn: int, uid: int | None
    ) -> None:
        """The server is full of busy clients: hear one safety request, refuse anything else."""
        if self._in_reserved >= self.reserved:
            self.refused_connections += 1
            with contextlib.suppress(ConnectionError, BrokenPipeError, TimeoutError):
                await self._reply(writer, conn, None, {"id": None, "ok": False, "error": TOO_MANY})
            await self._close_writer(writer)
            return
        self._in_reserved += 1
        try:
            try:
                async with asyncio.timeout(self.reserved_timeout_s):
                    line = await reader.readline()
            except (TimeoutError, ValueError, asyncio.LimitOverrunError):
                line = b""
            name: str | None = None
            with contextlib.suppress(ProtocolError):
                name = parse_request(line).request if line.strip() else None
            if name in SAFETY_REQUESTS:
                self.reserved_served += 1
                await self._one_line(writer, conn, uid, line, None)
            else:
                self.refused_connections += 1
                if line.strip():
                    self._record(
                        "operator/request",
                        OperatorRequestRecord(
                            connection=conn,
                            peer_uid=uid,
                            line=line.decode("utf-8", errors="replace").rstrip("\r\n"),
                        ),
                    )
                await self._reply(
                    writer, conn, name, {"id": _id_of(line), "ok": False, "error": TOO_MANY}
                )
        except (ConnectionError, BrokenPipeError):
            pass
        finally:
            self._in_reserved -= 1
            await self._close_writer(writer)

    async def _refuse_long_line(
        self, writer: asyncio.StreamWriter, conn: int, uid: int | None
    ) -> None:
        self._record(
            "operator/request",
            OperatorRequestRecord(
                connection=conn, peer_uid=uid, line=f"<over {MAX_LINE_BYTES} bytes>"
            ),
        )
        await self._reply(
            writer,
            conn,
            None,
            {
                "id": None,
                "ok": False,
                "error": f"malformed request: line longer than {MAX_LINE_BYTES} bytes",
            },
        )

    def _record(self, topic: str, msg: object) -> None:
        try:
            self.record(topic, msg)
        except Exception:  # the recorder's problem must not silence the operator
            log.exception("recording an operator exchange failed", topic=topic)

    @staticmethod
    async def _close_writer(writer: asyncio.StreamWriter) -> None:
        writer.close()
        with contextlib.suppress(ConnectionError, BrokenPipeError):
            await writer.wait_closed()

    async def _reply(
        self, writer: asyncio.StreamWriter, conn: int, name: str | None, reply: dict[str, Any]
    ) -> bool:
        """Send one reply; False if the client did not take it within ``write_timeout_s``."""
        try:
            data = encode(reply)
        except (TypeError, ValueError, RecursionError) as exc:
            reply = {"id": None, "ok": False, "error": f"internal error: reply not JSON: {exc}"}
            data = encode(reply)
        self._record(
            "operator/reply",
            OperatorReplyRecord(
                connection=conn,
                request=name,
                ok=bool(reply.get("ok")),
                reply=data.decode().rstrip(),
            ),
        )
        writer.write(data)
        try:
            async with asyncio.timeout(self.write_timeout_s):
                await writer.drain()
        except TimeoutError:
            self.evicted += 1
            log.warning("operator client does not read its replies: dropped", connection=conn)
            transport = writer.transport
            if transport is not None:
                transport.abort()
            return False
        return True

    async def _answer(self, line: bytes) -> tuple[str | None, dict[str, Any]]:
        self.requests += 1
        try:
            req = parse_request(line)
        except ProtocolError as exc:
            self.errors += 1
            return None, {"id": _id_of(line), "ok": False, "error": str(exc)}
        except Exception as exc:  # any byte sequence gets a reply, whatever breaks in parsing
            self.errors += 1
            log.exception("operator request not parsed")
            return None, {"id": None, "ok": False, "error": f"malformed request: {exc!r}"[:200]}
        try:
            async with asyncio.timeout(self.request_timeout_s):
                result = await self._dispatch(req)
        except RequestRefused as exc:
            self.errors += 1
            return req.request, {"id": req.id, "ok": False, "error": str(exc)}
        except TimeoutError:
            self.errors += 1
            return req.request, {
                "id": req.id,
                "ok": False,
                "error": f"{req.request}: no answer within {self.request_timeout_s:g} s",
            }
        except Exception as exc:  # a handler bug must not take the socket down
            self.errors += 1
            log.exception("operator handler failed", request=req.request)
            return req.request, {
                "id": req.id,
                "ok": False,
                "error": f"internal error: {type(exc).__name__}: {exc}",
            }
        return req.request, {"id": req.id, "ok": True, "result": result}

    async def _dispatch(self, req: Request) -> dict[str, Any]:
        h = self.handler
        match req.request:
            case "status":
                status = await h.status()
                return json.loads(status.model_dump_json())  # type: ignore[no-any-return]
            case "start":
                # without overrides the call is the old one: a handler whose start() takes
                # none keeps working
                message = await (h.start(req.overrides) if req.overrides else h.start())
            case "preflight":
                checks = await h.preflight()
                failed = blocking(checks)
                return {
                    "checks": [dataclasses.asdict(c) for c in checks],
                    "message": "all checks pass"
                    if not failed
                    else f"{len(failed)} check(s) fail: {', '.join(c.name for c in failed)}",
                }
            case "pause":
                message = await h.pause()
            case "resume":
                message = await h.resume()
            case "abort":
                message = await h.abort()
            case "return-home":
                message = await h.return_home()
            case "base-teleop":
                assert req.teleop is not None
                message = await h.base_teleop(req.teleop)
            case _:
                raise AssertionError(req.request)
        return {"message": message}


def _id_of(line: bytes) -> Any:
    try:
        obj = json.loads(line)
    except (ValueError, RecursionError):
        return None
    ident = obj.get("id") if isinstance(obj, dict) else None
    # Echo only a scalar id: a nested one may not even encode again.
    return ident if ident is None or isinstance(ident, (str, int, float, bool)) else None
