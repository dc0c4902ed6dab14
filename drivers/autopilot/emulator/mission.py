"""The emulated PX4's side of the MAVLink mission protocol: missions, geofences, rally points.

Behaviour read from PX4's ``MavlinkMissionManager`` (``src/modules/mavlink/mavlink_mission.cpp``):

- One transfer at a time, with one partner (sysid, compid). Messages are taken when addressed
  to system 1 and to component 1, MAV_COMP_ID_MISSIONPLANNER (190) or 0.
- Upload: MISSION_COUNT → MISSION_REQUEST_INT for seq 0, 1, … → the last MISSION_ITEM(_INT) is
  answered by MISSION_ACK ACCEPTED. A request
  unanswered for 250 ms is sent again (MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT); a transfer
  with nothing heard for 5 s is dropped with "Operation timeout"
  (MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT). An item out of sequence is ignored; the
  repeated MISSION_COUNT of a client whose first request was lost restarts the requests.
  MISSION_COUNT 0 clears the list (ACK ACCEPTED); more items than the store holds:
  MAV_MISSION_NO_SPACE. A fence or rally command in a mission, a polygon vertex with
  fewer than 3 vertices: MAV_MISSION_ERROR. An unsupported command: MAV_MISSION_UNSUPPORTED;
  a frame other than global or MAV_FRAME_MISSION: MAV_MISSION_UNSUPPORTED_FRAME.
  The stored list changes only when the whole upload succeeded.
- Download: MISSION_REQUEST_LIST → MISSION_COUNT → each MISSION_REQUEST_INT
  (or MISSION_REQUEST) answered with the item; the expected seq or a repeat of the last one
  are served, anything else ends the transfer with MAV_MISSION_ERROR. The client's final
  MISSION_ACK ends it.
- MISSION_CLEAR_ALL of a type (or MAV_MISSION_TYPE_ALL) → MISSION_ACK ACCEPTED.

Deliberate simplifications: PX4 puts each list's CRC32 in MISSION_COUNT's and MISSION_ACK's
``opaque_id``; the pymavlink dialect the emulator encodes with predates that field, so
the CRC (zlib's over the packed items, not PX4's byte layout) stays in ``crc32``; the lists
live in memory, not in dataman; no MISSION_CURRENT / MISSION_ITEM_REACHED stream, and the
emulator does not fly AUTO.MISSION (the daemon flies offboard).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.emulator.model import COMPONENT_ID, SYSTEM_ID

RETRY_TIMEOUT_S = 0.25
PROTOCOL_TIMEOUT_S = 5.0
MAV_COMP_ID_MISSIONPLANNER = 190

MISSION: int = mavlink.MAV_MISSION_TYPE_MISSION
FENCE: int = mavlink.MAV_MISSION_TYPE_FENCE
RALLY: int = mavlink.MAV_MISSION_TYPE_RALLY
ALL: int = mavlink.MAV_MISSION_TYPE_ALL

MAX_COUNT = {MISSION: 500, FENCE: 64, RALLY: 32}
"""Items each list holds (PX4's dataman sizes: CONFIG_NUM_MISSION_ITMES_SUPPORTED, 64, 32)."""

ACCEPTED: int = mavlink.MAV_MISSION_ACCEPTED
ERROR: int = mavlink.MAV_MISSION_ERROR
NO_SPACE: int = mavlink.MAV_MISSION_NO_SPACE
UNSUPPORTED: int = mavlink.MAV_MISSION_UNSUPPORTED
UNSUPPORTED_FRAME: int = mavlink.MAV_MISSION_UNSUPPORTED_FRAME
INVALID: int = mavlink.MAV_MISSION_INVALID
INVALID_PARAM1: int = mavlink.MAV_MISSION_INVALID_PARAM1
CANCELLED: int = mavlink.MAV_MISSION_OPERATION_CANCELLED

FENCE_POLYGON_INCLUSION: int = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
FENCE_POLYGON_EXCLUSION: int = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
FENCE_CIRCLE_INCLUSION: int = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
FENCE_CIRCLE_EXCLUSION: int = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
FENCE_RETURN_POINT: int = mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT
RALLY_POINT: int = mavlink.MAV_CMD_NAV_RALLY_POINT
_FENCE_OR_RALLY = {
    FENCE_POLYGON_INCLUSION,
    FENCE_POLYGON_EXCLUSION,
    FENCE_CIRCLE_INCLUSION,
    FENCE_CIRCLE_EXCLUSION,
    RALLY_POINT,
}

_GLOBAL_FRAMES_FLOAT = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT}
_GLOBAL_FRAMES_INT = {mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_GLOBAL_COMMANDS = {
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LOITER_TO_ALT,
    mavlink.MAV_CMD_DO_SET_ROI_LOCATION,
    mavlink.MAV_CMD_NAV_VTOL_TAKEOFF,
    mavlink.MAV_CMD_NAV_VTOL_LAND,
    mavlink.MAV_CMD_CONDITION_GATE,
    FENCE_RETURN_POINT,
    *_FENCE_OR_RALLY,
}
_ROI_COMMANDS = {mavlink.MAV_CMD_NAV_ROI, mavlink.MAV_CMD_DO_SET_ROI}
_MISSION_FRAME_COMMANDS = {
    mavlink.MAV_CMD_DO_JUMP,
    mavlink.MAV_CMD_DO_WINCH,
    mavlink.MAV_CMD_DO_GRIPPER,
    mavlink.MAV_CMD_DO_CHANGE_SPEED,
    mavlink.MAV_CMD_DO_SET_HOME,
    mavlink.MAV_CMD_DO_LAND_START,
    mavlink.MAV_CMD_DO_TRIGGER_CONTROL,
    mavlink.MAV_CMD_DO_DIGICAM_CONTROL,
    mavlink.MAV_CMD_DO_MOUNT_CONFIGURE,
    mavlink.MAV_CMD_DO_MOUNT_CONTROL,
    mavlink.MAV_CMD_IMAGE_START_CAPTURE,
    mavlink.MAV_CMD_IMAGE_STOP_CAPTURE,
    mavlink.MAV_CMD_VIDEO_START_CAPTURE,
    mavlink.MAV_CMD_VIDEO_STOP_CAPTURE,
    mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
    mavlink.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL,
    mavlink.MAV_CMD_DO_VTOL_TRANSITION,
    mavlink.MAV_CMD_NAV_DELAY,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_DO_SET_ROI_NONE,
    mavlink.MAV_CMD_CONDITION_DELAY,
    mavlink.MAV_CMD_CONDITION_DISTANCE,
    mavlink.MAV_CMD_DO_SET_ACTUATOR,
}


class TransferState(IntEnum):
    IDLE = 0
    SENDLIST = 1  # a download: we send the items
    GETLIST = 2  # an upload: we request the items


@dataclass(frozen=True)
class MissionItem:
    """One stored item, in MISSION_ITEM_INT's terms (x, y in 1e-7 degrees in global frames)."""

    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    def packed(self) -> bytes:
        return struct.pack(
            "<BHBBffffiif",
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
        )


def list_crc32(items: list[MissionItem]) -> int:
    crc = 0
    for item in items:
        crc = zlib.crc32(item.packed(), crc)
    return crc


class MissionServer:
    """PX4's mission manager for one link; ``send`` writes a message, ``say`` a STATUSTEXT."""

    def __init__(
        self,
        mav: Any,
        send: Callable[[Any], None],
        say: Callable[[int, str], None],
        clock: Callable[[], float],
    ) -> None:
        self.mav = mav
        self._send = send
        self._say = say
        self._clock = clock
        self.lists: dict[int, list[MissionItem]] = {MISSION: [], FENCE: [], RALLY: []}
        self.crc32: dict[int, int] = {MISSION: 0, FENCE: 0, RALLY: 0}
        self.state = TransferState.IDLE
        self.mission_type = MISSION
        self._partner = (0, 0)
        self._seq = 0
        self._count = 0
        self._incoming: list[MissionItem] = []
        self._int_mode = True
        self._last_sent: float | None = None
        self._last_recv: float | None = None
        self.on_change: Callable[[int], None] | None = None
        """Called with the mission type whenever a stored list changes."""

    # ---- dispatch -------------------------------------------------------------------------

    def handle(self, msg: Any) -> None:
        if msg.target_system != SYSTEM_ID or msg.target_component not in (
            0,
            COMPONENT_ID,
            MAV_COMP_ID_MISSIONPLANNER,
        ):
            return
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            self._on_count(msg, src)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._int_mode = kind == "MISSION_ITEM_INT"
            self._on_item(msg, src)
        elif kind == "MISSION_REQUEST_LIST":
            self._on_request_list(msg, src)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._int_mode = kind == "MISSION_REQUEST_INT"
            self._on_request(msg, src)
        elif kind == "MISSION_ACK":
            self._on_ack(msg, src)
        elif kind == "MISSION_CLEAR_ALL":
            self._on_clear_all(msg, src)

    def tick(self, now: float) -> None:
        """Retries and the protocol timeout (PX4's MavlinkMissionManager::send)."""
        if (
            self.state == TransferState.GETLIST
            and self._last_sent is not None
            and now - self._last_sent > RETRY_TIMEOUT_S
        ):
            self._request(self._seq)
        elif (
            self.state != TransferState.IDLE
            and self._last_recv is not None
            and now - self._last_recv > PROTOCOL_TIMEOUT_S
        ):
            self._say(2, "Operation timeout")
            self.state = TransferState.IDLE
        elif self.state == TransferState.IDLE:
            self._last_sent = self._last_recv = None

    # ---- upload ---------------------------------------------------------------------------

    def _on_count(self, msg: Any, src: tuple[int, int]) -> None:
        self._last_recv = self._clock()
        mission_type = int(msg.mission_type)
        if self.state == TransferState.GETLIST:
            if src != self._partner:
                self._ack(src, ERROR, mission_type)
                return
            if self._seq != 0:
                self._say(2, "WPM: REJ. CMD: Busy")
                self._ack(src, ERROR, mission_type)
                return
            self._request(0)  # our first request was lost: ask again
            return
        if self.state != TransferState.IDLE:
            self._say(2, "WPM: IGN MISSION_COUNT: Busy")
            self._ack(src, ERROR, mission_type)
            return
        self._partner = src
        self.mission_type = mission_type
        if mission_type not in self.lists:
            self._ack(src, INVALID)
            return
        count = int(msg.count)
        if count > MAX_COUNT[mission_type]:
            self._ack(src, NO_SPACE)
            return
        if count == 0:
            self._store(mission_type, [])
            self._ack(src, ACCEPTED)
            return
        self.state = TransferState.GETLIST
        self._seq, self._count, self._incoming = 0, count, []
        self._request(0)

    def _on_item(self, msg: Any, src: tuple[int, int]) -> None:
        if src != self._partner:
            self._say(2, "REJ. MIS ITEM: partner id mismatch")
            return
        if int(msg.mission_type) != self.mission_type:
            self._ack(src, ERROR)
            return
        if self.state == TransferState.IDLE:
            if self._seq == int(msg.seq) + 1:  # our last ACK was lost: say it again
                self._ack(src, ACCEPTED)
            else:
                self._say(2, "IGN MISSION_ITEM: No transfer")
                self._ack(src, ERROR)
            return
        if self.state != TransferState.GETLIST:
            self._say(2, "IGN MISSION_ITEM: Busy")
            self._ack(src, ERROR)
            return
        self._last_recv = self._clock()
        if int(msg.seq) != self._seq:
            return  # out of sequence: ignored, the retry asks again
        item, result = self._parse(msg)
        if item is None:
            self._say(2, "IGN MISSION_ITEM: Invalid item")
            self._ack(src, result)
            self.state = TransferState.IDLE
            return
        if self._check_failed(item):
            self._ack(src, ERROR)
            self.state = TransferState.IDLE
            return
        self._incoming.append(item)
        self._seq += 1
        if self._seq < self._count:
            self._request(self._seq)
            return
        self.state = TransferState.IDLE
        self._store(self.mission_type, self._incoming)
        self._ack(src, ACCEPTED)

    def _parse(self, msg: Any) -> tuple[MissionItem | None, int]:
        frame, command = int(msg.frame), int(msg.command)
        x, y = msg.x, msg.y
        if frame in _GLOBAL_FRAMES_FLOAT or (self._int_mode and frame in _GLOBAL_FRAMES_INT):
            if command in _ROI_COMMANDS:
                if int(msg.param1) not in (
                    mavlink.MAV_ROI_LOCATION,
                    mavlink.MAV_ROI_NONE,
                ):
                    return None, INVALID_PARAM1
            elif command not in _GLOBAL_COMMANDS:
                return None, UNSUPPORTED
            if not self._int_mode:  # MISSION_ITEM carries degrees as floats
                x, y = round(x * 1e7), round(y * 1e7)
        elif frame == mavlink.MAV_FRAME_MISSION:
            if command not in _MISSION_FRAME_COMMANDS and command not in _ROI_COMMANDS:
                return None, UNSUPPORTED
            x, y = round(x), round(y)
        else:
            return None, UNSUPPORTED_FRAME
        if not (-(2**31) <= x < 2**31 and -(2**31) <= y < 2**31):
            return None, INVALID
        item = MissionItem(
            frame,
            command,
            int(msg.current),
            int(msg.autocontinue),
            float(msg.param1),
            float(msg.param2),
            float(msg.param3),
            float(msg.param4),
            int(x),
            int(y),
            float(msg.z),
        )
        return item, ACCEPTED

    def _check_failed(self, item: MissionItem) -> bool:
        if self.mission_type == MISSION:
            return item.command in _FENCE_OR_RALLY
        if self.mission_type == FENCE and item.command in (
            FENCE_POLYGON_INCLUSION,
            FENCE_POLYGON_EXCLUSION,
        ):
            return not item.param1 + 0.5 >= 3  # vertex count (NaN fails too)
        return False

    def _request(self, seq: int) -> None:
        self._last_sent = self._clock()
        sysid, compid = self._partner
        if self._int_mode:
            msg = self.mav.mission_request_int_encode(sysid, compid, seq, self.mission_type)
        else:
            msg = self.mav.mission_request_encode(sysid, compid, seq, self.mission_type)
        self._send(msg)

    # ---- download -------------------------------------------------------------------------

    def _on_request_list(self, msg: Any, src: tuple[int, int]) -> None:
        mission_type = int(msg.mission_type)
        if self.state == TransferState.SENDLIST and self._seq == self._count:
            self.state = TransferState.IDLE  # finished; the client's ACK was lost
        busy = self.state != TransferState.IDLE and not (
            self.state == TransferState.SENDLIST
            and mission_type == self.mission_type
            and src == self._partner
        )
        if busy:
            self._say(6, "Mission download request ignored, already active")
            return
        if mission_type not in self.lists:
            self._ack(src, INVALID, mission_type)
            return
        self._last_recv = self._clock()
        self.state = TransferState.SENDLIST
        self.mission_type = mission_type
        self._partner = src
        self._seq, self._count = 0, len(self.lists[mission_type])
        self._last_sent = self._clock()
        self._send(self.mav.mission_count_encode(src[0], src[1], self._count, mission_type))

    def _on_request(self, msg: Any, src: tuple[int, int]) -> None:
        if src != self._partner:
            self._say(2, "WPM: REJ. CMD: partner id mismatch")
            return
        if self.state == TransferState.IDLE:
            return  # PX4 ignores these in silence (some OSDs send them)
        if self.state != TransferState.SENDLIST:
            self._say(2, "WPM: REJ. CMD: Busy")
            return
        if int(msg.mission_type) != self.mission_type:
            return
        self._last_recv = self._clock()
        seq = int(msg.seq)
        if seq == self._seq and self._seq < self._count:
            self._seq += 1
        elif seq != self._seq - 1:
            self.state = TransferState.IDLE
            self._ack(src, ERROR)
            self._say(2, "WPM: REJ. CMD: Req. WP was unexpected")
            return
        self._send_item(src, seq)

    def _send_item(self, dst: tuple[int, int], seq: int) -> None:
        item = self.lists[self.mission_type][seq]
        self._last_sent = self._clock()
        args = (item.param1, item.param2, item.param3, item.param4)
        if self._int_mode:
            msg = self.mav.mission_item_int_encode(
                dst[0], dst[1], seq, item.frame, item.command, item.current,
                item.autocontinue, *args, item.x, item.y, item.z, self.mission_type,
            )  # fmt: skip
        else:
            frame = {
                mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            }.get(item.frame, item.frame)
            scale = 1e-7 if frame != mavlink.MAV_FRAME_MISSION else 1.0
            msg = self.mav.mission_item_encode(
                dst[0], dst[1], seq, frame, item.command, item.current, item.autocontinue,
                *args, item.x * scale, item.y * scale, item.z, self.mission_type,
            )  # fmt: skip
        self._send(msg)

    def _on_ack(self, msg: Any, src: tuple[int, int]) -> None:
        if src != self._partner:
            self._say(2, "REJ. WP CMD: partner id mismatch")
            return
        if self.state == TransferState.SENDLIST and int(msg.mission_type) == self.mission_type:
            self._last_recv = self._clock()
            self.state = TransferState.IDLE
        elif self.state == TransferState.GETLIST:
            if int(msg.type) == CANCELLED:
                self.state = TransferState.IDLE
            elif int(msg.type) == mavlink.MAV_MISSION_UNSUPPORTED:
                self._int_mode = not self._int_mode
                self._request(self._seq)

    # ---- clear ----------------------------------------------------------------------------

    def _on_clear_all(self, msg: Any, src: tuple[int, int]) -> None:
        if self.state != TransferState.IDLE:
            self._say(2, "WPM: IGN CLEAR CMD: Busy")
            return
        self._last_recv = self._clock()
        mission_type = int(msg.mission_type)
        types = list(self.lists) if mission_type == ALL else [mission_type]
        if not all(t in self.lists for t in types):
            self._ack(src, ERROR, mission_type)
            return
        for t in types:
            self._store(t, [])
        self._ack(src, ACCEPTED, mission_type)

    # ---- common ---------------------------------------------------------------------------

    def _store(self, mission_type: int, items: list[MissionItem]) -> None:
        self.lists[mission_type] = list(items)
        self.crc32[mission_type] = list_crc32(items)
        if self.on_change is not None:
            self.on_change(mission_type)

    def _ack(self, dst: tuple[int, int], result: int, mission_type: int | None = None) -> None:
        kind = self.mission_type if mission_type is None else mission_type
        self._send(self.mav.mission_ack_encode(dst[0], dst[1], result, kind))
