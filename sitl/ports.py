"""PX4 SITL's port layout: instance i sends to the ground station's offboard API port
14540 + i; instances 10 and above all send to 14549 (told apart by system id)."""

__all__ = ["PX4_BASE_PORT", "SHARED_FROM", "offboard_port"]

PX4_BASE_PORT = 14540  # PX4 SITL instance 0's offboard API port
SHARED_FROM = 10  # PX4: instances >= 10 share the last offboard port, base + 9


def offboard_port(instance: int, base: int = PX4_BASE_PORT) -> int:
    """The ground station's port PX4 SITL instance `instance` sends to."""
    return base + min(instance, SHARED_FROM - 1)
