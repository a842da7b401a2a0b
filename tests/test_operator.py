"""The operator's service (``asv-run MISSION --standby``: asv-autopilot --standby beside the SITL vehicle) driven
from ground stations nobody here wrote, MAVProxy and MAVSDK, and from a scripted station for what they cannot
send: plans uploaded, listed, started, paused, resumed, sped up and stopped, and bad input refused with the
service still up. Real processes on 127.0.0.1, stopped by their pids."""

from __future__ import annotations

import json
import math
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import ROOT, GroundStation, Service, read_or_empty

from mission.geodesy import geodetic_to_ned, ned_to_geodetic
from mission.load import load
from mission.mavlink.protocol import (
    ACCEPTED,
    INVALID,
    INVALID_PARAM2,
    INVALID_PARAM5_X,
    NO_SPACE,
    Item,
)
from mission.plan import items_from_wpl, read_plan
from tools.run import free_udp_port

INTERRUPTED = 130  # the service stopped by Ctrl-C (Service.stop): asv-run's exit for an interrupted run

pytestmark = pytest.mark.slow
HARBOUR6 = ROOT / "tests" / "missions" / "harbour6.waypoints"
MISSION_START, DO_PAUSE_CONTINUE, DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT = 300, 193, 178, 224
STANDBY, ACTIVE = 3, 4  # MAV_STATE
MAV_RESULT_ACCEPTED, MAV_RESULT_TEMPORARILY_REJECTED, MAV_RESULT_DENIED = 0, 1, 2


def wpl_items(path: Path) -> list[Item]:
    return items_from_wpl(path.read_text(), path.name)


def wait_until(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"not within {timeout} s: {what}")


