"""Recordings Foxglove opens: every channel's JSON schema in the subset its parser takes.

The subset checker (``pipebot_log.foxglove_subset``) is tested on what Foxglove refuses,
the Foxglove channels carry Foxglove's own published schemas with complete bodies, and
the daemon's own schemas are rewritten into the subset with their messages still valid
against them. The last test flies the compact mission in the real daemon and walks every
schema of its recording.
"""

from __future__ import annotations

import importlib
import json
import pkgutil
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from pipebot_log.check import check
from pipebot_log.foxglove_subset import subset_errors
from pipebot_log.reading import mapping, points
from pydantic import BaseModel

import drivers
import pipebotd
import pipebotd.foxglove as fg
from pipebotd.bus import BusDrops, Message
from pipebotd.config import load_scenario
from pipebotd.mission.messages import TcpSample
from pipebotd.planning.mission import plan_mission
from pipebotd.planning.plan import Plan
from pipebotd.recorder import schema_info
from pipebotd.scene import body_frames, body_pose, mission_scene, site_frames, site_scene
from tests.conftest import ROOT

SCENARIO = ROOT / "config" / "scenarios" / "paper-two-arrays.toml"
FOXGLOVE_TYPES = ("Log", "FrameTransforms", "PoseInFrame", "SceneUpdate")


def _schema(cls: type) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(schema_info(cls).data)
    return doc


def _body(cls: type, message: object) -> Any:
    return json.loads(schema_info(cls).serialize(message))


# -- the checker --------------------------------------------------------------------------------


