"""The autopilot's mode machine in process (autopilot/loop.py, modes/, operator.py, supervisor.py): a scripted
vehicle behind an in-memory link and a clock the test turns, so each mode's behaviour is checked tick by tick."""

from __future__ import annotations

import dataclasses
import itertools
import math
import random

import pytest

from autopilot.clock import MAX_AGE_S
from autopilot.loop import EXIT_OK, Autopilot, LoopConfig
from autopilot.mavlink_io import AckIn, CommandIn, GcsHeartbeatIn, HeartbeatIn, MissionIn, NavIn, StateIn, TimesyncIn
from autopilot.vehicle import PROFILES
from mission.load import load
from mission.mavlink.protocol import Item, MissionStore
from mission.schema import Vessel

VEHICLE = (1, 1)
MISSION_START, DO_PAUSE_CONTINUE, DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT = 300, 193, 178, 224
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3
HOLD, AUTO, MANUAL = 4, 10, 0


class FakeVehicle:
    """The link and the boat at once: a state every tick moving at u along its heading, commands acknowledged
    (arming, modes), a mission store answering the protocol, and every call the autopilot makes kept."""

    def __init__(self, mission, rover: bool = False, nav_ok: bool = True) -> None:
        self.mission = mission
        self.rover = rover
        self.sent: list[tuple] = []
        self.inbox: list[object] = []
        self.vehicle = VEHICLE
        self.signed = False
        self.rejected = 0
        self.foreign: dict = {}
        self.tlog = None
        self.rc_sysid = 255
        self.armed = False
        self.mode = HOLD if rover else 0
        self.nav_ok = nav_ok
        s0 = mission.start
        self.x, self.y, self.psi, self.u = s0.x, s0.y, s0.psi, s0.u
        self.t_usec = 0
        self.wait_next = 0.0  # [s] the next poll's records waited this long to be read (a stalled loop)
        self.clock_answers = False  # answer TIMESYNC with the vehicle's time (the state's stamp: no latency)
        self.store = MissionStore(self, lambda: Item(0, 0, 16, 0, 1, 0, 0, 0, 0, 464500000, 65500000, 0.0),
                                  lambda t, lvl: None)
        self.heartbeat()

    # the scripted boat

    def send_timesync(self, ts1_ns: int) -> None:
        self.sent.append(("send_timesync", ts1_ns))
        if self.clock_answers:
            self.inbox.append(TimesyncIn(self.t_usec * 1000, ts1_ns))
    def heartbeat(self) -> None:
        base = 128 if self.armed else 0
        self.inbox.append(HeartbeatIn(1, 1, 11, 3 if self.rover else 0, base, self.mode))

    def step(self, dt: float) -> None:
        self.t_usec += round(dt * 1e6)
        self.x += self.u * math.cos(self.psi) * dt
        self.y += self.u * math.sin(self.psi) * dt
        self.inbox.append(StateIn(self.t_usec, self.x, self.y, self.psi, self.u, 0.0, 0.0))
        if self.rover:
            self.inbox.append(NavIn(0x33F if self.nav_ok else 0xA7))

    # the link's inbound side
    def wait(self, timeout: float) -> bool:
        return bool(self.inbox)

    def poll(self) -> list[object]:
        out, self.inbox = self.inbox, []
        return out

    def poll_timed(self) -> list[tuple[object, float]]:
        wait, self.wait_next = self.wait_next, 0.0  # how long this poll's records waited in the socket
        return [(rec, wait) for rec in self.poll()]

    def dropped_text(self) -> str:
        return ""

    # the link's outbound side: everything kept; commands answered as a boat would
    def __getattr__(self, name: str):
        if not name.startswith(("send_", "mission_")):
            raise AttributeError(name)

        def call(*args):
            self.sent.append((name, *args))
        return call

    def send_arm(self, arm: bool) -> None:
        self.sent.append(("send_arm", arm))
        self.armed = arm
        self.inbox.append(AckIn(400, 0))
        self.heartbeat()

    def send_set_mode(self, mode: int) -> None:
        self.sent.append(("send_set_mode", mode))
        self.mode = mode
        self.inbox.append(AckIn(176, 0))
        self.heartbeat()

    def send_message_interval(self, name: str, interval_us: float) -> None:
        self.sent.append(("send_message_interval", name, interval_us))
        self.inbox.append(AckIn(511, 0))

    # the protocol: the autopilot's client talks to the store; the store answers into the inbox
    def mission_count(self, peer, count, mission_type):
        if peer == VEHICLE:
            self.store.count((1, 191), count, mission_type, 0.0)
        else:
            self.inbox.append(MissionIn("count", count, mission_type))

    def mission_request(self, peer, seq, mission_type):
        if peer == VEHICLE:
            self.store.request((1, 191), seq, mission_type)
        else:
            self.inbox.append(MissionIn("request", seq, mission_type))

    def mission_item(self, peer, item):
        if peer == VEHICLE:
            self.store.item((1, 191), item, 0.0)
        else:
            self.inbox.append(MissionIn("item", item.seq, item.mission_type, item))

    def mission_ack(self, peer, result, mission_type):
        if peer != VEHICLE:
            self.inbox.append(MissionIn("ack", result, mission_type))

    def mission_request_list(self, peer, mission_type):
        self.store.request_list((1, 191), mission_type)

    def controls(self) -> list[tuple]:
        return [c for c in self.sent if c[0] in ("send_controls", "send_rc_override", "send_velocity_yaw_rate")]