class MavProxy:
    """MAVProxy as a user runs it, its commands typed on its console (stdin), its console's lines kept."""

    def __init__(self, tmp: Path, master_port: int, out_port: int) -> None:
        import os

        self.lines: list[str] = []
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{master_port}",
             f"--out=udpout:127.0.0.1:{out_port}", "--default-modules=wp,cmdlong,mode", f"--state-basedir={tmp}",
             "--nowait"], cwd=tmp, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            bufsize=1, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def type(self, command: str) -> int:
        """Type a command; the index of the console's next line (for wait)."""
        mark = len(self.lines)
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return mark

    def wait(self, text: str, timeout: float, since: int = 0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.lines[since:]:
                if text in line:
                    return line
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy did not say {text!r} in {timeout} s:\n" + "\n".join(self.lines[-40:]))

    def close(self) -> None:
        self.proc.kill()  # this pid only: it ignores a terminate while its console waits
        self.proc.wait(10)
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None:
                pipe.close()


def test_mavproxy_loads_lists_starts_pauses_speeds_and_resumes_a_plan_the_boat_then_follows(tmp_path: Path) -> None:
    gcs_port, fwd_port = free_udp_port(), free_udp_port()
    svc = Service(tmp_path, "harbour", speedup=4.0, gcs_port=gcs_port, station_port=fwd_port)
    mp = MavProxy(tmp_path, gcs_port, fwd_port)
    st = svc.gcs
    try:
        wait_until(lambda: st.service_state() == STANDBY, 30.0, "the service heartbeats MAV_STATE_STANDBY")
        svc.wait_log("for ground stations to draw", 30.0)  # the file's path, written to the empty vehicle
        mark = mp.type(f"wp load {HARBOUR6}")
        mp.wait("Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 20.0, mark)
        mark = mp.type("wp list")
        mp.wait("Saved 8 waypoints", 20.0, mark)
        listed = [line for line in mp.lines[mark:] if line.startswith("16 3 ")]
        uploaded = [it for it in wpl_items(HARBOUR6) if it.command == 16 and it.seq > 0]
        assert [tuple(round(float(v), 6) for v in line.split()[2:4]) for line in listed] == \
            [(round(it.x * 1e-7, 6), round(it.y * 1e-7, 6)) for it in uploaded]
        mark = mp.type("long MISSION_START 0 0")
        mp.wait("Got COMMAND_ACK: MISSION_START: ACCEPTED", 20.0, mark)
        mp.wait("AP: run 1: the vehicle's mission (6 waypoints)", 20.0, mark)  # its words, as the vehicle's
        wait_until(lambda: st.service_state() == ACTIVE, 10.0, "the service heartbeats MAV_STATE_ACTIVE")
        time.sleep(12.0)  # 48 s of vehicle time: on the path
        mark = mp.type("long DO_PAUSE_CONTINUE 0")
        mp.wait("Got COMMAND_ACK: DO_PAUSE_CONTINUE: ACCEPTED", 10.0, mark)
        mp.wait("AP: paused", 10.0, mark)
        time.sleep(2.0)
        mark = mp.type("long DO_CHANGE_SPEED 1 1.5 -1")
        mp.wait("Got COMMAND_ACK: DO_CHANGE_SPEED: ACCEPTED", 10.0, mark)
        mark = mp.type("long DO_PAUSE_CONTINUE 1")
        mp.wait("Got COMMAND_ACK: DO_PAUSE_CONTINUE: ACCEPTED", 10.0, mark)
        mp.wait("AP: resumed", 10.0, mark)
        mp.wait("AP: finished: end of path", 120.0, mark)
        mp.wait("AP: holding station (the path's end)", 10.0, mark)  # [failsafe] path_end = "hold", the default
        time.sleep(1.0)
        assert st.service_state() == ACTIVE
        assert any("waypoint" in line for line in mp.lines)  # MAVProxy follows MISSION_CURRENT
    finally:
        mp.close()
        code = svc.stop()
    assert code == INTERRUPTED, read_or_empty(svc.out / "autopilot.log")[-3000:]
    (run,) = svc.runs()
    summary = read_or_empty(Path(svc.log.name))  # each run's line, its figures as the terminal shows them
    assert re.search(rf"{run.name}: .*; rms_ye [0-9.e-]+ m, t_conv_ye (never|[0-9.]{{1,6}} s), [0-9,]+ ticks",
                     summary), summary
    assert (run / "plan.waypoints").exists() and (run / "autopilot.tlog").stat().st_size > 0
    plan = read_plan(run / "plan.waypoints")
    want = read_plan(HARBOUR6)
    assert len(plan.waypoints) == len(want.waypoints) == 6 and plan.speed == 2.0
    assert all(abs(a - b) < 1e-7 for p, q in zip(plan.waypoints, want.waypoints, strict=True) for a, b in zip(p, q, strict=True))
    m = json.loads((run / "metrics.json").read_text())
    assert m["ended_by"].startswith("end of path"), m
    # the boat converges on the uploaded path and stays on it, through the pause and the slower resume
    rows = (run / "autopilot.csv").read_text().splitlines()
    head = rows[0].split(",")
    y_e = [abs(float(r.split(",")[head.index("y_e")])) for r in rows[1:]]
    assert max(y_e[-len(y_e) // 4:]) < 0.1, max(y_e[-len(y_e) // 4:])
    tau_u = [float(r.split(",")[head.index("tau_u")]) for r in rows[1:]]
    assert max(tau_u) > 0.0


def test_mavsdk_mission_raw_uploads_and_downloads_a_plan_item_for_item(tmp_path: Path) -> None:
    svc = Service(tmp_path, "harbour", speedup=2.0, station=False)
    items = wpl_items(HARBOUR6)
    (tmp_path / "items.json").write_text(json.dumps([it._asdict() for it in items]))
    try:
        # the service writes the file's path to the empty vehicle first; an upload meanwhile is refused
        # (MAV_MISSION_DENIED, as ArduPilot refuses a second uploader), which MAVSDK does not retry
        svc.wait_log("for ground stations to draw", 30.0)
        probe = subprocess.run([sys.executable, str(ROOT / "tests" / "mavsdk_mission.py"), str(svc.gcs_port),
                                str(tmp_path / "items.json")], capture_output=True, text=True, timeout=120)
    finally:
        svc.stop()
    assert probe.returncode == 0, probe.stderr[-2000:]
    got = json.loads(probe.stdout.strip().splitlines()[-1])
    assert len(got) == len(items)
    m = load("harbour")
    lat, lon = ned_to_geodetic(m.start.x, m.start.y, m.origin.lat, m.origin.lon)
    assert (got[0]["x"], got[0]["y"]) == (round(lat * 1e7), round(lon * 1e7))  # item 0: the boat's home
    for sent, back in zip(items[1:], got[1:], strict=True):
        assert Item(**back).same(sent), (sent, back)


def test_mavsdk_starts_holds_and_returns_an_ardupilot_boat_home(tmp_path: Path) -> None:
    """MAVSDK's start_mission, hold and return_to_launch against the service on an ArduPilot Rover (this SITL's
    personality): AUTO starts the run, HOLD pauses it drifting (Rover's HOLD stops the motors), RTL returns home
    with this autopilot's laws, the boat put back in MANUAL, and holds station there. (Against MAV_AUTOPILOT_GENERIC
    MAVSDK maps no flight mode: it refuses hold and return_to_launch itself.)"""
    svc = Service(tmp_path, "harbour", "--vehicle", "ardupilot-rover", speedup=4.0, station=False)
    try:
        svc.wait_log("for ground stations to draw", 30.0)
        probe = subprocess.run([sys.executable, str(ROOT / "tests" / "mavsdk_action.py"), str(svc.gcs_port),
                                "wait2", "start", "wait10", "hold", "wait3", "rtl"],
                               capture_output=True, text=True, timeout=120)
        assert probe.returncode == 0, probe.stderr[-2000:]
        results = [json.loads(line) for line in probe.stdout.splitlines() if line.startswith("{")]
        assert results == [{"step": s, "result": "SUCCESS"} for s in ("start", "hold", "rtl")], (
            results, svc.autopilot_log()[-3000:])
        svc.wait_log("holding station (home reached)", 60.0)
    finally:
        code = svc.stop()
    log = svc.autopilot_log()
    assert code == INTERRUPTED, log[-3000:]
    for said in ("the boat was put in AUTO: starting", "paused (the boat put in HOLD): zero thrust, drifting",
                 "vehicle says: mode RTL (command from sysid 250)", "returning home (the boat put in RTL)"):
        assert said in log, (said, log[-3000:])
    home = log.split("home set where the boat is: ")[1].split("\n")[0]
    held = log.split("holding station (home reached): at ")[1].split("\n")[0]
    assert held.startswith(home.split(" (")[0]), (home, held)  # held at home
    assert float(held.split(", ")[2].split(" m from the boat")[0]) < 3.0, held
    assert len(svc.runs()) == 2  # the plan's, and the return home's


def test_bad_uploads_are_refused_with_the_old_plan_kept_and_the_service_up(tmp_path: Path) -> None:
    svc = Service(tmp_path, "harbour", speedup=2.0)
    st = svc.gcs
    good = wpl_items(HARBOUR6)
    try:
        wait_until(lambda: st.service_state() == STANDBY, 30.0, "the service in standby")
        assert st.upload(good).result == ACCEPTED
        m = load("harbour")
        far_lat, far_lon = ned_to_geodetic(50_000.0, 0.0, m.origin.lat, m.origin.lon)
        far = [*good[:4], good[4]._replace(x=round(far_lat * 1e7), y=round(far_lon * 1e7)), *good[5:]]
        nan_speed = [good[0], good[1]._replace(param2=math.nan), *good[2:]]
        for items, result, said in ((far, INVALID_PARAM5_X, "50.0 km from the mission's origin"),
                                    (nan_speed, INVALID_PARAM2, "DO_CHANGE_SPEED with speed nan"),
                                    (good[:2], INVALID, "0 waypoint item(s)")):
            since = time.monotonic()
            assert st.upload(items).result == result
            st.wait_text(said, 10.0, since)
        # a count of 0 and of 65535
        for count, result in ((0, INVALID), (65535, NO_SPACE)):
            n = len(st.mission_acks)
            st.mission_count((1, 1), count, 0)
            wait_until(lambda n=n: len(st.mission_acks) > n, 10.0, f"an ACK to a count of {count}")
            assert st.mission_acks[-1] == result
        # an upload cut off halfway: the vehicle asks again, gives up, and keeps the old plan
        st.transfer = None
        st.mission_count((1, 1), 20, 0)
        st.wait_text("cut off after 0 of 20 items; the old mission is kept", 15.0)
        dl = st.download()
        assert dl.error is None and all(a.same(b) for a, b in zip(dl.items[1:], good[1:], strict=True))
        # DO_JUMP: taken, and named as not followed when a run starts; NAV_LOITER_TIME, on the waypoint after it:
        # a stop there (one point of the path)
        extra = [*good[:3], Item(3, 2, 177, 0, 1, 2.0, 1.0, 0, 0, 0, 0, 0.0),
                 Item(4, 3, 19, 0, 1, 10.0, 0, 0, 0, good[3].x, good[3].y, 0.0),
                 *[it._replace(seq=it.seq + 2) for it in good[3:]]]
        assert st.upload(extra).result == ACCEPTED
        since = time.monotonic()
        st.command(MISSION_START)
        assert st.wait_ack(MISSION_START, 10.0, since) == MAV_RESULT_ACCEPTED
        st.wait_text("item 3: MAV_CMD 177 (DO_JUMP) skipped", 20.0, since)
        st.wait_text("started", 20.0, since)
        assert "NAV_LOITER_TIME) skipped" not in svc.autopilot_log()
        assert svc.proc.poll() is None
    finally:
        code = svc.stop()
    assert code == INTERRUPTED


def test_strangers_unstarted_resumes_and_a_fuzzing_ground_station_are_refused_and_the_service_runs_on(
        tmp_path: Path) -> None:
    svc = Service(tmp_path, "paper", speedup=2.0)
    st = svc.gcs
    try:
        wait_until(lambda: st.service_state() == STANDBY, 30.0, "the service in standby")
        since = time.monotonic()
        st.command(DO_PAUSE_CONTINUE, 1)  # a resume, never started
        assert st.wait_ack(DO_PAUSE_CONTINUE, 10.0, since) == MAV_RESULT_DENIED
        st.wait_text("resume refused: nothing is paused", 10.0, since)
        since = time.monotonic()
        st.command(DO_CHANGE_SPEED, 1, 50.0, -1)  # beyond the hull's
        assert st.wait_ack(DO_CHANGE_SPEED, 10.0, since) == MAV_RESULT_DENIED
        st.wait_text("speed 50 m/s refused: u_d must be below 4 m/s", 10.0, since)
        # a stranger's start, through the vehicle: it reaches the autopilot, which refuses it
        since = time.monotonic()
        with st.lock:
            st.ep.mav.srcSystem = 77
            st.ep.send(st.ep.mav.command_long_encode(1, 1, MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0))
            st.ep.mav.srcSystem = 255
        assert st.wait_ack(MISSION_START, 10.0, since) == MAV_RESULT_DENIED
        st.wait_text("refused: commands are taken from the ground station (sysid 255) only", 10.0, since)
        assert st.service_state() == STANDBY
        # a fuzzing ground station: 1,000 random commands and mission messages, from the trusted id
        rnd = random.Random(7)
        mav = st.ep.mav
        for _ in range(1000):
            kind = rnd.randrange(6)
            n = rnd.choice([0, 1, 2, 65535, rnd.randrange(-5, 70000), -1])
            x = rnd.choice([math.nan, math.inf, -1.0, 0.0, 1.0, 1e9, rnd.uniform(-1e3, 1e3)])
            if kind == 0:
                st.command(rnd.choice([MISSION_START, DO_PAUSE_CONTINUE, DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT,
                                       rnd.randrange(65536)]), x, x, x, x, x, x, x,
                           target=(1, rnd.choice([0, 1, 191, 250])))
            elif kind == 1:
                st.send(mav.mission_count_encode(1, 1, max(0, min(65535, n)), rnd.choice([0, 1, 2, 7])))
            elif kind == 2:
                st.send(mav.mission_item_int_encode(1, 1, max(0, min(65535, n)), rnd.randrange(20),
                                                    rnd.randrange(65536), 0, 1, x, x, x, x,
                                                    rnd.randrange(-2**31, 2**31), rnd.randrange(-2**31, 2**31), x,
                                                    rnd.choice([0, 1])))
            elif kind == 3:
                st.send(mav.mission_request_int_encode(1, 1, max(0, min(65535, n)), rnd.choice([0, 1, 2])))
            elif kind == 4:
                st.send(mav.mission_ack_encode(1, 1, rnd.randrange(16), rnd.choice([0, 1])))
            else:
                st.send(mav.mission_set_current_encode(1, 1, max(0, min(65535, n))))
            if _ % 50 == 0:
                time.sleep(0.02)
        time.sleep(3.0)
        assert svc.proc.poll() is None
        assert "Traceback" not in svc.autopilot_log() and "Traceback" not in read_or_empty(svc.out / "sitl.log")
        # the service still does its work: a clean start now follows
        st.transfer = None
        time.sleep(2.0)
        since = time.monotonic()
        st.command(DO_PAUSE_CONTINUE, 0)  # whatever the fuzz left running, pause it
        st.command(MISSION_START)
        wait_until(lambda: st.service_state() == ACTIVE, 30.0, "a run after the fuzz")
    finally:
        code = svc.stop()
    assert code == INTERRUPTED, svc.autopilot_log()[-2000:]


def test_a_vehicle_that_restarts_is_found_again_and_a_start_then_follows(tmp_path: Path) -> None:
    """The vehicle's process killed and started again on the same port (a boat's flight controller rebooting):
    the service says the vehicle is back, believes its new clock, and follows on the next start."""
    from conftest import Spawner

    port, gcs = free_udp_port(), free_udp_port()
    spawn = Spawner(tmp_path)
    st = GroundStation(gcs)
    try:
        ap = spawn("autopilot.cli", "paper", "--standby", "--realtime", "--speedup", "2", "--link",
                   f"udpin:127.0.0.1:{port}", "--runs", str(tmp_path / "runs"), "--rerun", "off", name="autopilot")
        time.sleep(1.0)
        sitl_args = ("sitl.cli", "paper", "--realtime", "--speedup", "2", "--link", f"udpout:127.0.0.1:{port}",
                     "--gcs", f"udpout:127.0.0.1:{gcs}", "--rerun", "off")
        first = spawn(*sitl_args, name="sitl1")
        wait_until(lambda: "vehicle 1:1 found" in read_or_empty(ap.log_path), 30.0, "the vehicle found")
        first.kill()
        first.wait()
        time.sleep(4.0)  # past the lost timeout (3 s)
        spawn(*sitl_args, name="sitl2")
        wait_until(lambda: "vehicle 1:1 back" in read_or_empty(ap.log_path), 30.0, "the vehicle back")
        time.sleep(3.0)
        since = time.monotonic()
        st.command(MISSION_START)
        assert st.wait_ack(MISSION_START, 15.0, since) == MAV_RESULT_ACCEPTED
        wait_until(lambda: "following" in read_or_empty(ap.log_path).split("vehicle 1:1 back")[-1], 30.0,
                   "following after the restart")
        assert ap.poll() is None
        ap.send_signal(signal.SIGTERM)  # systemd's stop: the boat handed back, exit 0
        assert ap.wait(20) == 0
        log = read_or_empty(ap.log_path)
        assert "interrupted: handing back" in log and log.rstrip().endswith("malformed datagrams dropped")
        assert "disarmed" in log.split("interrupted: handing back")[-1]
    finally:
        st.close()
        spawn.stop()


@pytest.mark.parametrize("profile", ["ardupilot-rover", "ardupilot-rover-guided"])
def test_with_rovers_interface_auto_starts_hold_pauses_auto_resumes_and_another_mode_takes_over(
        tmp_path: Path, profile: str) -> None:
    """The personality (ArduPilot Rover's face): QGroundControl's Start Mission is MISSION_START, which Rover
    answers with AUTO; its Pause is HOLD. The service follows the mode; another mode takes over, and the
    service stands by again (it does not exit)."""
    svc = Service(tmp_path, "blueboat", "--vehicle", profile, speedup=2.0)
    st = svc.gcs
    try:
        wait_until(lambda: st.service_state() == STANDBY, 40.0, "the service in standby")
        svc.wait_log("for ground stations to draw", 30.0)
        since = time.monotonic()
        st.command(MISSION_START)
        assert st.wait_ack(MISSION_START, 10.0, since) == MAV_RESULT_ACCEPTED
        st.wait_text("started", 30.0, since)
        drive = 0 if profile == "ardupilot-rover" else 15
        wait_until(lambda: st.vehicle_mode() == drive, 10.0, "the boat in the profile's mode")
        time.sleep(6.0)
        since = time.monotonic()
        st.command(176, 1, 4)  # HOLD, as QGroundControl's Pause
        st.wait_text("paused", 10.0, since)
        time.sleep(2.0)
        since = time.monotonic()
        st.command(176, 1, 10)  # AUTO, as Start Mission
        st.wait_text("resumed", 15.0, since)
        wait_until(lambda: st.vehicle_mode() == drive, 10.0, "the boat back in the profile's mode")
        time.sleep(3.0)
        since = time.monotonic()
        st.command(176, 1, 0 if drive == 15 else 15)  # another mode: the operator takes over
        st.wait_text("operator took over", 10.0, since)
        wait_until(lambda: st.service_state() == STANDBY, 10.0, "standing by after the takeover")
        assert svc.proc.poll() is None
    finally:
        code = svc.stop()
    assert code == INTERRUPTED
    (run,) = svc.runs()
    m = json.loads((run / "metrics.json").read_text())
    assert "operator took over" in m["ended_by"] and m["exit_code"] == 7


def test_a_start_without_an_ekf_fix_is_refused_and_the_service_stands_by(spawn, tmp_path: Path) -> None:
    """The personality reports no GPS in its EKF for its first 60 s, as ArduPilot's does after boot: a start
    then is refused (MAV_RESULT_TEMPORARILY_REJECTED) with the reason, and nothing is armed."""
    port, gcs = free_udp_port(), free_udp_port()
    st = GroundStation(gcs)
    try:
        ap = spawn("autopilot.cli", "blueboat", "--standby", "--vehicle", "ardupilot-rover", "--speedup", "1",
                   "--link", f"udpin:127.0.0.1:{port}", "--runs", str(tmp_path / "runs"), "--rerun", "off",
                   name="autopilot")
        time.sleep(1.0)
        spawn("sitl.cli", "blueboat", "--personality", "ardupilot-rover", "--speedup", "1", "--ekf-fix-after", "60",
              "--link", f"udpout:127.0.0.1:{port}", "--gcs", f"udpout:127.0.0.1:{gcs}", "--rerun", "off",
              name="sitl")
        wait_until(lambda: st.service_state() == STANDBY, 40.0, "the service in standby")
        time.sleep(3.0)  # the EKF's report (1 Hz) is in
        since = time.monotonic()
        st.command(MISSION_START, target=(1, 191))  # to the autopilot itself: its refusal is its own
        assert st.wait_ack(MISSION_START, 10.0, since) == MAV_RESULT_TEMPORARILY_REJECTED
        st.wait_text("start refused: no EKF fix yet", 10.0, since)
        time.sleep(1.0)
        assert st.service_state() == STANDBY and ap.poll() is None
        assert "armed" not in read_or_empty(ap.log_path).split("start refused")[-1]
    finally:
        st.close()


def test_guided_on_the_papers_hull_is_not_started_and_the_service_stands_by(tmp_path: Path) -> None:
    """The paper's hull (harbour.toml) leaves a straight run at 2.64 1/s at 2 m/s, and through ArduPilot's own
    yaw-rate loop it diverged or swung at every speed tried: with Rover's interface, a Start Mission (AUTO) in the
    GUIDED profile is not started, the reason goes out as a STATUSTEXT, nothing is armed, and the service stands
    by; a DO_CHANGE_SPEED to 1 m/s is refused."""
    svc = Service(tmp_path, "harbour", "--vehicle", "ardupilot-rover-guided", speedup=2.0)
    st = svc.gcs
    try:
        wait_until(lambda: st.service_state() == STANDBY, 40.0, "the service in standby")
        svc.wait_log("for ground stations to draw", 30.0)
        assert "a start at the mission's u_d will be refused" in svc.autopilot_log()
        since = time.monotonic()
        st.command(MISSION_START)  # Rover answers with AUTO; the service reads the plan, then refuses
        st.wait_text("not starting: ardupilot-rover-guided: this hull is directionally unstable", 30.0, since)
        wait_until(lambda: st.service_state() == STANDBY, 10.0, "standing by after the refusal")
        since = time.monotonic()
        st.command(DO_CHANGE_SPEED, 1, 1.0, target=(1, 191))
        assert st.wait_ack(DO_CHANGE_SPEED, 10.0, since) == MAV_RESULT_DENIED
        st.wait_text("speed 1 m/s refused", 10.0, since)
        assert svc.proc.poll() is None
        log = svc.autopilot_log()
        assert "asv-autopilot: armed" not in log and "send_arm" not in log, log[-2000:]
    finally:
        code = svc.stop()
    assert code == INTERRUPTED
    assert svc.runs() == []  # no run was made


def test_geodesy_of_the_test_plan() -> None:
    """tests/missions/harbour6.waypoints is the first six waypoints of mission/examples/harbour.plan."""
    six = read_plan(HARBOUR6)
    m = load("harbour")
    harbour = read_plan(ROOT / "mission" / "examples" / "harbour.plan")
    assert all(abs(a - b) < 1e-7 for p, q in zip(six.waypoints, harbour.waypoints[:6], strict=True)
               for a, b in zip(p, q, strict=True)) and six.speed == 2.0
    assert all(math.hypot(*geodetic_to_ned(la, lo, m.origin.lat, m.origin.lon)) < 400 for la, lo, _ in
               six.waypoints)


def _as(st: GroundStation, sysid: int, compid: int, msg) -> None:
    """Send msg from the ground station's socket as another (sysid, compid): a stranger on the same port."""
    with st.lock:
        mav = st.ep.mav
        mav.srcSystem, mav.srcComponent = sysid, compid
        try:
            st.ep.send(msg)
        finally:
            mav.srcSystem, mav.srcComponent = st.me


def test_a_stranger_on_the_unsigned_link_neither_uploads_disarms_nor_poses_as_the_service(tmp_path: Path) -> None:
    """A stranger (sysid 42) on the ground station's port: its plan is never flown (MISSION_COUNT and CLEAR_ALL
    DENIED, each said once) and never holds the operator's upload off; its disarm is DENIED and the run goes on;
    its heartbeats as the service (1:191) do not take the operator's commands away. The operator (255) is
    answered throughout."""
    svc = Service(tmp_path, "harbour", speedup=4.0)
    st = svc.gcs
    mav = st.ep.mav
    stop = threading.Event()

    def lockout() -> None:  # a MISSION_COUNT every 0.3 s, never an item
        while not stop.is_set():
            _as(st, 42, 190, mav.mission_count_encode(1, 1, 4, 0))
            time.sleep(0.3)

    attacker = threading.Thread(target=lockout, daemon=True)
    try:
        wait_until(lambda: st.service_state() == STANDBY, 30.0, "the service in standby")
        attacker.start()
        st.wait_text("mission changes from 42:190 on the gcs link refused: only the ground station (sysid 255)", 10.0)
        _as(st, 42, 190, mav.mission_clear_all_encode(1, 1, 0))
        assert st.upload(wpl_items(HARBOUR6)).result == ACCEPTED  # not DENIED behind the stranger's count
        since = time.monotonic()
        st.command(MISSION_START)
        assert st.wait_ack(MISSION_START, 10.0, since) == MAV_RESULT_ACCEPTED
        wait_until(lambda: st.service_state() == ACTIVE, 30.0, "a run on the operator's plan")
        svc.wait_log("run 1: the vehicle's mission (6 waypoints)", 10.0)  # the operator's plan, not the stranger's
        since = time.monotonic()
        _as(st, 42, 190, mav.command_long_encode(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))  # disarm
        assert st.wait_ack(400, 10.0, since) == MAV_RESULT_DENIED
        time.sleep(1.0)
        assert st.service_state() == ACTIVE and "disarmed" not in svc.autopilot_log()
        for _ in range(40):  # 2 s of heartbeats as the service, at 20 Hz
            _as(st, 1, 191, mav.heartbeat_encode(18, 8, 0, 0, 4))
            time.sleep(0.05)
        since = time.monotonic()
        st.command(DO_PAUSE_CONTINUE, 0)
        assert st.wait_ack(DO_PAUSE_CONTINUE, 10.0, since) == MAV_RESULT_ACCEPTED  # still the service's to answer
        st.wait_text("heartbeats from 1:191 on the gcs link refused: system 1 is this boat's", 10.0)
    finally:
        stop.set()
        code = svc.stop()
    assert code == INTERRUPTED
    said = read_or_empty(svc.out / "sitl.log")
    assert said.count("asv-sitl: mission changes from 42:190 on the gcs link refused") == 1, said[-3000:]  # once
    assert " mission changes from 42:190 on the gcs link refused" in said.splitlines()[-1], said[-500:]  # counted
