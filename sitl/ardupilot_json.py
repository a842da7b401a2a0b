"""``asv-sitl --personality ardupilot-json``: this project's vessel as the physics of real ArduPilot SITL.

ArduPilot's SITL binary run with ``--model JSON:127.0.0.1`` sends its servo
outputs to UDP port 9002 (+ 10 per ``-I`` instance) and waits, under ``-S``,
for the physics to answer each frame with the vehicle's state. This module
is that physics: the mission's vessel (``[vessel]``, the paper's 3-DOF model
(1)-(2)) and environment (``[disturbance]``), the same integrator as the
other personalities, behind ArduPilot's JSON interface (ArduPilot's
libraries/SITL/examples/JSON/readme.md):

- in: ``uint16 magic (18458: 16 channels; 29569: 32), uint16 frame_rate,
  uint32 frame_count, uint16 pwm[16 or 32]`` (little endian). frame_rate is
  the step ArduPilot asks for (SIM_RATE_HZ); frame_count counts frames: a
  repeated count is answered again without stepping, a count that goes
  back means ArduPilot restarted, and the vessel starts over;
- the servos through the mission's ``[actuator]``: kind "scale" reads
  SERVO1 as steering and SERVO3 as throttle (Rover's ground steering and
  throttle, SERVOn_FUNCTION 26 and 70); kind "skid-steer" reads SERVO1 and
  SERVO3 as the left and right thrusters (73 and 74), each through the
  thrusters' curve. Pulse widths map to [-1, 1] by the ``[actuator]``
  channels' min, trim and max;
- out, one line of compact JSON per frame (ArduPilot's parser rejects
  Python's default spacing): ``timestamp`` [s] physics time, ``imu.gyro``
  [rad/s] and ``imu.accel_body`` [m/s^2] (specific force, body FRD, gravity
  included), ``position`` [m] NED about ``--home``, ``attitude`` [rad]
  (roll, pitch, yaw) and ``velocity`` [m/s] NED.

The boat waits moored at ``[start]`` (x, y, psi), at rest, until a force
from ArduPilot's servos has held for CAST_OFF_S of physics time: ArduPilot
boots, calibrates and aligns its EKF for 20-40 s, and a boat at the dock
does not drift off meanwhile. (Measured with ArduRover 4.6.2: it outputs
its trims from its first frame, then at 1.87 s of boot, as its parameters
apply, 1000 us on SERVO1 and SERVO3 for 24 frames, 20 ms, then the trims
again. Taken as a force, that kick cast the boat off 40 s before the run,
full astern and hard over, and the run started 10.8 m from ``[start]``.)
It then starts from rest, not at ``[start]``'s speed: a real boat starts
from rest, and an EKF takes a jump in velocity for a GPS glitch.

The truth log (``--truth``) and the live view get the state, the applied
forces and the true disturbance at the mission's rate, not at every frame.
A packet of the wrong size or magic is counted and said once per kind; it
never stops the physics.
"""

from __future__ import annotations

import json
import math
import socket
import struct
from collections.abc import Callable
from dataclasses import dataclass

from mission.geodesy import LOCATION_SCALING_FACTOR, longitude_scale, ned_to_geodetic, sitl_home
from mission.mavlink.wire import to_usec
from mission.runs.record import CsvRecord
from mission.runs.sink import ViewSink
from mission.schema import Actuator, Mission
from sitl.environment import Environment
from sitl.rover import forces
from sitl.vessel import VesselSim, VesselState

MAGIC_16, MAGIC_32 = 18458, 29569
HEADER = struct.Struct("<HHI")
PACKETS = {MAGIC_16: struct.Struct("<HHI16H"), MAGIC_32: struct.Struct("<HHI32H")}
GRAVITY = 9.80665  # [m/s^2]
STEERING_OR_LEFT, THROTTLE_OR_RIGHT = 0, 2  # SERVO1, SERVO3 (0-based)
CAST_OFF_S = 0.1  # [s] a force from the servos this long casts the moored boat off (the boot kick: 20 ms)


