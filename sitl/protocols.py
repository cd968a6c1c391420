"""The parameter and mission microservices of a simulated PX4.

Parameters: PARAM_REQUEST_LIST / _READ answered with PARAM_VALUE, PARAM_SET applied and
echoed; an unknown name gets no answer (the client times out), as on PX4. Mission: the
vehicle holds no mission: downloads of any mission type return count 0, clearing is
acknowledged, and uploads of items are refused (MAV_MISSION_DENIED).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mav

__all__ = ["handle_mission", "handle_param", "param_value"]

PARAM_MESSAGES = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET")
MISSION_MESSAGES = ("MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_CLEAR_ALL",
                    "MISSION_REQUEST_INT", "MISSION_REQUEST")


def _name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


def param_value(v, name: str):
    return v.mav.param_value_encode(*v.params.wire(name))


def handle_param(v, msg) -> None:
    """Answer one parameter protocol message addressed to this vehicle."""
    kind, store = msg.get_type(), v.params
    if kind == "PARAM_REQUEST_LIST":
        names = [store.name_at(i) for i in range(len(store))]
        v.send([param_value(v, n) for n in names])
    elif kind == "PARAM_REQUEST_READ":
        name = store.name_at(msg.param_index) if msg.param_index >= 0 else _name(msg.param_id)
        if name is not None and store.index_of(name) >= 0:
            v.send([param_value(v, name)])
    elif kind == "PARAM_SET":
        name = _name(msg.param_id)
        if store.set_carried(name, msg.param_value):
            v.send([param_value(v, name)])


def handle_mission(v, msg) -> None:
    """Answer one mission protocol message: the mission is always empty."""
    kind = msg.get_type()
    src, comp = msg.get_srcSystem(), msg.get_srcComponent()
    mtype = getattr(msg, "mission_type", mav.MAV_MISSION_TYPE_MISSION)
    if kind == "MISSION_REQUEST_LIST":
        v.send([v.mav.mission_count_encode(src, comp, 0, mtype)])
        return
    if kind == "MISSION_COUNT":
        result = mav.MAV_MISSION_ACCEPTED if msg.count == 0 else mav.MAV_MISSION_DENIED
    elif kind == "MISSION_CLEAR_ALL":
        result = mav.MAV_MISSION_ACCEPTED
    else:  # an item of the (empty) mission
        result = mav.MAV_MISSION_INVALID_SEQUENCE
    v.send([v.mav.mission_ack_encode(src, comp, result, mtype)])
