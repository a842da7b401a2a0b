"""The wire contract both processes agree on, in plain Python (no pymavlink here).

Messages (MAVLink 2, common dialect; docs/design.md §4):

- vehicle -> autopilot: HEARTBEAT (MAV_TYPE_SURFACE_BOAT, component 1, 1 Hz)
  and ODOMETRY every step: time_usec = vehicle time, frame MAV_FRAME_LOCAL_NED,
  child frame MAV_FRAME_BODY_FRD, position [m], attitude quaternion
  (w, x, y, z) from yaw, body velocities vx = u, vy = v [m/s], yawspeed = r
  [rad/s].
- autopilot -> vehicle: HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) and
  HIL_ACTUATOR_CONTROLS with time_usec echoing the state it answers,
  controls[0] = tau_u / tau_u_max and controls[1] = tau_r / tau_r_max in
  [-1, 1], mode with MAV_MODE_FLAG_SAFETY_ARMED, flags = 1 in lockstep
  (PX4's simulator convention).

That is the contract with this project's SITL. With an ArduPilot Rover boat
(or ``asv-sitl --personality ardupilot-rover``) the autopilot speaks
ArduPilot's own interface instead: autopilot/vehicle.py and sitl/rover.py.

The .tlog format and its writer are in mission/mavlink/logs.py.
"""

from __future__ import annotations

import math

CONTROL_SURGE = 0  # controls[] index of tau_u / tau_u_max
CONTROL_YAW = 1  # controls[] index of tau_r / tau_r_max
FLAG_LOCKSTEP = 1  # HIL_ACTUATOR_CONTROLS.flags bit in lockstep
VEHICLE_SYSID = 1
VEHICLE_COMPID = 1
AUTOPILOT_SYSID = VEHICLE_SYSID  # a companion computer shares its vehicle's system id (MAVLink's convention)
AUTOPILOT_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
RC_SYSID = 255  # ArduPilot takes RC overrides from SYSID_MYGCS only; its default

def to_usec(t: float) -> int:
    """Seconds -> integer microseconds (vehicle time on the wire)."""
    return round(t * 1e6)


def from_usec(us: int) -> float:
    return us * 1e-6


def normalize(tau: float, tau_max: float) -> float:
    """tau [N or N m] -> the [-1, 1] command of HIL_ACTUATOR_CONTROLS, clipped."""
    x = tau / tau_max
    return 1.0 if x > 1.0 else -1.0 if x < -1.0 else x


def denormalize(x: float, tau_max: float) -> float:
    """The [-1, 1] command -> tau; non-finite or out-of-range values are clipped/zeroed."""
    if not math.isfinite(x):
        return 0.0
    return tau_max * (1.0 if x > 1.0 else -1.0 if x < -1.0 else x)


def yaw_to_quaternion(psi: float) -> tuple[float, float, float, float]:
    """Heading psi [rad] (NED, roll = pitch = 0) -> quaternion (w, x, y, z)."""
    return (math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi))


def quaternion_to_yaw(q: tuple[float, float, float, float] | list[float]) -> float:
    """Quaternion (w, x, y, z) -> yaw [rad] in (-pi, pi] (ZYX Euler angles)."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