class ModelVehicle(FakeVehicle):
    """The boat as the mission's vessel model (sitl.vessel.VesselSim, its disturbances) under the autopilot's last
    HIL_ACTUATOR_CONTROLS."""

    def __init__(self, mission, **kw) -> None:
        super().__init__(mission, **kw)
        from sitl.environment import Environment
        from sitl.vessel import VesselSim, VesselState

        s0, p = mission.start, mission.plant
        self.sim = VesselSim(p, Environment(mission.disturbance, p), VesselState(s0.x, s0.y, s0.psi, s0.u, 0.0, 0.0),
                             mission.run.max_substep_s)

    def step(self, dt: float) -> None:
        sent = [c for c in self.sent[-20:] if c[0] == "send_controls"]
        p = self.mission.plant
        self.sim.advance(sent[-1][2] * p.tau_u_max if sent else 0.0, sent[-1][3] * p.tau_r_max if sent else 0.0, dt)
        s = self.sim.state
        self.t_usec += round(dt * 1e6)
        self.x, self.y, self.psi, self.u = s.x, s.y, s.psi, s.u
        self.inbox.append(StateIn(self.t_usec, s.x, s.y, s.psi, s.u, s.v, s.r))


class Harness:
    def __init__(self, name: str = "paper", standby: bool = True, profile: str = "sitl", nav_ok: bool = True,
                 lockstep: bool = False, tmp=None, allow_unstable_hull: bool = False, sets=(),
                 model: bool = False) -> None:
        self.mission = load(name, sets)
        self.t = 0.0
        self.v = (ModelVehicle if model else FakeVehicle)(self.mission, rover=profile != "sitl", nav_ok=nav_ok)
        cfg = LoopConfig(rate_hz=50.0, lockstep=lockstep, standby=standby, runs=tmp,
                         duration_s=None if standby else 30.0, connect_timeout_s=5.0,
                         allow_unstable_hull=allow_unstable_hull)
        self.said: list[str] = []
        self.ap = Autopilot(self.mission, self.v, cfg, log=self.said.append, clock=lambda: self.t,
                            profile=PROFILES[profile])
        self.ap.set_mode("standby", "started")

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.t += 0.02
            self.v.step(0.02)
            if int(self.t * 50) % 50 == 0:
                self.v.heartbeat()
            self.ap.pump(0.0)
            self.ap._periodic(self.t)
            self.ap.mode.update(self.t, 0.02)

    def tick_until(self, done, seconds: float) -> None:
        """Ticks until done() holds, for at most seconds [s] of vehicle time."""
        for _ in range(round(seconds * 50)):
            self.tick()
            if done():
                return

    def command(self, command: int, *params: float, sysid: int = 255) -> int | None:
        p = tuple([*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7])
        mark = len(self.v.sent)
        self.ap.operator.command(CommandIn(command, p, sysid, 190, True))
        acks = [c for c in self.v.sent[mark:] if c[0] == "send_command_ack"]
        return acks[-1][2] if acks else None

    def mode(self) -> str:
        return self.ap.mode.name

    def close(self) -> None:
        """A run still open at the end of a test: its files closed."""
        if self.ap.run is not None:
            self.ap.run.close(self.ap.stats(0), self.said.append)


@pytest.fixture
def make(tmp_path):
    made: list[Harness] = []

    def factory(*args, **kw) -> Harness:
        kw.setdefault("tmp", tmp_path)
        h = Harness(*args, **kw)
        made.append(h)
        return h

    yield factory
    for h in made:
        h.close()


def test_standby_commands_nothing_arms_nothing_and_heartbeats_standby(make) -> None:
    h = make()
    h.tick(200)
    assert h.mode() == "standby"
    assert not h.v.controls() and not [c for c in h.v.sent if c[0] == "send_arm"]
    beats = [c for c in h.v.sent if c[0] == "send_heartbeat"]
    assert beats and all(c[1] is False for c in beats)  # MAV_STATE_STANDBY
    assert len(h.v.store.items()) > 2  # the file's path written to the empty vehicle, for ground stations


def test_start_follows_a_pause_zeroes_the_next_command_and_a_resume_rejoins_near_the_pause(make) -> None:
    """[failsafe] pause = "drift": the pause as it was (zero thrust, the heading held)."""
    h = make(sets=["failsafe.pause=drift"])
    h.tick(100)
    assert h.command(MISSION_START) == ACCEPTED
    h.tick(50)
    assert h.mode() == "following" and h.v.controls()
    assert [c for c in h.v.sent if c[0] == "send_heartbeat"][-1][1] is True  # MAV_STATE_ACTIVE
    h.tick(200)
    theta = h.ap.run.controller.theta
    mark = len(h.v.sent)
    assert h.command(DO_PAUSE_CONTINUE, 0) == ACCEPTED
    h.tick(1)  # within one control period
    after = [c for c in h.v.sent[mark:] if c[0] == "send_controls"]
    assert after and all(c[2] == 0.0 for c in after), after  # no forward thrust (the moment holds the heading)
    h.tick(50)
    assert h.mode() == "paused"
    assert h.command(DO_PAUSE_CONTINUE, 1) == ACCEPTED
    h.tick(30)
    assert h.mode() == "following"
    assert abs(h.ap.run.controller.theta - theta) < 15.0  # rejoined near where it paused
    assert any("rejoining the path" in s for s in h.said)


def test_refusals_strangers_unstarted_resumes_a_speed_beyond_the_hull_and_no_ekf_fix(make) -> None:
    h = make()
    h.tick(50)
    assert h.command(MISSION_START, sysid=77) == DENIED and h.mode() == "standby"
    assert h.command(DO_PAUSE_CONTINUE, 1) == DENIED
    assert h.command(DO_PAUSE_CONTINUE, 0) == TEMPORARILY_REJECTED
    assert h.command(DO_CHANGE_SPEED, 1, 9.0) == DENIED  # the paper's speed limit: twice u_d, 4 m/s
    assert h.command(DO_CHANGE_SPEED, 1, math.nan) == DENIED
    assert h.command(DO_CHANGE_SPEED, 1, 1.5) == ACCEPTED and h.ap.operator.next_speed == 1.5
    assert h.command(DO_SET_MISSION_CURRENT, 3) == TEMPORARILY_REJECTED
    assert h.command(31000) == UNSUPPORTED
    r = make(profile="ardupilot-rover", nav_ok=False)
    r.tick(100)
    assert r.command(MISSION_START) == TEMPORARILY_REJECTED
    assert any("no EKF fix yet" in s for s in r.said) and r.mode() == "standby"


