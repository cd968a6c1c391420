"""Foxglove's message types as JSON: their JSON Schemas and builders for the messages.

Foxglove opens an MCAP channel with JSON encoding and a schema named e.g.
"foxglove.SceneUpdate" as that built-in type, so the recording's scene is drawn by its 3D
panel as it is. The schemas below describe the fields swarmcap writes, with Foxglove's
field names and types (https://docs.foxglove.dev/docs/sdk/schemas); they are built here
from a few parts because no Python package ships them as JSON Schema (foxglove-sdk encodes
protobuf through a native library).
"""

from __future__ import annotations

import math

import numpy as np

NUM = {"type": "number"}
STR = {"type": "string"}


def _obj(title: str, **props) -> dict:
    return {"title": title, "type": "object", "properties": props, "required": list(props)}


def _arr(item: dict) -> dict:
    return {"type": "array", "items": item}


TIME = {"type": "object", "title": "time",
        "properties": {"sec": {"type": "integer", "minimum": 0},
                       "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
DURATION = {"type": "object", "title": "duration",
            "properties": {"sec": {"type": "integer"},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
VECTOR3 = _obj("foxglove.Vector3", x=NUM, y=NUM, z=NUM)
POINT3 = _obj("foxglove.Point3", x=NUM, y=NUM, z=NUM)
QUATERNION = _obj("foxglove.Quaternion", x=NUM, y=NUM, z=NUM, w=NUM)
COLOR = _obj("foxglove.Color", r=NUM, g=NUM, b=NUM, a=NUM)
POSE = _obj("foxglove.Pose", position=VECTOR3, orientation=QUATERNION)
CUBE = _obj("foxglove.CubePrimitive", pose=POSE, size=VECTOR3, color=COLOR)
SPHERE = _obj("foxglove.SpherePrimitive", pose=POSE, size=VECTOR3, color=COLOR)
LINE = _obj("foxglove.LinePrimitive",
            type={"title": "foxglove.LineType", "oneOf": [
                {"title": "LINE_STRIP", "const": 0}, {"title": "LINE_LOOP", "const": 1},
                {"title": "LINE_LIST", "const": 2}]},
            pose=POSE, thickness=NUM, scale_invariant={"type": "boolean"},
            points=_arr(POINT3), color=COLOR)
TEXT = _obj("foxglove.TextPrimitive", pose=POSE, billboard={"type": "boolean"},
            font_size=NUM, scale_invariant={"type": "boolean"}, color=COLOR, text=STR)
ENTITY = _obj("foxglove.SceneEntity", timestamp=TIME, frame_id=STR, id=STR, lifetime=DURATION,
              frame_locked={"type": "boolean"}, cubes=_arr(CUBE), spheres=_arr(SPHERE),
              lines=_arr(LINE), texts=_arr(TEXT))
ENTITY["required"] = ["timestamp", "frame_id", "id"]
DELETION = _obj("foxglove.SceneEntityDeletion", timestamp=TIME,
                type={"oneOf": [{"title": "MATCHING_ID", "const": 0},
                                {"title": "ALL", "const": 1}]}, id=STR)

SCHEMAS = {
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", deletions=_arr(DELETION),
                                 entities=_arr(ENTITY)),
    "foxglove.FrameTransforms": _obj(
        "foxglove.FrameTransforms",
        transforms=_arr(_obj("foxglove.FrameTransform", timestamp=TIME, parent_frame_id=STR,
                             child_frame_id=STR, translation=VECTOR3, rotation=QUATERNION))),
    "foxglove.PoseInFrame": _obj("foxglove.PoseInFrame", timestamp=TIME, frame_id=STR,
                                 pose=POSE),
    "foxglove.Log": _obj("foxglove.Log", timestamp=TIME,
                         level={"title": "foxglove.LogLevel", "oneOf": [
                             {"title": n, "const": i} for i, n in enumerate(
                                 ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))]},
                         message=STR, name=STR, file=STR, line={"type": "integer"}),
}

INFO, WARNING, ERROR = 2, 3, 4


def stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def vec(p, nd: int = 4) -> dict:
    return {"x": round(float(p[0]), nd), "y": round(float(p[1]), nd),
            "z": round(float(p[2]), nd)}


def quat(q_wxyz, nd: int = 5) -> dict:
    return {"x": round(float(q_wxyz[1]), nd), "y": round(float(q_wxyz[2]), nd),
            "z": round(float(q_wxyz[3]), nd), "w": round(float(q_wxyz[0]), nd)}


def color(rgb, a: float = 1.0) -> dict:
    return {"r": rgb[0] / 255, "g": rgb[1] / 255, "b": rgb[2] / 255, "a": a}


IDENTITY = (1.0, 0.0, 0.0, 0.0)


def pose(p, q=IDENTITY) -> dict:
    return {"position": vec(p), "orientation": quat(q)}


def line(points, rgb, kind: int = 0, thickness: float = 2.0, a: float = 1.0) -> dict:
    pts = [vec(p) for p in np.asarray(points) if np.isfinite(p).all()]
    return {"type": kind, "pose": pose((0, 0, 0)), "thickness": thickness,
            "scale_invariant": True, "points": pts, "color": color(rgb, a)}


def sphere(p, size: float, rgb, a: float = 1.0) -> dict:
    return {"pose": pose(p), "size": vec((size, size, size)), "color": color(rgb, a)}


def text(p, words: str, rgb=(20, 20, 20), size: float = 14.0) -> dict:
    return {"pose": pose(p), "billboard": True, "font_size": size, "scale_invariant": True,
            "color": color(rgb), "text": words}


def entity(ns: int, ident: str, frame: str = "world", lifetime: float = 0.0,
           **prims) -> dict:
    """A scene entity; `lifetime` s after which Foxglove drops it (0: until replaced)."""
    life = int(lifetime * 1e9)
    e = {"timestamp": stamp(ns), "frame_id": frame, "id": ident,
         "lifetime": {"sec": life // 1_000_000_000, "nsec": life % 1_000_000_000},
         "frame_locked": False}
    e.update(prims)
    return e


def finite(x):
    """x as JSON allows it: NaN and infinities become null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
