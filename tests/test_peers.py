"""Third-party peers see the SITL vehicle as a standard MAVLink boat (neither tool was written here)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import PAPER, ROOT, log_of, read_or_empty

from mission.geodesy import ned_to_geodetic
from mission.load import load
from mission.mavlink.endpoint import Endpoint
from sitl.parameters import mission_params
from tools.run import free_udp_port

pytestmark = pytest.mark.slow


def test_mavproxy_sees_the_vehicle_and_its_position(spawn, tmp_path: Path) -> None:
    gcs, fwd = free_udp_port(), free_udp_port()
    listener = Endpoint(f"udpin:127.0.0.1:{fwd}", 250, 1)
    sitl = spawn("sitl.cli", str(PAPER), "--rerun", "off", "--realtime", "--link", f"udpout:127.0.0.1:{free_udp_port()}",
                 "--gcs", f"udpout:127.0.0.1:{gcs}", name="sitl")
    log = (tmp_path / "mavproxy.log").open("w")
    mp = subprocess.Popen(
        [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{gcs}", f"--out=udpout:127.0.0.1:{fwd}",
         "--non-interactive", "--daemon", "--default-modules=param,fence", f"--state-basedir={tmp_path}"],
        cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT,
    )
    try:
        positions = []
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and (len(positions) < 5 or "parameters" not in read_or_empty(tmp_path / "mavproxy.log")):
            listener.wait(0.1)
            positions += [m for m in listener.receive()
                          if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 1]
    finally:
        mp.terminate()
        try:
            mp.wait(5)
        except subprocess.TimeoutExpired:
            mp.kill()
            mp.wait()
        log.close()
        listener.close()
    text = (tmp_path / "mavproxy.log").read_text()
    assert "Detected vehicle 1:1" in text, text
    n = len(mission_params(load(PAPER)))
    assert f"Received {n} parameters" in text, text  # MAVProxy's parameter fetch completes
    assert "fence breach" not in text, text  # SYS_STATUS: the geofence bit is healthy
    assert positions, "MAVProxy forwarded no GLOBAL_POSITION_INT of system 1"
    m = load(PAPER)
    lat, lon = ned_to_geodetic(m.start.x, m.start.y, m.origin.lat, m.origin.lon)
    assert positions[0].lat == pytest.approx(lat * 1e7, abs=2000)  # within ~0.2 m: the boat drifts a little
    assert positions[0].lon == pytest.approx(lon * 1e7, abs=2000)
    assert sitl.poll() is None, log_of(sitl)


def test_mavsdk_reads_position_and_attitude(spawn) -> None:
    gcs = free_udp_port()
    spawn("sitl.cli", str(PAPER), "--rerun", "off", "--realtime", "--link", f"udpout:127.0.0.1:{free_udp_port()}",
          "--gcs", f"udpout:127.0.0.1:{gcs}", name="sitl")
    probe = subprocess.run([sys.executable, str(ROOT / "tests" / "mavsdk_probe.py"), str(gcs)],
                           capture_output=True, text=True, timeout=60)
    assert probe.returncode == 0, probe.stderr[-2000:]
    got = json.loads(probe.stdout.strip().splitlines()[-1])
    m = load(PAPER)
    lat, lon = ned_to_geodetic(m.start.x, m.start.y, m.origin.lat, m.origin.lon)
    assert got["lat"] == pytest.approx(lat, abs=1e-5) and got["lon"] == pytest.approx(lon, abs=1e-5)
    assert got["alt"] == pytest.approx(m.origin.alt, abs=0.1)
    assert math.isfinite(got["yaw"]) and abs(got["roll"]) < 1e-6 and abs(got["pitch"]) < 1e-6