def test_on_a_signed_link_any_sender_is_the_operator(make) -> None:
    """Only correctly signed packets get in: the sender's id then says nothing, and nobody is a stranger."""
    h = make()
    h.v.signed = True
    h.tick(50)
    assert h.command(MISSION_START, sysid=77) == ACCEPTED
    h.tick(30)
    assert h.mode() == "following"


def test_a_speed_change_while_following_is_the_laws_u_d_at_once(make) -> None:
    h = make()
    h.tick(20)
    h.command(MISSION_START)
    h.tick(60)
    assert h.command(DO_CHANGE_SPEED, 1, 1.5) == ACCEPTED
    assert h.ap.run.controller.u_d == 1.5
    h.tick(2)
    assert h.ap.run.controller.diag.u_d == 1.5


@pytest.mark.parametrize(("action", "mode"), [("hold", "holding"), ("return", "returning"), ("drift", "paused"),
                                              ("continue", "following"), ("smart_return", "returning")])
def test_a_ground_station_that_goes_quiet_fires_the_missions_action(make, action: str, mode: str) -> None:
    """[failsafe] gcs_lost: hold station (the default: a resume goes back to the path), return home, drift (the
    pause as it was), or go on."""
    h = make(sets=[f"failsafe.gcs_lost={action}"])
    h.ap.supervisor.gcs_heard(GcsHeartbeatIn(255, 190), h.t)
    h.tick(10)
    h.command(MISSION_START)
    h.tick(60)
    assert h.mode() == "following"
    h.tick(int(5.5 * 50))  # no ground-station heartbeat for more than --gcs-timeout (5 s)
    assert h.mode() == mode
    assert any("no ground station heard" in s for s in h.said)
    if action == "hold":
        assert h.command(DO_PAUSE_CONTINUE, 1) == ACCEPTED
        h.tick(30)
        assert h.mode() == "following"


def test_one_shot_starts_when_the_vehicle_is_there_and_exits_with_the_run(make) -> None:
    h = make(standby=False, tmp=None)
    h.tick_until(lambda: h.ap.exit_code is not None, 40)
    assert h.ap.exit_code == EXIT_OK and "duration reached" in h.ap.life.ended_by


def test_rovers_modes_auto_starts_hold_pauses_auto_resumes_another_takes_over(make) -> None:
    h = make("blueboat", profile="ardupilot-rover")
    h.tick(100)
    h.v.mode = AUTO  # the operator's Start Mission: Rover in AUTO
    h.v.heartbeat()
    h.tick(250)  # streams, the state's rate, up to 3 s for a pre-arm report (this boat sends none), arming
    assert h.mode() == "following" and h.v.mode == MANUAL
    assert ("send_set_mode", HOLD) in h.v.sent  # AUTO left for HOLD at once: Rover would steer itself meanwhile
    h.v.mode = HOLD
    h.v.heartbeat()
    h.tick(5)
    assert h.mode() == "paused"
    h.v.mode = AUTO
    h.v.heartbeat()
    h.tick(50)
    assert h.mode() == "following"
    h.v.mode = 5  # LOITER: held with this autopilot's laws, the boat put back in MANUAL
    h.v.heartbeat()
    h.tick(20)
    assert h.mode() == "holding" and h.v.mode == MANUAL
    assert ("send_set_mode", MANUAL) in h.v.sent
    h.v.mode = 1  # ACRO: the operator's
    h.v.heartbeat()
    h.tick(20)
    assert h.mode() == "standby"
    assert any("operator took over: the boat is now in ACRO" in s for s in h.said)
    assert h.ap.life.last_run is not None and h.ap.life.last_run.code == 7


def test_a_pause_holds_station_and_a_resume_rejoins_the_path(make) -> None:
    """The default pause: holding, the law's thrust both ways (the fake boat runs on at 2 m/s: it brakes), then
    a resume back to the path near where it paused."""
    h = make()
    h.tick(100)
    h.command(MISSION_START)
    h.tick(250)
    theta = h.ap.run.controller.theta
    assert h.command(DO_PAUSE_CONTINUE, 0) == ACCEPTED and h.mode() == "holding"
    assert any(s.startswith("asv-autopilot: paused (DO_PAUSE_CONTINUE 0): holding station at") for s in h.said)
    mark = len(h.v.sent)
    h.tick(20)
    surge = [c[2] for c in h.v.sent[mark:] if c[0] == "send_controls"]
    assert surge and min(surge) < 0.0, surge  # astern, against the boat running on past its point
    assert h.command(DO_PAUSE_CONTINUE, 0) == ACCEPTED and h.mode() == "holding"  # a pause again: as it is
    assert h.command(DO_PAUSE_CONTINUE, 1) == ACCEPTED
    h.tick(30)
    assert h.mode() == "following" and abs(h.ap.run.controller.theta - theta) < 25.0


