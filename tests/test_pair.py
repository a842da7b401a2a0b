"""The SITL pair end to end: real processes on 127.0.0.1, stopped by the pids the tests started."""

from __future__ import annotations

import csv
import json
import math
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import NEAR, PAPER, Station, log_of, malformed, read_or_empty
from pymavlink.dialects.v20 import common as mavlink2

from mission.load import load
from mission.mavlink.endpoint import Endpoint
from tools.run import free_udp_port
from tools.run import main as run_main
from tools.sim import simulate

pytestmark = pytest.mark.slow


def _close(a: float | None, b: float | None, rel: float = 0.01, abs_: float = 1e-4) -> bool:
    if a is None or b is None:
        return a is b
    return abs(a - b) <= max(rel * abs(b), abs_)


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lockstep")
    assert run_main([str(PAPER), "--lockstep", "--out", str(out), "--rerun", f"save={out / 'run.rrd'}"]) == 0
    return out


def test_lockstep_pair_matches_the_in_process_simulation(lockstep_run: Path) -> None:
    """Over the wire (float32 fields) every metric is within 1% (or 0.1 mm) of asv-sim's."""
    pair = json.loads((lockstep_run / "metrics.json").read_text())
    sim = simulate(load(PAPER), rate_hz=50.0).metrics()
    assert pair["steps"] == sim["steps"] == 8000
    for key, value in sim.items():
        if key == "wall_time":
            continue
        assert _close(pair[key], value), f"{key}: pair {pair[key]} vs asv-sim {value}"


def test_a_run_folder_holds_a_plain_picture_of_the_run(lockstep_run: Path) -> None:
    """run.png (matplotlib, no Vulkan): the track over the path and y_e, u, tau_r; a real PNG of a real size."""
    png = lockstep_run / "run.png"
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, len(data)
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert (width, height) == (1170, 630), (width, height)


def test_tlog_is_readable_by_mavlogdump_both_directions(lockstep_run: Path) -> None:
    tlog = lockstep_run / "autopilot.tlog"
    counts = {}
    for mtype in ("ODOMETRY", "HIL_ACTUATOR_CONTROLS", "COMMAND_ACK", "HEARTBEAT"):
        out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", mtype, str(tlog)],
                             capture_output=True, text=True, check=True).stdout
        counts[mtype] = sum(1 for line in out.splitlines() if f": {mtype} {{" in line)
    assert counts["ODOMETRY"] >= 8000  # received from the vehicle
    assert counts["HIL_ACTUATOR_CONTROLS"] >= 8000  # sent by the autopilot
    assert counts["COMMAND_ACK"] >= 2  # arm and disarm answered
    assert counts["HEARTBEAT"] >= 2  # both sides' heartbeats


