"""The JSON schemas the recorder gives its channels, in the subset Foxglove parses.

Foxglove's player drops a topic whose schema its ``parseJsonSchema`` cannot read (see
``pipebot_log.foxglove_subset``): only objects with ``properties``, scalars, arrays of
one typed item, and enums as ``oneOf`` of numeric ``const``. Pydantic's
``model_json_schema()`` writes much more, so it is rewritten here, and where the data's
shape cannot be said in the subset the data is reshaped the same way:

- ``$ref`` into ``$defs``: the definition inlined;
- ``anyOf: [X, null]`` (``X | None``): ``X``, not required. A ``None`` field is left out
  of the message (``exclude_none``), so the schema stays strict for a value that is there;
- ``prefixItems`` of one type (``tuple[float, float, float]``): an array of that type,
  ``minItems`` = ``maxItems`` = its length;
- an array of such tuples (``list[tuple[float, float, float]]``): an array of objects
  ``{x, y, z}`` (Foxglove has no arrays of arrays);
- ``additionalProperties`` (``dict[str, int]``): an array of ``{key, value}`` objects, as
  Foxglove's own ``KeyValuePair``.

Anything else it cannot say (a union of two types, ``Any``) is a :class:`WireSchemaError`
when the channel is first registered, so a new message type that Foxglove would drop
is caught by the tests, not in the field.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

Reshape = Callable[[Any], Any]
TUPLE_FIELD_NAMES = ("x", "y", "z")
"""Names of a point's coordinates when a list of tuples becomes a list of objects."""


class WireSchemaError(ValueError):
    """A message type whose JSON schema has no form in Foxglove's subset."""


def wire_schema(schema: dict[str, Any]) -> tuple[dict[str, Any], Reshape | None]:
    """Pydantic's JSON schema in Foxglove's subset, and the reshaping its data needs.

    The second item is ``None`` when the data (dumped with ``exclude_none``) already has
    the schema's shape, else a function from that JSON value to the recorded one.
    """
    defs = schema.get("$defs", {})
    out, reshape = _convert(schema, defs, schema.get("title", "(root)"), ())
    for key in ("title", "description"):
        if key in schema:
            out[key] = schema[key]
    if out.get("type") != "object":
        raise WireSchemaError(f"{out.get('title')}: the root is not an object")
    return out, reshape


def _resolve(
    schema: dict[str, Any], defs: dict[str, Any], seen: tuple[str, ...]
) -> tuple[dict[str, Any], tuple[str, ...]]:
    ref = schema.get("$ref")
    if ref is None:
        return schema, seen
    name = ref.rsplit("/", 1)[-1]
    if not ref.startswith("#/$defs/") or name not in defs:
        raise WireSchemaError(f"unresolvable $ref {ref!r}")
    if name in seen:
        raise WireSchemaError(f"recursive type {name} has no form in Foxglove's subset")
    merged = dict(defs[name])
    merged.update({k: v for k, v in schema.items() if k != "$ref"})
    return merged, (*seen, name)


def _convert(
    schema: dict[str, Any], defs: dict[str, Any], where: str, seen: tuple[str, ...]
) -> tuple[dict[str, Any], Reshape | None]:
    schema, seen = _resolve(schema, defs, seen)
    keep: dict[str, Any] = {k: schema[k] for k in ("description", "title") if k in schema}
    if "anyOf" in schema:
        alts = [a for a in schema["anyOf"] if a.get("type") != "null"]
        if len(alts) != 1:
            raise WireSchemaError(f"{where}: a union of {len(alts)} types has no Foxglove form")
        out, reshape = _convert(alts[0], defs, where, seen)
        for k, v in keep.items():
            out.setdefault(k, v)
        return out, reshape
    kind = schema.get("type")
    if kind == "object":
        return _object(schema, defs, where, seen, keep)
    if kind == "array":
        return _array(schema, defs, where, seen, keep)
    if kind in ("string", "number", "integer", "boolean"):
        out = {
            k: v
            for k, v in schema.items()
            if k not in ("default", "examples", "format") or (k == "format" and kind == "string")
        }
        if "const" in out and "enum" not in out:
            out["enum"] = [out.pop("const")]
        return out, None
    if "enum" in schema or "const" in schema:
        values = schema.get("enum", [schema.get("const")])
        types = {type(v) for v in values}
        json_type = {str: "string", int: "integer", float: "number", bool: "boolean"}
        if len(types) != 1 or next(iter(types)) not in json_type:
            raise WireSchemaError(f"{where}: an enum of mixed or non-scalar values")
        return {**keep, "type": json_type[next(iter(types))], "enum": list(values)}, None
    raise WireSchemaError(f"{where}: type {kind!r} ({sorted(schema)}) has no Foxglove form")