def test_loiter_home_and_return_are_commanded_and_bad_ones_refused(make) -> None:
    """NAV_LOITER_UNLIM here or at a position, DO_SET_HOME, REQUEST_MESSAGE for HOME_POSITION and
    NAV_RETURN_TO_LAUNCH; refused with a reason: a NaN loiter, a home 50 km away, a return with nothing running,
    HOME_POSITION while nothing is known of home."""
    h = make()
    h.tick(50)
    assert h.command(20) == TEMPORARILY_REJECTED  # nothing is running
    assert h.command(512, 242) == 4  # MAV_RESULT_FAILED: nothing known of home
    assert any("nothing is known of home yet" in s for s in h.said)
    assert h.command(17) == TEMPORARILY_REJECTED
    h.command(MISSION_START)
    h.tick(100)
    home = h.ap.home.point
    assert home is not None and math.hypot(home[0] - 0.0, home[1] - 25.0) < 5.0  # where the first run steered
    assert h.command(512, 242) == ACCEPTED
    sent = [c for c in h.v.sent if c[0] == "send_home_position"]
    assert sent and abs(sent[-1][4] - home[0]) < 1e-9 and abs(sent[-1][5] - home[1]) < 1e-9
    assert h.command(17, 0, 0, 0, 0, math.nan, math.nan) == DENIED and h.mode() == "following"
    o = h.mission.origin
    assert h.command(179, 0, 0, 0, 0, o.lat + 0.45, o.lon) == DENIED  # 50 km north
    assert any("home refused: 50" in s and "outside the fence" in s for s in h.said), h.said[-3:]
    assert h.command(179, 0, 0, 0, 0, o.lat + 10.0 / 111_111.0, o.lon) == ACCEPTED  # 10 m north of the origin
    assert abs(h.ap.home.point[0] - 10.0) < 0.1 and abs(h.ap.home.point[1]) < 0.1
    assert h.command(17, 0, 0, 0, 0, o.lat, o.lon + 20.0 / 76_000.0) == ACCEPTED and h.mode() == "holding"
    assert abs(h.ap.mode.point[0]) < 0.5 and 10.0 < h.ap.mode.point[1] < 30.0
    assert h.command(20) == ACCEPTED and h.mode() == "returning"
    assert any("returning home (NAV_RETURN_TO_LAUNCH)" in s for s in h.said)
    run = h.ap.run
    assert run.mission.path.theta_max == pytest.approx(math.hypot(h.v.x - 10.0, h.v.y), abs=1.0)
    assert h.ap.life.last_run.ended_by.startswith("NAV_RETURN_TO_LAUNCH: returning home")


def test_a_return_facing_away_from_home_at_speed_brakes_and_turns_first_then_goes_home(make) -> None:
    """On the paper's hull at 2 m/s, home 60 m astern: the boat is braked and turned before the line's laws
    start (started at once, they spun this hull until u < 0 within 0.3 s: diverged); then home, and held."""
    h = make(model=True)
    h.tick(50)
    h.command(MISSION_START)
    h.tick(30 * 50)  # 30 s on the paper's path, home where it began
    assert h.mode() == "following" and h.v.sim.state.u > 1.5
    assert h.command(20) == ACCEPTED and h.mode() == "returning"
    assert any(s.startswith("asv-autopilot: turning for home first: ") for s in h.said), h.said[-5:]
    h.tick_until(lambda: h.mode() != "returning", 120)
    said = "\n".join(h.said)
    assert "diverged" not in said and "turned for home in " in said, h.said[-8:]
    assert h.mode() == "holding" and "holding station (home reached)" in said, h.said[-8:]
    turned = float(said.split("turned for home in ")[1].split(" s")[0])
    assert turned < 15.0, turned
    hx, hy = h.ap.home.point
    h.tick(20 * 50)
    s = h.v.sim.state
    assert math.hypot(s.x - hx, s.y - hy) < 3.0, (s.x, s.y, hx, hy)


def test_a_smart_return_goes_home_back_along_the_boats_own_trail(make) -> None:
    """[failsafe] gcs_lost = "smart_return" on the paper's hull: after 50 s on the paper's curving path, home back
    along the trail the boat left (autopilot/trail.py), within a metre of it, then held at home."""
    from autopilot.trail import ACCURACY_M
    from mission.shapes import SplinePath

    h = make(sets=["failsafe.gcs_lost=smart_return"], model=True)
    h.ap.supervisor.gcs_heard(GcsHeartbeatIn(255, 190), h.t)
    h.tick(10)
    h.command(MISSION_START)
    for _ in range(50 * 50):  # the station keeps beating for 50 s, then goes quiet
        h.tick()
        if int(h.t * 50) % 50 == 0:
            h.ap.supervisor.gcs_heard(GcsHeartbeatIn(255, 190), h.t)
    h.tick(int(5.5 * 50))
    assert h.mode() == "returning" and isinstance(h.ap.run.mission.path.path, SplinePath), h.said[-5:]
    assert any("back along its trail" in s for s in h.said), h.said[-5:]
    trail = list(h.ap.home.trail.points)  # a point each 2 m, from home; a return adds none
    assert len(trail) > 40 and all(math.dist(a, b) >= ACCURACY_M - 1e-9 for a, b in itertools.pairwise(trail))
    assert trail[0] == h.ap.home.point
    off, joined = [], False
    for _ in range(150 * 50):
        h.tick()
        if h.mode() != "returning":
            break
        s = h.v.sim.state
        near = min(math.dist((s.x, s.y), p) for p in trail)
        joined = joined or near < 1.0  # (it coasts on past the trail's end while it brakes and turns)
        if joined:
            off.append(near)
    assert h.mode() == "holding" and any("holding station (home reached)" in s for s in h.said), h.said[-6:]
    assert len(off) > 40 * 50 and max(off) < ACCURACY_M, max(off)  # along the trail's points all the way home
    assert h.ap.home.trail.points == trail
    assert math.dist((h.v.sim.state.x, h.v.sim.state.y), h.ap.home.point) < 3.0


def test_the_paths_end_holds_station_in_a_service_and_a_start_then_begins_where_the_boat_is(make) -> None:
    """[failsafe] path_end = "hold" (the default): the run stays open, held; the next MISSION_START ends it
    ("end of path ..., then held station; then started again") and starts the next one."""
    h = make()
    h.tick(50)
    h.command(MISSION_START)
    h.tick(100)
    run = h.ap.run  # the paper's path has no end: one is put half a metre ahead of the virtual target
    m = dataclasses.replace(run.mission, path=dataclasses.replace(run.mission.path,
                                                                  theta_max=run.controller.theta + 0.5))
    run.plan = dataclasses.replace(run.plan, mission=m)
    h.tick(50)
    assert h.mode() == "holding"
    assert any("holding station (the path's end)" in s for s in h.said)
    assert h.command(MISSION_START) == ACCEPTED
    assert h.ap.life.last_run.ended_by.startswith("end of path (theta = ")
    assert "then held station; then started again" in h.ap.life.last_run.ended_by
    h.tick(50)
    assert h.mode() == "following"


