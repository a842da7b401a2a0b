"""The ArduPilot Rover profiles end to end against SITL's ardupilot-rover personality, on 127.0.0.1.

Real processes, stopped by the pids these tests started (conftest.Spawner).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER, ROOT, Station, log_of, malformed
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.run import RECORD_COLUMNS
from mission.mavlink.endpoint import Endpoint
from mission.mavlink.logs import read_tlog
from tools.run import free_udp_port
from tools.run import main as run_main

pytestmark = pytest.mark.slow
BLUEBOAT = ROOT / "mission" / "examples" / "blueboat.toml"
MANUAL, HOLD = 0, 4


def _truth(path: Path) -> list[dict[str, float]]:
    with path.open() as fh:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def _rover_pair(spawn, tmp_path: Path, mission: Path, gcs_port: int, ap_extra=(), sitl_extra=()):
    port = free_udp_port()
    ap = spawn("autopilot.cli", str(mission), "--vehicle", "ardupilot-rover", "--rerun", "off",
               "--link", f"udpin:127.0.0.1:{port}", "--tlog", str(tmp_path / "autopilot.tlog"), *ap_extra,
               name="autopilot")
    time.sleep(0.3)
    sitl = spawn("sitl.cli", str(mission), "--personality", "ardupilot-rover", "--rerun", "off",
                 "--link", f"udpout:127.0.0.1:{port}", "--gcs", f"udpout:127.0.0.1:{gcs_port}",
                 "--truth", str(tmp_path / "truth.csv"), *sitl_extra, name="sitl")
    return ap, sitl


# ------------------------------------------------------------------ it converges


@pytest.mark.parametrize(
    ("mission", "vehicle", "duration", "t_conv"),
    [
        (PAPER, "ardupilot-rover", 80.0, 40.0),  # the paper's controller through RC override
        # skid-steer allocation, mixer, slew. The boat coasts from [start] u = 1.5 m/s until the first command,
        # 0.3 s or 1.3 s after arming by the phase of the 1 Hz heartbeat that confirms the mode (measured), and
        # (37) starts S_u at 0, so the speed then sets the approach: t_conv 23.5 s or 31.8 s (4 runs).
        # rms_ye is the last half's: over 60 s that held the late approach's tail (42.8 mm quiet, 50.8 mm beside
        # the suite, against 50 mm: a failure in the suite once, after a faster mission load moved the
        # vehicle's start earlier against the autopilot's); over 80 s the last half is tracking (9-13 mm, 40-60 s)
        (BLUEBOAT, "ardupilot-rover", 80.0, 35.0),
        (BLUEBOAT, "ardupilot-rover-guided", 60.0, 25.0),  # the boat's own inner loops
    ],
)
def test_mission_converges_against_the_rover_personality(
    tmp_path: Path, mission: Path, vehicle: str, duration: float, t_conv: float
) -> None:
    out = tmp_path / "run"
    assert run_main([str(mission), "--vehicle", vehicle, "--speedup", "5", "--duration", str(duration),
                     "--out", str(out), "--rerun", "off"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["t_conv_ye"] is not None and m["t_conv_ye"] < t_conv, m
    assert m["rms_ye"] < 0.05, m
    # the loop ran and stayed sane; how punctual it was is a benchmark's figure (tools/bench/wire.py), not a test's
    assert isinstance(m["overruns"], int) and m["overruns"] >= 0, m
    log = (out / "sitl.log").read_text()
    mode = "GUIDED" if vehicle.endswith("guided") else "MANUAL"
    assert f"mode {mode} (command from sysid 1)" in log and "mode HOLD (command from sysid 1)" in log  # the autopilot: 1:191
    assert "disarmed" in log  # handed back at the end
    # the boat's clock is read (TIMESYNC, through the ArduPilot profile's state assembly) and each state's age with it
    assert "answers no TIMESYNC" not in (out / "autopilot.log").read_text()
    ages = np.loadtxt(out / "autopilot.csv", delimiter=",", skiprows=1, usecols=RECORD_COLUMNS.index("age"))
    assert ages.max() > 0.0
    # as ArduRover 4.6.2 sends them (measured): ATTITUDE, then LOCAL_POSITION_NED with the same time_boot_ms, so
    # each state's heading is its position's (sent a step apart, every heading was 20 ms old)
    attitude, gaps = None, []
    for _, r in read_tlog(str(out / "autopilot.tlog")):
        if r["src"][0] == 1 and r["type"] == "ATTITUDE":
            attitude = r["time_boot_ms"]
        elif r["src"][0] == 1 and r["type"] == "LOCAL_POSITION_NED" and attitude is not None:
            gaps.append(r["time_boot_ms"] - attitude)
    assert len(gaps) > 100 and sum(g == 0 for g in gaps) >= 0.99 * len(gaps), sorted(set(gaps))


# ------------------------------------------------------------------ who may drive


def test_overrides_count_only_from_sysid_mygcs_in_manual_and_lapse(spawn, tmp_path: Path) -> None:
    port = free_udp_port()
    me = Station(port, sysid=42)
    try:
        sitl = spawn("sitl.cli", str(PAPER), "--personality", "ardupilot-rover", "--rerun", "off",
                     "--link", f"udpout:127.0.0.1:{port}", "--gcs", "none", "--truth", str(tmp_path / "truth.csv"),
                     "--param", "RC_OVERRIDE_TIME=1", name="sitl")
        me.wait_heartbeat(HOLD, False, 10.0)
        full = me.ep.mav.rc_channels_override_encode(1, 1, 1500, 65535, 1900, 65535, 65535, 65535, 65535, 65535,
                                                    *([0] * 10))

        def drive(seconds: float) -> tuple[float, float]:
            t0 = time.monotonic()
            while time.monotonic() < t0 + seconds:
                me.send(full)
                time.sleep(0.05)
            return t0, time.monotonic()

        me.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # commands are taken from any ground station
        me.wait_heartbeat(HOLD, True, 5.0)
        me.ep.mav.srcSystem = 255
        hold = drive(0.8)  # SYSID_MYGCS, but HOLD: no thrust
        me.wait_text("RC override lapsed after 1 s", 3.0)  # (taken in HOLD, it would drive in MANUAL until then)
        me.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, MANUAL)
        me.wait_heartbeat(MANUAL, True, 5.0)
        me.ep.mav.srcSystem = 42
        stranger = drive(0.8)  # MANUAL, but not SYSID_MYGCS: ignored
        me.ep.mav.srcSystem = 255
        mine = drive(1.0)  # MANUAL from SYSID_MYGCS: full throttle
        t_mine = time.monotonic()
        while not any("lapsed" in text and t > t_mine for t, text in me.texts):
            assert time.monotonic() < t_mine + 3.0, me.texts
            time.sleep(0.02)
        lapsed = time.monotonic()
        time.sleep(1.5)
        sitl.send_signal(signal.SIGTERM)
        assert sitl.wait(5) == 0
    finally:
        me.close()
    rows = _truth(tmp_path / "truth.csv")

    def during(window: tuple[float, float], pad: float = 0.1) -> list[dict[str, float]]:
        return [r for r in rows if window[0] + pad < r["wall"] < window[1]]

    assert all(r["tau_u"] == 0.0 for r in during(hold) + during(stranger))
    assert max(r["tau_u"] for r in during(mine)) > 100.0  # 1900 us = full: 200 N after the throttle slew
    ramp = [r["tau_u"] for r in rows if lapsed < r["wall"] < lapsed + 1.0]
    assert all(a >= b for a, b in itertools.pairwise(ramp))  # down at the slew rate (1 per s)
    after = [r for r in rows if r["wall"] > lapsed + 1.05]
    assert after and all(r["tau_u"] == 0.0 for r in after)
    assert "RC override from sysid 42 ignored: not 255" in log_of(sitl)


# ------------------------------------------------------------------ the operator is in charge


def test_an_operators_mode_change_stops_the_autopilot(spawn, tmp_path: Path) -> None:
    gcs_port = free_udp_port()
    op = Station(gcs_port, sysid=250)  # another ground station on the boat's telemetry link
    try:
        ap, sitl = _rover_pair(spawn, tmp_path, PAPER, gcs_port)
        op.wait_heartbeat(MANUAL, True, 15.0)
        time.sleep(1.0)  # the autopilot steers
        sent = time.monotonic()
        op.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, HOLD)
        assert ap.wait(5) == 7, log_of(ap)
        exited = time.monotonic()
        time.sleep(1.5)  # heartbeats after the autopilot is gone
        after = [(m, a) for t, m, a in op.heartbeats if t > exited + 0.2]
    finally:
        op.close()
    text = log_of(ap)
    assert "operator took over: the boat is now in HOLD" in text
    assert after and all(m == HOLD and a for m, a in after)  # mode and arming left as the operator set them
    assert exited - sent < 4.0  # at once, on the next heartbeat (1 Hz), with room for a busy machine
    sitl.send_signal(signal.SIGTERM)
    sitl.wait(5)
    assert log_of(sitl).count("mode MANUAL") == 1 and "disarmed" not in log_of(sitl)
    overrides = [(t, r) for t, r in read_tlog(str(tmp_path / "autopilot.tlog"))
                 if r["type"] == "RC_CHANNELS_OVERRIDE"]
    assert len(overrides) > 20
    *_, (_, last) = overrides
    assert last["chan1_raw"] == 0 and last["chan3_raw"] == 0  # its last word: the channels handed back


# ------------------------------------------------------------------ lost links


def test_a_dead_autopilot_leaves_the_boat_to_its_own_failsafes(spawn, tmp_path: Path) -> None:
    gcs_port = free_udp_port()
    op = Station(gcs_port, sysid=250)
    try:
        ap, sitl = _rover_pair(spawn, tmp_path, PAPER, gcs_port,
                               sitl_extra=("--param", "RC_OVERRIDE_TIME=1", "--param", "FS_GCS_TIMEOUT=2"))
        op.wait_heartbeat(MANUAL, True, 15.0)
        time.sleep(1.0)
        ap.send_signal(signal.SIGKILL)  # no hand-back at all
        killed = time.monotonic()
        ap.wait(5)
        lapsed = op.wait_text("RC override lapsed", 3.0)
        failsafe = op.wait_text("GCS failsafe", 4.0)
        op.wait_heartbeat(HOLD, True, 2.0)
        time.sleep(max(0.3, lapsed + 1.3 - time.monotonic()))
        sitl.send_signal(signal.SIGTERM)
        assert sitl.wait(5) == 0
    finally:
        op.close()
    # RC_OVERRIDE_TIME = 1 s, heard by its STATUSTEXT; FS_GCS_TIMEOUT = 2 s after the last 1 Hz heartbeat from
    # 255. The upper margins absorb a busy machine's scheduling (the suite must pass with another job running);
    # they still tell these timers from the next ones (lost link 3 s, no failsafe at all)
    assert 0.5 < lapsed - killed < 2.5
    assert 0.9 < failsafe - killed < 3.5
    rows = _truth(tmp_path / "truth.csv")
    assert any(r["tau_u"] != 0.0 for r in rows if r["wall"] < killed)
    after = [r for r in rows if r["wall"] > lapsed + 1.05]  # (+ 1 s: the throttle slews down)
    assert after and all(r["tau_u"] == 0.0 and r["tau_r"] == 0.0 for r in after)


def test_a_dead_boat_makes_the_autopilot_fail_safe_and_exit(spawn, tmp_path: Path) -> None:
    ap, sitl = _rover_pair(spawn, tmp_path, PAPER, free_udp_port(), ap_extra=("--lost-timeout", "1.5"))
    deadline = time.monotonic() + 20
    while "armed" not in log_of(ap) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    sitl.send_signal(signal.SIGKILL)
    assert ap.wait(15) == 5, log_of(ap)
    text = log_of(ap)
    assert "failsafe: no vehicle state for 0.25 s, commanding zero thrust" in text
    assert "vehicle lost: no state for" in text


def test_leaving_the_fence_stops_and_hands_back(spawn, tmp_path: Path) -> None:
    fenced = tmp_path / "fenced.toml"
    fenced.write_text(PAPER.read_text() + "\n[safety]\nmax_cross_track_m = 15.0\n")  # the start is 22 m off
    ap, sitl = _rover_pair(spawn, tmp_path, fenced, free_udp_port())
    assert ap.wait(30) == 6, log_of(ap)
    # (about 22 m: the boat coasts while the autopilot checks its telemetry rate and arms it)
    assert re.search(r"fence: 2\d\.\d m from the path \(limit 15 m\): stopping and handing back", log_of(ap))
    time.sleep(0.3)
    sitl.send_signal(signal.SIGTERM)
    sitl.wait(5)
    text = log_of(sitl)
    assert "mode HOLD (command from sysid 1)" in text and "disarmed" in text


# ------------------------------------------------------------------ flags


@pytest.mark.parametrize(
    ("module", "args", "message"),
    [
        ("autopilot.cli", ["--vehicle", "ardupilot-rover", "--lockstep"], "runs in real time only"),
        ("sitl.cli", ["--personality", "ardupilot-rover", "--lockstep"], "runs in real time only"),
        ("sitl.cli", ["--personality", "ardupilot-rover", "--param", "SYSID_MYGCS=0"], "SYSID_MYGCS"),
        ("sitl.cli", ["--param", "RC_OVERRIDE_TIME=1"], "only the ardupilot-rover personality has parameters"),
        ("sitl.cli", ["--personality", "ardupilot-rover", "--rate", "100"], "Rover's main loop runs at 50 Hz"),
        ("autopilot.cli", ["--sysid", "0"], "--sysid must be in 1..255"),
        ("autopilot.cli", ["--vehicle", "ardupilot-rover", "--rate", "5"], ">= 10 Hz"),
        ("autopilot.cli", ["--signing-passphrase-env", "ASV_NO_SUCH_VAR"], "ASV_NO_SUCH_VAR is not set"),
        ("sitl.cli", ["--signing-key", "/nonexistent/key"], "cannot read the key"),
    ],
)
def test_bad_rover_flags_are_named(module: str, args: list[str], message: str) -> None:
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", module, str(PAPER), *args], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr


# ------------------------------------------------------------------ more of the personality


def test_rover_streams_are_1_hz_until_asked_and_too_fast_a_request_is_refused(spawn, tmp_path: Path) -> None:
    """As ArduRover 4.6.2 does (measured): a rate at or above SCHED_LOOP_RATE is refused, not capped; a rate
    taken is acknowledged at once and applied from the old stream's next send."""
    port = free_udp_port()
    me = Station(port, sysid=255)
    counts: dict[str, list[float]] = {}
    orig = me.ep.receive

    def counting() -> list:
        msgs = orig()
        for m in msgs:
            counts.setdefault(m.get_type(), []).append(time.monotonic())
        return msgs

    me.ep.receive = counting  # type: ignore[method-assign]
    try:
        spawn("sitl.cli", str(PAPER), "--personality", "ardupilot-rover", "--rerun", "off",
              "--link", f"udpout:127.0.0.1:{port}", "--gcs", "none", name="sitl")
        me.wait_heartbeat(HOLD, False, 10.0)
        t0 = time.monotonic()
        time.sleep(3.0)
        default = [t for t in counts.get("LOCAL_POSITION_NED", []) if t > t0]
        assert "ODOMETRY" not in counts  # not ArduPilot's
        asked = time.monotonic()
        me.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 50_000)  # 20 Hz
        me.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1_000)
        time.sleep(1.2)  # acknowledged at once, applied at the old stream's next send (within its 1 s period)
        t1 = time.monotonic()
        time.sleep(2.0)
        att = [t for t in counts.get("ATTITUDE", []) if t > t1]
        lpn = [t for t in counts.get("LOCAL_POSITION_NED", []) if t > t1]
        me.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        time.sleep(0.5)
    finally:
        me.close()
    assert 2 <= len(default) <= 4  # 1 Hz over 3 s
    assert 36 <= len(att) <= 44  # 20 Hz over 2 s
    before = [t for t in counts["ATTITUDE"] if t < asked]
    after = [t for t in counts["ATTITUDE"] if t > asked]
    assert 0.85 <= after[0] - before[-1] <= 1.15  # the new interval began at the 1 Hz stream's next send
    assert 1 <= len(lpn) <= 3  # asked for 1 kHz: refused, so still 1 Hz
    assert counts.get("GPS_GLOBAL_ORIGIN")
    assert (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAV_RESULT_ACCEPTED) in me.acks  # the 20 Hz one
    assert (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAV_RESULT_DENIED) in me.acks  # the 1 kHz one
    assert any("ID 32 too fast. Increas" in text for _, text in me.texts)  # in chunks of 50, as ArduPilot sends


