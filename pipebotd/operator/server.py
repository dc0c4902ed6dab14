"""The operator socket: a Unix-domain socket (mode 0660, the service's group) speaking JSON lines.

The daemon supplies an :class:`OperatorHandler` that implements the requests
(on top of the task manager) and a ``record(topic, msg)`` callable (the bus);
every request line and every reply goes to ``record`` on ``operator/request`` and
``operator/reply``. A request the handler refuses raises :class:`RequestRefused`;
it becomes an error reply, as do malformed and unknown requests. Nothing a client
sends can stop the server.

Use it inside the daemon's TaskGroup::

    server = OperatorServer(cfg.operator.socket, handler, bus.publish, group=cfg.operator.group)
    tg.create_task(server.run())
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import itertools
import json
import os
import socket
import stat
import struct
from collections.abc import Callable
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

log = structlog.get_logger(__name__)

Record = Callable[[str, object], None]


class RequestRefused(Exception):
    """The handler will not do this now; the message goes to the operator."""


class OperatorError(RuntimeError):
    """The socket cannot be served (another daemon holds it, the group does not exist, …)."""


class OperatorHandler(Protocol):
    """What the daemon implements. Each method returns a message for the operator or raises
    RequestRefused; it must return promptly (the server waits ``request_timeout_s``)."""

    async def status(self) -> OperatorStatus: ...

    async def start(self) -> str: ...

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
    ) -> None:
        self.path = Path(path)
        self.handler = handler
        self.record = record
        self.group = group
        self.mode = mode
        self.request_timeout_s = request_timeout_s
        self.max_connections = max_connections
        self.idle_timeout_s = idle_timeout_s
        self._server: asyncio.Server | None = None
        self._connections: set[asyncio.Task[None]] = set()
        self._closing = False
        self._ids = itertools.count(1)
        self.requests = 0
        self.errors = 0
        self.refused_connections = 0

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

    async def _serve_client(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        task = asyncio.current_task()
        assert task is not None
        conn = next(self._ids)
        if len(self._connections) >= self.max_connections:
            self.refused_connections += 1
            with contextlib.suppress(ConnectionError, BrokenPipeError):
                await self._reply(
                    writer,
                    conn,
                    None,
                    {"id": None, "ok": False, "error": "too many operator connections"},
                )
            await self._close_writer(writer)
            return
        self._connections.add(task)
        uid = _peer_uid(writer)
        try:
            while True:
                try:
                    async with asyncio.timeout(self.idle_timeout_s):
                        line = await reader.readline()
                except TimeoutError:
                    return  # an idle client must not hold one of the few slots for ever
                except (ValueError, asyncio.LimitOverrunError):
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
                    return
                if not line:
                    return
                text = line.decode("utf-8", errors="replace").rstrip("\r\n")
                if not text.strip():
                    continue
                self._record(
                    "operator/request",
                    OperatorRequestRecord(connection=conn, peer_uid=uid, line=text),
                )
                name, reply = await self._answer(line)
                await self._reply(writer, conn, name, reply)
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
            await self._close_writer(writer)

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
    ) -> None:
        try:
            data = encode(reply)
        except (TypeError, ValueError) as exc:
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
        await writer.drain()

    async def _answer(self, line: bytes) -> tuple[str | None, dict[str, Any]]:
        self.requests += 1
        try:
            req = parse_request(line)
        except ProtocolError as exc:
            self.errors += 1
            return None, {"id": _id_of(line), "ok": False, "error": str(exc)}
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
                message = await h.start()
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
    except ValueError:
        return None
    return obj.get("id") if isinstance(obj, dict) else None
