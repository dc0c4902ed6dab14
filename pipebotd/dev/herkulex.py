"""HerkuleX bring-up: scan a chain, re-address, jog, reboot and clear a servo's errors.

Everything goes through :class:`drivers.herkulex.client.HerkulexBus`. A scan sends STAT
(answered whatever the ACK policy) to every ID 0…0xFD with a short timeout; each servo
that answers is then read out (EEP 0–4: model, firmware, baud code; RAM 48–49 status,
54 voltage, 55 temperature, 5 its temperature limit, 52 torque, 58 position).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from drivers.herkulex.client import HerkulexBus, HerkulexError, HerkulexTimeout
from drivers.herkulex.codec import (
    BAUD_RATES,
    EEP_BAUD_RATE,
    EEP_RAM_OFFSET,
    MAX_ID,
    MODELS,
    AckPolicy,
    Ram,
    ReadAck,
    RegisterRead,
    RegisterWrite,
    StatusDetail,
    StatusError,
)

VOLTS_PER_COUNT = 0.074
"""RAM 54 scale (the DRS-0101/0201 manual)."""

MODEL_NAMES = {b"\x01\x01": "DRS-0101", b"\x02\x01": "DRS-0201", b"\x04\x02": "DRS-0402"}
"""EEP 0–1 → model."""


@dataclass(frozen=True)
class ServoInfo:
    servo_id: int
    model: str
    firmware: str
    baud: int | None
    """The speed EEP 4 asks for (after the next REBOOT), None for an unknown code."""
    status_error: int
    status_detail: int
    voltage_v: float
    temperature_raw: int
    """RAM 55 in the servo's ADC counts (the manual converts them with a table)."""
    max_temperature_raw: int
    torque: int
    position_counts: int
    reads_answered: bool = True
    """False: only STAT answers (ACK policy 0): the rest of the row is unknown."""

    @property
    def errors(self) -> list[str]:
        return [e.name or hex(e) for e in StatusError if self.status_error & e]

    @property
    def details(self) -> list[str]:
        return [d.name or hex(d) for d in StatusDetail if self.status_detail & d]

    @property
    def too_hot(self) -> bool:
        return bool(self.status_error & StatusError.TEMPERATURE) or (
            self.temperature_raw >= self.max_temperature_raw
        )


def scan_bus(url: str, baud: int, timeout_s: float) -> HerkulexBus:
    """A bus for probing: short timeouts, a short post-timeout drain, replies to reads."""
    return HerkulexBus(
        url,
        baud,
        request_timeout_s=timeout_s,
        retries=1,
        late_guard_s=min(0.01, timeout_s),
        ack_policy=AckPolicy.READS,
        reconnect_interval_s=3600.0,  # a lost port ends the command, it is not reopened
    )


async def _eep(bus: HerkulexBus, sid: int, addr: int, length: int) -> bytes:
    reply = await bus.request(RegisterRead(sid, addr, length, "eep"))
    if not isinstance(reply, ReadAck):
        raise HerkulexError(f"servo {sid}: EEP read not answered (ACK policy 0?)")
    return reply.data


async def read_info(bus: HerkulexBus, sid: int) -> ServoInfo:
    head = await _eep(bus, sid, 0, EEP_BAUD_RATE + 1)
    model = MODEL_NAMES.get(head[0:2], f"model {head[0]:02X}{head[1]:02X}")
    status = (await bus.read_ram(sid, Ram.STATUS_ERROR, 2)).data
    power = (await bus.read_ram(sid, Ram.VOLTAGE, 2)).data
    limit = (await bus.read_ram(sid, Ram.MAX_TEMPERATURE, 1)).data[0]
    torque = (await bus.read_ram(sid, Ram.TORQUE_CONTROL, 1)).data[0]
    if sid not in bus.models and model in MODELS:  # a configured model stays as configured
        bus.models[sid] = MODELS[model]
    position = await bus.read_position(sid)
    return ServoInfo(
        servo_id=sid,
        model=model,
        firmware=f"{head[2]}.{head[3]}",
        baud=BAUD_RATES.get(head[EEP_BAUD_RATE]),
        status_error=status[0],
        status_detail=status[1],
        voltage_v=power[0] * VOLTS_PER_COUNT,
        temperature_raw=power[1],
        max_temperature_raw=limit,
        torque=torque,
        position_counts=position,
    )


async def scan(bus: HerkulexBus, ids: Iterable[int] = range(MAX_ID + 1)) -> list[ServoInfo]:
    found: list[ServoInfo] = []
    for sid in ids:
        try:
            await bus.read_status(sid)
        except HerkulexTimeout:
            continue
        # read out at once: the answer just ended the link's silence, so the reads get
        # their retries (a silent link gives each request a single attempt)
        try:
            found.append(await read_info(bus, sid))
        except HerkulexError:
            # reads unanswered (ACK policy 0 in its RAM 1): what STAT says is all there is
            status = await bus.read_status(sid)
            found.append(
                ServoInfo(
                    sid,
                    "?",
                    "?",
                    None,
                    status.status_error,
                    status.status_detail,
                    math.nan,
                    -1,
                    -1,
                    -1,
                    -1,
                    reads_answered=False,
                )
            )
    return found