def test_ctrl_c_hands_the_boat_back(spawn, tmp_path: Path) -> None:
    gcs_port = free_udp_port()
    op = Station(gcs_port, sysid=250)
    try:
        ap, _sitl = _rover_pair(spawn, tmp_path, PAPER, gcs_port)
        op.wait_heartbeat(MANUAL, True, 15.0)
        time.sleep(1.0)
        ap.send_signal(signal.SIGINT)
        assert ap.wait(10) == 130, log_of(ap)
        op.wait_heartbeat(HOLD, False, 3.0)  # HOLD and disarmed, by the autopilot
    finally:
        op.close()
    assert "interrupted: handing back" in log_of(ap)
    overrides = [r for _, r in read_tlog(str(tmp_path / "autopilot.tlog")) if r["type"] == "RC_CHANNELS_OVERRIDE"]
    assert (overrides[-1]["chan1_raw"], overrides[-1]["chan3_raw"]) == (0, 0)
    assert (overrides[-2]["chan1_raw"], overrides[-2]["chan3_raw"]) == (1500, 1500)  # zero first, then release


def test_manual_control_and_global_position_drive_the_paper_mission(spawn, tmp_path: Path) -> None:
    """MANUAL_CONTROL out; GLOBAL_POSITION_INT (degE7, cm/s) in, projected about HOME_POSITION."""
    # real time, not faster: a pair stalled by the machine's load holds a braking command for that many more
    # seconds of vehicle time, long enough to stop the boat (u <= 0 at t = 10 s, the run diverged): measured
    # in 2 of 9 runs at x5 under two CPU hogs, and in 1 full CI run under them at x2 (0 of 10 on its own)
    ap, sitl = _rover_pair(spawn, tmp_path, PAPER, free_udp_port(),
                           ap_extra=("--command", "manual-control", "--position", "global", "--origin", "home",
                                     "--duration", "60", "--record", str(tmp_path / "ap.csv")))
    assert ap.wait(120) == 0, log_of(ap)
    with (tmp_path / "ap.csv").open() as fh:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    # on the path after the paper's 34 s, but by decimetres: GLOBAL_POSITION_INT's 1 cm/s velocity steps
    # alone give rms_ye 0.10 m over 40-80 s in process (0.0075 m unquantized; docs/real-boat.md)
    t0 = rows[0]["t"]  # the boat's clock counts from its boot; the run from its first command
    late = [abs(r["y_e"]) for r in rows if r["t"] - t0 > 40.0]
    # measured with the states' ages read: rms 0.09-0.10 m, peak 0.16-0.20 m; under two CPU hogs the x5 pair
    # stalls now and then, and 2 of 6 runs peaked at 0.40-0.59 m for a moment: rms for the tracking, the
    # peak only against a run that left the path
    assert (sum(e * e for e in late) / len(late)) ** 0.5 < 0.25 and max(late) < 1.0, (max(late), len(late))
    types = {r["type"] for _, r in read_tlog(str(tmp_path / "autopilot.tlog"))}
    assert "MANUAL_CONTROL" in types and "RC_CHANNELS_OVERRIDE" not in types
    assert {"GLOBAL_POSITION_INT", "HOME_POSITION"} <= types
    assert "state from the vehicle (global position, path frame origin: home)" in log_of(ap)
    sitl.send_signal(signal.SIGTERM)
    sitl.wait(5)


