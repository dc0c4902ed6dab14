"""The operator socket and pipebotctl, over a real Unix-domain socket, on the real task manager."""

from __future__ import annotations

import asyncio
import contextlib
import grp
import json
import os
import shutil
import socket
import stat
import sys
import tempfile
from collections.abc import AsyncIterator, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mission_plans import inspection_plan

from pipebotd.mission import task_manager as tm
from pipebotd.mission.control import MissionRefused, MissionStatus
from pipebotd.operator import ctl
from pipebotd.operator.handler import TaskManagerHandler
from pipebotd.operator.protocol import BaseTeleop, OperatorStatus, ProtocolError, parse_request
from pipebotd.operator.server import OperatorError, OperatorServer, RequestRefused
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parent.parent


class Control:
    """The runner's side, minus the devices: the real task manager, actions collected."""

    def __init__(self) -> None:
        cfg = tm.TaskConfig()
        self.state = tm.initial_state(tm.build_phases(inspection_plan(2), cfg), cfg)
        self.actions: list[tm.Action] = []
        self.teleops: list[BaseTeleop] = []
        self.submit(tm.Start())
        self.submit(tm.CommandDone(tm.Command.ARM, self.state.epoch))  # taking off now

    def submit(self, event: tm.Event) -> Sequence[tm.Action]:
        self.state, out = tm.step(self.state, event)
        self.actions += out
        return out

    def status(self) -> MissionStatus:
        return MissionStatus(
            self.state,
            elapsed_s=83.2,
            position_e=(1.0, 2.5, 0.4),
            fix_quality="fine (prism locked)",
            battery_fraction=0.76,
            battery_voltage_v=15.9,
        )

    def describe(self) -> str:
        return tm.describe(self.state)

    async def base_teleop(self, speed: float, steering_deg: float, duration_s: float) -> str:
        refusal = tm.base_teleop_refusal(self.state)
        if refusal:
            raise MissionRefused(refusal)
        self.teleops.append(BaseTeleop(speed=speed, steering=steering_deg, duration=duration_s))
        return f"rolling base: {speed} m/s, {steering_deg}° for {duration_s} s"


