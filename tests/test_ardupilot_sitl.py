"""The autopilot against real ArduPilot Rover SITL (the ardurover binary) flying this project's vessel as its JSON
physics, over MAVLink on 127.0.0.1. The binary is found through $ARDUPILOT_SITL or shared/ardupilot/ardurover
beside the repository; without it these tests are skipped, and say why. Processes are stopped by their pids."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, Station
from pymavlink.dialects.v20 import common as mavlink2

from tools.run import free_udp_port
from tools.run import main as run_main


def _ardurover() -> str | None:
    for candidate in (os.environ.get("ARDUPILOT_SITL"), str(ROOT.parent / "shared" / "ardupilot" / "ardurover")):
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return candidate
    return None


ARDUROVER = _ardurover()
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(ARDUROVER is None, reason="no ArduPilot SITL binary: set ARDUPILOT_SITL to an ardurover "
                                                 "built with ./waf configure --board sitl && ./waf rover"),
]
BLUEBOAT = ROOT / "mission" / "examples" / "blueboat.toml"
HOLD = 4


def test_the_blueboat_flies_under_real_ardupilot_and_its_tlog_replays(tmp_path: Path) -> None:
    from tools.replay import main as replay_main

    out = tmp_path / "run"
    code = run_main([str(BLUEBOAT), "--vehicle", "ardupilot-rover", "--ardupilot", str(ARDUROVER), "--speedup", "2",
                     "--duration", "40", "--out", str(out), "--rerun", "off", "--gcs", "none"])
    log = (out / "autopilot.log").read_text()
    assert code == 0, log[-3000:]
    assert "telemetry: state at" in log and "the vehicle's pre-arm checks pass" in log, log
    assert "malformed datagrams dropped" in log and " 0 malformed datagrams dropped" in log  # ArduPilot's dialect
    m = json.loads((out / "metrics.json").read_text())
    assert m["steps"] > 1500 and m["rms_ye"] < 1.0, m  # bounded; the figures are the benchmark's (docs/real-boat.md)
    truth = (out / "truth.csv").read_text().splitlines()
    assert len(truth) > 1000  # the physics logged the run
    assert replay_main([str(out / "autopilot.tlog"), "--mission", str(BLUEBOAT), "-o", str(tmp_path / "r.rrd")]) == 0


def test_an_operators_hold_stops_the_autopilot_under_real_ardupilot(tmp_path: Path) -> None:
    gcs_port = free_udp_port()
    op = Station(gcs_port, sysid=250)
    out = tmp_path / "run"
    run = subprocess.Popen([sys.executable, "-m", "tools.run", str(BLUEBOAT), "--vehicle", "ardupilot-rover",
                            "--ardupilot", str(ARDUROVER), "--speedup", "2", "--duration", "120", "--out", str(out),
                            "--rerun", "off", "--gcs", f"udpout:127.0.0.1:{gcs_port}"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, start_new_session=True)
    try:
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline and "asv-autopilot: armed" not in _read(out / "autopilot.log"):
            assert run.poll() is None, run.communicate()
            time.sleep(0.2)
        time.sleep(2.0)  # steering
        op.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, HOLD)
        _, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGINT)
            run.wait(30)
        op.close()
    assert run.returncode == 7, err
    assert "operator took over: the boat is now in HOLD" in _read(out / "autopilot.log")


def _read(path: Path) -> str:
    try:
        return path.read_text()
    except OSError:
        return ""