def test_a_plans_loiter_holds_for_its_time_then_goes_on_and_its_return_goes_home(make) -> None:
    """An uploaded plan's NAV_LOITER_TIME (2 s) holds station at its point, then the run resumes on its own; its
    NAV_RETURN_TO_LAUNCH returns home; the waypoint after it is skipped, and said."""
    from mission.geodesy import ned_to_geodetic

    h = make()
    o = h.mission.origin

    def item(seq: int, command: int, north: float, p1: float = 0.0) -> Item:
        lat, lon = ned_to_geodetic(north, 25.0, o.lat, o.lon)
        return Item(seq, 3, command, 0, 1, p1, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), 0.0)

    h.v.store.plans[0] = (item(0, 16, 0.0), item(1, 16, 10.0), item(2, 16, 40.0), item(3, 19, 70.0, 2.0),
                          item(4, 16, 100.0), item(5, 16, 130.0), item(6, 20, 0.0), item(7, 16, 160.0))
    h.tick(50)
    assert h.command(MISSION_START) == ACCEPTED
    h.tick_until(lambda: h.mode() == "holding", 60)
    assert h.mode() == "holding" and any("item 3: holding for 2 s" in s for s in h.said), h.said[-5:]
    assert abs(h.ap.mode.point[0] - 70.0) < 0.5 and abs(h.ap.mode.point[1] - 25.0) < 0.5
    assert any("item 7: MAV_CMD 16 (NAV_WAYPOINT) skipped: it comes after the return home" in s for s in h.said)
    h.tick(2 * 50 + 60)  # its 2 s, then the resume's handshakes
    assert h.mode() == "following", h.said[-5:]
    h.tick_until(lambda: h.mode() == "returning", 60)
    assert h.mode() == "returning" and any("returning home (item 6: NAV_RETURN_TO_LAUNCH)" in s for s in h.said)


STOPS_MISSION = """[path]
kind = "spline"
waypoints = [[0.0, 25.0], [20.0, 25.0], [60.0, 25.0], [100.0, 25.0]]
[start]
x = 0.0
y = 25.0
[[stop]]
waypoint = 1
hold_s = 2.0
[[stop]]
waypoint = 2
action = "return"
"""


def test_a_mission_files_stops_are_made_one_shot_and_the_duration_counts_the_time_following(make, tmp_path) -> None:
    """A one-shot run of a mission file with [[stop]]s (as asv-mission convert writes a plan's loiters): it holds
    2 s at waypoint 1, resumes on its own, and its 30 s duration does not count the hold."""
    f = tmp_path / "stops.toml"
    f.write_text(STOPS_MISSION.replace('[[stop]]\nwaypoint = 2\naction = "return"\n', ""))
    h = make(str(f), standby=False, tmp=None)
    h.tick_until(lambda: h.mode() == "holding", 60)
    assert any("item 2: holding for 2 s" in s for s in h.said), h.said[-5:]
    assert abs(h.ap.mode.point[0] - 20.0) < 1e-6 and abs(h.ap.mode.point[1] - 25.0) < 1e-6
    h.tick_until(lambda: h.ap.exit_code is not None, 60)
    ended = h.ap.life.ended_by
    assert h.ap.exit_code == EXIT_OK and "duration reached" in ended, ended
    stopped = float(ended.split(" s of it stopped")[0].rsplit(", ", 1)[1])
    assert 2.0 <= stopped < 4.0, ended  # the hold, and the resume's handshakes
    after = float(ended.split(" s after the first command")[0].rsplit("(t = ", 1)[1].split(" s, ")[1])
    assert after == pytest.approx(30.0 + stopped, abs=0.05), ended


def test_a_mission_files_stops_are_made_on_the_path_a_service_writes_to_the_vehicle(make, tmp_path) -> None:
    """In a service the file's path goes to the vehicle as dense waypoints: its stops are made at the items
    there, the hold for its time, then the return home."""
    f = tmp_path / "stops.toml"
    f.write_text(STOPS_MISSION)
    h = make(str(f))
    h.tick(50)
    assert h.command(MISSION_START) == ACCEPTED
    h.tick_until(lambda: h.mode() == "holding", 60)
    held = [s for s in h.said if ": holding for 2 s" in s]
    assert held and h.mode() == "holding", h.said[-5:]
    seq = int(held[0].split("item ")[1].split(":")[0])
    assert h.ap.run.plan.thetas[h.ap.run.plan.seqs.index(seq)] >= h.ap.run.mission.stops[0].theta - 1e-6
    h.tick_until(lambda: h.mode() == "returning", 60)
    assert h.mode() == "returning" and any(": NAV_RETURN_TO_LAUNCH)" in s and "returning home (item " in s
                                           for s in h.said), h.said[-5:]


@pytest.mark.parametrize(("action", "mode"), [("return", "returning"), ("hold", "holding"), ("hand_back", "standby")])
def test_a_fence_breach_in_a_service_fires_the_missions_action(make, action: str, mode: str) -> None:
    """[failsafe] fence: return home (the default), hold station where the breach was, or hand back (exit 6, as
    one-shot always does); a hold outside the fence hands back once the boat is 20 m from its point."""
    h = make(sets=[f"failsafe.fence={action}"])
    h.tick(50)
    h.command(MISSION_START)
    h.tick(100)
    assert h.mode() == "following"
    h.ap.run.safety.max_range_m = 1.0  # the boat is 25 m from the origin: outside
    h.tick(5)
    assert h.mode() == mode, h.said[-5:]
    assert any("fence: " in s and "m from the origin" in s for s in h.said)
    if action == "hand_back":
        assert h.ap.life.last_run.code == 6
    if action == "return":  # its own fence (the boat's distance and the cross-track bound) is not breached
        h.tick(50)
        assert h.mode() == "returning"
    if action == "hold":  # held where the breach was, outside: the fence acts again only 20 m from there
        h.tick(100)
        assert h.mode() == "holding" and any("holding station" in s for s in h.said)
        h.ap.mode.keeper.x_t += 30.0  # the point 30 m off, as a boat 30 m adrift of it
        h.tick(5)
        assert h.mode() == "standby" and h.ap.life.last_run.code == 6, h.said[-3:]