def test_a_pulse_width_that_is_not_one_is_ignored(spawn, tmp_path: Path) -> None:
    port = free_udp_port()
    me = Station(port, sysid=255)
    try:
        sitl = spawn("sitl.cli", str(PAPER), "--personality", "ardupilot-rover", "--rerun", "off",
                     "--link", f"udpout:127.0.0.1:{port}", "--gcs", "none", "--truth", str(tmp_path / "truth.csv"),
                     name="sitl")
        me.wait_heartbeat(HOLD, False, 10.0)
        me.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, MANUAL)
        me.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        me.wait_heartbeat(MANUAL, True, 5.0)
        for _ in range(10):  # ch3 = 100 us would read as full astern if it were clamped
            me.send(me.ep.mav.rc_channels_override_encode(1, 1, 1500, 65535, 100, 65535, 65535, 65535, 65535,
                                                          65535, *([0] * 10)))
            time.sleep(0.05)
        me.wait_text("RC ch3 = 100 us ignored: not 800-2200", 2.0)
        time.sleep(0.2)
        sitl.send_signal(signal.SIGTERM)
        assert sitl.wait(5) == 0
    finally:
        me.close()
    assert all(r["tau_u"] == 0.0 for r in _truth(tmp_path / "truth.csv"))


def test_the_wrong_profile_does_not_arm_the_boat(spawn, tmp_path: Path) -> None:
    """The default (SITL) profile against an ArduPilot boat: no ODOMETRY comes, so it must not arm it."""
    port = free_udp_port()
    ap = spawn("autopilot.cli", str(PAPER), "--realtime", "--connect-timeout", "2", "--rerun", "off",
               "--link", f"udpin:127.0.0.1:{port}", name="autopilot")
    time.sleep(0.3)
    sitl = spawn("sitl.cli", str(PAPER), "--personality", "ardupilot-rover", "--rerun", "off",
                 "--link", f"udpout:127.0.0.1:{port}", "--gcs", "none", name="sitl")
    assert ap.wait(15) == 4, log_of(ap)
    text = log_of(ap)
    assert "did you mean --vehicle ardupilot-rover?" in text and "not arming it" in text
    sitl.send_signal(signal.SIGTERM)
    sitl.wait(5)
    assert "armed" not in log_of(sitl)


