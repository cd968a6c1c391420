"""PX4 SITL's port layout: instance i sends to the ground station's offboard API port
14540 + i; instances 10 and above all send to 14549 (told apart by system id)."""

__all__ = ["OWN_FROM_OFFSET", "PX4_BASE_PORT", "SHARED_FROM", "offboard_port", "own_port"]

PX4_BASE_PORT = 14540  # PX4 SITL instance 0's offboard API port
SHARED_FROM = 10  # PX4: instances >= 10 share the last offboard port, base + 9


def offboard_port(instance: int, base: int = PX4_BASE_PORT) -> int:
    """The ground station's port PX4 SITL instance `instance` sends to."""
    return base + min(instance, SHARED_FROM - 1)


OWN_FROM_OFFSET = 200  # own_port: instances >= 10 from base + 200 + instance


def own_port(instance: int, base: int = PX4_BASE_PORT) -> int:
    """A ground-station port of its own for every instance: PX4's for 0..9, then base + 200
    + instance (clear of PX4's local ports, base + 40 + i). For our simulated swarms: on a
    shared port MAVSDK sends every message to every vehicle behind it, and 23 Python
    vehicles each receiving 23 swarms' setpoints overflow their sockets (PX4 in C++ keeps
    up)."""
    return base + instance if instance < SHARED_FROM else base + OWN_FROM_OFFSET + instance
