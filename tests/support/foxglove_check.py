"""What Foxglove does with a JSON channel of an MCAP file, as a checker for the tests.

Written from Foxglove's documentation and the rules of its JSON-schema reader
(``parseJsonSchema`` in foxglove's mcap-support package), not from its code:

- a channel is readable when its message encoding is ``json`` and its schema (if any) has
  encoding ``jsonschema``; any other message encoding is "unsupported";
- the schema root, and every nested object, must have ``"type": "object"`` and a
  ``properties`` map (an object without ``properties`` is an error);
- a field is one of: ``oneOf`` alternatives that are all numeric ``const`` (an enum);
  ``boolean``; ``string`` (``contentEncoding`` absent or ``base64``, the latter decoded to
  bytes); ``number``/``integer``; ``object`` (recursively); ``array`` whose ``items`` is
  required and is ``boolean``, ``string`` (no ``contentEncoding``), ``number``/``integer`` or
  ``object`` (recursively) -- arrays of arrays are refused; ``null`` or any other type
  (a list of types too) is refused.

:func:`check_message` goes further than Foxglove does: every key a message carries must be
named by the schema with a value of the declared type, so a schema that says ``positions``
while the messages carry ``pos`` fails.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from typing import Any


class SchemaRejected(ValueError):
    """Foxglove would refuse this schema (the message names the field)."""


@dataclass
class Field:
    kind: str  # bool | string | bytes | number | enum | object | array
    item: Field | None = None
    fields: dict[str, Field] = field(default_factory=dict)


def parse_schema(schema: dict[str, Any], name: str = "root") -> Field:
    """The datatypes Foxglove would build, or :class:`SchemaRejected`."""
    return _object(schema, name)


def _object(schema: dict[str, Any], path: str) -> Field:
    if schema.get("type") != "object":
        raise SchemaRejected(f'{path}: expected "type": "object", got {schema.get("type")!r}')
    props = schema.get("properties")
    if not isinstance(props, dict):
        raise SchemaRejected(f"{path}: an object without properties")
    return Field("object", fields={k: _field(v, f"{path}.{k}") for k, v in props.items()})


def _field(fs: dict[str, Any], path: str) -> Field:
    if isinstance(fs.get("oneOf"), list):
        if all(isinstance(a, dict) and isinstance(a.get("const"), (int, float))
               and not isinstance(a.get("const"), bool) for a in fs["oneOf"]):
            return Field("enum")
        raise SchemaRejected(f"{path}: oneOf alternatives must have number values")
    t = fs.get("type")
    if t == "boolean":
        return Field("bool")
    if t == "string":
        enc = fs.get("contentEncoding")
        if enc is None:
            return Field("string")
        if enc == "base64":
            return Field("bytes")
        raise SchemaRejected(f"{path}: unsupported contentEncoding {enc!r}")
    if t in ("number", "integer"):
        return Field("number")
    if t == "object":
        return _object(fs, path)
    if t == "array":
        items = fs.get("items")
        if not isinstance(items, dict):
            raise SchemaRejected(f"{path}: an array without items")
        it = items.get("type")
        if it == "boolean":
            return Field("array", Field("bool"))
        if it == "string":
            if items.get("contentEncoding") is not None:
                raise SchemaRejected(f"{path}: contentEncoding on array items")
            return Field("array", Field("string"))
        if it in ("number", "integer"):
            return Field("array", Field("number"))
        if it == "object":
            return Field("array", _object(items, path + "[]"))
        raise SchemaRejected(f"{path}: unsupported array item type {it!r}")
    raise SchemaRejected(f"{path}: unsupported type {t!r}")


def check_message(f: Field, value: Any, path: str = "") -> None:
    """Every key of ``value`` is in the schema with a value of its type (None = absent)."""
    if value is None:
        return
    k = f.kind
    ok = {"bool": lambda v: isinstance(v, bool),
          "string": lambda v: isinstance(v, str),
          "enum": lambda v: isinstance(v, int) and not isinstance(v, bool),
          "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)}
    if k in ok:
        if not ok[k](value):
            raise AssertionError(f"{path}: {value!r} is not {k}")
        return
    if k == "bytes":
        if not isinstance(value, str):
            raise AssertionError(f"{path}: base64 field holds {type(value).__name__}")
        base64.b64decode(value, validate=True)
        return
    if k == "array":
        if not isinstance(value, list):
            raise AssertionError(f"{path}: {type(value).__name__} where an array is declared")
        for i, v in enumerate(value):
            check_message(f.item, v, f"{path}[{i}]")
        return
    if not isinstance(value, dict):
        raise AssertionError(f"{path}: {type(value).__name__} where an object is declared")
    for key, v in value.items():
        if key not in f.fields:
            raise AssertionError(f"{path}.{key}: the schema does not name this field "
                                 f"(it names {sorted(f.fields)})")
        check_message(f.fields[key], v, f"{path}.{key}")


def check_file(path) -> dict[str, int]:
    """Every channel of an MCAP file as Foxglove reads it: messages checked per topic."""
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    parsed: dict[int, Field | None] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "json":
                raise AssertionError(f"{channel.topic}: unsupported encoding "
                                     f"{channel.message_encoding!r}")
            if channel.id not in parsed:
                if schema is None:
                    parsed[channel.id] = None
                else:
                    if schema.encoding != "jsonschema":
                        raise AssertionError(f"{channel.topic}: schema encoding "
                                             f"{schema.encoding!r}")
                    try:
                        parsed[channel.id] = parse_schema(json.loads(schema.data), schema.name)
                    except SchemaRejected as exc:
                        raise AssertionError(f"{channel.topic}: {exc}") from None
            value = json.loads(message.data)
            if parsed[channel.id] is not None:
                check_message(parsed[channel.id], value, channel.topic)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts
