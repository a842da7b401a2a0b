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

Also here: the .tlog format (what pymavlink's mavlogdump reads: for each
packet an 8-byte big-endian timestamp in microseconds since the epoch, then
the raw packet) and its writer, because mavutil's own logfile misses UDP
reception (docs/design.md §5).
"""

from __future__ import annotations

import math
import struct
import time
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

CONTROL_SURGE = 0  # controls[] index of tau_u / tau_u_max
CONTROL_YAW = 1  # controls[] index of tau_r / tau_r_max
FLAG_LOCKSTEP = 1  # HIL_ACTUATOR_CONTROLS.flags bit in lockstep
VEHICLE_SYSID = 1
VEHICLE_COMPID = 1
AUTOPILOT_SYSID = VEHICLE_SYSID  # a companion computer shares its vehicle's system id (MAVLink's convention)
AUTOPILOT_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
RC_SYSID = 255  # ArduPilot takes RC overrides from SYSID_MYGCS only; its default

# ArduPilot Rover's interface (docs/design.md §4): what --vehicle ardupilot-rover[-guided] sends and
# SITL's ardupilot-rover personality reads
ROVER_MODES = {  # HEARTBEAT.custom_mode, MAV_CMD_DO_SET_MODE param2
    0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 6: "FOLLOW", 7: "SIMPLE", 8: "DOCK",
    9: "CIRCLE", 10: "AUTO", 11: "RTL", 12: "SMART_RTL", 15: "GUIDED",
}
ROVER_MANUAL, ROVER_HOLD, ROVER_GUIDED = 0, 4, 15
ROVER_LOOP_HZ = 50.0  # Rover's main loop rate, which caps its streams
ROVER_THROTTLE_HIGH = 100  # Rover reads its throttle RC channel in whole percent, truncated toward zero
ROVER_STEERING_HIGH = 4500  # and its steering channel in centidegrees (SERVO_MAX)
ARDUPILOT_JSON_PORT = 9002  # ArduPilot SITL sends its servo packets here (JSON physics), + 10 per -I instance
RC_IGNORE = 65535  # RC_CHANNELS_OVERRIDE chan1..8: leave this channel as it is
RC_RELEASE = 0  # chan1..8: hand the channel back to the RC receiver
TYPE_MASK_VELOCITY_YAW_RATE = 1511  # SET_POSITION_TARGET_LOCAL_NED: use vx, vy and yaw_rate only


def rover_mode_name(custom_mode: int) -> str:
    return ROVER_MODES.get(custom_mode, f"mode {custom_mode}")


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


class TlogWriter:
    """Writes a .tlog: per packet, 8 bytes big-endian microseconds since the epoch, then the packet.

    ``clock`` gives seconds since the epoch (time.time by default; a test may
    pass its own). Both directions go to the same file in the order seen.
    """

    def __init__(self, path: str | Path, clock: object = time.time) -> None:
        self.path = Path(path)
        self._fh: BinaryIO = self.path.open("wb")
        self._clock = clock
        self.packets = 0

    def write(self, packet: bytes | bytearray) -> None:
        stamp = int(self._clock() * 1e6)  # type: ignore[operator]
        self._fh.write(struct.pack(">Q", stamp))
        self._fh.write(packet)
        self.packets += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