def _object(
    schema: dict[str, Any],
    defs: dict[str, Any],
    where: str,
    seen: tuple[str, ...],
    keep: dict[str, Any],
) -> tuple[dict[str, Any], Reshape | None]:
    props = schema.get("properties")
    if props is None:
        extra = schema.get("additionalProperties")
        if not isinstance(extra, dict):
            raise WireSchemaError(f"{where}: an untyped dict has no Foxglove form")
        value, value_reshape = _convert(extra, defs, f"{where}[value]", seen)
        pair = {
            "type": "object",
            "properties": {"key": {"type": "string"}, "value": value},
            "required": ["key", "value"],
            "additionalProperties": False,
        }

        def pairs(d: dict[str, Any]) -> list[dict[str, Any]]:
            if value_reshape is None:
                return [{"key": k, "value": v} for k, v in d.items()]
            return [{"key": k, "value": value_reshape(v)} for k, v in d.items()]

        return {**keep, "type": "array", "items": pair}, pairs
    required = set(schema.get("required", []))
    out_props: dict[str, Any] = {}
    reshapes: dict[str, Reshape] = {}
    for name, sub in props.items():
        resolved, _ = _resolve(sub, defs, seen)
        if _nullable(resolved):
            required.discard(name)  # None is not written (exclude_none)
        conv, reshape = _convert(sub, defs, f"{where}.{name}", seen)
        out_props[name] = conv
        if reshape is not None:
            reshapes[name] = reshape
    out: dict[str, Any] = {**keep, "type": "object", "properties": out_props}
    out["required"] = [n for n in props if n in required]
    if schema.get("additionalProperties") is False:
        out["additionalProperties"] = False
    if not reshapes:
        return out, None

    def reshape_object(d: dict[str, Any]) -> dict[str, Any]:
        d = dict(d)
        for name, fn in reshapes.items():
            if name in d:
                d[name] = fn(d[name])
        return d

    return out, reshape_object


def _nullable(schema: dict[str, Any]) -> bool:
    return any(a.get("type") == "null" for a in schema.get("anyOf", ()))


def _array(
    schema: dict[str, Any],
    defs: dict[str, Any],
    where: str,
    seen: tuple[str, ...],
    keep: dict[str, Any],
) -> tuple[dict[str, Any], Reshape | None]:
    limits: dict[str, Any] = {k: schema[k] for k in ("minItems", "maxItems") if k in schema}
    if "prefixItems" in schema:
        items = [_convert(s, defs, f"{where}[]", seen) for s in schema["prefixItems"]]
        first = items[0][0] if items else None
        if not items or any(
            json.dumps(s, sort_keys=True) != json.dumps(first, sort_keys=True) or r is not None
            for s, r in items
        ):
            raise WireSchemaError(f"{where}: a tuple of mixed types has no Foxglove form")
        n = len(items)
        return {**keep, "type": "array", "items": first, "minItems": n, "maxItems": n}, None
    sub = schema.get("items")
    if not isinstance(sub, dict):
        raise WireSchemaError(f"{where}: an array without one items schema")
    item, reshape = _convert(sub, defs, f"{where}[]", seen)
    if item.get("type") == "array":
        if reshape is not None or item.get("minItems") != item.get("maxItems"):
            raise WireSchemaError(f"{where}: an array of arrays has no Foxglove form")
        size = item.get("maxItems")
        if not isinstance(size, int) or size > len(TUPLE_FIELD_NAMES):
            raise WireSchemaError(f"{where}: an array of {size}-tuples has no Foxglove form")
        names = TUPLE_FIELD_NAMES[:size]
        point = {
            "type": "object",
            "properties": {k: item["items"] for k in names},
            "required": list(names),
            "additionalProperties": False,
        }

        def points(rows: list[Any]) -> list[dict[str, Any]]:
            return [dict(zip(names, row, strict=True)) for row in rows]

        return {**keep, "type": "array", "items": point, **limits}, points
    if reshape is None:
        return {**keep, "type": "array", "items": item, **limits}, None
    item_reshape = reshape

    def each(rows: list[Any]) -> list[Any]:
        return [item_reshape(r) for r in rows]

    return {**keep, "type": "array", "items": item, **limits}, each