def test_hostile_field_values_crash_neither_the_boat_nor_its_rules(spawn, tmp_path: Path) -> None:
    """Well-formed packets with NaN, infinite and out-of-range fields, from SYSID_MYGCS, to the personality."""
    import random

    rng = random.Random(7)
    port = free_udp_port()
    me = Station(port, sysid=255)
    nasty = [math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0, -1.0, 4.0, 15.0, 255.0, 1e9]
    try:
        sitl = spawn("sitl.cli", str(PAPER), "--personality", "ardupilot-rover", "--rerun", "off",
                     "--link", f"udpout:127.0.0.1:{port}", "--gcs", "none", name="sitl")
        me.wait_heartbeat(HOLD, False, 10.0)
        mav = me.ep.mav
        for _ in range(300):
            kind = rng.randrange(5)
            if kind == 0:
                me.command(rng.choice([176, 400, 511, 512, 31000]), *(rng.choice(nasty) for _ in range(7)))
            elif kind == 1:
                me.send(mav.rc_channels_override_encode(1, 1, *(rng.randrange(65536) for _ in range(8)),
                                                        *(rng.randrange(65536) for _ in range(10))))
            elif kind == 2:
                me.send(mav.manual_control_encode(1, *(rng.randrange(-32768, 32768) for _ in range(4)), 0))
            elif kind == 3:
                me.send(mav.set_position_target_local_ned_encode(
                    0, 1, 1, 1, rng.choice([1511, 0, 65535]), *(rng.choice(nasty) for _ in range(11))))
            else:
                me.send(mav.set_mode_encode(1, 1, rng.randrange(2**32)))
            time.sleep(0.002)
        me.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, HOLD)
        me.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        time.sleep(1.2)
        assert sitl.poll() is None, log_of(sitl)  # still running
        me.wait_heartbeat(HOLD, False, 3.0)  # and still answering: HOLD, disarmed on request
        sitl.send_signal(signal.SIGTERM)
        assert sitl.wait(5) == 0, log_of(sitl)
    finally:
        me.close()


