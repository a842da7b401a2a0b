"""The operator's requests: the ground station's commands and the boat's own mode, turned into mode requests.

As in ArduPilot Rover (GCS_MAVLink_Rover.cpp), the messages only ask for modes and targets; the modes decide.

Commands (COMMAND_LONG / COMMAND_INT to this autopilot, component 191 or 0; with this project's SITL, which
passes the operator's mission commands on, also those sent to the vehicle), each answered with COMMAND_ACK:

- MAV_CMD_MISSION_START (param1: the first item): start a run, from the path's start, from the nearest path
  point if the boat is elsewhere, or from that item. While following it starts again (a plan uploaded since
  is read); while paused it resumes.
- MAV_CMD_DO_PAUSE_CONTINUE: 0 pauses (zero thrust, drifting; HOLD on ArduPilot); 1 resumes, rejoining at the
  path point nearest the boat. A resume with nothing paused is refused.
- MAV_CMD_DO_CHANGE_SPEED (param2 [m/s]): u_d now, for this run and the next ones; refused beyond what the
  hull can do: 90 % of its top speed tau_u_max / d11 ([vessel]), and below the speed limit ([safety]
  max_speed_mps, default twice the mission's u_d); in GUIDED also below the speed where a straight run of the
  hull departs faster than the boat's own yaw-rate loop holds (autopilot.gain_policy.guided_refusal), unless
  --allow-unstable-hull.
- MAV_CMD_DO_SET_MISSION_CURRENT (param1: an item) and MISSION_SET_CURRENT: jump along the path to that item.
- MAV_CMD_NAV_LOITER_UNLIM (params 5, 6: lat, lon; both 0: here): hold station there (autopilot/modes/holding.py);
  a resume (DO_PAUSE_CONTINUE 1, MISSION_START) goes back to the path. Refused for a point that is not one, or
  outside the fence.
- MAV_CMD_NAV_RETURN_TO_LAUNCH: return home and hold there (autopilot/modes/returning.py).
- MAV_CMD_DO_SET_HOME (param1 1: here; else params 5, 6, 7: lat, lon, alt): home, refused outside the fence or
  not a position. Home is otherwise where the boat was when the first run began steering (ArduPilot sets it on
  arming). MAV_CMD_REQUEST_MESSAGE (param1 242) is answered with HOME_POSITION; with nothing known of home it
  is refused (MAV_RESULT_FAILED) and said.
- Anything else addressed to component 191 itself: MAV_RESULT_UNSUPPORTED (one sent to all components is left
  to the others).

Whose commands are obeyed: the ground station's system id (``--gcs-sysid``, default 255), or anyone's when the
link is signed (only signed packets get in). A stranger's is refused (MAV_RESULT_DENIED) and said.

The boat's own mode (ArduPilot, and the ardupilot-rover personality), from its heartbeat: a change this
autopilot did not ask for is the operator's.

- AUTO (QGroundControl's Start Mission sends MISSION_START, which puts Rover in AUTO; MAVProxy's ``mode auto``):
  start, or resume when paused; with the GUIDED profile, GUIDED too (the ArduPilot convention for companion
  computers).
- HOLD while following (QGroundControl's Pause on a Rover): pause, drifting (the operator's HOLD stops Rover's
  motors).
- LOITER while running (MAVProxy's ``mode loiter``): hold station where the boat is, with this autopilot's laws
  (the boat is put back in its driving mode); RTL: return home in a straight line; SMART_RTL: back along the
  boat's trail (autopilot/trail.py).
- Any other mode, or disarmed, while a run goes on: taken over. The autopilot stops commanding at once, hands
  the RC channels back, and goes back to standby (one-shot: exits 7). In the MANUAL profile the boat is driven
  in MANUAL: selecting MANUAL does not take over (the overrides outrank the sticks); HOLD pauses, another mode
  or a disarm takes over.
- The boat's current item changed by the operator (MAVProxy's ``wp set``): a jump to that item.

One-shot (without ``--standby``), any mode the operator picks, HOLD included, is a takeover: the run ends
(exit 7), as a transmitter's mode switch always ended it.
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING

from autopilot.exits import EXIT_TAKEN_OVER
from autopilot.gain_policy import GUIDED_MAX_DIVERGENCE_RATE
from autopilot.home import HOME_POSITION_ID
from autopilot.mavlink_io import CommandIn, HeartbeatIn, MissionCurrentIn, SetCurrentIn
from mission.mavlink.ardupilot import ROVER_LOITER, ROVER_RTL, ROVER_SMART_RTL, rover_mode_name
from mission.mavlink.wire import from_usec

if TYPE_CHECKING:
    from autopilot.loop import Autopilot

MISSION_START, DO_PAUSE_CONTINUE, DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT = 300, 193, 178, 224
NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH, DO_SET_HOME, REQUEST_MESSAGE = 17, 20, 179, 512
KNOWN = (MISSION_START, DO_PAUSE_CONTINUE, DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT, NAV_LOITER_UNLIM,
         NAV_RETURN_TO_LAUNCH, DO_SET_HOME, REQUEST_MESSAGE)
RUNNING = ("following", "paused", "holding", "returning")  # the modes a run is steered (or held) in
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4  # MAV_RESULT
AUTO = 10

DISARMED_BY = re.compile(r"\bdisarmed by (\d+:\d+)")  # the vehicle's event text (sitl/runner.py)


class Operator:
    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.next_speed: float | None = None  # a DO_CHANGE_SPEED for the next run [m/s]
        self.current_set: int | None = None  # the item this autopilot last set on the boat (its own jumps)
        self.vehicle_current: int | None = None
        self.refused_said: set[int] = set()

    # ------------------------------------------------------------ commands

    def _trusted(self, sysid: int) -> bool:
        return self.ap.link.signed or sysid == self.ap.cfg.gcs_sysid

    def command(self, c: CommandIn) -> None:
        ap = self.ap
        who = (c.source_system, c.source_component)
        known = c.command in KNOWN and (c.command != REQUEST_MESSAGE or c.params[0] == HOME_POSITION_ID)
        if not known:
            if c.to_us:
                ap.link.send_command_ack(c.command, UNSUPPORTED, who)
            return
        if not self._trusted(c.source_system):
            ap.link.send_command_ack(c.command, DENIED, who)
            if c.source_system not in self.refused_said:
                self.refused_said.add(c.source_system)
                ap.say(f"command {c.command} from {who[0]}:{who[1]} refused: commands are taken from the ground "
                       f"station (sysid {ap.cfg.gcs_sysid}) only, or signed", "WARN", operator=True)
            return
        if c.command == MISSION_START:
            first = c.params[0]
            result = self.start("started by MISSION_START", int(first) if math.isfinite(first) and first >= 1
                                else None)
        elif c.command == DO_PAUSE_CONTINUE:
            result = self.pause("DO_PAUSE_CONTINUE 0") if c.params[0] == 0 else self.resume("DO_PAUSE_CONTINUE 1")
        elif c.command == DO_CHANGE_SPEED:
            result = self.speed(c.params[1])
        elif c.command == DO_SET_MISSION_CURRENT:
            result = self.jump(c.params[0])
        elif c.command == NAV_LOITER_UNLIM:
            result = self.loiter(c)
        elif c.command == NAV_RETURN_TO_LAUNCH:
            result = self.go_home("NAV_RETURN_TO_LAUNCH")
        elif c.command == DO_SET_HOME:
            result = ap.home.set_from(c)
        else:
            result = ap.home.report()
        ap.link.send_command_ack(c.command, result, who)

    def set_current(self, rec: SetCurrentIn) -> None:
        if self._trusted(rec.source_system):
            self.jump(float(rec.seq))

    # ------------------------------------------------------------ requests

    def start(self, why: str, first_item: int | None) -> int:
        """A start: refused while the boat cannot be steered (no vehicle, no state, no EKF fix)."""
        ap = self.ap
        name = ap.mode.name
        if name == "paused" or self._paused_holding():
            return self.resume(why)
        if name in ("preparing", "handed back"):
            ap.say(f"start refused: the autopilot is {name}", "WARN", operator=True)
            return TEMPORARILY_REJECTED
        if ap.cfg.standby:  # one-shot waits for all of it in preparing, as it always did
            problem = None
            if ap.gate.vehicle_hb is None:
                problem = "no vehicle heard"
            elif ap.gate.latest is None and ap.gate.assembler is None:  # (ArduPilot's state comes with its streams)
                problem = "no state from the vehicle"
            elif not ap.gate.nav_ok():
                problem = f"no EKF fix yet ({ap.gate.not_ready()})"
            if problem is not None:
                ap.say(f"start refused: {problem}", "WARN", operator=True)
                self._stop_autos_own()
                return TEMPORARILY_REJECTED
        if name in ("following", "holding", "returning"):
            ap.life.restart(why, first_item)
            return ACCEPTED
        ap.set_mode("preparing", f"started: {why}", first_item=first_item)
        return ACCEPTED

    def _stop_autos_own(self) -> None:
        """A refused start with the boat in AUTO (Start Mission put it there): ArduPilot would follow its waypoints
        itself; it is put in HOLD."""
        ap = self.ap
        hb, hold = ap.gate.vehicle_hb, ap.profile.hold_mode
        if hold is not None and hb is not None and hb.custom_mode == AUTO:
            ap.gate.expected_mode = hold
            ap.link.send_set_mode(hold)
            ap.say("the boat is put in HOLD: AUTO would follow its waypoints on its own", "WARN", operator=True)

    def pause(self, why: str) -> int:
        ap = self.ap
        if ap.mode.name == "paused" or self._paused_holding():
            return ACCEPTED
        if ap.mode.name != "following":
            ap.say(f"pause refused: nothing is running ({ap.mode.name})", "WARN", operator=True)
            return TEMPORARILY_REJECTED
        self.halt(why, ap.mission.failsafe.pause)
        return ACCEPTED

    def halt(self, why: str, action: str) -> None:
        """Stop following, resumably: hold station where the boat is (action "hold"; the paused mode where
        holding is refused, as on GUIDED) or drift ("drift")."""
        ap = self.ap
        if action == "hold" and ap.set_mode("holding", why, resumable=True):
            return
        ap.set_mode("paused", why)

    def _paused_holding(self) -> bool:
        return self.ap.mode.name == "holding" and self.ap.modes["holding"].resumable  # type: ignore[attr-defined]

    def resume(self, why: str) -> int:
        ap = self.ap
        if ap.mode.name == "following":
            return ACCEPTED
        if ap.mode.name != "paused" and not self._paused_holding():
            ap.say("resume refused: nothing is paused (MISSION_START starts a run)", "WARN", operator=True)
            return DENIED
        near = ap.mode.theta  # type: ignore[attr-defined]
        since, s = getattr(ap.mode, "since_usec", None), ap.gate.latest
        if ap.run is not None and since is not None and s is not None:  # the run's duration goes on from here
            ap.run.stopped_s += max(0.0, from_usec(s.time_usec) - from_usec(since))
        ap.set_mode("preparing", f"resumed ({why})", resume=True, near=near)
        return ACCEPTED

    def speed(self, u: float) -> int:
        """u_d [m/s] now (the running laws', the GUIDED speed target's) and for the next runs."""
        ap = self.ap
        if u == -1.0:
            return ACCEPTED  # DO_CHANGE_SPEED's "no change"
        v = ap.mission.vessel
        refusal = ap.mission.speed_refusal(u)  # a number, at least MIN_SPEED_MPS, within the hull's reach
        if refusal is not None:
            ap.say(f"speed {u:g} m/s refused: {refusal}", "WARN", operator=True)
            return DENIED
        limits = [(ap.mission.max_speed(), "the speed limit ([safety] max_speed_mps, default twice the mission's "
                   "u_d)")]
        if ap.profile.vehicle_inner_loops and not ap.cfg.allow_unstable_hull:
            limits.append((v.speed_for_divergence_rate(GUIDED_MAX_DIVERGENCE_RATE),
                           f"GUIDED's on this hull: faster, a straight run departs at over "
                           f"{GUIDED_MAX_DIVERGENCE_RATE:g} 1/s, more than the boat's own yaw-rate loop holds "
                           "(autopilot.gain_policy.guided_refusal)"))
        limit, what = min(limits)
        if not u < limit:
            ap.say(f"speed {u:g} m/s refused: u_d must be below {limit:.3g} m/s, {what}", "WARN", operator=True)
            return DENIED
        self.next_speed = u
        run = ap.run
        if run is not None:
            run.controller.u_d = run.controller.diag.u_d = u
            if hasattr(run.output, "u_d"):
                run.output.u_d = u  # GUIDED: the speed target
        ap.say(f"speed changed: u_d {u:g} m/s", operator=True)
        return ACCEPTED

    def jump(self, seq_value: float) -> int:
        ap = self.ap
        run = ap.run
        if not math.isfinite(seq_value) or seq_value < 0:
            return DENIED
        seq = int(seq_value)
        if run is None or not (ap.mode.name in ("following", "paused") or self._paused_holding()):
            ap.say(f"jump to item {seq} refused: nothing is running", "WARN", operator=True)
            return TEMPORARILY_REJECTED
        theta = run.plan.theta_of(seq)
        if theta is None:
            ap.say(f"jump refused: the path has no item {seq} or after it", "WARN", operator=True)
            return DENIED
        run.placed(theta)
        if ap.mode.name in ("paused", "holding"):
            ap.mode.rejoin_at(theta)  # type: ignore[attr-defined]
        ap.say(f"jumped to item {seq} (theta = {theta:.2f})", operator=True)
        return ACCEPTED

    # ------------------------------------------------------------ holding station, home

    def loiter(self, c: CommandIn) -> int:
        """NAV_LOITER_UNLIM: hold station at its position (params 5, 6), or here (both 0)."""
        ap = self.ap
        if ap.mode.name not in RUNNING:
            ap.say(f"loiter refused: nothing is running ({ap.mode.name})", "WARN", operator=True)
            return TEMPORARILY_REJECTED
        lat, lon = c.lat_lon()
        point = None
        if not (lat == 0.0 and lon == 0.0):
            point = self.ap.home.position_of(lat, lon)
            if point is None:
                ap.say(f"loiter refused: ({c.params[4]:g}, {c.params[5]:g}) is not a position", "WARN",
                       operator=True)
                return DENIED
        resumable = ap.mode.name == "following" or self._paused_holding() or ap.mode.name == "paused"
        return ACCEPTED if ap.set_mode("holding", "NAV_LOITER_UNLIM", point=point, resumable=resumable) else DENIED

    def go_home(self, why: str) -> int:
        ap = self.ap
        if ap.mode.name == "returning":
            return ACCEPTED
        if ap.mode.name not in RUNNING:
            ap.say(f"return refused: nothing is running ({ap.mode.name})", "WARN", operator=True)
            return TEMPORARILY_REJECTED
        return ACCEPTED if ap.set_mode("returning", why) else DENIED

    # ------------------------------------------------------------ the boat's own word

    def vehicle_heartbeat(self, hb: HeartbeatIn, previous: HeartbeatIn | None) -> None:
        """The boat's mode and arming: the operator's changes (the module docstring)."""
        ap = self.ap
        name = ap.mode.name
        running = name in RUNNING or (name == "preparing" and ap.life.steering)
        if not ap.profile.speaks_ardupilot:  # this project's SITL: no modes; a disarm is a stop
            if running and not hb.armed and ap.life.steering:
                self._taken_over(self._disarmed_by())
            return
        mode, was = hb.custom_mode, previous.custom_mode if previous is not None else None
        ours = mode == ap.gate.expected_mode
        if name == "standby" or name == "handed back":
            if ap.cfg.standby and name == "standby" and was is not None and mode != was and (
                    mode == AUTO or (mode == ap.profile.drive_mode == 15)):
                ap.say(f"the boat was put in {rover_mode_name(mode)}: starting", operator=True)
                self.start(f"the boat put in {rover_mode_name(mode)}", None)
            return
        if not running:
            return
        if not hb.armed:
            self._taken_over(self._disarmed_by())
            return
        if ours or mode == was:
            return
        if not ap.cfg.standby:  # one-shot: any mode the operator picks is theirs (a transmitter's HOLD stops it)
            self._taken_over(f"operator took over: the boat is now in {rover_mode_name(mode)}")
            return
        if mode == ap.profile.hold_mode:
            if name in ("following", "holding", "returning"):
                ap.say("the boat was put in HOLD: pausing, drifting", operator=True)
                ap.set_mode("paused", "the boat put in HOLD")
            return
        if mode == ROVER_LOITER and name in RUNNING:
            ap.say("the boat was put in LOITER: holding station with this autopilot's laws", operator=True)
            if not ap.set_mode("holding", "the boat put in LOITER", resumable=name == "following"):
                self._taken_over("operator took over: the boat is now in LOITER")
            return
        if mode in (ROVER_RTL, ROVER_SMART_RTL) and name in RUNNING:
            ap.say(f"the boat was put in {rover_mode_name(mode)}: returning home with this autopilot's laws",
                   operator=True)
            if not ap.set_mode("returning", f"the boat put in {rover_mode_name(mode)}",
                               along_trail=mode == ROVER_SMART_RTL):
                self._taken_over(f"operator took over: the boat is now in {rover_mode_name(mode)}")
            return
        if mode == AUTO or mode == ap.profile.drive_mode:
            if name == "paused" or self._paused_holding():
                self.resume(f"the boat put in {rover_mode_name(mode)}")
            elif mode == AUTO:
                self.start(f"the boat put in {rover_mode_name(mode)}", None)
            return
        self._taken_over(f"operator took over: the boat is now in {rover_mode_name(mode)}")

    def _disarmed_by(self) -> str:
        """Who disarmed the boat, where its own text says ("disarmed by 255:190 on the gcs link", this project's
        SITL), else someone else (ArduPilot names nobody)."""
        said = DISARMED_BY.search(self.ap.gate.last_text or "")
        return f"stopped: disarmed by {said[1]}" if said else "stopped: the vehicle was disarmed by someone else"

    def _taken_over(self, why: str) -> None:
        ap = self.ap
        text = why + ("; stopped commanding, standing by" if ap.cfg.standby else
                      "; stopped commanding, staying out (restart to steer again)")
        ap.say(text, "WARN", operator=True)
        ap.life.hand_back(EXIT_TAKEN_OVER, text)

    def boat_current(self, seq: int) -> None:
        """This autopilot moves the boat's current item (ArduPilot: DO_SET_MISSION_CURRENT), so that its own
        MISSION_CURRENT shows the progress; the boat's report of it is then no jump."""
        self.current_set = seq
        self.ap.link.send_command(DO_SET_MISSION_CURRENT, float(seq))

    def baseline(self) -> None:
        """A run starts (or the plan was written): the boat's next report of its current item is where it is, not
        a jump (its MISSION_CURRENT comes at 1 Hz, so a report may be older than the change)."""
        self.vehicle_current = self.current_set = None

    def mission_current(self, rec: MissionCurrentIn) -> None:
        """The boat's own current item (ArduPilot): a change this autopilot did not make is a jump."""
        ap = self.ap
        was, self.vehicle_current = self.vehicle_current, rec.seq
        if was is None or rec.seq == was or rec.seq == self.current_set or not ap.profile.speaks_ardupilot:
            return
        if ap.mode.name in ("following", "paused") or self._paused_holding():
            self.current_set = rec.seq
            self.jump(float(rec.seq))
