"""Simulated PX4 multicopters on MAVLink 2 / UDP, for flying the ground station without
hardware: `SimSwarm(px4_specs(5)).start()` puts five vehicles on PX4 SITL's ports.

Modules: spec (VehicleSpec, ports), swarm (SimSwarm), sim_vehicle (one vehicle's link and
loop), autopilot (PX4 behaviour, no I/O), estimator (EKF2 on external vision), navigator
(automatic modes), telemetry (messages), commands, protocols (parameters, mission),
params, modes, faults, frames (ENU/NED, mocap axes, quaternions), mocap_sim (SimMocap, a
simulated motion-capture stream with libmotioncapture's interface), cli.
"""

from mission.frames import GeoRef
from sitl.faults import Faults
from sitl.mocap_sim import SimMocap
from sitl.modes import Mode
from sitl.sim_vehicle import SimVehicle, Truth
from sitl.spec import PX4_BASE_PORT, VehicleSpec, px4_specs
from sitl.swarm import SimSwarm

__all__ = ["PX4_BASE_PORT", "Faults", "GeoRef", "Mode", "SimMocap", "SimSwarm", "SimVehicle",
           "Truth", "VehicleSpec", "px4_specs"]
