"""ArduPilot Rover's conventions, as the firmware has them: its mode numbers and loop rate, its RC channels
(how a command becomes a pulse width, and how the firmware reads a pulse back: RC_Channel, SRV_Channel) and
its skid-steer mixer (AP_MotorsUGV). The autopilot (which writes RC overrides) and SITL's Rover personality
(which reads them) share them, so both sides round a pulse the same way. Pure: no pymavlink here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mission.schema import Actuator

# ArduPilot Rover's interface (docs/design.md §4): what --vehicle ardupilot-rover[-guided] sends and
# SITL's ardupilot-rover personality reads
ROVER_MODES = {  # HEARTBEAT.custom_mode, MAV_CMD_DO_SET_MODE param2
    0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 6: "FOLLOW", 7: "SIMPLE", 8: "DOCK",
    9: "CIRCLE", 10: "AUTO", 11: "RTL", 12: "SMART_RTL", 15: "GUIDED",
}
ROVER_MANUAL, ROVER_HOLD, ROVER_GUIDED = 0, 4, 15
ROVER_LOITER, ROVER_RTL, ROVER_SMART_RTL = 5, 11, 12
ROVER_LOOP_HZ = 50.0  # Rover's main loop rate, which caps its streams
ROVER_THROTTLE_HIGH = 100  # Rover reads its throttle RC channel in whole percent, truncated toward zero
ROVER_STEERING_HIGH = 4500  # and its steering channel in centidegrees (SERVO_MAX)
# Rover's rudder disarm (ARMING_RUDDER 2, its default): armed, the throttle in its trim dead zone (RC3_DZ, default
# 30 us) and the steering read below -4000 of 4500 (full left) for 3 s disarms the boat ("Throttle disarmed",
# measured with 4.6.2 on the motorboat's bring-up, where the laws held full steering at rest). An autopilot must
# never hold that gesture: steering sent with the throttle that near trim stays inside RUDDER_SAFE_STEERING.
ROVER_RUDDER_DISARM_STEERING = -4000  # [centidegrees] read below this, with the throttle at trim: the gesture
ROVER_RUDDER_TRIM_ZONE_US = 30  # [us] ArduPilot's default RCn_DZ: the throttle pulses that count as at trim
RUDDER_SAFE_STEERING = 0.85  # the largest left steering sent with the throttle in that zone (-4000 / 4500 = 0.89)
ARDUPILOT_JSON_PORT = 9002  # ArduPilot SITL sends its servo packets here (JSON physics), + 10 per -I instance
RC_IGNORE = 65535  # RC_CHANNELS_OVERRIDE chan1..8: leave this channel as it is
RC_RELEASE = 0  # chan1..8: hand the channel back to the RC receiver
TYPE_MASK_VELOCITY_YAW_RATE = 1511  # SET_POSITION_TARGET_LOCAL_NED: use vx, vy and yaw_rate only


def rover_mode_name(custom_mode: int) -> str:
    return ROVER_MODES.get(custom_mode, f"mode {custom_mode}")


@dataclass(frozen=True)
class RcChannel:
    """One RC channel's PWM [us], as ArduPilot's RCn_MIN, RCn_TRIM, RCn_MAX, RCn_REVERSED.

    The one mapping between a command in [-1, 1] and a pulse width that the
    autopilot (which writes overrides) and SITL's Rover personality (which
    reads them) share: trim at 0, max at +1, min at -1, mirrored if reversed.
    """

    min: int = 1100
    trim: int = 1500
    max: int = 1900
    reversed: bool = False

    def pulse(self, x: float) -> int:
        """A command x in [-1, 1] -> PWM [us]; clipped, and trim for a non-finite x."""
        x = 0.0 if not math.isfinite(x) else max(-1.0, min(1.0, x))
        if self.reversed:
            x = -x
        span = (self.max - self.trim) if x >= 0.0 else (self.trim - self.min)
        return round(self.trim + x * span)

    def command(self, pulse: int) -> float:
        """A PWM [us] -> the command in [-1, 1] it stands for (the inverse of :meth:`pulse`), clipped."""
        if pulse >= self.trim:
            x = (pulse - self.trim) / (self.max - self.trim)
        else:
            x = (pulse - self.trim) / (self.trim - self.min)
        x = max(-1.0, min(1.0, x))
        return -x if self.reversed else x

    def read(self, pulse: int, high: int) -> int:
        """The integer in [-high, high] ArduPilot reads from this pulse (RC_Channel::pwm_to_angle_dz_trim with
        RCn_DZ 0): clipped to [min, max], scaled about trim, truncated toward zero, mirrored if reversed. Rover
        reads its throttle channel with high = 100 (whole percent: on the paper's 200 N hull a 2 N step, which
        the firmware truncates toward zero) and its steering with 4500 (centidegrees)."""
        r = max(self.min, min(self.max, pulse))
        if r > self.trim:
            num, den = high * (r - self.trim), self.max - self.trim
        elif r < self.trim:
            num, den = high * (r - self.trim), self.trim - self.min
        else:
            return 0
        q = abs(num) // den  # C's integer division truncates toward zero
        q = q if num > 0 else -q
        return -q if self.reversed else q

    def pulse_read_as(self, value: int, high: int) -> int:
        """The pulse nearest trim that ArduPilot reads (:meth:`read`) as value, or the nearest one if none does."""
        p = self.pulse(value / high)
        away = 1 if (value > 0) != self.reversed else -1
        for _ in range(max(self.max - self.trim, self.trim - self.min) // high + 2):
            if value == 0 or self.read(p, high) == value:
                return p
            p += away
        return self.pulse(value / high)

    def servo_pulse(self, scaled: float, high: int) -> int:
        """The pulse [us] ArduPilot puts out on a servo of this channel's range (SERVOn_MIN, _TRIM, _MAX,
        _REVERSED as the RC channel's, which asv-run sets) for an output scaled in [-high, high]
        (SRV_Channel::pwm_from_angle): about trim, truncated toward it. On the paper's steering (1100-1900 us,
        high 4500 centidegrees) a pulse read as k us off trim goes out 1 us short unless k is a multiple of 4:
        measured against ArduRover 4.6.2 (RC_CHANNELS against SERVO_OUTPUT_RAW), a mean 0.28 N m of yaw moment
        lost toward zero."""
        x = -scaled if self.reversed else scaled
        x = max(-high, min(high, x))
        if x > 0:
            return self.trim + int(x * (self.max - self.trim) / high)
        return self.trim - int(-x * (self.trim - self.min) / high)

    def manual_control_pulse(self, axis: int) -> int:
        """The pulse ArduPilot makes of a MANUAL_CONTROL axis in [-1000, 1000] (GCS_MAVLINK::manual_override):
        min + (max - min) (axis + 1000) / 2000 in floating point, truncated; min at -1000, max at +1000,
        whatever the trim."""
        return int(self.min + (self.max - self.min) * (axis + 1000) / 2000.0)


def rover_reads(a: Actuator, throttle_pulse: int, steering_pulse: int) -> tuple[float, float]:
    """(throttle, steering) in [-1, 1] as ArduPilot Rover reads these RC pulses (RcChannel.read): the
    throttle in whole percent, the steering in centidegrees, both truncated toward zero."""
    return (a.throttle.read(throttle_pulse, ROVER_THROTTLE_HIGH) / ROVER_THROTTLE_HIGH,
            a.steering.read(steering_pulse, ROVER_STEERING_HIGH) / ROVER_STEERING_HIGH)

def rover_outputs(a: Actuator, throttle_pulse: int, steering_pulse: int) -> tuple[float, float]:
    """(throttle, steering) in [-1, 1] as ArduPilot Rover's servos put them out in MANUAL for these RC
    pulses: :func:`servo_outputs` of what it reads (:func:`rover_reads`)."""
    return servo_outputs(a, *rover_reads(a, throttle_pulse, steering_pulse))

def servo_outputs(a: Actuator, throttle: float, steering: float) -> tuple[float, float]:
    """What Rover's servos put out for its (throttle, steering) in [-1, 1], each output pulse truncated
    toward trim (:meth:`RcChannel.servo_pulse`). kind "scale": the throttle (SERVO3, in percent) and the
    steering (SERVO1, in centidegrees). kind "skid-steer": Rover's mixer (:func:`skid_steer_mix`, which
    turns the steering about when the throttle is negative) makes the left and right thrusters' outputs
    (SERVO1, SERVO3, in the throttle channel's range, in percent), given back as the thrusters' mean and
    half difference, (left + right) / 2 and (left - right) / 2: what they push and turn."""
    if a.kind == "skid-steer":
        left, right = (_servo_output(a.throttle, c, ROVER_THROTTLE_HIGH)
                       for c in skid_steer_mix(throttle, steering))
        return 0.5 * (left + right), 0.5 * (left - right)
    return (_servo_output(a.throttle, throttle, ROVER_THROTTLE_HIGH),
            _servo_output(a.steering, steering, ROVER_STEERING_HIGH))


def _servo_output(ch: RcChannel, x: float, high: int) -> float:
    """The command in [-1, 1] a servo of ch's range puts out for x in [-1, 1] (RcChannel.servo_pulse). x * high
    is the integer the firmware read (or its own float) to within the rounding error of x's division by high,
    which would truncate 58 % to 57.99999999999999: rounded off."""
    return ch.command(ch.servo_pulse(round(x * high, 6), high))


def skid_steer_mix(throttle: float, steering: float) -> tuple[float, float]:
    """Rover's skid-steer mixer (MOT_STR_THR_MIX 0.5): (left, right) in [-1, 1], rescaled when saturated, and
    the steering turned about while the throttle is negative, "to mimic regular rovers" (AP_MotorsUGV::
    output_skid_steering): measured with ArduRover 4.6.2, a 1720 us steering override (+55 %) at -1 % throttle
    put the left thruster astern (1276 us) and the right ahead (1716 us), the other way round from a positive
    throttle. A regular boat's steering is not turned (measured too)."""
    sat = abs(throttle) + abs(steering)
    if sat > 1.0:
        steering /= sat
        throttle = math.copysign(1.0 - abs(steering), throttle)
    if throttle < 0.0:
        steering = -steering
    return throttle + steering, throttle - steering