def test_hostile_ardupilot_telemetry_crashes_nothing(spawn) -> None:
    """A fake ArduPilot boat that sends NaN, infinite and out-of-range telemetry: the autopilot drops it,
    never arms, and gives up cleanly (exit 4) instead of steering on garbage."""
    import random

    rng = random.Random(11)
    port = free_udp_port()
    ap = spawn("autopilot.cli", str(PAPER), "--vehicle", "ardupilot-rover", "--connect-timeout", "3",
               "--rerun", "off", "--link", f"udpin:127.0.0.1:{port}", name="autopilot")
    time.sleep(0.5)
    boat = Endpoint(f"udpout:127.0.0.1:{port}", 1, 1)
    nasty = [math.nan, math.inf, -math.inf, 1e30, -1e30, 7.5, -100.0]
    try:
        mav = boat.mav
        deadline = time.monotonic() + 4.0
        while time.monotonic() < deadline and ap.poll() is None:
            boat.send(mav.heartbeat_encode(11, 3, 1, HOLD, 3))
            for _ in range(20):
                kind = rng.randrange(5)
                f = [rng.choice(nasty) for _ in range(6)]
                if kind == 0:
                    boat.send(mav.local_position_ned_encode(rng.randrange(2**32), *f))
                elif kind == 1:
                    boat.send(mav.attitude_encode(rng.randrange(2**32), *f))
                elif kind == 2:
                    boat.send(mav.global_position_int_encode(
                        rng.randrange(2**32), rng.randrange(-2**31, 2**31), rng.randrange(-2**31, 2**31),
                        0, 0, rng.randrange(-32768, 32768), rng.randrange(-32768, 32768), 0, 65535))
                elif kind == 3:
                    boat.send(mav.gps_global_origin_encode(rng.randrange(-2**31, 2**31),
                                                           rng.randrange(-2**31, 2**31), 0, 0))
                else:
                    boat.send(mav.command_ack_encode(rng.choice([176, 400, 511, 512]), rng.randrange(256),
                                                     0, 0, 255, 191))
            time.sleep(0.05)
        code = ap.wait(10)
    finally:
        boat.close()
    text = log_of(ap)
    assert code in (1, 4), text  # refused or gave up; never a crash
    assert "Traceback" not in text and "armed" not in text
    assert malformed(text, "asv-autopilot") > 0  # the non-finite fields among the nasty values


