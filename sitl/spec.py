"""What one simulated vehicle is: where it spawns, its ids and ports, faults, settings.

Ports follow PX4 SITL: instance i has system id i + 1, binds 14580 + i and sends to the
offboard API port 14540 + i on 127.0.0.1; instances 10 and above all send to 14549 (told
apart by system id). `base_port` shifts the whole layout (remote base + i, local
base + 40 + i), so tests can run swarms side by side.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mav

from mission.declare import Settings, setting
from mission.vehicle import VehicleParams
from sitl.faults import Faults
from sitl.params import ParamStore
from sitl.ports import PX4_BASE_PORT, offboard_port
from sitl.telemetry import STREAMS

__all__ = ["PX4_BASE_PORT", "VehicleSpec", "offboard_port", "px4_specs"]



@dataclass(frozen=True)
class VehicleSpec(Settings):
    """One simulated PX4 (all fields optional).

    instance: PX4 instance number; system id and default ports derive from it.
    spawn: world ENU position (m) at boot: the EKF (local NED) origin and first home.
    system_id: MAVLink system id (default instance + 1).
    base_port, remote_port, local_port: see the module doc; local_port 0 = any free port.
    host: address of the ground station (datagrams go to host:remote_port).
    bind: local address to bind.
    yaw_deg: initial heading (deg, 0 = north).
    boot_time: s until the estimator and GPS are ready (health ok, armable).
    physics_rate: Hz of the vehicle's fixed-step loop.
    rates: message name -> Hz, overriding the default stream rates (0 = off).
    params: PX4 parameter overrides (sitl.params.PARAMS names).
    faults: initial fault injection (changeable at run time).
    model: constants of the velocity response (mission.vehicle).
    first_mode_ack: the immediate ack of mode changes before commander's answer
    (MAV_RESULT_ACCEPTED as PX4, MAV_RESULT_IN_PROGRESS, or None for one ack only).
    seed: random seed of the packet loss and of the estimate's wander.
    alt_bias: m, the height estimate's error with GPS (PX4's barometer puts its local
    origin up to about a metre off the ground at home): the local position reports the
    true height plus this; vision-mode vehicles take their height from vision instead.
    ekf_wander: with GPS, the velocity estimate wanders off the truth as PX4 SIH's EKF2
    did (mission.vehicle.EKF_WANDER_STD / _TAU); PX4 flies on it and reports it.
    """

    instance: int = setting(0, ge=0, le=254, doc="PX4 instance number")
    spawn: tuple[float, float, float] = setting((0.0, 0.0, 0.0), unit="m",
                                                doc="world ENU at boot")
    system_id: int | None = setting(None, ge=1, le=254, doc="default instance + 1")
    base_port: int = setting(PX4_BASE_PORT, ge=1024, le=65535 - 300,
                             doc="offboard port of instance 0")
    remote_port: int | None = setting(None, ge=1, le=65535, doc="the ground station's port")
    local_port: int | None = setting(None, ge=0, le=65535, doc="its own port, 0: any")
    host: str = setting("127.0.0.1", doc="the ground station's address")
    bind: str = setting("127.0.0.1", doc="the address it binds")
    yaw_deg: float = setting(0.0, unit="deg", doc="initial heading")
    boot_time: float = setting(1.0, unit="s", ge=0.0, le=120.0, doc="until ready to arm")
    physics_rate: float = setting(100.0, unit="Hz", ge=20.0, le=1000.0,
                                  doc="its fixed-step loop")
    rates: Mapping[str, float] = setting(factory=dict, doc="stream rates, Hz")
    params: Mapping[str, float] = setting(factory=dict, doc="PX4 parameter overrides")
    faults: Faults = field(default_factory=Faults)
    model: VehicleParams = field(default_factory=VehicleParams)
    first_mode_ack: int | None = setting(mav.MAV_RESULT_ACCEPTED,
                                         doc="the immediate ack of a mode change")
    seed: int | None = setting(None, doc="of the packet loss and the wander")
    alt_bias: float = setting(0.0, unit="m", ge=-5.0, le=5.0, doc="height estimate error")
    ekf_wander: bool = setting(False, doc="the velocity estimate wanders as PX4 SIH's")

    def rules(self):
        for name in ("host", "bind"):
            try:
                ipaddress.ip_address(getattr(self, name))
                ok = True
            except ValueError:
                ok = False
            yield name, ok, "must be an IP address"
        for name, hz in self.rates.items():
            yield "rates", name in STREAMS, (f"unknown message {name!r}: known are "
                                             f"{', '.join(STREAMS)}")
            yield ("rates", isinstance(hz, int | float) and 0.0 <= hz <= 1000.0,
                   f"{name} rate must be in [0, 1000] Hz")
        ParamStore(self.params)  # raises ValueError naming the bad parameter
        yield ("first_mode_ack", self.first_mode_ack in (None, mav.MAV_RESULT_ACCEPTED,
                                                         mav.MAV_RESULT_IN_PROGRESS),
               "must be MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS or None")

    @property
    def sysid(self) -> int:
        return self.system_id if self.system_id is not None else self.instance + 1

    @property
    def remote(self) -> int:
        """The ground station's port this vehicle sends to."""
        if self.remote_port is not None:
            return self.remote_port
        return offboard_port(self.instance, self.base_port)

    @property
    def local(self) -> int:
        """The port this vehicle binds (0: any)."""
        return self.local_port if self.local_port is not None else self.base_port + 40 + \
            self.instance


def px4_specs(n: int, spacing: float = 2.0, base_port: int = PX4_BASE_PORT,
              **common) -> list[VehicleSpec]:
    """n vehicles as PX4 SITL numbers them (instances 0..n-1), spawned `spacing` m apart
    along world east; `common` sets the other VehicleSpec fields of all of them."""
    if not isinstance(n, int) or not 1 <= n <= 254:
        raise ValueError(f"n = {n!r}: must be an integer in [1, 254]")
    if not isinstance(spacing, (int, float)) or not 0.0 <= spacing <= 1000.0:
        raise ValueError(f"spacing = {spacing!r}: must be in [0, 1000] m")
    return [VehicleSpec(instance=i, spawn=(i * float(spacing), 0.0, 0.0), base_port=base_port,
                        **common) for i in range(n)]