def format_scan(servos: list[ServoInfo], baud: int, expected: Iterable[int] = ()) -> list[str]:
    lines = [f"{len(servos)} servo(s) answered at {baud} baud"]
    if servos:
        lines.append(
            f"{'ID':>4}  {'model':<9} {'fw':<5} {'EEP baud':>8}  {'volt':>5}  {'temp':>9}  "
            f"{'torque':<6} {'pos':>5}  status"
        )
    torque_names = {0x00: "free", 0x40: "brake", 0x60: "on"}
    for s in servos:
        state = ", ".join(s.errors) if s.errors else "ok"
        factory = "  (factory ID: give it its own with set-id)" if s.servo_id == MAX_ID else ""
        if not s.reads_answered:
            lines.append(
                f"{s.servo_id:>4}  answers STAT only (ACK policy 0: reads get no reply; a "
                f"reboot loads EEP's policy)  {state}{factory}"
            )
            continue
        lines.append(
            f"{s.servo_id:>4}  {s.model:<9} {s.firmware:<5} {s.baud or '?':>8}  "
            f"{s.voltage_v:>4.1f}V  {s.temperature_raw:>3}/{s.max_temperature_raw:<3}raw  "
            f"{torque_names.get(s.torque, hex(s.torque)):<6} {s.position_counts:>5}  "
            f"{state}{factory}"
        )
    answered = {s.servo_id for s in servos}
    missing = [sid for sid in expected if sid not in answered]
    if missing:
        lines.append(
            f"missing: {', '.join(map(str, missing))} (not answering at {baud} baud: check "
            f"power and wiring, or scan --baud with the other rates: "
            f"{', '.join(str(b) for b in sorted(BAUD_RATES.values()) if b != baud)})"
        )
    return lines


async def set_id(bus: HerkulexBus, old: int, new: int) -> str:
    """EEP ID ← new, then REBOOT so the servo answers to it; checked with a STAT."""
    if not 0 <= new <= MAX_ID:
        raise HerkulexError(f"ID {new} out of range 0…{MAX_ID}")
    try:
        await bus.read_status(new)
    except HerkulexTimeout:
        pass
    else:
        if new != old:
            raise HerkulexError(f"ID {new} already answers on this chain: nothing changed")
    await bus.read_status(old)
    await bus.request(RegisterWrite(old, EEP_RAM_OFFSET + Ram.ID, bytes((new,)), "eep"))
    stored = (await _eep(bus, old, EEP_RAM_OFFSET + Ram.ID, 1))[0]
    if stored != new:
        raise HerkulexError(f"servo {old}: EEP ID reads back {stored}, wrote {new}")
    await bus.reboot(old)
    await _wait_answer(bus, new)
    return f"servo {old} is now ID {new} (EEP written, rebooted, answers to {new})"


async def _wait_answer(bus: HerkulexBus, sid: int, attempts: int = 10) -> None:
    """STAT until it answers (a rebooting servo is silent for some tens of ms)."""
    for _ in range(attempts):
        try:
            await bus.read_status(sid)
            return
        except HerkulexTimeout:
            continue
    raise HerkulexError(f"servo {sid} does not answer after the reboot")


async def jog(bus: HerkulexBus, sid: int, position: int, playtime_s: float) -> str:
    info = await read_info(bus, sid)
    if info.status_error:
        raise HerkulexError(f"servo {sid} has errors {info.errors}: clear-errors first")
    await bus.torque(sid, "on")
    await bus.i_jog({sid: position}, max(1, round(playtime_s / 0.0112)))
    return f"servo {sid}: torque on, jog to {position} counts in {playtime_s:g} s"


async def reboot(bus: HerkulexBus, sid: int) -> str:
    await bus.read_status(sid)
    await bus.reboot(sid)
    await _wait_answer(bus, sid)
    return f"servo {sid} rebooted (torque free, RAM reloaded from EEP)"


async def clear_errors(bus: HerkulexBus, sid: int) -> str:
    before = await bus.read_status(sid)
    await bus.clear_errors(sid)
    after = await bus.read_status(sid)
    was = [e.name for e in StatusError if before.status_error & e] or ["none"]
    left = [e.name for e in StatusError if after.status_error & e]
    tail = f"; still set: {', '.join(str(n) for n in left)}" if left else ""
    return f"servo {sid}: errors cleared (were {', '.join(str(n) for n in was)}){tail}"