def _root(**props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": props}


@pytest.mark.parametrize(
    ("schema", "why"),
    [
        ({"properties": {}}, 'expected "type": "object"'),
        ({"type": "object"}, "without properties"),
        (_root(a={"$ref": "#/$defs/A"}), "$ref is not understood"),
        (_root(a={"anyOf": [{"type": "number"}, {"type": "null"}]}), "anyOf is not understood"),
        (_root(a={"type": ["number", "null"]}), "unsupported type ['number', 'null']"),
        (_root(a={"type": "null"}), "unsupported type 'null'"),
        (_root(a={"type": "array", "prefixItems": [{"type": "number"}]}), "prefixItems"),
        (_root(a={"type": "array", "items": {"type": "array", "items": {}}}), "array items"),
        (_root(a={"type": "array", "items": {"oneOf": [{"title": "A", "const": 0}]}}), "items"),
        (_root(a={"type": "object", "additionalProperties": {"type": "integer"}}), "untyped"),
        (_root(a={"oneOf": [{"title": "A", "const": "a"}]}), "number values"),
        (_root(a={"type": "string", "contentEncoding": "base16"}), "contentEncoding"),
        (_root(a=_root(b={"type": "object"})), "a.b: an object without properties"),
    ],
)
def test_the_checker_refuses_what_foxglove_refuses(schema: dict[str, Any], why: str) -> None:
    errors = subset_errors(schema)
    assert errors and why in errors[0], errors


def test_the_checker_takes_the_subset() -> None:
    schema = _root(
        flag={"type": "boolean"},
        name={"type": "string", "enum": ["a", "b"]},
        blob={"type": "string", "contentEncoding": "base64"},
        n={"type": "integer", "minimum": 0},
        xyz={"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
        level={"oneOf": [{"title": "LOW", "const": 0}, {"title": "HIGH", "const": 1}]},
        pose=_root(x={"type": "number"}),
        pairs={"type": "array", "items": _root(key={"type": "string"})},
    )
    assert subset_errors(schema) == []


# -- Foxglove's own types -----------------------------------------------------------------------


def _fields(model: type[BaseModel], schema: dict[str, Any], path: str) -> list[str]:
    """Where the model's fields differ from the schema's properties, recursively."""
    out = []
    props = schema["properties"]
    if set(model.model_fields) != set(props):
        out.append(f"{path}: model {sorted(model.model_fields)} vs schema {sorted(props)}")
    for name, info in model.model_fields.items():
        sub = props.get(name, {})
        ann = info.annotation
        inner = getattr(ann, "__args__", (ann,))[0]
        if sub.get("type") == "array" and sub["items"].get("type") == "object":
            out += _fields(inner, sub["items"], f"{path}.{name}[]")
        elif sub.get("type") == "object":
            out += _fields(ann, sub, f"{path}.{name}")  # type: ignore[arg-type]
    return out


@pytest.mark.parametrize("name", FOXGLOVE_TYPES)
def test_foxglove_channels_carry_foxglove_s_schemas(name: str) -> None:
    cls = getattr(fg, name)
    info = schema_info(cls)
    official = json.loads(fg.foxglove_schema_text(f"foxglove.{name}"))
    assert info.name == f"foxglove.{name}" and official["title"] == info.name
    assert json.loads(info.data) == official  # the published text, not pydantic's
    assert subset_errors(official) == []
    assert _fields(cls, official, name) == []  # every field Foxglove defines, and no other


def test_foxglove_bodies_are_complete_and_valid() -> None:
    scenario = load_scenario(SCENARIO)
    plan = plan_mission(scenario, "exact")
    t = 1_900_000_000_123_456_789
    track = [(0.0, 0.0, 0.0), (1.0, 0.5, 2.0), (2.0, 2.0, 2.5)]
    scene = mission_scene(t, plan, track, [(4.0, 4.0, 1.3)])
    tagged = fg.SceneEntity(
        timestamp=fg.Time.from_ns(t),
        frame_id="E",
        id="tags",
        arrows=[
            fg.ArrowPrimitive(
                pose=fg.Pose(),
                shaft_length=0.3,
                shaft_diameter=0.02,
                head_length=0.1,
                head_diameter=0.05,
                color=fg.Color(),
            )
        ],
        texts=[fg.TextPrimitive(pose=fg.Pose(), color=fg.Color(), text="IP-1")],
        triangles=[fg.TriangleListPrimitive(points=[fg.Point3()] * 3, color=fg.Color())],
        models=[fg.ModelPrimitive(pose=fg.Pose(), data=b"\x00glb", media_type="model/gltf")],
    )
    deleted = fg.SceneUpdate(
        deletions=[
            fg.SceneEntityDeletion(
                timestamp=fg.Time.from_ns(t), type=fg.SceneEntityDeletionType.ALL
            )
        ],
        entities=[tagged],
    )
    samples: list[tuple[str, object]] = [
        ("SceneUpdate", site_scene(scenario, t)),
        ("SceneUpdate", scene),
        ("SceneUpdate", deleted),
        ("FrameTransforms", site_frames(scenario, t)),
        ("FrameTransforms", body_frames(t, (1, 2, 3), (0.1, 0.2, 0.3), (0, 0, -0.1))),
        ("PoseInFrame", body_pose(t, (1, 2, 3), (0.1, 0.2, 0.3))),
        (
            "Log",
            fg.Log(timestamp=fg.Time.from_ns(t), level=fg.LogLevel.WARNING, message="m", name="n"),
        ),
    ]
    for name, msg in samples:
        official = json.loads(fg.foxglove_schema_text(f"foxglove.{name}"))
        body = _body(type(msg), msg)
        jsonschema.validate(body, official)  # the required lists hold every field
    body = _body(fg.SceneUpdate, deleted)
    entity = body["entities"][0]
    for key in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts"):
        assert isinstance(entity[key], list)
    assert body["deletions"][0]["type"] == 1  # enums as their numbers
    assert entity["models"][0]["data"] == "AGdsYg=="  # bytes as base64 (contentEncoding)
    assert _body(fg.Log, samples[-1][1])["level"] == 3
    assert _body(fg.SceneUpdate, scene)["entities"][0]["lines"][0]["type"] == 0


# -- the daemon's own types ---------------------------------------------------------------------


DRIVER_AND_DAEMON_TYPES = [
    "drivers.autopilot.client:Armed",
    "drivers.autopilot.client:Attitude",
    "drivers.autopilot.client:Battery",
    "drivers.autopilot.client:CommandRecord",
    "drivers.autopilot.client:FlightMode",
    "drivers.autopilot.client:Health",
    "drivers.autopilot.client:LandedState",
    "drivers.autopilot.client:LinkState",
    "drivers.autopilot.client:MavlinkRecord",
    "drivers.autopilot.client:PositionVelocityNed",
    "drivers.autopilot.client:SetpointRecord",
    "drivers.autopilot.client:StatusText",
    "drivers.common.sink:DeviceEvent",
    "drivers.common.sink:RawFrame",
    "drivers.herkulex.client:ServoReading",
    "drivers.herkulex.client:ServoStatus",
    "drivers.leica.client:TotalStationFix",
    "drivers.microservo.client:MicroServoState",
    "drivers.microservo.client:ProbeSample",
    "drivers.rolling_base.client:RollingBaseTelemetry",
    "pipebotd.app:DaemonStatus",
    "pipebotd.app:LoopLag",
]
"""The types of a dry-run recording that are not ``bus.Message`` subclasses (dataclasses,
drivers' models)."""


def _message_types() -> list[type]:
    """Every bus message type: the ``Message`` subclasses (a new one is covered too) and
    the drivers' and the daemon's other published types."""
    for pkg in (pipebotd, drivers):
        for mod in pkgutil.walk_packages(pkg.__path__, f"{pkg.__name__}."):
            if ".hil" in mod.name or mod.name.endswith(("__main__", ".cli")):
                continue
            importlib.import_module(mod.name)
    seen: list[type] = []
    todo: list[type] = [Message]
    while todo:
        cls = todo.pop()
        for sub in cls.__subclasses__():
            if sub not in seen:
                seen.append(sub)
                todo.append(sub)
    for ref in DRIVER_AND_DAEMON_TYPES:
        mod_name, _, qual = ref.partition(":")
        seen.append(getattr(importlib.import_module(mod_name), qual))
    return seen


def test_every_message_type_has_a_schema_foxglove_parses() -> None:
    types = _message_types()
    assert len(types) >= 35 and Plan in types and BusDrops in types
    refused = {t.__qualname__: subset_errors(_schema(t)) for t in types}
    assert {k: v for k, v in refused.items() if v} == {}


def test_none_is_left_out_and_the_schema_stays_strict() -> None:
    sample = TcpSample(
        t_s=0.5,
        reference_0=(0.3, 0.1, -0.3),
        measured_0=(0.3, 0.1, -0.3),
        error_m=0.0,
        segment="contour",
        inspection_point=None,
    )
    schema = _schema(TcpSample)
    body = _body(TcpSample, sample)
    assert "inspection_point" not in body
    jsonschema.validate(body, schema)
    assert schema["properties"]["reference_0"]["maxItems"] == 3
    for bad in ({**body, "inspection_point": None}, {**body, "reference_0": [0.1, 0.2]}):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, schema)
    jsonschema.validate({**body, "inspection_point": "IP-1"}, schema)


def test_lists_of_points_and_dicts_are_reshaped_and_read_back() -> None:
    plan = plan_mission(load_scenario(SCENARIO), "exact")
    body = _body(Plan, plan)
    jsonschema.validate(body, _schema(Plan))
    seg = body["segments"][0]
    assert seg["waypoints_e"][0].keys() == {"x", "y", "z"}
    assert points(seg["waypoints_e"]) == [tuple(p) for p in plan.segments[0].waypoints_e]
    roll = next(s for s in plan.segments if s.waypoints_p)
    recorded = body["segments"][plan.segments.index(roll)]
    assert points(recorded["waypoints_p"]) == [tuple(p) for p in roll.waypoints_p or []]
    drops = BusDrops(total=3, per_topic={"vehicle/state": 3}, per_subscriber={"mission": 3})
    dbody = _body(BusDrops, drops)
    jsonschema.validate(dbody, _schema(BusDrops))
    assert dbody["per_topic"] == [{"key": "vehicle/state", "value": 3}]
    assert mapping(dbody["per_topic"]) == {"vehicle/state": 3}
    assert mapping({"a": 1}) == {"a": 1} and points([[1, 2, 3]]) == [(1.0, 2.0, 3.0)]


def test_check_names_a_schema_foxglove_would_drop(tmp_path: Path) -> None:
    """A recording with pydantic's own schema (as before) fails check, by name and field;
    its messages are still validated (jsonschema takes what fastjsonschema is not given)."""
    path = tmp_path / "old.mcap"
    good = _body(
        TcpSample,
        TcpSample(
            t_s=0.0, reference_0=(0, 0, 0), measured_0=(0, 0, 0), error_m=0.0, segment="contour"
        ),
    )
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema(
            "old.TcpSample", "jsonschema", json.dumps(TcpSample.model_json_schema()).encode()
        )
        cid = w.register_channel("arm/tcp", "json", sid)
        w.add_message(cid, 1, json.dumps({**good, "inspection_point": None}).encode(), 1)
        w.add_message(cid, 2, json.dumps({**good, "error_m": "x"}).encode(), 2)
        w.finish()
    rep = check(path)
    text = "\n".join(rep.lines())
    assert rep.foxglove_refused == ["old.TcpSample"]
    assert "'old.TcpSample' is outside the subset Foxglove parses" in text
    assert "Foxglove parses 0 of 1 schemas" in text
    assert rep.invalid_messages == 1 and "at error_m" in text


def test_check_counts_invalid_messages_with_compiled_validators(tmp_path: Path) -> None:
    path = tmp_path / "new.mcap"
    info = schema_info(TcpSample)
    good = _body(
        TcpSample,
        TcpSample(
            t_s=0.0, reference_0=(0, 0, 0), measured_0=(0, 0, 0), error_m=0.0, segment="contour"
        ),
    )
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        cid = w.register_channel(
            "arm/tcp", "json", w.register_schema(info.name, "jsonschema", info.data)
        )
        bad = [{**good, "segment": "nosuch"}, {**good, "measured_0": [0, 0]}, {**good, "x": 1}]
        for k, body in enumerate([good, *bad, good]):
            w.add_message(cid, k + 1, json.dumps(body).encode(), k + 1, sequence=k)
        w.finish()
    rep = check(path)
    assert rep.invalid_messages == 3 and rep.messages == 5 and rep.foxglove_refused == []
    text = "\n".join(rep.lines())
    assert "at segment:" in text and "at measured_0:" in text and "seq 3" in text
    assert "Foxglove parses 1 of 1 schemas" in text


# -- a real run ----------------------------------------------------------------------------------


@pytest.mark.hil
@pytest.mark.timeout(240)
async def test_every_schema_of_a_dry_run_recording_is_in_foxglove_s_subset(
    tmp_path: Path,
) -> None:
    from tests.mission_rig import compact_config, hil_process, run_mission

    scenario = ROOT / "config" / "scenarios" / "compact-one-array.toml"
    async with hil_process(scenario, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path)
    # Whether the mission succeeds is not the point (on a loaded machine a phase can time
    # out): a failed run's recording, with its faults, must open in Foxglove all the same.
    assert run.complete()
    with open(run.recording, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    schemas = list(summary.schemas.values())
    names = {s.name for s in schemas}
    # foxglove.Log comes from the CLI's log tee, which an in-process daemon does not attach
    assert {"foxglove.SceneUpdate", "foxglove.FrameTransforms", "foxglove.PoseInFrame"} <= names
    assert len(schemas) >= 25
    refused = {s.name: subset_errors(json.loads(s.data)) for s in schemas}
    assert {k: v for k, v in refused.items() if v} == {}
    rep = check(run.recording)
    assert rep.ok, rep.lines()
    assert rep.foxglove_refused == [] and rep.invalid_messages == 0
    assert f"Foxglove parses {len(schemas)} of {len(schemas)} schemas" in "\n".join(rep.lines())
