"""Hostile and faulty links (the attacks themselves, as real processes on 127.0.0.1): whom the vehicle
obeys, whom the autopilot believes, replays, floods."""

from __future__ import annotations

import csv
import itertools
import math
import re
import signal
import time
from pathlib import Path

import pytest
from conftest import NEAR, PAPER, Station, log_of

from mission.mavlink.endpoint import Endpoint
from tools.run import free_udp_port

pytestmark = pytest.mark.slow

ARM = 400


class Peer:
    """A MAVLink peer listening where asv-sitl sends (udpin), as the autopilot does."""

    def __init__(self, port: int, sysid: int = 1, compid: int = 191) -> None:  # the autopilot's: the boat's sysid
        self.ep = Endpoint(f"udpin:127.0.0.1:{port}", sysid, compid)
        self.got: list = []

    def collect(self, seconds: float) -> list:
        out, deadline = [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.ep.wait(0.02)
            out += self.ep.receive()
        self.got += out
        return out

    def wait_for_vehicle(self, timeout: float = 20.0) -> tuple[str, int]:
        """The vehicle's address (host, port), from its first heartbeat."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(m.get_type() == "HEARTBEAT" for m in self.collect(0.1)):
                return next(iter(self.ep.conn.clients))
        raise AssertionError(f"no vehicle heartbeat within {timeout} s")

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.ep.send(self.ep.mav.command_long_encode(1, 1, cmd, 0, *p))

    def controls(self, surge: float, yaw: float, time_usec: int = 0) -> None:
        self.ep.send(self.ep.mav.hil_actuator_controls_encode(time_usec, [surge, yaw] + [0.0] * 14, 128, 0))

    def acks(self, cmd: int) -> list[int]:
        return [m.result for m in self.got if m.get_type() == "COMMAND_ACK" and m.command == cmd]


def _truth(path: Path) -> list[dict[str, float]]:
    with path.open() as fh:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def test_sitl_obeys_only_the_autopilot_on_its_own_link(spawn, tmp_path: Path) -> None:
    """A stranger (sysid 42) on the autopilot link, and the autopilot's own sysid:compid on the GCS link (as a
    replay would be), can neither arm the boat nor drive it; the autopilot then can; nor can the stranger
    disarm it (only the operator's ground station and the autopilot's system change what the boat does)."""
    port, gcs_port = free_udp_port(), free_udp_port()
    ap = Peer(port)
    replayer = Endpoint(f"udpout:127.0.0.1:{free_udp_port()}", 1, 191)  # the autopilot's own ids
    gcs = Station(gcs_port, sysid=250)
    sitl = spawn("sitl.cli", str(PAPER), "--rerun", "off", "--realtime", "--link", f"udpout:127.0.0.1:{port}",
                 "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--truth", str(tmp_path / "truth.csv"), name="sitl")
    try:
        stranger = Peer(free_udp_port(), sysid=42, compid=1)
        vehicle = ap.wait_for_vehicle()
        gcs.wait_text("vehicle up", 10.0)
        stranger.ep.conn.clients.add(vehicle)  # it sends where the autopilot's replies go
        replayer.conn.destination_addr = next(iter(gcs.ep.conn.clients))  # the vehicle's GCS link
        stranger.command(ARM, 1.0)
        replayer.send(replayer.mav.command_long_encode(1, 1, ARM, 0, 1.0, 0, 0, 0, 0, 0, 0))
        for _ in range(60):  # 1.2 s of driving attempts from both
            stranger.controls(-1.0, 0.75)
            replayer.send(replayer.mav.hil_actuator_controls_encode(0, [1.0, -1.0] + [0.0] * 14, 128, 0))
            time.sleep(0.02)
        ap.collect(0.3)
        assert ap.acks(ARM) == [2]  # MAV_RESULT_DENIED, sent where the vehicle's link sends
        gcs.wait_text("MAV_CMD 400 from 42:1 on the autopilot link refused: only the ground station (sysid 255) "
                      "and the autopilot (sysid 1) change what this boat does", 3.0)
        gcs.wait_text("a command from 1:191 on the gcs link refused: system 1 is this boat's, heard on the "
                      "autopilot link only", 3.0)
        gcs.wait_text("actuator commands from 1:191 on the gcs link refused", 3.0)
        # the autopilot arms and drives; the stranger goes on trying
        ap.command(ARM, 1.0)
        for _ in range(50):
            ap.controls(0.5, 0.0)
            stranger.controls(-1.0, 0.75)
            time.sleep(0.02)
        ap.collect(0.1)
        assert ap.acks(ARM) == [2, 0]
        stranger.command(ARM, 0.0)  # a stranger's disarm would end the operator's run: refused too
        ap.collect(0.3)
        assert ap.acks(ARM) == [2, 0, 2], ap.acks(ARM)  # DENIED, sent where the vehicle's link sends
        time.sleep(0.3)
        assert not any("disarmed" in t for _, t in gcs.texts), gcs.texts
        ap.command(ARM, 0.0)  # the autopilot's own disarm
        gcs.wait_text("disarmed", 3.0)
    finally:
        sitl.send_signal(signal.SIGTERM)
        assert sitl.wait(5) == 0, log_of(sitl)
        for ep in (ap.ep, stranger.ep, replayer):
            ep.close()
        gcs.close()
    rows = _truth(tmp_path / "truth.csv")
    applied = {(r["tau_u"], r["tau_r"]) for r in rows if r["commanded"] == 1.0}
    assert applied == {(100.0, 0.0)}, applied  # only the autopilot's 0.5 of 200 N, never a stranger's
    log = log_of(sitl)
    assert "actuator commands from 42:1 on the autopilot link refused" in log
    assert "2 MAV_CMD 400 from 42:1 on the autopilot link refused" in log.split("stopped after")[1]  # at exit


def _odometry(ep: Endpoint, time_usec: int, x: float, y: float) -> None:
    cov = [float("nan")] + [0.0] * 20
    ep.send(ep.mav.odometry_encode(time_usec, 1, 12, x, y, 0.0, [1.0, 0.0, 0.0, 0.0], 2.0, 0.0, 0.0, 0.0, 0.0,
                                   0.0, cov, cov, 0, 0, 100))


def test_the_autopilot_believes_only_the_vehicle_and_its_clock(spawn, tmp_path: Path) -> None:
    """Forged ODOMETRY while a real-time pair runs, its stamps sniffed from the vehicle's telemetry: from
    another component of the vehicle's system (10^15 us, 30 s ahead), and with the vehicle's own ids (10^15 us,
    30 s ahead, and 25 states 30 ms ahead and 20 m off). The run goes on to its duration on genuine states."""
    port, gcs_port = free_udp_port(), free_udp_port()
    sniffer = Station(gcs_port, sysid=250)
    ap = spawn("autopilot.cli", str(NEAR), "--rerun", "off", "--realtime", "--link", f"udpin:127.0.0.1:{port}",
               "--duration", "8", "--record", str(tmp_path / "ap.csv"), name="autopilot")
    time.sleep(0.3)
    sitl = spawn("sitl.cli", str(NEAR), "--rerun", "off", "--realtime", "--link", f"udpout:127.0.0.1:{port}",
                 "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--exit-on-disarm", name="sitl")
    camera = Endpoint(f"udpout:127.0.0.1:{port}", 1, 197)
    spoof = Endpoint(f"udpout:127.0.0.1:{port}", 1, 1)
    try:
        sniffer.wait_text("armed", 20.0)
        time.sleep(1.0)

        def now_usec() -> int:  # the vehicle's clock, from its own ATTITUDE on the telemetry link
            return sniffer.vehicle_ms * 1000

        assert now_usec() > 0
        for ep in (camera, spoof):
            _odometry(ep, 10**15, 500.0, 500.0)
            _odometry(ep, now_usec() + 30_000_000, 0.0, 0.0)
            time.sleep(0.2)
        for _ in range(25):
            _odometry(spoof, now_usec() + 30_000, 60.0, 60.0)
            time.sleep(0.04)
        assert ap.wait(30) == 0, log_of(ap)
    finally:
        for ep in (camera, spoof):
            ep.close()
        sniffer.close()
    sitl.wait(10)
    log = log_of(ap)
    assert "duration reached" in log, log
    # from their own ports (the usual forger): dropped at the link, whatever ids they give, while the vehicle
    # is heard; the state gates below them are the next test's
    assert re.search(r"[1-9]\d* packets from another address than the peer's \(127\.0\.0\.1:\d+\) dropped", log), log
    assert "failsafe" not in log, log
    with (tmp_path / "ap.csv").open() as fh:
        rows = [(float(r["x"]), float(r["y"])) for r in csv.DictReader(fh)]
    assert len(rows) > 300  # 8 s at 50 Hz, give or take a busy machine's ticks
    jumps = [abs(b[0] - a[0]) + abs(b[1] - a[1]) for a, b in itertools.pairwise(rows)]
    assert max(jumps) < 0.5, max(jumps)  # the controller saw only the boat's own track


def test_forged_states_from_the_vehicles_own_address_are_held_and_never_steered_on(spawn, tmp_path: Path) -> None:
    """A forger on the vehicle's own address (on the path, or spoofing the source): ODOMETRY with the vehicle's
    ids, sent in through the relay the vehicle's traffic comes by. One state 0.4 s ahead and 8 m east (inside
    the outer gate: 8 m < 20 m/s x 0.4 s + 2 m), then ten of them in a row, 20 ms apart and agreeing with each
    other. The genuine stream goes on, so none is believed: the run ends at its duration with no failsafe, and
    the controller's record holds the boat's own track only."""
    from tools.harness.relay import Relay

    ap_port, relay_port, gcs_port = free_udp_port(), free_udp_port(), free_udp_port()
    sniffer = Station(gcs_port, sysid=250)
    relay = Relay(relay_port, ap_port)
    forger = Endpoint(f"udpout:127.0.0.1:{free_udp_port()}", 1, 1)  # only its packing is used: the vehicle's ids
    try:
        ap = spawn("autopilot.cli", str(NEAR), "--rerun", "off", "--realtime", "--link", f"udpin:127.0.0.1:{ap_port}",
                   "--duration", "8", "--record", str(tmp_path / "ap.csv"), name="autopilot")
        time.sleep(0.3)
        spawn("sitl.cli", str(NEAR), "--rerun", "off", "--realtime", "--link", f"udpout:127.0.0.1:{relay_port}",
              "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--exit-on-disarm", name="sitl")
        sniffer.wait_text("armed", 20.0)
        time.sleep(1.0)

        def forged(usec: int, x: float, y: float) -> bytes:
            cov = [float("nan")] + [0.0] * 20
            return bytes(forger.mav.odometry_encode(usec, 1, 12, x, y, 0.0, [1.0, 0.0, 0.0, 0.0], 2.0, 0.0, 0.0,
                                                    0.0, 0.0, 0.0, cov, cov, 0, 0, 100).pack(forger.mav))

        x0, y0 = sniffer.position  # where the boat is (its telemetry, 10 Hz)
        relay.inject(forged(sniffer.vehicle_ms * 1000 + 400_000, x0, y0 + 8.0))
        time.sleep(1.5)
        x0, y0 = sniffer.position
        t = sniffer.vehicle_ms * 1000 + 400_000
        for k in range(10):
            relay.inject(forged(t + 20_000 * k, x0 + 0.04 * k, y0 + 8.0))
            time.sleep(0.02)
        assert ap.wait(30) == 0, log_of(ap)
    finally:
        relay.close()
        forger.close()
        sniffer.close()
    log = log_of(ap)
    assert "duration reached" in log and "failsafe" not in log, log
    assert "state held: " in log, log  # seen, and not believed
    with (tmp_path / "ap.csv").open() as fh:
        rows = [(float(r["x"]), float(r["y"])) for r in csv.DictReader(fh)]
    jumps = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(rows)]
    assert max(jumps) < 0.5, max(jumps)  # not one tick on a forged state


def test_a_heartbeat_spray_with_the_vehicles_ids_from_another_port_takes_nothing(spawn, tmp_path: Path) -> None:
    """A stranger sends HEARTBEATs as the vehicle (1:1) from its own port, 1,000 a second for 5 s, while a
    real-time pair runs. The autopilot's replies stay with the vehicle's address: the stranger gets no command
    and no disarm, and the run ends as a clean one, at its duration."""
    import socket

    port = free_udp_port()
    ap = spawn("autopilot.cli", str(NEAR), "--rerun", "off", "--realtime", "--link", f"udpin:127.0.0.1:{port}",
               "--duration", "8", name="autopilot")
    time.sleep(0.3)
    spawn("sitl.cli", str(NEAR), "--rerun", "off", "--realtime", "--link", f"udpout:127.0.0.1:{port}",
          "--gcs", "none", "--exit-on-disarm", name="sitl")
    mav = Endpoint(f"udpout:127.0.0.1:{free_udp_port()}", 1, 1)
    hb = bytes(mav.mav.heartbeat_encode(11, 0, 128, 0, 4).pack(mav.mav))  # an armed surface boat's
    mav.close()
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    stranger.setblocking(False)
    got = 0
    try:
        deadline = time.monotonic() + 20
        while "armed" not in log_of(ap) and time.monotonic() < deadline:
            time.sleep(0.05)
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end:
            stranger.sendto(hb, ("127.0.0.1", port))
            time.sleep(0.001)
            while True:
                try:
                    stranger.recvfrom(65535)
                except BlockingIOError:
                    break
                got += 1
        assert ap.wait(30) == 0, log_of(ap)
    finally:
        stranger.close()
    assert got == 0
    log = log_of(ap)
    assert "duration reached" in log and "failsafe" not in log, log
    assert "dropped while it was heard" in log, log


def test_a_lost_answer_in_lockstep_costs_a_resend_not_a_failsafe(spawn, tmp_path: Path) -> None:
    """3 % of datagrams lost both ways in lockstep: the vehicle resends an unanswered state after 50 ms, and the
    autopilot answers a resent state again with the same command (the state it answered is the same), so no
    step runs on the zero-thrust failsafe."""
    from tools.harness.relay import Relay

    ap_port, relay_port = free_udp_port(), free_udp_port()
    relay = Relay(relay_port, ap_port, loss=0.03, seed=7)
    try:
        ap = spawn("autopilot.cli", str(NEAR), "--rerun", "off", "--lockstep", "--link", f"udpin:127.0.0.1:{ap_port}",
                   "--record", str(tmp_path / "ap.csv"), name="autopilot")
        time.sleep(0.3)
        sitl = spawn("sitl.cli", str(NEAR), "--rerun", "off", "--lockstep", "--link",
                     f"udpout:127.0.0.1:{relay_port}", "--gcs", "none", "--exit-on-disarm",
                     "--truth", str(tmp_path / "truth.csv"), name="sitl")
        assert ap.wait(120) == 0, log_of(ap)
        assert sitl.wait(30) == 0, log_of(sitl)
    finally:
        relay.close()
    assert relay.lost > 10, relay.lost  # the fault was there
    log = log_of(ap)
    # each lost datagram was a 0.25 s stale-state failsafe before the resends; now none is, but a machine busy
    # with other jobs may stall a process for 0.25 s by itself (seen once in a full suite on 2 cores, 3 workers),
    # so one failsafe is the machine's, more than one would be the losses'
    assert log.count("failsafe: no vehicle state") <= 1 < relay.lost, log
    resent = int(log.split(" resent states answered again")[0].rsplit(", ", 1)[1])
    assert resent > 0, log
    rows = _truth(tmp_path / "truth.csv")
    armed = [r for r in rows if r["armed"] == 1.0]
    assert len(armed) >= 599 and all(r["commanded"] == 1.0 for r in armed[:-1])  # every armed step driven


def test_a_port_spray_gets_no_replies_and_a_flood_does_not_freeze_the_loop(spawn, tmp_path: Path) -> None:
    """While a real-time pair runs: 200 strangers (one socket each, as a spoofed port spray) send the autopilot's
    listening port a heartbeat each, and then 65 kB random datagrams come at 400 a second for 3 s (26 MB/s).
    No stranger gets a reply (the reply list holds the vehicle only), and the loop runs on time to the end."""
    import os
    import socket

    port = free_udp_port()
    ap = spawn("autopilot.cli", str(NEAR), "--rerun", "off", "--realtime", "--link", f"udpin:127.0.0.1:{port}",
               "--duration", "7", name="autopilot")
    time.sleep(0.3)
    sitl = spawn("sitl.cli", str(NEAR), "--rerun", "off", "--realtime", "--link", f"udpout:127.0.0.1:{port}",
                 "--gcs", "none", "--exit-on-disarm", name="sitl")
    strangers: list[socket.socket] = []
    try:
        deadline = time.monotonic() + 20
        while "armed" not in log_of(ap) and time.monotonic() < deadline:
            time.sleep(0.05)
        mav = Endpoint(f"udpout:127.0.0.1:{port}", 250, 190)
        hb = bytes(mav.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav.mav))  # a ground station's heartbeat
        mav.close()
        for _ in range(200):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            s.sendto(hb, ("127.0.0.1", port))
            strangers.append(s)
        flood = strangers[0]
        blob = os.urandom(65000)
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            for _ in range(4):
                try:
                    flood.sendto(blob, ("127.0.0.1", port))
                except BlockingIOError:
                    pass
            time.sleep(0.01)
        assert ap.wait(30) == 0, log_of(ap)
        replies = 0
        for s in strangers:
            while True:
                try:
                    s.recvfrom(65535)
                except BlockingIOError:
                    break
                replies += 1
    finally:
        for s in strangers:
            s.close()
    sitl.wait(10)
    log = log_of(ap)
    assert replies == 0, replies
    assert "duration reached" in log and "failsafe" not in log, log
    assert "datagrams over 8192 bytes dropped unparsed" in log, log


def test_the_fence_follows_the_runs_duration(tmp_path: Path) -> None:
    """asv-run paper --duration 200: the fence's default range is drawn about the path the run can reach in
    200 s, not the file's 160 s (which fence-stopped it at 185.8 s, 420.3 m from the origin, limit 420 m)."""
    import json

    from tools.run import main as run_main

    out = tmp_path / "run"
    assert run_main([str(PAPER), "--lockstep", "--duration", "200", "--out", str(out), "--rerun", "off"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["steps"] == 10000 and "duration reached" in m["ended_by"], m


def test_a_restarted_autopilot_resumes_at_the_nearest_path_point(spawn, tmp_path: Path) -> None:
    """The boat is 50 m along the path from the mission's start when the autopilot starts (as after a restart
    mid-run): it resumes there. Before, it restarted the path from the mission's start, far behind the boat,
    and tripped the fence on its first tick."""
    text = NEAR.read_text()
    moved = tmp_path / "moved.toml"  # the vessel's world: the boat by the path point theta = 70, on course
    moved.write_text(text.replace("x = 29.0930", "x = 76.5699").replace("y = 21.0", "y = 70.5")
                     .replace("psi = 1.0", "psi = 0.52"))
    assert moved.read_text() != text
    port = free_udp_port()
    ap = spawn("autopilot.cli", str(NEAR), "--rerun", "off", "--lockstep", "--link", f"udpin:127.0.0.1:{port}",
               "--record", str(tmp_path / "ap.csv"), name="autopilot")
    time.sleep(0.3)
    sitl = spawn("sitl.cli", str(moved), "--rerun", "off", "--lockstep", "--link", f"udpout:127.0.0.1:{port}",
                 "--gcs", "none", "--exit-on-disarm", name="sitl")
    assert ap.wait(60) == 0, log_of(ap)
    sitl.wait(10)
    log = log_of(ap)
    assert "from the mission's start: resuming at the path point nearest it (theta = 70." in log, log
    with (tmp_path / "ap.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert abs(float(rows[0]["y_e"])) < 1.0 and abs(float(rows[-1]["y_e"])) < 0.2
    assert 70.0 < float(rows[0]["theta"]) < 71.0