def test_a_thousand_random_commands_leave_the_machine_in_one_of_its_modes(make) -> None:
    h = make()
    rnd = random.Random(3)
    h.tick(20)
    for i in range(1000):
        c = rnd.choice([MISSION_START, DO_PAUSE_CONTINUE, DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT, 400, 176,
                        17, 20, 179, 512, rnd.randrange(65536)])
        params = [rnd.choice([math.nan, math.inf, -math.inf, -1.0, 0.0, 1.0, 2.5, 1e9, rnd.uniform(-100, 100)])
                  for _ in range(7)]
        h.command(c, *params, sysid=rnd.choice([255, 255, 255, 77]))
        if i % 10 == 0:
            h.tick(rnd.randrange(1, 20))
    assert h.mode() in h.ap.modes
    h.tick(50)
    assert h.mode() in h.ap.modes


@pytest.mark.parametrize("profile", ["sitl", "ardupilot-rover"])
def test_the_run_folder_holds_the_record_the_tlog_the_plan_and_the_metrics(make, tmp_path, profile: str) -> None:
    h = make("blueboat" if profile != "sitl" else "paper", profile=profile)
    h.tick(50)
    if profile == "sitl":
        h.command(MISSION_START)
    else:
        h.v.mode = AUTO
        h.v.heartbeat()
    h.tick(400)
    h.command(DO_PAUSE_CONTINUE, 0)
    h.tick(50)
    h.v.armed = False  # a stop: the operator disarms
    h.v.heartbeat()
    h.tick(20)
    assert h.mode() == "standby"
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    names = {p.name for p in folder.iterdir()}
    assert {"autopilot.csv", "autopilot.tlog", "loop.json", "metrics.json"} <= names, names


def test_a_state_read_late_is_as_old_as_it_waited_and_one_older_than_the_stale_timeout_is_not_steered_on(make):
    """Busy computers: a loop the machine stalled reads its states late. Their age counts from their
    arrival (the kernel's stamp), not from the read: a state that waited 0.1 s is carried 0.1 s further forward;
    after a stall longer than the stale timeout there was no fresh state for that long, and the failsafe's zero
    goes out instead of a command on it (read as arrived when read, both were taken as fresh)."""
    h = make()
    h.v.clock_answers = True
    h.tick(100)
    assert h.command(MISSION_START) == ACCEPTED
    h.tick(100)
    run, ctrl = h.ap.run, h.ap.run.controller
    assert h.mode() == "following" and ctrl.diag.age == pytest.approx(0.0, abs=1e-9)
    h.v.wait_next = 0.1
    h.tick()
    assert ctrl.diag.age == pytest.approx(0.1, abs=1e-6)
    assert run.max_state_wait_s == pytest.approx(0.1)
    h.tick(10)  # (the fake's clock did not move on: the next state finds it behind, and its time is retaken)
    assert ctrl.rewinds == 1
    assert ctrl.diag.age == pytest.approx(0.0, abs=1e-9)
    h.v.wait_next = h.ap.cfg.stale_s + 0.1
    mark = len(h.v.controls())
    h.tick()
    assert [c[2:4] for c in h.v.controls()[mark:]] == [(0.0, 0.0)] and h.ap.supervisor.failsafe
    h.tick()
    assert h.v.controls()[-1][2:4] != (0.0, 0.0) and not h.ap.supervisor.failsafe and h.mode() == "following"


def test_a_state_older_than_max_age_when_read_is_held_not_steered_on(make) -> None:
    """A vehicle whose states are 0.35 s old on arrival (a slow link: steered on, carried forward), read 0.2 s late:
    0.55 s old, over MAX_AGE_S. Carried that far it would be a guess: it is held (no command on it), said and
    counted, and steering resumes on the next state."""
    h = make()
    answer = h.v.send_timesync  # kept in sent; the answer below says the states are 0.35 s old on arrival
    h.v.send_timesync = lambda ts1: (answer(ts1), h.v.inbox.append(TimesyncIn(h.v.t_usec * 1000 + 350_000_000, ts1)))
    h.tick(100)
    assert h.command(MISSION_START) == ACCEPTED
    h.tick(100)
    run, ctrl = h.ap.run, h.ap.run.controller
    assert h.mode() == "following" and ctrl.diag.age == pytest.approx(0.35, abs=0.025)  # (0.33: the fake answers a tick early)
    sent = len(h.v.controls())
    h.v.wait_next = 0.2
    h.tick()
    assert len(h.v.controls()) == sent and run.late_states == 1 and not h.ap.supervisor.failsafe
    assert any("state held" in line and "old when read" in line for line in h.said)
    assert MAX_AGE_S < 0.55
    h.tick()
    assert len(h.v.controls()) == sent + 1 and h.mode() == "following"
    assert "states waited up to 200.0 ms in the socket, 1 states over 0.5 s old held" in h.ap.loop_stats_text()


@pytest.mark.parametrize(("name", "sets", "unstable"), [("harbour", [], True), ("blueboat", [], False),
                                                     ("blueboat", ["speed.u_d=2"], True)])
