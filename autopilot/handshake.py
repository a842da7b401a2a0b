"""Getting a vehicle ready to steer, one request and its answer at a time: streams, the first state, the rate,
the pre-arm checks, the mode, arming.

Each step is a generator: it sends, then ``yield``\\ s until the answer is in or its time is up, so the loop
keeps ticking meanwhile (heartbeats, the operator's commands, the supervisor's failsafes) and a mode steps it
once a tick (autopilot/modes/preparing.py, handed_back.py). A step that cannot go on raises
:class:`autopilot.loop.Stop` with the exit code and the reason, as the one-shot run always did.

What the vehicle says comes in through autopilot/inbound.py: COMMAND_ACKs (``ap.inbound.acks``, each
numbered), and into the state gate (autopilot/state_gate.py) heartbeats (``ap.gate.vehicle_hb``, counted in
``ap.gate.heartbeats``), SYS_STATUS (``ap.gate.ready``), EKF_STATUS_REPORT (``ap.gate.nav``) and states
(``ap.gate.latest``, counted in ``ap.gate.states_seen``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator
from typing import TYPE_CHECKING

from autopilot.exits import EXIT_FAILED, EXIT_NO_VEHICLE, Stop
from autopilot.mavlink_io import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    HeartbeatIn,
)
from mission.mavlink.ardupilot import ROVER_LOOP_HZ, rover_mode_name

if TYPE_CHECKING:
    from autopilot.modes.base import ModeContext

Steps = Generator[None, None, object]
STREAM_STEPS = (1.0, 0.8, 0.5, 0.4, 0.25, 0.2)  # fractions of the control rate tried for a refused stream
ARM_RETRY_S = 2.0  # [s] between arming attempts while the boat refuses
RATE_SAMPLES = 11  # states whose timestamps give the delivered state rate (their mean rate)
STREAM_SWITCH_S = 1.5  # [s] vehicle time: a new stream interval may take this long to apply (the old 1 Hz send)


def wait(ap: ModeContext, seconds: float) -> Generator[None, None, None]:
    """Let seconds of wall time pass."""
    until = ap.clock() + seconds
    while ap.clock() < until:
        yield


def command_ack(ap: ModeContext, send: Callable[[], None], command: int,
                tries: int) -> Generator[None, None, int | None]:
    """Send (a COMMAND_LONG) until its COMMAND_ACK arrives; the MAV_RESULT, or None after tries."""
    for _attempt in range(tries):
        mark = ap.inbound.acks_seen
        send()
        deadline = ap.clock() + ap.cfg.arm_timeout_s
        while ap.clock() < deadline:
            for ack in ap.inbound.acks_since(mark):
                if ack.command == command:
                    return ack.result
            yield
    return None


def await_heartbeat(ap: ModeContext, ok: Callable[[HeartbeatIn], bool],
                    timeout: float) -> Generator[None, None, bool]:
    """Wait until a vehicle heartbeat satisfies ok (the boat's own word on its mode and arming)."""
    hb = ap.gate.vehicle_hb
    if hb is not None and ok(hb):
        return True
    mark = ap.gate.heartbeats  # only a heartbeat that arrives from now on counts
    deadline = ap.clock() + timeout
    while ap.clock() < deadline:
        hb = ap.gate.vehicle_hb
        if ap.gate.heartbeats > mark and hb is not None and ok(hb):
            return True
        yield
    return False


def set_mode(ap: ModeContext, mode: int, tries: int | None = None) -> Generator[None, None, bool]:
    """MAV_CMD_DO_SET_MODE, then the heartbeat must show the mode."""
    tries = tries or ap.cfg.arm_retries
    ap.gate.expected_mode = mode  # the operator's changes are the ones that differ from ours (autopilot/operator.py)
    result = yield from command_ack(ap, lambda: ap.link.send_set_mode(mode), MAV_CMD_DO_SET_MODE, tries)
    if result != MAV_RESULT_ACCEPTED:
        ap.say(f"the vehicle refused {rover_mode_name(mode)} "
               f"({'no answer' if result is None else f'MAV_RESULT {result}'})", "WARN")
        return False
    if not (yield from await_heartbeat(ap, lambda hb: hb.custom_mode == mode, 3.0 * ap.cfg.heartbeat_s)):
        ap.say(f"the vehicle acknowledged {rover_mode_name(mode)} but its heartbeat does not show it", "WARN")
        return False
    ap.say(f"mode {rover_mode_name(mode)}")
    return True


def arm(ap: ModeContext, arm: bool = True) -> Generator[None, None, bool]:
    """MAV_CMD_COMPONENT_ARM_DISARM, checked by its ACK and, on ArduPilot, by the heartbeat. A boat that refuses
    to arm (pre-arm checks still running: "Arm: Gyros inconsistent") is asked again every ARM_RETRY_S until
    ready_timeout_s; each refusal and the boat's reason are said."""

    what = "arm" if arm else "disarm"
    tries = ap.cfg.arm_retries if arm else 2
    rover = ap.profile.speaks_ardupilot
    deadline = ap.clock() + (ap.cfg.ready_timeout_s if arm and rover else 0.0)
    while True:
        result = yield from command_ack(ap, lambda: ap.link.send_arm(arm), MAV_CMD_COMPONENT_ARM_DISARM, tries)
        if result is None:
            if arm:
                raise Stop(EXIT_NO_VEHICLE, f"no answer to {what} after {tries} tries")
            ap.say("no answer to disarm")
            return False
        if result == MAV_RESULT_ACCEPTED:
            break
        if not arm:
            ap.say(f"the vehicle refused to disarm (MAV_RESULT {result})", "WARN")
            return False
        retry = result in (MAV_RESULT_TEMPORARILY_REJECTED, MAV_RESULT_FAILED) and ap.clock() < deadline
        reason = f" ({ap.gate.last_text})" if ap.gate.last_text else ""
        if not retry:
            raise Stop(EXIT_FAILED, f"the vehicle refused to arm (MAV_RESULT {result}){reason}")
        ap.say(f"the vehicle refused to arm (MAV_RESULT {result}){reason}; asking again in {ARM_RETRY_S:g} s, for "
               f"up to {deadline - ap.clock():.0f} s more", "WARN")
        yield from wait(ap, ARM_RETRY_S)
    if rover and not (yield from await_heartbeat(ap, lambda hb: hb.armed == arm, 3.0 * ap.cfg.heartbeat_s)):
        if arm:
            raise Stop(EXIT_FAILED, "the vehicle acknowledged arming but its heartbeat does not show armed")
        ap.say("the vehicle acknowledged disarming but its heartbeat still shows armed", "WARN")
        return False
    ap.gate.armed = arm
    ap.say("armed" if arm else "disarmed")
    return True


def await_state(ap: ModeContext, why_not: Callable[[], str],
                each_second: Callable[[], None] | None = None) -> Generator[None, None, None]:
    """Until a first state, calling each_second once a second; Stop(EXIT_NO_VEHICLE, why_not()) after
    connect_timeout_s: an armed boat the autopilot cannot see is a boat adrift."""

    deadline = ap.clock() + ap.cfg.connect_timeout_s
    next_call = -math.inf
    while ap.gate.latest is None:
        now = ap.clock()
        if now > deadline:
            raise Stop(EXIT_NO_VEHICLE, why_not())
        if each_second is not None and now >= next_call:
            each_second()
            next_call = now + 1.0
        yield


def negotiate(ap: ModeContext, name: str) -> Generator[None, None, float | None]:
    """Ask for a stream at the control rate; where the boat refuses, the fastest rate it takes (it does not cap
    a request, it refuses it: MAV_RESULT_DENIED, "Increase SCHED_LOOP_RATE"). The rate [Hz of vehicle time]
    accepted, or None."""

    cfg = ap.cfg
    want = min(cfg.rate_hz, ROVER_LOOP_HZ)
    result: int | None = None
    for hz in [want * k for k in STREAM_STEPS if want * k >= cfg.min_state_hz]:
        def request(n: str = name, h: float = hz) -> None:
            ap.link.send_message_interval(n, 1e6 / h)  # in the vehicle's clock, as ArduPilot reads it

        result = yield from command_ack(ap, request, MAV_CMD_SET_MESSAGE_INTERVAL, cfg.arm_retries)
        if result == MAV_RESULT_ACCEPTED:
            if hz < want:
                ap.say(f"warning: the vehicle refused {name} at {want:g} Hz and took {hz:g} Hz: for the full rate "
                       f"raise its SCHED_LOOP_RATE (to {4 * want:g})", "WARN")
            return hz
        if result is None:
            ap.say(f"warning: no answer to SET_MESSAGE_INTERVAL for {name}; its default rate (SRn_* parameters) "
                   "will do or not", "WARN")
            return None
    raise Stop(EXIT_FAILED, f"the vehicle refused {name} at every rate down to {cfg.min_state_hz:g} Hz (MAV_RESULT "
                            f"{result}), below which the laws cannot steer: raise its SCHED_LOOP_RATE (e.g. 200); "
                            "not arming it")


def _mean_rate(stamps: list[int]) -> float:
    """[Hz] the mean rate of stamps [us] (a 40 Hz stream on 50 Hz steps comes 20, 20, 20, 40 ms apart)."""
    span = stamps[-1] - stamps[0] if len(stamps) > 1 else 0
    return 1e6 * (len(stamps) - 1) / span if span > 0 else 0.0


def measure_state_rate(ap: ModeContext, accepted: dict[str, float | None]) -> Generator[None, None, None]:
    """The delivered state rate, from the vehicle's own timestamps of RATE_SAMPLES new states at the new rate.
    ArduPilot acknowledges a new interval at once and applies it only at the old stream's next send (ArduRover
    4.6.2, measured: a 1 Hz stream asked for 50 Hz went on at 1 Hz for up to a second after the ACK; timed from
    the ACK, eight stamps read 6.4 Hz), so a gap longer than a period at min_state_hz starts the count afresh:
    the states before it were the old stream's. The measurement takes at most STREAM_SWITCH_S of vehicle time
    plus RATE_SAMPLES periods at min_state_hz. A 50 Hz loop must never steer on 1 Hz state: a slower rate, or
    too few states in that time, is a Stop naming the parameter to change. The stale-state timeout follows the
    measured rate."""

    cfg = ap.cfg
    window = (STREAM_SWITCH_S + RATE_SAMPLES / cfg.min_state_hz) / cfg.speedup  # [s] wall
    slowest_us = 1e6 / cfg.min_state_hz
    stamps: list[int] = []  # since the last gap of more than slowest_us
    seen, t0, n = ap.gate.states_seen, ap.clock(), 0
    while len(stamps) < RATE_SAMPLES and ap.clock() - t0 < window:
        if ap.gate.states_seen != seen and ap.gate.latest is not None:
            seen, n = ap.gate.states_seen, n + 1
            stamp = ap.gate.latest.time_usec
            if stamps and stamp - stamps[-1] > slowest_us:
                stamps.clear()
            stamps.append(stamp)
        yield
    hz = _mean_rate(stamps)
    if len(stamps) < RATE_SAMPLES:  # no RATE_SAMPLES at one rate: at most what came in the whole window
        hz = min(hz, n / max(window * cfg.speedup, 1e-9))
    ap.gate.state_hz = hz
    asked = ", ".join(f"{n} {'refused' if a is None else f'{a:g} Hz'}" for n, a in accepted.items())
    ap.say(f"telemetry: state at {hz:.1f} Hz of vehicle time ({asked}); control at {cfg.rate_hz:g} Hz")
    if hz < cfg.min_state_hz:
        raise Stop(EXIT_FAILED, f"the vehicle's state comes at {hz:.1f} Hz, below the {cfg.min_state_hz:g} Hz the "
                                "laws need: raise its SCHED_LOOP_RATE (e.g. 200) so that it accepts "
                                "SET_MESSAGE_INTERVAL at the control rate, or its SRn_POSITION and SRn_EXTRA1 stream "
                                "rates; not arming it")
    stale = 3.0 / (hz * cfg.speedup)  # three state periods of wall time
    if stale > cfg.stale_s:
        ap.say(f"stale-state timeout {stale:.2f} s (three state periods), not {cfg.stale_s:g} s")
        cfg.stale_s = stale
        cfg.lost_s = max(cfg.lost_s, stale)


def await_ready(ap: ModeContext) -> Generator[None, None, None]:
    """Wait for the boat to be ready, with progress, up to ready_timeout_s: its pre-arm checks (SYS_STATUS
    MAV_SYS_STATUS_PREARM_CHECK; ArduPilot's pass some 20-40 s after boot) and, where it reports one, its
    navigation filter (EKF_STATUS_REPORT: an absolute horizontal position, not constant-position mode). The two
    are separate: ArduPilot Rover's pre-arm checks pass, and MANUAL arms, while its EKF waits for GPS and the
    AHRS is DCM (measured: 9 s of a run on that state, then the EKF took over). A vehicle that reports neither
    is armed at once (arm() still retries a refusal)."""

    cfg = ap.cfg
    deadline = ap.clock() + min(3.0, cfg.ready_timeout_s)
    while ap.gate.ready is None and ap.clock() < deadline:  # SYS_STATUS comes at 1 Hz
        yield
    if ap.gate.prearm_ok() and ap.gate.nav_ok():
        return
    start = ap.clock()
    deadline = start + cfg.ready_timeout_s
    next_say = start
    while not (ap.gate.prearm_ok() and ap.gate.nav_ok()):
        now = ap.clock()
        waiting = ap.gate.not_ready()
        if now > deadline:
            raise Stop(EXIT_FAILED, f"waited {cfg.ready_timeout_s:g} s for {waiting} "
                                    f"(last word: {ap.gate.last_text or 'none'})")
        if now >= next_say:
            ap.say(f"waiting for {waiting}: {now - start:.0f} s of {cfg.ready_timeout_s:g} s")
            next_say = now + 5.0
        yield
    what = "pre-arm checks pass" if ap.gate.nav is None else "pre-arm checks pass and its EKF has a fix"
    ap.say(f"the vehicle's {what} (after {ap.clock() - start:.1f} s)")


def streams(ap: ModeContext) -> Generator[None, None, None]:
    """On ArduPilot: the telemetry streams at the control rate and the origins the state needs, a first state,
    the rate it comes at (a run's first steps: a rebooted boat has lost its stream rates)."""
    assembler = ap.gate.assembler
    assert assembler is not None
    hb = ap.gate.vehicle_hb
    if hb is not None and hb.autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA:
        ap.say(f"warning: the vehicle's autopilot is MAV_AUTOPILOT {hb.autopilot}, not ArduPilot; --vehicle "
               f"{ap.profile.name} expects ArduPilot Rover", "WARN")
    names = ["LOCAL_POSITION_NED" if assembler.position == "local" else "GLOBAL_POSITION_INT", "ATTITUDE"]
    accepted = {}
    for name in names:
        accepted[name] = yield from negotiate(ap, name)

    def request_origins() -> None:
        for name in assembler.needs():
            ap.link.send_request_message(name)

    yield from await_state(ap, lambda: f"no usable state within {ap.cfg.connect_timeout_s:g} s: waiting for "
                                       f"{', '.join(assembler.needs() or names)}", request_origins)
    ap.say(f"state from the vehicle ({assembler.position} position, path frame origin: {assembler.origin})")
    yield from measure_state_rate(ap, accepted)