# ------------------------------------------------------------------ stream rates, as the real firmware answers


@pytest.mark.parametrize(("loop_rate", "expect"), [("50", "fallback"), ("2", "refused")])
def test_stream_rates_are_negotiated_and_too_slow_a_state_is_refused(spawn, tmp_path: Path, loop_rate: str,
                                                                    expect: str) -> None:
    """ArduRover 4.6.2 at its default SCHED_LOOP_RATE (50) refuses 50 Hz streams and takes 40 Hz; with a loop too
    slow for any useful rate the streams stay at 1 Hz, and the autopilot must not steer on that."""
    ap, sitl = _rover_pair(spawn, tmp_path, BLUEBOAT, free_udp_port(), ap_extra=("--duration", "8"),
                           sitl_extra=("--param", f"SCHED_LOOP_RATE={loop_rate}"))
    code = ap.wait(60)
    text = log_of(ap)
    sitl.send_signal(signal.SIGTERM)
    sitl.wait(5)
    assert "vehicle says: Requested rate for message ID 32 too fast. Increase SCHED_LOOP_RATE" in text, text
    if expect == "fallback":
        assert code == 0, text
        assert "refused LOCAL_POSITION_NED at 50 Hz and took 40 Hz: for the full rate raise its SCHED_LOOP_RATE" in text
        assert re.search(r"telemetry: state at (3[5-9]|4[0-5])\.\d Hz", text), text  # 40 Hz streams on 50 Hz steps
    else:
        assert code == 1, text
        assert "the vehicle refused LOCAL_POSITION_NED at every rate down to 10 Hz" in text, text
        assert "raise its SCHED_LOOP_RATE (e.g. 200); not arming it" in text
        assert "asv-autopilot: armed" not in text and "armed" not in log_of(sitl).replace("disarmed", "")


