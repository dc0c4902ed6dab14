"""The operator protocol: JSON lines over a Unix-domain socket, shared by server and pipebotctl.

One request per line, one reply per line::

    → {"id": 7, "request": "base-teleop", "speed": 0.05, "steering": -10, "duration": 2}
    ← {"id": 7, "ok": true, "result": {"message": "rolling base: 0.05 m/s, -10.0° for 2.0 s"}}
    → {"request": "fly"}
    ← {"id": null, "ok": false, "error": "unknown request 'fly' (known: status, pause, …)"}

``id`` is optional and echoed. ``status`` answers ``{"result": <OperatorStatus>}``;
the other requests answer ``{"result": {"message": …}}`` or an error.
"""

from __future__ import annotations

import json
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pipebotd.message import Message

REQUESTS = (
    "status",
    "pause",
    "resume",
    "abort",
    "return-home",
    "base-teleop",
    "start",
    "preflight",
)
MAX_LINE_BYTES = 4096


class ProtocolError(ValueError):
    """A request line that is not valid JSON, not an object, unknown, or with bad parameters."""


class BaseTeleop(BaseModel):
    """Drive the rolling base by hand (only landed, disarmed and with no program running)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    speed: float
    """Forward speed (m/s), signed; the daemon clamps it to the base's v_max."""
    steering: Annotated[float, Field(ge=-90, le=90)]
    """Steering angle (deg); the daemon clamps it to the steering servo's range."""
    duration: Annotated[float, Field(gt=0, le=30)]
    """Seconds; the base stops by itself afterwards."""


class Request(BaseModel):
    model_config = ConfigDict(frozen=True)

    request: str
    id: Any = None
    teleop: BaseTeleop | None = None
    overrides: tuple[str, ...] = ()
    """``start``: preflight checks the operator overrides by name (recorded with the request)."""


class OperatorStatus(Message):
    """What ``pipebotctl status`` shows."""

    mode: str
    phase_index: int | None = None
    phase_count: int = 0
    phase_title: str = ""
    waiting_for: str = ""
    reason: str = ""
    elapsed_s: float | None = None
    position_e: tuple[float, float, float] | None = None
    """Vehicle position in {E} (x East, y North, z up; m) from the last fix."""
    fix_quality: str = "unknown"
    battery_fraction: float | None = None
    battery_voltage_v: float | None = None
    armed: bool | None = None
    airborne: bool | None = None
    arm_out: bool = False
    """The arm is away from rest and did not come back: nothing arms or takes off."""
    faults: list[str] = Field(default_factory=list)
    alarms: list[str] = Field(default_factory=list)
    """What is wrong beside the mission, which flies on (the recording stopped, …)."""


class OperatorRequestRecord(Message):
    """Recorded on ``operator/request``: every line a client sent."""

    connection: int
    peer_uid: int | None
    line: str


class PreflightOverrideRecord(Message):
    """Recorded on ``operator/preflight-override``: a start that overrode failed checks."""

    overridden: list[str]
    """The failed checks' names, with what each read: ``name: value (expected …)``."""


class OperatorReplyRecord(Message):
    """Recorded on ``operator/reply``: every reply the server sent."""

    connection: int
    request: str | None
    ok: bool
    reply: str


def parse_request(line: bytes | str) -> Request:
    """One request line → Request; ProtocolError says what is wrong."""
    try:
        obj = json.loads(line)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ProtocolError(f"malformed request: not JSON ({exc})") from exc
    except RecursionError as exc:  # "[[[[…" deeper than the parser's recursion limit
        raise ProtocolError("malformed request: nested too deeply") from exc
    if not isinstance(obj, dict):
        raise ProtocolError("malformed request: expected a JSON object")
    name = obj.get("request")
    if not isinstance(name, str):
        raise ProtocolError('malformed request: missing "request"')
    if name not in REQUESTS:
        raise ProtocolError(f"unknown request {name!r} (known: {', '.join(REQUESTS)})")
    params = {k: v for k, v in obj.items() if k not in ("request", "id")}
    teleop = None
    if name == "base-teleop":
        try:
            teleop = BaseTeleop.model_validate(params)
        except ValidationError as exc:
            problems = "; ".join(
                f"{'.'.join(str(p) for p in e['loc']) or 'request'}: {e['msg']}"
                for e in exc.errors()
            )
            raise ProtocolError(f"bad base-teleop parameters: {problems}") from exc
    elif name == "start" and set(params) <= {"override"}:
        names = params.get("override", [])
        if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
            raise ProtocolError("bad start parameters: override is a list of check names")
        return Request(request=name, id=obj.get("id"), overrides=tuple(names))
    elif params:
        raise ProtocolError(f"{name} takes no parameters (got {', '.join(sorted(params))})")
    return Request(request=name, id=obj.get("id"), teleop=teleop)


def encode(obj: dict[str, Any]) -> bytes:
    """One reply line (NaN/infinity are not JSON: the caller turns them into null)."""
    text = json.dumps(obj, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    return text.encode() + b"\n"
