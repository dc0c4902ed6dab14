"""Does Foxglove's player take this JSON schema, or drop the topic?

Foxglove (and Lichtblick, and ``@mcap/support``) turn every ``jsonschema`` channel's
schema into message definitions with ``parseJsonSchema``; when that throws, the topic is
not shown at all. This is a checker of the subset it understands, written from its rules
(read, not copied):

- a schema (the root, a nested object, an array's object items) has ``"type": "object"``
  (the string, not a list of types) and a ``properties`` object;
- a property with ``oneOf`` is an enum: every alternative has a numeric ``const`` (and a
  ``title``, the constant's name); any other ``oneOf`` is refused;
- otherwise its ``type`` is one of ``boolean``, ``string`` (with no ``contentEncoding``
  or ``base64``), ``number``, ``integer``, ``object`` (checked like the root) or
  ``array``, whose ``items`` is one schema with ``type`` ``boolean``, ``string`` (no
  ``contentEncoding``), ``number``, ``integer`` or ``object`` — not an array, not an enum;
- nothing else: ``$ref``, ``anyOf``, ``allOf``, ``prefixItems``, ``null``, a list of types
  or a missing ``type`` all make the parse throw. Keywords it does not read
  (``required``, ``minimum``, ``minItems``, ``enum`` beside a ``type``…) are ignored.
"""

from __future__ import annotations

from typing import Any

_SCALARS = ("boolean", "number", "integer")


def subset_errors(schema: Any, root: str = "") -> list[str]:
    """Why Foxglove's parser would refuse ``schema`` (empty: it accepts it).

    Each reason names the field by its dotted path, as Foxglove's own error does.
    """
    errors: list[str] = []
    _object(schema, root or "(root)", [], errors)
    return errors


def _where(path: list[str]) -> str:
    return ".".join(path) or "(root)"


def _object(schema: Any, name: str, path: list[str], errors: list[str]) -> None:
    if not isinstance(schema, dict) or schema.get("type") != "object":
        got = schema.get("type") if isinstance(schema, dict) else type(schema).__name__
        errors.append(f'{_where(path)}: expected "type": "object" for {name}, got {got!r}')
        return
    props = schema.get("properties")
    if not isinstance(props, dict):
        errors.append(f"{_where(path)}: an object without properties (an untyped dict?)")
        return
    for field, sub in props.items():
        _field(sub, f"{name}.{field}", [*path, field], errors)


def _field(schema: Any, name: str, path: list[str], errors: list[str]) -> None:
    where = _where(path)
    if not isinstance(schema, dict):
        errors.append(f"{where}: the field's schema is {type(schema).__name__}, not an object")
        return
    if "oneOf" in schema:
        alts = schema["oneOf"]
        if not isinstance(alts, list) or not all(
            isinstance(a, dict)
            and isinstance(a.get("const"), int | float)
            and not isinstance(a.get("const"), bool)
            for a in alts
        ):
            errors.append(f"{where}: oneOf alternatives must have number values")
        elif not all(isinstance(a.get("title"), str) for a in alts):
            errors.append(f"{where}: an enum alternative without a title (its constant's name)")
        return
    kind = schema.get("type")
    if kind in _SCALARS:
        return
    if kind == "string":
        enc = schema.get("contentEncoding")
        if enc not in (None, "base64"):
            errors.append(f"{where}: unsupported contentEncoding {enc!r}")
        return
    if kind == "object":
        _object(schema, name, path, errors)
        return
    if kind == "array":
        items = schema.get("items")
        if not isinstance(items, dict):
            how = "prefixItems (a tuple)" if "prefixItems" in schema else "no items schema"
            errors.append(f"{where}: an array with {how}")
            return
        item_kind = items.get("type")
        if item_kind in _SCALARS:
            return
        if item_kind == "string":
            if items.get("contentEncoding") is not None:
                errors.append(f"{where}: contentEncoding on array items is unsupported")
            return
        if item_kind == "object":
            _object(items, name, path, errors)
            return
        errors.append(f"{where}: unsupported type {_describe(items)} for array items")
        return
    errors.append(f"{where}: unsupported type {_describe(schema)}")


def _describe(schema: dict[str, Any]) -> str:
    if "type" in schema:
        return repr(schema["type"])
    for key in ("$ref", "anyOf", "allOf", "oneOf", "prefixItems", "enum", "const"):
        if key in schema:
            return f"undefined ({key} is not understood)"
    return "undefined"
