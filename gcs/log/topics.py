"""The recording's vocabulary: topic names and the JSON Schemas of our own messages.

Shared by the writer (gcs.log.writer) and the reader (gcs.log.reader); Foxglove's own
message types are gcs.log.foxglove's.

- `/mission` (swarmcap.Mission): mission time, the flight's mode, ring centre, ring angle,
  radii, capture, safety filter/geofence counts, the target's state, per-tick minimum
  separation.
- `/vehicle/<name>/state` (swarmcap.VehicleState): world position, velocity, attitude,
  the command sent, phase, assignment, the game's predicted target point, convergence
  and iterations, and the raw telemetry (local NED, armed, mode, battery, link age ...).
- `/vehicle/<name>/pose` (foxglove.PoseInFrame), `/tf` (foxglove.FrameTransforms),
  `/scene` (foxglove.SceneUpdate): what Foxglove's 3D panel draws.
- `/loop` (swarmcap.Loop): lateness, compute time, telemetry age, overruns.
- `/events` (foxglove.Log, `name` = the event's kind).
- `/mocap` (swarmcap.MocapFrame): raw mocap frames, where mocap is used.
"""

from __future__ import annotations

__all__ = ["EVENTS", "LOOP", "MISSION", "MOCAP", "PROFILE", "SCENE", "SCHEMAS",
           "SCHEMA_VERSION", "TF", "pose_topic", "state_topic"]

SCHEMA_VERSION = "2"  # 2: the flight's modes (gcs.flight.modes), outcome events
PROFILE = "swarmcap"
MISSION, LOOP, EVENTS, TF, SCENE, MOCAP = "/mission", "/loop", "/events", "/tf", "/scene", "/mocap"


def state_topic(name: str) -> str:
    return f"/vehicle/{name}/state"


def pose_topic(name: str) -> str:
    return f"/vehicle/{name}/pose"


def _num(**k):
    return {"type": "object", "properties": k}


_N = {"type": ["number", "null"]}
_XYZ = _num(x=_N, y=_N, z=_N)
_WXYZ = _num(w=_N, x=_N, y=_N, z=_N)
_B = {"type": "boolean"}
_I = {"type": "integer"}
_S = {"type": "string"}
SCHEMAS = {
    "swarmcap.Mission": _num(
        k=_I, t=_N, mode=_S, centre=_XYZ, ring_angle=_N, r_l=_N, r_x=_N, captured=_B,
        capture_time=_N, filtered=_I, fenced=_I, reassigned=_B, active=_I,
        min_separation=_N, target=_num(position=_XYZ, velocity=_XYZ), target_known=_B),
    "swarmcap.VehicleState": _num(
        k=_I, t=_N, role=_S, position=_XYZ, velocity=_XYZ, attitude_ned=_WXYZ,
        commanded=_B, command=_XYZ, phase={"type": ["string", "null"]}, phase_code=_I,
        assigned=_I, active=_B, predicted=_XYZ, game_converged=_B, game_iterations=_I,
        raw=_num(position_ned=_XYZ, velocity_ned=_XYZ, origin=_XYZ, armed=_B, flight_mode=_S,
                 battery=_N, connected=_B, link_age=_N, link_rtt=_N, local_position_ok=_B,
                 in_air=_B)),
    "swarmcap.Loop": _num(k=_I, t=_N, lateness_ms=_N, compute_ms=_N, telemetry_age_ms=_N,
                          overruns=_I),
    "swarmcap.MocapFrame": _num(
        frame_time=_N,
        raw={"type": "array", "items": _num(name=_S, position=_XYZ, orientation=_WXYZ)},
        bodies={"type": "array", "items": _num(name=_S, position=_XYZ, orientation=_WXYZ,
                                               rejected=_B)}),
}