@pytest.mark.parametrize("vehicle", ["ardupilot-rover", "ardupilot-rover-guided"])
def test_the_autopilot_waits_for_the_boats_ekf_before_it_arms(spawn, tmp_path: Path, vehicle: str) -> None:
    """ArduPilot's pre-arm checks pass, and MANUAL arms, while its EKF waits for GPS (constant-position mode; 9 s
    of a run driven on that state, measured on 4.6.2): the autopilot arms only once EKF_STATUS_REPORT shows an
    absolute position, in GUIDED without a refused arm."""
    ap, sitl = _rover_pair(spawn, tmp_path, BLUEBOAT, free_udp_port(),
                           ap_extra=("--vehicle", vehicle, "--duration", "3"), sitl_extra=("--ekf-fix-after", "4"))
    assert ap.wait(60) == 0, log_of(ap)
    sitl.send_signal(signal.SIGTERM)
    sitl.wait(10)
    text = log_of(ap)
    assert "waiting for the vehicle's EKF (no absolute horizontal position, constant-position mode" in text, text
    assert "pre-arm checks pass and its EKF has a fix" in text and "refused to arm" not in text, text
    armed = _armed_at(tmp_path / "autopilot.tlog")
    assert armed and armed[0] >= 4.0, armed  # vehicle time of the accepted arm: after the fix came
    assert "EKF lost its fix" not in text