class ServoPacketError(ValueError):
    """A datagram that is not one of ArduPilot's servo packets; the message says why, ``kind`` what is wrong
    ("size", "magic" or "frame_rate")."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class ServoFrame:
    frame_rate: int  # [Hz] the step ArduPilot asks for
    frame_count: int
    pwm: tuple[int, ...]  # [us], 16 or 32 channels


def parse_servo_packet(data: bytes) -> ServoFrame:
    """One servo packet; ServoPacketError naming the size or magic that is wrong."""
    if len(data) < HEADER.size:
        raise ServoPacketError("size", f"{len(data)} bytes, shorter than the 8-byte header")
    magic = HEADER.unpack_from(data)[0]
    packet = PACKETS.get(magic)
    if packet is None:
        raise ServoPacketError("magic", f"magic {magic}, not {MAGIC_16} (16 channels) or {MAGIC_32} (32 channels)")
    if len(data) != packet.size:
        raise ServoPacketError("size", f"{len(data)} bytes with magic {magic}; that packet has {packet.size}")
    _, frame_rate, frame_count, *pwm = packet.unpack(data)
    if frame_rate <= 0:
        raise ServoPacketError("frame_rate", f"frame_rate {frame_rate} Hz")
    return ServoFrame(frame_rate, frame_count, tuple(pwm))


def servo_forces(actuator: Actuator, pwm: tuple[int, ...]) -> tuple[float, float]:
    """(tau_u [N], tau_r [N m]) the boat's servo outputs make, through the mission's [actuator]."""
    a, b = pwm[STEERING_OR_LEFT], pwm[THROTTLE_OR_RIGHT]
    if actuator.kind == "skid-steer":  # left and right thrusters: back to (throttle, steering) for the plant
        left = actuator.throttle.command(a) if a else 0.0
        right = actuator.throttle.command(b) if b else 0.0
        return forces(actuator, 0.5 * (left + right), 0.5 * (left - right))
    steering = actuator.steering.command(a) if a else 0.0
    throttle = actuator.throttle.command(b) if b else 0.0
    return forces(actuator, throttle, steering)


def gps_reported(steps: int) -> int:
    """The latitude or longitude [1e-7 degree] ArduPilot SITL's GPS reports for its location at ``steps``: the
    simulator hands the GPS ``steps * 1e-7`` degrees as a double, and the GPS packs ``degrees * 1e7`` as an
    int32, truncating; ``464500000 * 1e-7 * 1e7`` is 464499999.99999994, so 38-41 % of values come out one
    step toward zero (measured on the EKF origin, 46.45 deg N given as 464499999)."""
    return int(steps * 1e-7 * 1e7)


class SitlGps:
    """Where to put the boat in the JSON packet so that ArduPilot SITL's GPS reports the fix nearest to it.

    ArduPilot SITL makes its GPS's latitude and longitude from the JSON position in two truncations, neither
    of which a receiver has: ``Location::offset`` cuts the offset from home to whole 1e-7 degree steps toward
    home (1.11 cm of latitude; 1.11 cm times cos(latitude) of longitude), and :func:`gps_reported` cuts
    another step off 38-41 % of the values. Measured on the paper mission (ArduRover 4.6.2, 46.45 deg N): a
    fix 0.9 step south and west of the boat on average, 7 mm, that the EKF carries as an offset, which
    the turning course made 5.7 mm rms of error across the path (2.3-2.6 mm with this). Here the position
    goes out half a step past the grid point chosen (so the first truncation lands on it), and the point
    chosen is the one whose reported value is nearest to the boat; where no point reports the nearest value,
    a neighbour does, one step off either way, so the fix has no bias.

    lat0, lon0 [deg]: the mission's origin, about which the physics' x, y are. Home is the 1e-7 degree grid
    point nearest it, as :func:`mission.geodesy.sitl_home_text` gives it to ArduPilot.
    """

    def __init__(self, lat0: float, lon0: float) -> None:
        self.lat0, self.lon0 = lat0, lon0
        self.home_lat, self.home_lon = sitl_home(lat0, lon0)

    @staticmethod
    def _nearest(home: int, want: float) -> int:
        """The step count from home, of the three about want, whose reported value is nearest home + want."""
        n0 = round(want)
        return min((n0, n0 - 1, n0 + 1), key=lambda n: abs(gps_reported(home + n) - home - want))

    def position(self, x: float, y: float) -> tuple[float, float]:
        """North, east [m] about home to send for a boat at north x, east y [m] about the mission's origin."""
        lat, lon = ned_to_geodetic(x, y, self.lat0, self.lon0)  # as the EKF maps it back (mission/geodesy.py)
        dlat = self._nearest(self.home_lat, lat * 1e7 - self.home_lat)
        dlon = self._nearest(self.home_lon, (lon * 1e7 - self.home_lon + 1.8e9) % 3.6e9 - 1.8e9)
        # Location::offset scales east at home's latitude plus half the north offset, in whole steps
        scale = longitude_scale((self.home_lat + int(dlat / 2)) * 1e-7)
        return ((dlat + math.copysign(0.5, dlat)) * LOCATION_SCALING_FACTOR,
                (dlon + math.copysign(0.5, dlon)) * LOCATION_SCALING_FACTOR * scale)