def test_guided_on_a_directionally_unstable_hull_is_warned_and_keeps_a_soft_heading(make, name, sets,
                                                                                     unstable) -> None:
    """The paper's hull (harbour.toml's: d22 d33 + m11 (m11 - m22) u_d^2 = -824) never converged in GUIDED, where
    the boat's own yaw-rate loop steers without the laws' model terms: a start is refused (below), and flown only
    when told (--allow-unstable-hull), warned. The blueboat at 1.5 m/s (+314) converges on autopilot.gain_policy.GUIDED_K1;
    at 2 m/s (-64, departing at 0.10 1/s) that gain swung at the target's bound (measured), the paper's did not:
    warned, not refused. Either way the real-boat heading side gives way, without boundary layers."""
    from autopilot.gain_policy import GUIDED_DELTA, GUIDED_K1
    from autopilot.plans import RunPlan
    from mission.schema import FTGains, Guidance

    assert round(Vessel().straight_line_stability(2.0)) == -824
    h = make(name, profile="ardupilot-rover-guided", allow_unstable_hull=True)
    mission = load(name, sets)
    run = h.ap.life.new_run(RunPlan(mission, "test", (), ()))
    try:
        assert bool([s for s in h.said if "directionally unstable" in s and "fly MANUAL" in s.replace("Fly", "fly")
                     ]) is unstable, h.said
        assert any("flown as told (--allow-unstable-hull)" in s for s in h.said) is (name == "harbour"), h.said
        ft = run.plan.mission.controller.ft
        k1 = FTGains().k1 if unstable else GUIDED_K1
        assert ft.k1 == k1 and ft.phi == 0.0, ft
        assert any(f"k1 {mission.controller.ft.k1:g} -> {k1:g}" in s for s in h.said), h.said
        # with k1 2 the look-ahead shortens, so that the harbour's gust stays inside the 0.1 m band
        delta = Guidance().Delta if unstable else GUIDED_DELTA
        assert run.plan.mission.controller.guidance.Delta == delta
        assert any(f"Delta 10 -> {GUIDED_DELTA:g}" in s for s in h.said) is (not unstable), h.said
    finally:
        run.close(h.ap.stats(0), h.said.append)


def test_the_divergence_rate_is_the_sway_yaw_pairs_unstable_root() -> None:
    """Vessel.divergence_rate is the positive root of m22 m33 s^2 + (m22 d33 + m33 d22) s + (d22 d33 + m11 (m11 -
    m22) u^2): a straight run of the linearized pair, left alone, grows as exp(s t); speed_for_divergence_rate
    inverts it."""
    import numpy as np
    from scipy.linalg import expm

    v = Vessel()
    for u in (0.5, 0.885, 2.0):
        a = np.array([[-v.d22 / v.m22, -v.m11 * u / v.m22], [(v.m11 - v.m22) * u / v.m33, -v.d33 / v.m33]])
        assert max(np.linalg.eigvals(a).real) == pytest.approx(v.divergence_rate(u), rel=1e-9)
        x10, x20 = (expm(a * t) @ np.array([0.0, 1e-3]) for t in (10.0, 20.0))  # a small yaw rate, later
        assert np.log(np.hypot(*x20) / np.hypot(*x10)) / 10.0 == pytest.approx(v.divergence_rate(u), rel=1e-3)
    assert v.divergence_rate(2.0) == pytest.approx(2.636, abs=1e-3)
    assert v.divergence_rate(v.speed_for_divergence_rate(1.0)) == pytest.approx(1.0, rel=1e-9)
    blueboat = load("blueboat").vessel
    assert blueboat.divergence_rate(1.5) == 0.0 and blueboat.divergence_rate(2.0) == pytest.approx(0.101, abs=1e-3)
    assert load("motorboat").vessel.speed_for_divergence_rate(1.0) == math.inf  # m11 >= m22: stable at any speed


def test_guided_refuses_a_start_and_a_speed_the_hulls_yaw_rate_loop_cannot_hold(make) -> None:
    """The paper's hull at its 2 m/s departs from straight at 2.64 1/s; through ArduPilot's own yaw-rate loop it
    diverged in 5 of 5 runs. A GUIDED start there is refused before arming, with the reason, and the service
    stands by; a DO_CHANGE_SPEED above GUIDED's speed for the hull is refused, and one below it is the next run's
    u_d, which then starts."""
    h = make("harbour", profile="ardupilot-rover-guided")
    h.tick(100)
    assert h.command(MISSION_START) == ACCEPTED
    h.tick(300)
    assert h.mode() == "standby" and h.ap.run is None
    assert any("not starting: ardupilot-rover-guided: this hull is directionally unstable at u_d 2 m/s" in s
               and "2.64 1/s" in s and "Fly MANUAL" in s and "--allow-unstable-hull" in s for s in h.said), h.said
    assert not h.v.controls() and not [c for c in h.v.sent if c[0] == "send_arm" and c[1]]
    assert h.command(DO_CHANGE_SPEED, 1, 0.3) == DENIED  # 0.20 1/s
    assert any("speed 0.3 m/s refused: u_d must be below 0.258 m/s, GUIDED's on this hull" in s
               for s in h.said), h.said
    assert h.command(DO_CHANGE_SPEED, 1, 0.25) == ACCEPTED  # 0.14 1/s
    h.tick(50)
    assert h.command(MISSION_START) == ACCEPTED
    h.tick(400)
    assert h.mode() == "following", h.said
    assert h.ap.run.controller.u_d == 0.25 and h.ap.run.plan.mission.u_d == 0.25
    assert any("u_d 0.25 m/s, the operator's DO_CHANGE_SPEED (the plan's: 2 m/s)" in s for s in h.said), h.said
    # the duration grows with the slower speed: the path is still finished
    assert h.ap.run.plan.mission.run.duration_s == pytest.approx(load("harbour").run.duration_s * 2.0 / 0.25)


def test_a_speed_changed_in_standby_is_the_next_runs(make) -> None:
    """DO_CHANGE_SPEED: u_d now, for this run and the next ones (autopilot/operator.py); in standby, the next."""
    h = make()
    h.tick(50)
    assert h.command(DO_CHANGE_SPEED, 1, 1.5) == ACCEPTED
    assert h.command(MISSION_START) == ACCEPTED
    h.tick(60)
    assert h.mode() == "following" and h.ap.run.controller.u_d == 1.5