@pytest.fixture
def sock_dir(tmp_path: Path) -> Iterator[Path]:
    """tmp_path, or a shorter directory when a socket path there would exceed sun_path."""
    if len(str(tmp_path / "operator.sock")) < 100:
        yield tmp_path
        return
    d = Path(tempfile.mkdtemp(prefix="op", dir="/tmp"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


def own_group() -> str:
    return (
        "dialout"
        if os.getuid() == 0 and _group_exists("dialout")
        else grp.getgrgid(os.getgid()).gr_name
    )


def _group_exists(name: str) -> bool:
    try:
        grp.getgrnam(name)
    except KeyError:
        return False
    return True


Records = list[tuple[str, object]]


@pytest.fixture
async def served(sock_dir: Path) -> AsyncIterator[tuple[OperatorServer, Control, Records]]:
    control = Control()
    records: Records = []
    server = OperatorServer(
        sock_dir / "run" / "operator.sock",
        TaskManagerHandler(control),
        lambda topic, msg: records.append((topic, msg)),
        group=own_group(),
    )
    async with server:
        yield server, control, records


class Client:
    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    async def send(self, line: bytes) -> dict[str, Any]:
        self.writer.write(line)
        await self.writer.drain()
        async with asyncio.timeout(5):
            reply = await self.reader.readline()
        assert reply.endswith(b"\n")
        obj = json.loads(reply)
        assert isinstance(obj, dict)
        return obj

    async def request(self, **fields: Any) -> dict[str, Any]:
        return await self.send(json.dumps(fields).encode() + b"\n")

    async def close(self) -> None:
        self.writer.close()
        await self.writer.wait_closed()


async def connect(server: OperatorServer) -> Client:
    reader, writer = await asyncio.open_unix_connection(str(server.path))
    return Client(reader, writer)


async def test_socket_is_group_owned_and_0660(
    served: tuple[OperatorServer, Control, Records],
) -> None:
    server, _, _ = served
    st = server.path.stat()
    assert stat.S_ISSOCK(st.st_mode)
    assert stat.S_IMODE(st.st_mode) == 0o660
    assert st.st_gid == grp.getgrnam(own_group()).gr_gid


async def test_status_and_every_exchange_recorded(
    served: tuple[OperatorServer, Control, Records],
) -> None:
    server, _, records = served
    c = await connect(server)
    reply = await c.request(id=7, request="status")
    await c.close()
    assert reply["ok"] is True and reply["id"] == 7
    status = OperatorStatus.model_validate(reply["result"])
    assert status.mode == "RUNNING"
    assert (status.phase_index, status.phase_count, status.phase_title) == (0, 13, "take-off")
    assert status.position_e == (1.0, 2.5, 0.4)
    assert status.battery_fraction == 0.76
    topics = [t for t, _ in records]
    assert topics == ["operator/request", "operator/reply"]
    req, rep = records[0][1], records[1][1]
    assert json.loads(req.line) == {"id": 7, "request": "status"}  # type: ignore[attr-defined]
    assert req.peer_uid == os.getuid()  # type: ignore[attr-defined]
    assert rep.ok and rep.request == "status"  # type: ignore[attr-defined]


async def test_pause_resume_abort_drive_the_task_manager(
    served: tuple[OperatorServer, Control, Records],
) -> None:
    server, control, _ = served
    c = await connect(server)
    r = await c.request(request="pause")
    assert r["ok"] and control.state.mode is tm.Mode.PAUSED
    assert r["result"]["message"].startswith("PAUSED")
    r = await c.request(request="pause")
    assert r == {"id": None, "ok": False, "error": "not possible in PAUSED"}
    r = await c.request(request="resume")
    assert r["ok"] and control.state.mode is tm.Mode.RUNNING
    r = await c.request(request="return-home")
    assert r["ok"] and control.state.mode is tm.Mode.RETURNING
    r = await c.request(request="return-home")
    assert not r["ok"] and "not possible in RETURNING" in r["error"]
    r = await c.request(request="abort")
    assert r["ok"] and control.state.mode in (tm.Mode.ABORTING, tm.Mode.ABORTED)
    await c.close()


async def test_base_teleop_refused_in_flight_and_validated(
    served: tuple[OperatorServer, Control, Records],
) -> None:
    server, control, _ = served
    c = await connect(server)
    r = await c.request(request="base-teleop", speed=0.05, steering=-10, duration=2)
    assert r == {"id": None, "ok": False, "error": "the vehicle is armed"}
    r = await c.request(request="base-teleop", speed=0.05, steering=-10)
    assert not r["ok"] and r["error"] == "bad base-teleop parameters: duration: Field required"
    r = await c.send(b'{"request": "base-teleop", "speed": NaN, "steering": 0, "duration": 1}\n')
    assert not r["ok"] and "speed" in r["error"]
    r = await c.request(request="base-teleop", speed=0.1, steering=0, duration=60)
    assert not r["ok"] and "duration" in r["error"]
    await c.close()
    assert control.teleops == []


async def test_base_teleop_refused_idle_at_home(sock_dir: Path) -> None:
    """docs/deploy.md: landed, disarmed, paused only. IDLE at home is not paused."""
    cfg = tm.TaskConfig()
    control = Control()
    control.state = tm.initial_state(tm.build_phases(inspection_plan(2), cfg), cfg)
    control.submit(tm.VehicleReport(armed=False, airborne=False))
    assert control.state.mode is tm.Mode.IDLE
    async with OperatorServer(
        sock_dir / "op.sock", TaskManagerHandler(control), lambda t, m: None
    ) as server:
        c = await connect(server)
        r = await c.request(request="base-teleop", speed=0.05, steering=-10, duration=2)
        await c.close()
    assert r == {
        "id": None,
        "ok": False,
        "error": "base-teleop only while a mission is paused (mode IDLE)",
    }
    assert control.teleops == []


async def test_base_teleop_allowed_paused_on_the_ground(sock_dir: Path) -> None:
    control = Control()
    control.submit(tm.OperatorPause())  # paused on the ground at home, armed: refused
    control.submit(tm.VehicleReport(armed=False, airborne=False))
    async with OperatorServer(
        sock_dir / "op.sock", TaskManagerHandler(control), lambda t, m: None
    ) as server:
        c = await connect(server)
        r = await c.request(request="base-teleop", speed=0.05, steering=-10, duration=2)
        await c.close()
    assert r["ok"], r
    assert control.teleops == [BaseTeleop(speed=0.05, steering=-10, duration=2)]


@pytest.mark.parametrize(
    ("line", "error"),
    [
        (b"hello\n", "malformed request: not JSON"),
        (b"[1, 2]\n", "malformed request: expected a JSON object"),
        (b'{"id": 3}\n', 'malformed request: missing "request"'),
        (b'{"request": 5}\n', 'malformed request: missing "request"'),
        (b'{"request": "fly", "id": 4}\n', "unknown request 'fly' (known: status, pause,"),
        (b'{"request": "pause", "now": true}\n', "pause takes no parameters (got now)"),
        (b'\xff\xfe{"request"\n', "malformed request: not JSON"),
    ],
)
async def test_malformed_and_unknown_requests_get_an_error_reply(
    served: tuple[OperatorServer, Control, Records],
    line: bytes,
    error: str,
) -> None:
    server, control, records = served
    before = control.state
    c = await connect(server)
    r = await c.send(line)
    assert r["ok"] is False and r["error"].startswith(error)
    r2 = await c.request(request="status")  # the connection still works
    assert r2["ok"]
    await c.close()
    assert control.state is before
    assert [t for t, _ in records] == ["operator/request", "operator/reply"] * 2
    assert records[1][1].ok is False  # type: ignore[attr-defined]
    if b'"id": 4' in line:
        assert r["id"] == 4


async def test_an_over_long_line_is_refused_and_the_server_survives(
    served: tuple[OperatorServer, Control, Records],
) -> None:
    server, _, _ = served
    c = await connect(server)
    r = await c.send(b'{"request": "status", "pad": "' + b"x" * 10000 + b'"}\n')
    assert not r["ok"] and "longer than" in r["error"]
    await c.close()
    c2 = await connect(server)
    assert (await c2.request(request="status"))["ok"]
    await c2.close()


class Broken:
    async def status(self) -> OperatorStatus:
        raise ZeroDivisionError("oops")

    async def start(self) -> str:
        raise RequestRefused("already RUNNING")

    async def pause(self) -> str:
        await asyncio.sleep(10)  # a request that hangs: the server's own timeout answers
        return "never"

    async def resume(self) -> str:
        raise RequestRefused("nothing to resume")

    async def abort(self) -> str:
        return "ok"

    async def return_home(self) -> str:
        return "ok"

    async def base_teleop(self, teleop: BaseTeleop) -> str:
        return "ok"


async def test_handler_errors_and_slowness_become_error_replies(sock_dir: Path) -> None:
    async with OperatorServer(
        sock_dir / "op.sock", Broken(), lambda t, m: None, request_timeout_s=0.2
    ) as server:
        c = await connect(server)
        r = await c.request(request="status")
        assert r == {"id": None, "ok": False, "error": "internal error: ZeroDivisionError: oops"}
        r = await c.request(request="pause")
        assert r == {"id": None, "ok": False, "error": "pause: no answer within 0.2 s"}
        r = await c.request(request="resume")
        assert r == {"id": None, "ok": False, "error": "nothing to resume"}
        r = await c.request(request="abort")
        assert r == {"id": None, "ok": True, "result": {"message": "ok"}}
        await c.close()
        assert server.errors == 3


async def test_closing_drops_idle_clients_and_removes_the_socket(sock_dir: Path) -> None:
    loop = asyncio.get_running_loop()
    problems: list[dict[str, Any]] = []
    loop.set_exception_handler(lambda _loop, context: problems.append(context))
    try:
        server = OperatorServer(sock_dir / "op.sock", Broken(), lambda t, m: None)
        await server.start()
        c = await connect(server)
        await c.request(request="abort")
        await server.close()
        assert not server.path.exists()
        assert await c.reader.read() == b""
        await c.close()
        for _ in range(5):
            await asyncio.sleep(0)  # loop turns, not time: the cancelled client tasks finish
    finally:
        loop.set_exception_handler(None)
    assert problems == []  # no "Exception in callback" from a cancelled client task


async def test_stale_socket_is_replaced_and_a_live_one_refused(sock_dir: Path) -> None:
    path = sock_dir / "op.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(path))
    stale.close()  # the file stays, nobody listens: a dead daemon's leftover
    async with OperatorServer(path, Broken(), lambda t, m: None) as first:
        with pytest.raises(OperatorError, match="another daemon"):
            await OperatorServer(path, Broken(), lambda t, m: None).start()
        c = await connect(first)
        assert (await c.request(request="abort"))["ok"]
        await c.close()
    path.write_text("not a socket")
    with pytest.raises(OperatorError, match="not a socket"):
        await OperatorServer(path, Broken(), lambda t, m: None).start()
    with pytest.raises(OperatorError, match="group 'no-such-group-x' does not exist"):
        await OperatorServer(
            sock_dir / "b.sock", Broken(), lambda t, m: None, group="no-such-group-x"
        ).start()


async def test_run_serves_until_cancelled(sock_dir: Path) -> None:
    server = OperatorServer(sock_dir / "op.sock", Broken(), lambda t, m: None)
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(server.run())
        await wait_until(server.path.exists, 10.0, message=f"{server.path} created")
        c = await connect(server)
        assert (await c.request(request="abort"))["ok"]
        await c.close()
        task.cancel()
    assert not server.path.exists()


# ------------------------------------------------------------------ pipebotctl


async def test_ctl_status_is_human_readable(
    served: tuple[OperatorServer, Control, Records],
    capsys: pytest.CaptureFixture[str],
) -> None:
    server, control, _ = served
    control.submit(tm.ArmCollision("tcp error 4 cm"))
    code = await asyncio.to_thread(ctl.main, ["--socket", str(server.path), "status"])
    out = capsys.readouterr().out
    assert code == 0
    lines = out.splitlines()
    assert lines[0] == "mode      RUNNING"
    assert "phase     1/13 take-off (retract the arm)" in lines
    assert "position  E 1.000  N 2.500  H 0.400 m" in lines
    assert "fix       fine (prism locked)" in lines
    assert "battery   76% 15.9 V" in lines
    assert "faults    arm collision: tcp error 4 cm" in lines
    assert "elapsed   1:23" in lines


async def test_ctl_commands_and_exit_codes(
    served: tuple[OperatorServer, Control, Records],
    capsys: pytest.CaptureFixture[str],
) -> None:
    server, control, _ = served
    sock = str(server.path)
    assert await asyncio.to_thread(ctl.main, ["--socket", sock, "pause"]) == ctl.EXIT_OK
    assert capsys.readouterr().out.startswith("PAUSED")
    assert await asyncio.to_thread(ctl.main, ["--socket", sock, "pause"]) == ctl.EXIT_REFUSED
    assert "pause refused: not possible in PAUSED" in capsys.readouterr().err
    code = await asyncio.to_thread(
        ctl.main,
        [
            "--socket",
            sock,
            "base-teleop",
            "--speed",
            "0.05",
            "--steering",
            "-10",
            "--duration",
            "2",
        ],
    )
    assert code == ctl.EXIT_REFUSED
    assert "base-teleop refused: the vehicle is armed" in capsys.readouterr().err
    assert await asyncio.to_thread(ctl.main, ["--socket", sock, "--json", "resume"]) == 0
    assert json.loads(capsys.readouterr().out)["ok"] is True
    assert await asyncio.to_thread(ctl.main, ["--socket", sock, "return-home"]) == 0
    assert control.state.mode is tm.Mode.RETURNING
    assert await asyncio.to_thread(ctl.main, ["--socket", sock, "abort"]) == 0
    assert ctl.main(["--socket", sock, "fly"]) == ctl.EXIT_USAGE
    assert ctl.main(["--socket", sock, "base-teleop", "--speed", "1"]) == ctl.EXIT_USAGE


def test_ctl_says_clearly_when_the_daemon_is_not_running(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    missing = tmp_path / "nothing.sock"
    assert ctl.main(["--socket", str(missing), "status"]) == ctl.EXIT_NOT_RUNNING
    assert capsys.readouterr().err == (
        f"pipebotctl: pipebotd is not running (nothing listening on {missing})\n"
    )


async def test_pipebotctl_as_a_process(served: tuple[OperatorServer, Control, Records]) -> None:
    server, _, _ = served
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "pipebotd.operator.ctl",
        "--socket",
        str(server.path),
        "status",
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    async with asyncio.timeout(30):
        out, err = await proc.communicate()
    assert proc.returncode == 0, err
    assert out.decode().startswith("mode      RUNNING\nphase     1/13 take-off\n")


def test_ctl_on_a_stale_socket_file_says_not_running(
    sock_dir: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = sock_dir / "stale.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.close()
    assert ctl.main(["--socket", str(path), "status"]) == ctl.EXIT_NOT_RUNNING
    assert "pipebotd is not running" in capsys.readouterr().err


async def test_ctl_when_the_daemon_hangs_up_or_stays_silent(
    sock_dir: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    async def hang_up(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        await reader.readline()
        writer.close()

    async def silent(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        await reader.read()  # until the client gives up
        writer.close()

    for handler, expected in (
        (hang_up, "closed the connection without answering"),
        (silent, "did not answer within 0.3 s"),
    ):
        path = sock_dir / f"{handler.__name__}.sock"
        server = await asyncio.start_unix_server(handler, path=str(path))
        try:
            code = await asyncio.to_thread(
                ctl.main, ["--socket", str(path), "--timeout", "0.3", "status"]
            )
        finally:
            server.close()
            await server.wait_closed()
        assert code == ctl.EXIT_NO_ANSWER
        assert expected in capsys.readouterr().err


async def test_connections_beyond_the_limit_are_refused_politely(sock_dir: Path) -> None:
    async with OperatorServer(
        sock_dir / "op.sock", Broken(), lambda t, m: None, max_connections=1, reserved=1
    ) as server:
        first = await connect(server)
        assert (await first.request(request="abort"))["ok"]
        second = await connect(server)  # a reserved slot: one safety request, nothing else
        assert await second.request(request="status") == {
            "id": None,
            "ok": False,
            "error": "too many operator connections",
        }
        assert await second.reader.read() == b""
        await second.close()
        assert (await first.request(request="abort"))["ok"]
        await first.close()
        assert server.refused_connections == 1


async def test_idle_clients_cannot_lock_abort_out(sock_dir: Path) -> None:
    """Eight idle connections used to lock abort out for 60 s; reconnecting renewed it."""
    control = Control()
    async with OperatorServer(
        sock_dir / "op.sock", TaskManagerHandler(control), lambda t, m: None, evict_idle_s=0.2
    ) as server:
        idle = [await connect(server) for _ in range(8)]
        await wait_until(lambda: len(server._clients) == 8)
        # Fresh idle clients (not yet idle for evict_idle_s): abort gets a reserved slot.
        c = await connect(server)
        r = await c.request(request="pause")
        assert r["ok"], r
        assert await c.reader.read() == b""  # one request, then the slot is free again
        await c.close()
        assert server.reserved_served == 1
        # Once they have idled, a newcomer evicts the one idle longest and stays connected.
        await asyncio.sleep(0.3)
        c = await connect(server)
        assert (await c.request(request="status"))["ok"]
        assert (await c.request(request="abort"))["ok"]
        await c.close()
        assert server.evicted == 1
        async with asyncio.timeout(5):
            assert await idle[0].reader.read() == b""  # the oldest idle one was hung up on
        for i in idle:
            i.writer.close()
    assert control.state.mode in (tm.Mode.ABORTING, tm.Mode.ABORTED)


async def test_busy_clients_cannot_lock_abort_out(sock_dir: Path) -> None:
    """Clients that keep their slots busy: a safety request still gets through, others don't."""
    control = Control()
    async with OperatorServer(
        sock_dir / "op.sock", TaskManagerHandler(control), lambda t, m: None, max_connections=2
    ) as server:
        busy = [await connect(server) for _ in range(2)]
        stop = asyncio.Event()

        async def chatter(c: Client) -> None:
            while not stop.is_set():
                await c.request(request="status")
                await asyncio.sleep(0.01)

        tasks = [asyncio.create_task(chatter(b)) for b in busy]
        await wait_until(lambda: len(server._clients) == 2)
        c = await connect(server)
        assert (await c.request(request="status"))["error"] == "too many operator connections"
        await c.close()
        c = await connect(server)
        assert (await c.request(request="return-home"))["ok"]
        await c.close()
        stop.set()
        await asyncio.gather(*tasks)
        for b in busy:
            await b.close()
    assert control.state.mode is tm.Mode.RETURNING


async def pipelined(server: OperatorServer, n: int) -> tuple[Client, list[dict[str, Any]]]:
    c = await connect(server)
    c.writer.write(b'{"request": "status"}\n' * n)
    replies = []
    async with asyncio.timeout(20):
        for _ in range(n):
            replies.append(json.loads(await c.reader.readline()))
    return c, replies


async def test_a_pipelining_client_is_rate_limited_and_does_not_stall_the_loop(
    sock_dir: Path,
) -> None:
    control = Control()
    lags: list[float] = []
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()

    async def ticker() -> None:
        while not stop.is_set():
            t = loop.time()
            await asyncio.sleep(0)
            lags.append(loop.time() - t)

    async with OperatorServer(
        sock_dir / "op.sock", TaskManagerHandler(control), lambda t, m: None, rate_hz=10, burst=5
    ) as server:
        tick = asyncio.create_task(ticker())
        c, replies = await pipelined(server, 100)
        stop.set()
        await tick
        ok = [r for r in replies if r["ok"]]
        limited = [r for r in replies if not r["ok"]]
        assert 5 <= len(ok) <= 10  # the burst, and what refilled meanwhile
        assert limited and all(r["error"].startswith("rate limit") for r in limited)
        c.writer.write(b'{"request": "abort"}\n')  # never rate-limited
        assert json.loads(await c.reader.readline())["ok"]
        await c.close()
    assert server.rate_limited == len(limited)
    # The ticker ran between the requests: no single turn took the whole batch.
    assert len(lags) >= 100
    assert control.state.mode in (tm.Mode.ABORTING, tm.Mode.ABORTED)


async def test_a_flooding_client_is_hung_up_on(sock_dir: Path) -> None:
    async with OperatorServer(
        sock_dir / "op.sock", Broken(), lambda t, m: None, rate_hz=1, burst=1, flood_limit=20
    ) as server:
        c = await connect(server)
        c.writer.write(b'{"request": "resume"}\n' * 100)
        async with asyncio.timeout(5):
            data = await c.reader.read()  # until the server hangs up
        assert data.count(b"\n") == 21  # one answered, twenty refused, then EOF
        await c.close()
        assert server.evicted == 1


async def test_a_client_that_does_not_read_is_dropped(sock_dir: Path) -> None:
    control = Control()
    async with OperatorServer(
        sock_dir / "op.sock",
        TaskManagerHandler(control),
        lambda t, m: None,
        write_timeout_s=0.2,
        rate_hz=1e6,
        burst=1_000_000,
    ) as server:
        _reader, writer = await asyncio.open_unix_connection(str(server.path))
        # Replies of ~600 bytes each: a few thousand fill both socket buffers and the
        # transport's high-water mark, then drain() waits for a reader that never comes.
        writer.write(b'{"request": "status"}\n' * 4000)
        await wait_until(lambda: server.evicted == 1, timeout_s=10)
        await wait_until(lambda: not server._clients)
        writer.close()
        c = await connect(server)
        assert (await c.request(request="abort"))["ok"]
        await c.close()


def test_deeply_nested_json_is_a_protocol_error() -> None:
    for line in (b"[" * 4000, b'{"request": "status", "id": ' + b"[" * 4000 + b"]" * 4000 + b"}"):
        with pytest.raises(ProtocolError, match="nested too deeply"):
            parse_request(line)


@given(st.binary(max_size=300) | st.text(max_size=200).map(str.encode))
@settings(max_examples=300, deadline=None)
def test_parse_request_of_any_bytes_is_a_request_or_a_protocol_error(line: bytes) -> None:
    with contextlib.suppress(ProtocolError):
        parse_request(line)


async def test_any_bytes_get_an_error_reply_or_a_closed_connection(
    served: tuple[OperatorServer, Control, Records],
) -> None:
    server, _control, _ = served
    lines = [
        b"[" * 4000 + b"\n",
        b'{"a":' * 800 + b"\n",
        b'{"request": "status", "id": ' + b"[" * 2000 + b"]" * 2000 + b"}\n",
        b'{"request": "status", "id": 1' + b"0" * 4000 + b"}\n",
        b'{"request": "status", "id": 1' + b"0" * 5000 + b"}\n",  # over the line limit
        b"\x00\x01\x02\xff\n",
        b'{"request": "\xff"}\n',
        b'{"request": "status", "id": {"x": [1, 2]}}\n',
        bytes(range(256)) + b"\n",
    ]
    for line in lines:
        c = await connect(server)
        c.writer.write(line)
        async with asyncio.timeout(5):
            reply = await c.reader.readline()
        if reply:
            obj = json.loads(reply)
            assert isinstance(obj, dict) and isinstance(obj["ok"], bool), (line[:40], obj)
        await c.close()
    c = await connect(server)
    assert (await c.request(request="status"))["ok"]  # still served
    await c.close()


async def test_a_failing_recorder_does_not_silence_the_operator(sock_dir: Path) -> None:
    def broken_record(topic: str, msg: object) -> None:
        raise RuntimeError("disk full")

    async with OperatorServer(sock_dir / "op.sock", Broken(), broken_record) as server:
        c = await connect(server)
        assert (await c.request(request="abort"))["ok"]
        await c.close()


async def test_idle_clients_are_dropped(sock_dir: Path) -> None:
    async with OperatorServer(
        sock_dir / "op.sock", Broken(), lambda t, m: None, idle_timeout_s=0.2
    ) as server:
        c = await connect(server)
        async with asyncio.timeout(5):
            assert await c.reader.read() == b""  # the server hung up on us
        await c.close()