def test_short_realtime_run_converges(tmp_path: Path) -> None:
    out = tmp_path / "rt"
    assert run_main([str(NEAR), "--realtime", "--speedup", "2", "--out", str(out), "--rerun", "off"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["t_conv_ye"] is not None and m["t_conv_ye"] < 11.0
    assert m["rms_ye"] < 0.2
    # the loop's statistics are there and sane; their size is a benchmark's business (tools/bench/wire.py)
    assert all(isinstance(m[k], float) and m[k] > 0 for k in ("period_p50", "period_p99", "period_max")), m
    assert isinstance(m["overruns"], int) and m["overruns"] >= 0, m


def _pair_realtime(spawn, tmp_path: Path, gcs_port: int, *ap_extra: str) -> tuple[subprocess.Popen, subprocess.Popen]:
    port = free_udp_port()
    ap = spawn("autopilot.cli", str(PAPER), "--rerun", "off", "--realtime", "--link", f"udpin:127.0.0.1:{port}", *ap_extra,
               name="autopilot")
    time.sleep(0.3)
    sitl = spawn("sitl.cli", str(PAPER), "--rerun", "off", "--realtime", "--link", f"udpout:127.0.0.1:{port}",
                 "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--truth", str(tmp_path / "truth.csv"), name="sitl")
    return ap, sitl


def test_killing_the_autopilot_zeroes_thrust_within_the_timeout(spawn, tmp_path: Path) -> None:
    gcs_port = free_udp_port()
    gcs = Station(gcs_port, sysid=250)
    try:
        ap, sitl = _pair_realtime(spawn, tmp_path, gcs_port)
        gcs.wait_text("armed", 10.0)
        time.sleep(1.0)  # steering for a while
        ap.send_signal(signal.SIGKILL)  # dead, no hand-back
        killed = time.monotonic()
        ap.wait(5)
        said = gcs.wait_text("zero thrust", 3.0)
        # the 0.5 s command timeout; the margin absorbs a busy machine's scheduling, and still tells this
        # timer from the autopilot's 3 s lost-link one
        assert said - killed <= 0.5 + 1.0
        time.sleep(0.3)
        sitl.send_signal(signal.SIGTERM)
        assert sitl.wait(5) == 0
    finally:
        gcs.close()
    with (tmp_path / "truth.csv").open() as fh:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    before = [r for r in rows if r["wall"] < killed - 0.1]
    after = [r for r in rows if r["wall"] > said + 0.05]  # from the announcement on
    assert any(r["commanded"] == 1.0 and r["tau_u"] != 0.0 for r in before)
    assert after and all(r["tau_u"] == 0.0 and r["tau_r"] == 0.0 and r["commanded"] == 0.0 for r in after)


def test_killing_sitl_makes_the_autopilot_fail_safe_and_exit(spawn, tmp_path: Path) -> None:
    ap, sitl = _pair_realtime(spawn, tmp_path, free_udp_port(), "--lost-timeout", "1.5")
    deadline = time.monotonic() + 20
    while "armed" not in log_of(ap) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert "armed" in log_of(ap), log_of(ap)
    time.sleep(0.5)
    sitl.send_signal(signal.SIGKILL)
    killed = time.monotonic()
    code = ap.wait(10)
    gone = time.monotonic() - killed
    text = log_of(ap)
    assert code == 5, text
    # the 1.5 s lost-link timer, then a hand-back that waits for nobody (it waited 2 s for unanswered ACKs);
    # the room above absorbs a busy machine and still tells the two apart
    assert 1.4 <= gone <= 1.5 + 1.4, gone
    assert "zero thrust, HOLD and disarm sent once, unanswered" in text
    assert "failsafe: no vehicle state for 0.25 s, commanding zero thrust" in text
    assert "vehicle lost: no state for" in text


def _garbage(rng: random.Random, valid: bytes) -> list[bytes]:
    out = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) for _ in range(5)]
    out += [valid[: rng.randrange(1, len(valid))] for _ in range(5)]  # truncated
    flipped = bytearray(valid)
    flipped[rng.randrange(10, len(valid))] ^= 0xFF  # bad CRC
    out.append(bytes(flipped))
    out.append(b"\xfd" + bytes(8))  # a header with nothing after it
    out.append(b"")
    return out


