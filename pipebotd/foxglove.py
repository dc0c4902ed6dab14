"""Foxglove well-known message schemas, as pydantic models (JSON encoding).

Channels carrying these are registered under the Foxglove schema names
(``foxglove.Log``, ``foxglove.FrameTransforms``, ``foxglove.PoseInFrame``,
``foxglove.SceneUpdate``) so Foxglove draws them: logs in its log panel, the
frame tree, the robot's pose and the pipes as cylinders in the 3-D panel.
Every field of Foxglove's published schemas is present (their JSON schemas mark
them all required), enums are written as their numbers, and the channels carry
Foxglove's own schema texts (``pipebotd/foxglove_schemas/``, from ``@foxglove/schemas``).
"""

from __future__ import annotations

import base64
import functools
import math
from enum import IntEnum
from importlib import resources
from typing import ClassVar

from pydantic import BaseModel, ConfigDict, Field, field_serializer


@functools.cache
def foxglove_schema_text(name: str) -> bytes:
    """Foxglove's published JSON schema of ``foxglove.<Type>`` (``name``), as vendored."""
    short = name.removeprefix("foxglove.")
    return (resources.files("pipebotd") / "foxglove_schemas" / f"{short}.json").read_bytes()


class _Fg(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Time(_Fg):
    sec: int = Field(ge=0)
    nsec: int = Field(ge=0, lt=1_000_000_000)

    @classmethod
    def from_ns(cls, t_ns: int) -> Time:
        return cls(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


class Duration(_Fg):
    sec: int
    nsec: int = Field(ge=0, lt=1_000_000_000)


class Vector3(_Fg):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class Quaternion(_Fg):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0

    @classmethod
    def from_rpy(cls, roll: float, pitch: float, yaw: float) -> Quaternion:
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        return cls(
            w=cr * cp * cy + sr * sp * sy,
            x=sr * cp * cy - cr * sp * sy,
            y=cr * sp * cy + sr * cp * sy,
            z=cr * cp * sy - sr * sp * cy,
        )


class Pose(_Fg):
    position: Vector3 = Vector3()
    orientation: Quaternion = Quaternion()


class Color(_Fg):
    r: float = Field(1.0, ge=0, le=1)
    g: float = Field(1.0, ge=0, le=1)
    b: float = Field(1.0, ge=0, le=1)
    a: float = Field(1.0, ge=0, le=1)


class LogLevel(IntEnum):
    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


class Log(_Fg):
    __foxglove_schema__: ClassVar[str] = "foxglove.Log"
    timestamp: Time
    level: LogLevel
    message: str
    name: str
    file: str = ""
    line: int = Field(0, ge=0)


class FrameTransform(_Fg):
    timestamp: Time
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion


class FrameTransforms(_Fg):
    __foxglove_schema__: ClassVar[str] = "foxglove.FrameTransforms"
    transforms: list[FrameTransform]


class PoseInFrame(_Fg):
    __foxglove_schema__: ClassVar[str] = "foxglove.PoseInFrame"
    timestamp: Time
    frame_id: str
    pose: Pose


class Point3(_Fg):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class KeyValuePair(_Fg):
    key: str
    value: str


class CylinderPrimitive(_Fg):
    pose: Pose
    size: Vector3
    bottom_scale: float = 1.0
    top_scale: float = 1.0
    color: Color


class CubePrimitive(_Fg):
    pose: Pose
    size: Vector3
    color: Color


class SpherePrimitive(_Fg):
    pose: Pose
    size: Vector3
    color: Color


class LineType(IntEnum):
    LINE_STRIP = 0
    LINE_LOOP = 1
    LINE_LIST = 2


class LinePrimitive(_Fg):
    type: LineType = LineType.LINE_STRIP
    pose: Pose = Pose()
    thickness: float = 0.05
    scale_invariant: bool = False
    points: list[Point3]
    color: Color
    colors: list[Color] = []
    indices: list[int] = []


class ArrowPrimitive(_Fg):
    """An arrow from ``pose``'s position along its +x axis."""

    pose: Pose
    shaft_length: float
    shaft_diameter: float
    head_length: float
    head_diameter: float
    color: Color


class TriangleListPrimitive(_Fg):
    pose: Pose = Pose()
    points: list[Point3]
    color: Color
    colors: list[Color] = []
    indices: list[int] = []


class TextPrimitive(_Fg):
    pose: Pose
    billboard: bool = True
    font_size: float = 12.0
    scale_invariant: bool = True
    color: Color
    text: str


class ModelPrimitive(_Fg):
    pose: Pose
    scale: Vector3 = Vector3(x=1.0, y=1.0, z=1.0)
    color: Color = Color()
    override_color: bool = False
    url: str = ""
    media_type: str = ""
    data: bytes = b""

    @field_serializer("data")
    def _base64(self, data: bytes) -> str:
        return base64.b64encode(data).decode()  # the schema's contentEncoding


class SceneEntity(_Fg):
    timestamp: Time
    frame_id: str
    id: str
    lifetime: Duration = Duration(sec=0, nsec=0)
    frame_locked: bool = False
    metadata: list[KeyValuePair] = []
    arrows: list[ArrowPrimitive] = []
    cubes: list[CubePrimitive] = []
    spheres: list[SpherePrimitive] = []
    cylinders: list[CylinderPrimitive] = []
    lines: list[LinePrimitive] = []
    triangles: list[TriangleListPrimitive] = []
    texts: list[TextPrimitive] = []
    models: list[ModelPrimitive] = []


class SceneEntityDeletionType(IntEnum):
    MATCHING_ID = 0
    ALL = 1


class SceneEntityDeletion(_Fg):
    timestamp: Time
    type: SceneEntityDeletionType = SceneEntityDeletionType.MATCHING_ID
    id: str = ""


class SceneUpdate(_Fg):
    __foxglove_schema__: ClassVar[str] = "foxglove.SceneUpdate"
    deletions: list[SceneEntityDeletion] = []
    entities: list[SceneEntity]