def _armed_at(tlog: Path) -> list[float]:
    """The vehicle times [s] (its last ATTITUDE's stamp) at which the tlog shows an accepted arm."""
    t, out = None, []
    for _, r in read_tlog(str(tlog)):
        if r["type"] == "ATTITUDE":
            t = r["time_boot_ms"] * 1e-3
        elif r["type"] == "COMMAND_ACK" and r["command"] == 400 and r["result"] == 0 and t is not None:
            out.append(t)
    return out


def test_a_real_time_run_says_how_long_it_will_take_and_why(tmp_path: Path, capsys) -> None:
    assert run_main([str(PAPER), "--vehicle", "ardupilot-rover", "--duration", "2", "--out", str(tmp_path / "run"),
                     "--rerun", "off"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("asv-run: real time x1: 2 s of vehicle time take about 2 s of wall time"), first
    assert "runs in real time only" in first and "--speedup 5" in first, first


def test_a_vehicle_sped_up_without_the_autopilot_told_is_flown_and_the_cause_said(spawn, tmp_path: Path) -> None:
    """The Rover personality sped up, the autopilot not told: its gate ignored every state (each stamped too far
    ahead of the one believed, which then never changed), ran 0 ticks and refused to arm naming the wrong
    cause. It now measures the clock from the stream, says "runs 8.0x wall time ... pass --speedup 8", and
    flies. Whether its 1 Hz first stream trips the gate or its 50 Hz one is asked for first (loaded: every state
    believed, 125 ticks, the cause unsaid, a failure once in CI), the words are said: 40 s of vehicle time leave
    the believed stream's measurement its two windows."""
    ap, _sitl = _rover_pair(spawn, tmp_path, PAPER, free_udp_port(), ap_extra=("--duration", "40"),
                            sitl_extra=("--speedup", "8", "--param", "SCHED_LOOP_RATE=200"))
    assert ap.wait(90) == 0, log_of(ap)
    log = log_of(ap)
    # (at x4 its 1 Hz first stream lands on the gate's edge, believed or not by a millisecond: x8 is past it)
    said = re.search(r"the vehicle's clock runs (\d+\.\d)x wall time", log)  # measured from arrivals: 7.9 loaded
    # (a vehicle slowed by a loaded machine runs slower than x8, and says so: 7.1x, "pass --speedup 7")
    assert said and 6.0 <= float(said[1]) <= 9.0 and f"pass --speedup {float(said[1]):.0f}" in log, log
    ticks = int(log.split(" ticks in 1 run")[0].rsplit("\n", 1)[-1].split(": ")[-1])
    assert ticks > 200, log  # 40 s of vehicle time at 50 Hz of wall time: an eighth of it