def test_garbage_to_the_autopilot_crashes_nothing(spawn, tmp_path: Path) -> None:
    port = free_udp_port()
    ap = spawn("autopilot.cli", str(PAPER), "--rerun", "off", "--lockstep", "--link", f"udpin:127.0.0.1:{port}", "--duration", "40",
               "--record", str(tmp_path / "ap.csv"), name="autopilot")
    time.sleep(0.3)
    sitl = spawn("sitl.cli", str(PAPER), "--rerun", "off", "--lockstep", "--link", f"udpout:127.0.0.1:{port}", "--gcs", "none",
                 "--exit-on-disarm", name="sitl")
    # a stranger on the same port: random bytes, truncated and corrupted packets, and
    # well-formed ODOMETRY from another system with absurd values
    stranger = Endpoint(f"udpout:127.0.0.1:{port}", 77, 1)
    cov = [math.nan] + [0.0] * 20
    rng = random.Random(1)
    sent = 0
    deadline = time.monotonic() + 20
    while "asv-autopilot: armed" not in read_or_empty(ap.log_path) and time.monotonic() < deadline:
        time.sleep(0.01)  # the attack while it steers (before, most of it came before the vehicle was up)
    while sitl.poll() is None and sent < 3000:
        msg = stranger.mav.odometry_encode(10**12, 1, 12, 1e9, -1e9, 0, (1, 0, 0, 0), math.nan, 0, 0, 0, 0, 0,
                                           cov, cov, 0, 0, 0)
        valid = bytes(msg.pack(stranger.mav))
        for g in [*_garbage(rng, valid), valid]:
            stranger.conn.write(g)
            sent += 1
        time.sleep(0.002)
    stranger.close()
    assert sitl.wait(30) == 0, log_of(sitl)
    assert ap.wait(30) == 0, log_of(ap)
    assert malformed(log_of(ap), "asv-autopilot") >= 50  # the truncated and corrupted ones, counted
    # the stranger's well-formed ODOMETRY came from another address than the vehicle's while
    # the vehicle was heard: dropped at the link, counted (docs/design.md, whom the autopilot believes)
    dropped = re.search(r"(\d+) packets from another address than the peer's", log_of(ap))
    assert dropped and int(dropped.group(1)) >= 100, log_of(ap)
    with (tmp_path / "ap.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2000  # every state of 40 s at 50 Hz answered, none from the stranger
    assert max(abs(float(r["x"])) for r in rows) < 1000


class FakeAutopilot:
    """Plays the autopilot against a real asv-sitl: listens where the vehicle sends."""

    def __init__(self, port: int) -> None:
        self.ep = Endpoint(f"udpin:127.0.0.1:{port}", 1, 191)  # the autopilot's ids: the boat's sysid, 191

    def wait_for_vehicle(self, timeout: float = 20.0) -> None:
        """Until the vehicle's first heartbeat: udpin can answer only a peer it has heard from."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(m.get_type() == "HEARTBEAT" for m in self.collect(0.1)):
                return
        raise AssertionError(f"no vehicle heartbeat within {timeout} s")

    def collect(self, seconds: float) -> list:
        out, deadline = [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.ep.wait(0.02)
            out += self.ep.receive()
        return out

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.ep.send(self.ep.mav.command_long_encode(1, 1, cmd, 0, *p))


def test_garbage_to_sitl_crashes_nothing_and_it_still_steers(spawn, tmp_path: Path) -> None:
    port = free_udp_port()
    ap = FakeAutopilot(port)
    sitl = spawn("sitl.cli", str(PAPER), "--rerun", "off", "--realtime", "--link", f"udpout:127.0.0.1:{port}", "--gcs", "none",
                 "--truth", str(tmp_path / "truth.csv"), name="sitl")
    try:
        ap.wait_for_vehicle()
        mav = ap.ep.mav
        valid = bytes(mav.hil_actuator_controls_encode(0, [0.5, 0.1] + [0.0] * 14, 128, 0).pack(mav))
        rng = random.Random(2)
        for _ in range(200):
            for g in _garbage(rng, valid):
                ap.ep.conn.write(g)
        # well-formed but wrong: NaN controls, a NaN message interval, an unknown command
        ap.ep.send(mav.hil_actuator_controls_encode(0, [math.nan, math.inf] + [0.0] * 14, 128, 0))
        ap.command(511, math.nan, 1000.0)
        ap.command(31999, 1.0)
        want, acks = {(511, 2), (31999, 3)}, set()  # DENIED, UNSUPPORTED
        deadline = time.monotonic() + 10.0  # under load the vehicle reads the spray's backlog first (0.5 s failed)
        while not acks >= want and time.monotonic() < deadline:
            acks |= {(m.command, m.result) for m in ap.collect(0.2) if m.get_type() == "COMMAND_ACK"}
        assert acks >= want, acks
        assert sitl.poll() is None
        # and it still arms and steers
        ap.command(400, 1.0)
        msgs = ap.collect(0.3)
        assert any(m.get_type() == "COMMAND_ACK" and m.command == 400 and m.result == 0 for m in msgs)
        for _ in range(50):
            ap.ep.send(mav.hil_actuator_controls_encode(0, [0.5, 0.0] + [0.0] * 14, 128, 0))
            time.sleep(0.02)
    finally:
        sitl.send_signal(signal.SIGTERM)
        assert sitl.wait(5) == 0, log_of(sitl)
        ap.ep.close()
    assert malformed(log_of(sitl), "asv-sitl") >= 1000  # 200 rounds of 13 kinds of garbage
    with (tmp_path / "truth.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert any(float(r["tau_u"]) == pytest.approx(0.5 * 200.0, rel=1e-6) for r in rows)


def test_sitl_honours_message_intervals(spawn) -> None:
    port = free_udp_port()
    ap = FakeAutopilot(port)
    sitl = spawn("sitl.cli", str(PAPER), "--rerun", "off", "--realtime", "--link", f"udpout:127.0.0.1:{port}", "--gcs", "none",
                 name="sitl")
    try:
        ap.wait_for_vehicle()
        ap.command(511, 33, 50000.0)  # GLOBAL_POSITION_INT every 50 ms on this link
        msgs = ap.collect(1.0)
        n = sum(m.get_type() == "GLOBAL_POSITION_INT" for m in msgs)
        assert 15 <= n <= 25
        gp = next(m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT")
        assert gp.lat == pytest.approx(46.45e7, abs=1e4) and gp.lon == pytest.approx(6.55e7 + 3275, abs=100)
        ap.command(511, 33, -1.0)  # off again
        ap.collect(0.2)
        assert not any(m.get_type() == "GLOBAL_POSITION_INT" for m in ap.collect(0.5))
        odo = [m for m in msgs if m.get_type() == "ODOMETRY"]
        assert len(odo) >= 40  # every step at 50 Hz
    finally:
        sitl.send_signal(signal.SIGTERM)
        sitl.wait(5)
        ap.ep.close()


def test_autopilot_without_a_vehicle_says_so(spawn) -> None:
    ap = spawn("autopilot.cli", str(PAPER), "--rerun", "off", "--link", f"udpin:127.0.0.1:{free_udp_port()}",
               "--connect-timeout", "0.5", name="autopilot")
    assert ap.wait(10) == 4
    assert "no vehicle heartbeat within 0.5 s" in log_of(ap)


@pytest.mark.parametrize(
    ("module", "args", "message"),
    [
        ("sitl.cli", ["--link", "udpout:127.0.0.1:99999"], "port must be in 1..65535"),
        ("sitl.cli", ["--link", "http://x"], "expected udpin:HOST:PORT"),
        ("autopilot.cli", ["--link", "udpin:nohost"], "expected udpin:HOST:PORT"),
        ("autopilot.cli", ["--speedup", "-2"], "must be a finite number > 0"),
        ("tools.run", ["--cpu", "x"], "expected auto, none or a CPU number"),
    ],
)
def test_bad_flags_are_named(module: str, args: list[str], message: str) -> None:
    r = subprocess.run([sys.executable, "-m", module, str(PAPER), *args], capture_output=True, text=True)
    assert r.returncode == 2
    assert message in r.stderr


def test_pinning_puts_both_processes_on_one_cpu(tmp_path: Path, capsys) -> None:
    cpu = max(os.sched_getaffinity(0))
    assert run_main([str(NEAR), "--lockstep", "--duration", "2", "--cpu", str(cpu), "--out", str(tmp_path),
                     "--rerun", "off"]) == 0
    assert f"both on CPU {cpu}" in capsys.readouterr().out


# ------------------------------------------------------------------ asv-run tells the truth about a run


def _tight_circle(tmp_path: Path) -> Path:
    """A 40 m circle: tighter than this hull can turn (R_min = m11 u / d22 = 60 m), so the run diverges."""
    circle = (PAPER.parent / "circle.toml").read_text()
    m = tmp_path / "circle40.toml"
    m.write_text(circle.replace("radius = 80.0 ", "radius = 40.0 ").replace("x = -90.0", "x = -50.0"))
    return m


def test_a_diverged_pair_run_exits_3_like_asv_sim(tmp_path: Path, capsys) -> None:
    from tools.sim import main as sim_main

    mission = _tight_circle(tmp_path)
    assert sim_main([str(mission), "--rerun", "off"]) == 3
    sim_err = capsys.readouterr().err
    out = tmp_path / "run"
    assert run_main([str(mission), "--out", str(out), "--rerun", "off"]) == 3
    err = capsys.readouterr().err
    why = sim_err.split("run diverged: ", 1)[1].strip()  # the same rule, at the same tick
    assert f"the autopilot ended the run: run diverged: {why} (exit 3)" in err, err
    m = json.loads((out / "metrics.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert m["ended_by"] == f"run diverged: {why}" and m["steps"] > 100  # the metrics of what ran


def test_a_fence_trip_exits_with_the_autopilots_code_and_says_why(tmp_path: Path, capsys) -> None:
    fenced = tmp_path / "fenced.toml"
    fenced.write_text(PAPER.read_text() + "\n[safety]\nmax_cross_track_m = 15.0\n")  # the start is 22 m off
    assert run_main([str(fenced), "--out", str(tmp_path / "run"), "--rerun", "off"]) == 6
    err = capsys.readouterr().err
    assert "the autopilot ended the run: fence: 22." in err and "m from the path (limit 15 m)" in err, err
    assert "sitl failed" not in err  # stopping the vehicle afterwards is no failure of it


def test_ctrl_c_hands_back_before_the_vehicle_stops_and_prints_what_ran(tmp_path: Path) -> None:
    out = tmp_path / "run"
    # as a terminal does: SIGINT to the whole foreground process group
    run = subprocess.Popen([sys.executable, "-m", "tools.run", str(PAPER), "--realtime", "--speedup", "4",
                            "--out", str(out), "--rerun", "off"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and "asv-autopilot: armed" not in read_or_empty(out / "autopilot.log"):
            time.sleep(0.1)
        time.sleep(1.0)
        os.killpg(run.pid, signal.SIGINT)
        stdout, stderr = run.communicate(timeout=30)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 130, stderr
    ap_log = read_or_empty(out / "autopilot.log")
    assert "interrupted: handing back" in ap_log and "asv-autopilot: disarmed" in ap_log, ap_log
    assert "could not hand back" not in ap_log
    assert "ended by: interrupted" in stdout and "rms_ye" in stdout, stdout  # the partial metrics


@pytest.mark.parametrize("mode", [["--lockstep"], ["--realtime", "--speedup", "2"]], ids=["lockstep", "real time"])
def test_a_ground_stations_disarm_mid_run_stops_it_as_taken_over(tmp_path: Path, mode: list[str]) -> None:
    """A ground station disarms the boat mid-run: the run ends "stopped: disarmed by 255:190", exit 7, as the
    exit table says. It was recorded as a divergence (u <= 0 while the boat coasted, exit 3) or a lost vehicle (it
    had exited on the disarm, exit 5): the vehicle now tells every link of the arming at once."""
    gcs_port = free_udp_port()
    op = Station(gcs_port, sysid=255)
    out = tmp_path / "run"
    run = subprocess.Popen([sys.executable, "-m", "tools.run", str(PAPER), *mode, "--duration", "600", "--out",
                            str(out), "--rerun", "off", "--gcs", f"udpout:127.0.0.1:{gcs_port}"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        op.wait_heartbeat(0, True, 30.0)
        time.sleep(1.0)  # the autopilot steers
        op.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        stdout, stderr = run.communicate(timeout=60)
    finally:
        op.close()
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
    assert run.returncode == 7, (stdout, stderr)
    assert "ended by: stopped: disarmed by 255:190" in stdout, stdout
    assert "diverged" not in stdout + stderr and "vehicle lost" not in stdout + stderr, (stdout, stderr)


def test_run_folders_started_in_one_second_are_distinct(tmp_path: Path) -> None:
    from mission.runs.record import new_run_folder

    folders = {new_run_folder(tmp_path, "paper") for _ in range(5)}
    assert len(folders) == 5 and all(f.is_dir() for f in folders)


# ------------------------------------------------------------------ what a ground station finds


def test_a_ground_station_finds_what_mavproxy_and_qgc_look_for(tmp_path: Path) -> None:
    gcs_port = free_udp_port()
    got: dict[str, list] = {}
    ep = Endpoint(f"udpin:127.0.0.1:{gcs_port}", 250, 190)
    run = subprocess.Popen([sys.executable, "-m", "tools.run", str(PAPER), "--realtime", "--speedup", "2",
                            "--duration", "8", "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--out", str(tmp_path / "run"),
                            "--rerun", "off"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    asked = False
    try:
        deadline = time.monotonic() + 60
        while run.poll() is None and time.monotonic() < deadline:
            ep.wait(0.05)
            for m in ep.receive():
                got.setdefault(m.get_type(), []).append(m)
            if not asked and "HEARTBEAT" in got:
                ep.send(ep.mav.param_request_list_encode(1, 1))
                ep.send(ep.mav.param_set_encode(1, 1, b"FT_K2", 1.0, 9))  # read-only: refused, said
                asked = True
    finally:
        if run.poll() is None:
            run.terminate()
        _, err = run.communicate(timeout=30)
        ep.close()
    assert run.returncode == 0, err
    for mtype in ("MISSION_CURRENT", "NAV_CONTROLLER_OUTPUT", "GPS_RAW_INT", "VFR_HUD", "SYS_STATUS", "PARAM_VALUE"):
        assert mtype in got, f"no {mtype}; got {sorted(got)}"
    # the autopilot's cross-track error, relayed by the vehicle: the paper's run starts 22 m off the path
    assert max(abs(m.xtrack_error) for m in got["NAV_CONTROLLER_OUTPUT"]) > 10.0
    assert got["GPS_RAW_INT"][-1].fix_type == 3 and got["GPS_RAW_INT"][-1].satellites_visible > 0
    params = {m.param_id: m.param_value for m in got["PARAM_VALUE"]}
    assert params["ASV_M11"] == pytest.approx(25.8) and params["FT_K2"] == pytest.approx(120.0)
    assert {m.param_count for m in got["PARAM_VALUE"]} == {len({m.param_index for m in got["PARAM_VALUE"]})}
    st = got["SYS_STATUS"][-1]
    geofence = 1 << 20  # MAV_SYS_STATUS_GEOFENCE: healthy, so MAVProxy does not announce a breach
    assert st.onboard_control_sensors_health & geofence and st.onboard_control_sensors_present
    severity = {m.text: m.severity for m in got.get("STATUSTEXT", [])}
    assert severity.get("armed") == 6 and severity.get("disarmed") == 6  # INFO, not WARNING
    assert severity.get("FT_K2 is read-only: the mission file sets it") == 4  # WARNING