def state_json(t: float, s: VesselState, du: float, dv: float, gps: SitlGps) -> bytes:
    """ArduPilot's JSON input for the state s at physics time t [s]; du, dv: u_dot, v_dot [m/s^2]; the position
    is the one gps reports nearest to s (:class:`SitlGps`)."""
    c, sn = math.cos(s.psi), math.sin(s.psi)
    px, py = gps.position(s.x, s.y)
    vn, ve = s.u * c - s.v * sn, s.u * sn + s.v * c
    doc = {
        "timestamp": t,
        "imu": {"gyro": [0.0, 0.0, s.r], "accel_body": [du - s.v * s.r, dv + s.u * s.r, -GRAVITY]},
        "position": [px, py, 0.0],
        "attitude": [0.0, 0.0, math.atan2(sn, c)],
        "velocity": [vn, ve, 0.0],
    }
    return ("\n" + json.dumps(doc, separators=(",", ":")) + "\n").encode()


class JsonPhysics:
    """The vessel stepped frame by frame for ArduPilot; ``handle`` is pure (no socket), ``run`` is the loop."""

    def __init__(self, mission: Mission, truth: CsvRecord | None = None, view: ViewSink | None = None,
                 log: Callable[[str], None] = print) -> None:
        self.mission = mission
        self.truth = truth
        self.view = view
        self.log = log
        self.record_dt = 1.0 / mission.run.rate_hz
        self.bad: dict[str, int] = {}
        self.frames = 0
        self.resets = 0
        self.stop_requested = False
        self.gps = SitlGps(mission.origin.lat, mission.origin.lon)
        self._start()

    def _start(self) -> None:
        s0 = self.mission.start
        self.sim = VesselSim(self.mission.plant, Environment(self.mission.disturbance, self.mission.plant),
                             VesselState(s0.x, s0.y, s0.psi, 0.0, 0.0, 0.0), self.mission.run.max_substep_s)
        self.moored = True  # until a force has held CAST_OFF_S
        self.force_since: float | None = None  # when the force now held began [s of physics time]
        self.t = 0.0
        self.last_count: int | None = None
        self.last_reply = state_json(0.0, self.sim.state, 0.0, 0.0, self.gps)
        self.next_record = 0.0
        self.tau = (0.0, 0.0)
        self.pwm: tuple[int, ...] = ()

    def handle(self, data: bytes) -> bytes | None:
        """One datagram from ArduPilot -> the JSON reply (None for a packet that is not a servo packet)."""
        try:
            frame = parse_servo_packet(data)
        except ServoPacketError as exc:
            self.bad[exc.kind] = self.bad.get(exc.kind, 0) + 1
            if self.bad[exc.kind] == 1:  # one line per kind of trouble
                self.log(f"asv-sitl: ignored a datagram that is not an ArduPilot servo packet: {exc}")
            return None
        if self.last_count is not None and frame.frame_count < self.last_count:
            self.resets += 1
            self.log(f"asv-sitl: ArduPilot restarted (frame_count {frame.frame_count} after {self.last_count}): "
                     "the vessel starts over")
            self._start()
        if self.last_count is not None and frame.frame_count == self.last_count:
            return self.last_reply  # a resent frame: answered again, not stepped
        self.last_count = frame.frame_count
        self.frames += 1
        self.pwm = frame.pwm
        dt = 1.0 / frame.frame_rate
        s0 = self.sim.state
        tau_u, tau_r = servo_forces(self.mission.actuator, frame.pwm)
        self.tau = (tau_u, tau_r)
        if self.moored:
            if not (tau_u or tau_r):
                self.force_since = None
            elif self.force_since is None:
                self.force_since = self.t
            elif self.t - self.force_since >= CAST_OFF_S - 1e-9:
                self.moored = False
                self.log(f"asv-sitl: a force from ArduPilot since t={self.force_since:.2f} s (SERVO1 {frame.pwm[0]} "
                         f"us, SERVO3 {frame.pwm[2]} us): the boat casts off")
        if self.moored:
            tau_u = tau_r = 0.0  # a moored boat is not driven, whatever the boot outputs
            self.tau = (0.0, 0.0)
        if self.t + 1e-12 >= self.next_record:
            self._record(s0, tau_u, tau_r)
        if self.moored:
            self.sim.t += dt  # the clock runs (and so do the disturbances), the boat does not move
        else:
            self.sim.advance(tau_u, tau_r, dt)
        self.t += dt
        s1 = self.sim.state
        if not s1.is_finite():
            raise FloatingPointError(f"vessel state is not finite at t={self.t:.3f} s")
        self.last_reply = state_json(self.t, s1, (s1.u - s0.u) / dt, (s1.v - s0.v) / dt, self.gps)
        return self.last_reply

    def _record(self, s: VesselState, tau_u: float, tau_r: float) -> None:
        self.next_record += self.record_dt
        d = self.sim.disturbance()
        if self.view is not None:
            self.view.vessel_tick(self.t, d[0], d[1], d[2])
        if self.truth is not None:
            self.truth.write((to_usec(self.t), self.t, 0.0, s.x, s.y, s.psi, s.u, s.v, s.r, tau_u, tau_r,
                              d[0], d[1], d[2], True, bool(tau_u or tau_r), 0))

    def run(self, sock: socket.socket, duration_s: float | None = None) -> int:
        """Answer ArduPilot's frames until stopped (or duration_s of physics time); returns the frames."""
        sock.settimeout(0.2)
        waiting_said = False
        while not self.stop_requested and (duration_s is None or self.t < duration_s):
            try:
                data, peer = sock.recvfrom(512)
            except TimeoutError:
                if not waiting_said and self.frames == 0:
                    self.log(f"asv-sitl: waiting for ArduPilot's servo packets on udp {sock.getsockname()[1]}")
                    waiting_said = True
                continue
            except OSError as exc:
                self.log(f"asv-sitl: receive failed: {exc}")
                continue
            reply = self.handle(data)
            if reply is not None:
                try:
                    sock.sendto(reply, peer)
                except OSError as exc:
                    self.log(f"asv-sitl: cannot answer ArduPilot at {peer}: {exc}")
        return self.frames
