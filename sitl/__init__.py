"""Simulated PX4 multicopters on MAVLink 2 / UDP, for flying the ground station without
hardware: `SimSwarm(px4_specs(5)).start()` (sitl.swarm, sitl.spec) puts five vehicles on
PX4 SITL's ports.

Modules: spec (VehicleSpec), ports (PX4 SITL's port layout), swarm (SimSwarm),
sim_vehicle (one vehicle's link and loop), autopilot (PX4's commander, no I/O), navigator
(automatic modes), estimator (EKF2 on external vision), telemetry (messages), commands,
protocols (parameters, mission), params, modes, failsafe, faults, mocap_sim (SimMocap, a
simulated motion-capture stream with libmotioncapture's interface), px4 (the harness of
real PX4 SITL instances). The package imports none of them by itself.
"""