def test_a_real_time_run_has_its_filters_gains_before_it_steers(make, monkeypatch) -> None:
    """Measured (CI, then beside two busy loops): a new interval's gains are three Riccati solves, and the tick
    that first met the nominal one took 90 ms while the SITL held the run's first yaw moment (-138 N m, the
    boat 20 m off the path); the paper's hull spun and u fell to -1.86 m/s. A run's controller now has the gains
    of 1-4 periods when it is made (so do a resume's and the safe gains' laws), and its first ticks solve none."""
    import autopilot.estimator as estimator
    from autopilot.plans import RunPlan

    h = make("harbour")  # an [estimator] for rtk (the real-boat default)
    run = h.ap.life.new_run(RunPlan(load("harbour"), "test", (), ()))
    try:
        ctrl = run.controller
        assert ctrl.estimator.active
        period = ctrl.h_nominal
        assert sorted(ctrl.estimator._cache) == [round(k * period, 6) for k in (1, 2, 3, 4)]
        solves: list[float] = []

        def no_solve(hh: float, *_args: object) -> None:
            solves.append(hh)
            raise AssertionError(f"a Riccati solve in a tick, for an interval of {hh} s")

        monkeypatch.setattr(estimator, "channel_gains", no_solve)
        s = load("harbour").start
        t = 1.0
        for gap in (1, 2, 1, 3, 1, 4, 1):  # states every period, or after missed ones
            t += gap * period
            ctrl.step(t, s.x + 2.0 * (t - 1.0), s.y, s.psi, 2.0, 0.0, 0.0)
        assert not solves
        monkeypatch.undo()
        h.ap.gate.latest = StateIn(round(t * 1e6), s.x + 2.0 * (t - 1.0), s.y, s.psi, 2.0, 0.0, 0.0)
        h.ap.life.rejoin(ctrl.theta)  # a resume's (and the safe gains') fresh laws
        assert run.controller is not ctrl
        assert sorted(run.controller.estimator._cache) == [round(k * period, 6) for k in (1, 2, 3, 4)]
    finally:
        run.close(h.ap.stats(0), h.said.append)


def test_the_live_line_says_what_a_start_waits_for(make) -> None:
    """A real-time ArduPilot run waits some 40 s for the pre-arm checks and the EKF's fix: said only in the log
    before; the live status line (asv-run's) now shows the phase as that wait."""
    from mission.runs.status import status_text

    r = make(profile="ardupilot-rover", nav_ok=False, standby=False)
    r.tick(300)
    assert r.mode() == "preparing"
    st = r.ap.reports.status(r.t)
    assert st["phase"] == f"waiting for {r.ap.gate.not_ready()}" and "EKF" in str(st["phase"]), st
    assert f"| waiting for {r.ap.gate.not_ready()}" in status_text(st)


@pytest.mark.parametrize("speed", [1.4e-45, 1e-30, 0.001, 0.049, 3.4e38, math.inf, -0.5])
def test_a_speed_no_boat_can_be_given_is_refused_from_anyone(make, speed: float) -> None:
    """DO_CHANGE_SPEED 1.4e-45 m/s was ACCEPTED (a run then steered 90 s at u ~ 0, y_e drifting to -9.7 m, and
    said 1,219 speed-limit lines); so were 1e-30 and 0.001. u_d must be at least 0.05 m/s and below 90 % of the
    hull's top speed, for every sender (the operator too) and in plans (below)."""
    h = make()
    h.tick(20)
    assert h.command(DO_CHANGE_SPEED, 1, speed) == DENIED
    assert any("u_d must be at least 0.05 m/s" in s or "u_d must be below" in s for s in h.said), h.said[-3:]
    assert h.command(DO_CHANGE_SPEED, 1, 0.05) == ACCEPTED  # the slowest a boat is given


@pytest.mark.parametrize("speed", [3.4e38, 1e-45, 0.01])
def test_a_plan_with_a_speed_no_boat_can_be_given_is_refused_by_the_vehicle_and_the_service(speed: float) -> None:
    """A plan whose DO_CHANGE_SPEED is 3.4e38 m/s (or 1e-45) was accepted by the vehicle and the service, and the
    run ended within a second. The SITL vehicle refuses the upload and the service the run, naming the speed."""
    from autopilot.plans import plan_from_vehicle
    from mission.mavlink.protocol import INVALID_PARAM2
    from mission.plan import ItemError, items_from_wpl
    from sitl.plans import check_plan

    m = load("harbour")
    path = __import__("pathlib").Path(__file__).parent / "missions" / "harbour6.waypoints"
    items = items_from_wpl(path.read_text(), path.name)
    items = [it._replace(param2=speed) if it.command == 178 else it for it in items]
    assert any(it.command == 178 for it in items)
    refusal = check_plan(m, tuple(items))
    assert refusal is not None and refusal.result == INVALID_PARAM2 and "u_d must be" in refusal.why, refusal
    o = m.origin
    with pytest.raises(ItemError, match=r"DO_CHANGE_SPEED .* m/s: u_d must be at least 0\.05 m/s") as raised:
        plan_from_vehicle(m, items, [], (o.lat, o.lon, o.alt))
    assert raised.value.result == INVALID_PARAM2


def test_a_start_at_an_item_far_from_the_boat_is_refused_before_arming(make) -> None:
    """MISSION_START param1 57 with the boat at the start armed it and handed it back at once ("path error ...
    past 200 m"): now the start stops before arming, naming the item and the distance, and the service stands
    by; a start at a near item goes on."""
    h = make()
    h.tick(300)  # the service writes the file's path to the vehicle, for ground stations to draw
    last = max(it.seq for it in h.v.store.items())
    assert h.command(MISSION_START, float(last)) == ACCEPTED
    h.tick(400)  # the plan read back, then the check before arming
    assert h.mode() == "standby", h.said[-5:]
    said = next(s for s in h.said if "not starting: item" in s)
    assert f"item {last} is" in said and "m from the boat, past the 50 m a run may be off its path" in said, said
    assert not [c for c in h.v.sent if c[0] == "send_arm" and c[1]]
    assert h.command(MISSION_START, 2.0) == ACCEPTED  # the path's first waypoint, 22 m off: near enough
    h.tick(400)
    assert h.mode() == "following", h.said[-5:]
