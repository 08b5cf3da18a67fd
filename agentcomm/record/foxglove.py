"""Foxglove's published message types the recorder writes, as JSON Schemas (by name).

Foxglove's panels recognise a channel by its schema *name* (``foxglove.SceneUpdate`` for the
3D panel, ``foxglove.Log`` for the log panel); the schema itself tells Foxglove's JSON reader
the field types.  The definitions below follow the documented message types
(https://docs.foxglove.dev/docs/sdk/schemas), limited to the subset Foxglove's JSON-schema
reader accepts (objects with properties, arrays with items, enums as numeric ``oneOf``).
Only what we use and its siblings are defined: SceneUpdate with every primitive list, Log
and Event.
"""

from __future__ import annotations

from typing import Any

from agentcomm.record.schemas import arr, enum, obj

_N = {"type": "number"}
_I = {"type": "integer"}
_S = {"type": "string"}
_B = {"type": "boolean"}

TIME = obj({"sec": _I, "nsec": _I}, title="time")
DURATION = obj({"sec": _I, "nsec": _I}, title="duration")
VECTOR3 = obj({"x": _N, "y": _N, "z": _N}, title="foxglove.Vector3")
POINT3 = obj({"x": _N, "y": _N, "z": _N}, title="foxglove.Point3")
QUATERNION = obj({"x": _N, "y": _N, "z": _N, "w": _N}, title="foxglove.Quaternion")
POSE = obj({"position": VECTOR3, "orientation": QUATERNION}, title="foxglove.Pose")
COLOR = obj({"r": _N, "g": _N, "b": _N, "a": _N}, "RGBA, each 0 to 1", title="foxglove.Color")
KEY_VALUE = obj({"key": _S, "value": _S}, title="foxglove.KeyValuePair")

ARROW = obj({"pose": POSE, "shaft_length": _N, "shaft_diameter": _N, "head_length": _N,
             "head_diameter": _N, "color": COLOR}, title="foxglove.ArrowPrimitive")
CUBE = obj({"pose": POSE, "size": VECTOR3, "color": COLOR}, title="foxglove.CubePrimitive")
SPHERE = obj({"pose": POSE, "size": VECTOR3, "color": COLOR}, title="foxglove.SpherePrimitive")
CYLINDER = obj({"pose": POSE, "size": VECTOR3, "bottom_scale": _N, "top_scale": _N,
                "color": COLOR}, title="foxglove.CylinderPrimitive")
LINE_TYPES = ["LINE_STRIP", "LINE_LOOP", "LINE_LIST"]
LINE = obj({"type": enum("foxglove.LineType", LINE_TYPES), "pose": POSE, "thickness": _N,
            "scale_invariant": _B, "points": arr(POINT3), "color": COLOR,
            "colors": arr(COLOR), "indices": arr(_I)}, title="foxglove.LinePrimitive")
TRIANGLES = obj({"pose": POSE, "points": arr(POINT3), "color": COLOR, "colors": arr(COLOR),
                 "indices": arr(_I)}, title="foxglove.TriangleListPrimitive")
TEXT = obj({"pose": POSE, "billboard": _B, "font_size": _N, "scale_invariant": _B,
            "color": COLOR, "text": _S}, title="foxglove.TextPrimitive")
MODEL = obj({"pose": POSE, "scale": VECTOR3, "color": COLOR, "override_color": _B, "url": _S,
             "media_type": _S, "data": {"type": "string", "contentEncoding": "base64"}},
            title="foxglove.ModelPrimitive")

PRIMITIVES = {"arrows": ARROW, "cubes": CUBE, "spheres": SPHERE, "cylinders": CYLINDER,
              "lines": LINE, "triangles": TRIANGLES, "texts": TEXT, "models": MODEL}
ENTITY = obj({"timestamp": TIME, "frame_id": _S, "id": _S, "lifetime": DURATION,
              "frame_locked": _B, "metadata": arr(KEY_VALUE),
              **{k: arr(v) for k, v in PRIMITIVES.items()}}, title="foxglove.SceneEntity")
DELETION = obj({"timestamp": TIME, "type": enum("foxglove.SceneEntityDeletionType",
                                                 ["MATCHING_ID", "ALL"]), "id": _S},
               title="foxglove.SceneEntityDeletion")

SCENE_UPDATE: tuple[str, dict[str, Any]] = ("foxglove.SceneUpdate", obj(
    {"deletions": arr(DELETION, "entities to delete"),
     "entities": arr(ENTITY, "entities to add or replace (by id)")},
    "An update to the entities displayed in a 3D scene", title="foxglove.SceneUpdate"))

LOG_LEVELS = ["UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"]
WARNING = 3
INFO = 2
LOG: tuple[str, dict[str, Any]] = ("foxglove.Log", obj(
    {"timestamp": TIME, "level": enum("foxglove.LogLevel", LOG_LEVELS), "message": _S,
     "name": _S, "file": _S, "line": _I}, "A log message", title="foxglove.Log"))


def stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
