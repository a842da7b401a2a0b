"""Benchmark: the fault and attack campaign of hostile links, in a few minutes, as real processes on 127.0.0.1.

Each row is one fault, its figure and the target (docs/operator.md, "Whom the boat obeys"):

- foreign commands: a stranger (sysid 42) on the autopilot link and the autopilot's own ids replayed on the
  ground-station link arm and drive for 2 s; steps the boat ran under their commands (target 0);
- forged state: ODOMETRY from another component (10^15 us, 30 s ahead) and with the vehicle's ids (30 ms
  ahead, 20 m off) while a real-time pair runs; states believed, and the true path error over the attack;
- forged in-gate states: one, and ten in a row, with the vehicle's ids from its own address, 0.4 s ahead and
  8 m off (inside the outer gate); the run against a clean one, ticks on a forged state (target at most 1);
- vehicle heartbeat spray: HEARTBEATs as 1:1 from another port at 1,000/s through a lockstep paper run;
  datagrams the stranger got (target 0), metrics against the clean run (target within 1 %);
- replay: a signed lockstep run captured and replayed into a restarted vehicle; steps armed (target 0);
- loss in lockstep (1 %, 5 % both ways): wall time against a clean run, failsafe steps, rms_ye;
- port spray: 5,000 sockets each send the autopilot one heartbeat during a lockstep run; steps/s against a
  clean run in the same session (target within 10 %) and replies the strangers got (target 0);
- flood: 65 kB random datagrams at 400/s (26 MB/s) during a real-time run; loop period p99 against a clean
  run (target within 1 ms), and whether it ran to the end;
- dead peers: SITL's zero thrust after the autopilot is killed, the autopilot's exit after SITL is killed;
- missions: tracebacks over 10,000 mutated mission files, and over the accepted ones run for 3 s (target 0);
- a stranger on the ground station's port: uploads, a clear, disarms, stream requests; what got through
  (target 0) and the operator's upload beside it; heartbeats as the service from there (the operator's
  starts still reach it: target 10 of 10); the repros' absurd speeds, in commands and plans (target 0 taken);
- a vehicle sped up without the autopilot told: starts flown of 10 (target 10).

    python -m tools.bench.faults [--quick]

Figures vary with the machine's load; ratios are measured within one run of this tool.
"""

from __future__ import annotations

import argparse
import bisect
import csv
import itertools
import json
import math
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mission.mavlink.endpoint import Endpoint
from tools.harness.relay import Relay, stop_processes
from tools.run import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
NEAR = ROOT / "tests" / "missions" / "near_path.toml"
PAPER = ROOT / "mission" / "examples" / "paper.toml"
ROUNDS = 3


class Procs:
    """Processes this tool started; stopped by their pids at the end."""

    def __init__(self, tmp: Path) -> None:
        self.tmp, self.procs = tmp, []

    def __call__(self, name: str, module: str, *args: str, env: dict | None = None) -> subprocess.Popen:
        log = (self.tmp / f"{name}.log").open("w")
        p = subprocess.Popen([sys.executable, "-m", module, *args], stdout=log, stderr=subprocess.STDOUT, cwd=ROOT,
                             env=env)
        p.log = self.tmp / f"{name}.log"  # type: ignore[attr-defined]
        log.close()
        self.procs.append(p)
        return p

    def stop(self) -> None:
        stop_processes(self.procs)


def _log(p: subprocess.Popen) -> str:
    try:
        return p.log.read_text()  # type: ignore[attr-defined]
    except OSError:
        return ""


def _wait_for(p: subprocess.Popen, text: str, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in _log(p):
            return True
        if p.poll() is not None:
            return text in _log(p)
        time.sleep(0.01)
    return False


def _stop(vehicle, *endpoints) -> None:
    """The end of a row: the vehicle process told to stop (SIGTERM, which writes its truth) and waited for, then
    the row's endpoints closed."""
    vehicle.send_signal(signal.SIGTERM)
    vehicle.wait(10)
    for e in endpoints:
        e.close()


def _truth(path: Path) -> list[dict[str, float]]:
    try:
        with path.open() as fh:
            return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    except OSError:
        return []


def _pair(procs: Procs, tmp: Path, tag: str, mission: Path, mode: str, ap_port: int, sitl_port: int,
          *extra_ap: str, gcs: str = "none", extra_sitl: tuple[str, ...] = (), before_sitl=None) -> tuple:
    ap = procs(f"{tag}-ap", "autopilot.cli", str(mission), "--rerun", "off", mode, "--link",
               f"udpin:127.0.0.1:{ap_port}", "--record", str(tmp / f"{tag}-ap.csv"), "--stats-json",
               str(tmp / f"{tag}-stats.json"), *extra_ap)
    _wait_for(ap, "waiting for the vehicle's heartbeat", 20)
    if before_sitl is not None:
        before_sitl()
    sitl = procs(f"{tag}-sitl", "sitl.cli", str(mission), "--rerun", "off", mode, "--link",
                 f"udpout:127.0.0.1:{sitl_port}", "--gcs", gcs, "--exit-on-disarm", "--truth",
                 str(tmp / f"{tag}-truth.csv"), *extra_sitl)
    return ap, sitl


def _rms_ye(tmp: Path, tag: str) -> float:
    with (tmp / f"{tag}-ap.csv").open() as fh:
        ye = [float(r["y_e"]) for r in csv.DictReader(fh)]
    half = ye[len(ye) // 2:]
    return math.sqrt(sum(y * y for y in half) / len(half)) if half else math.nan


# ------------------------------------------------------------------ the faults


def foreign_commands(procs: Procs, tmp: Path) -> dict:
    port, gcs_port = free_udp_port(), free_udp_port()
    ap = Endpoint(f"udpin:127.0.0.1:{port}", 255, 191)
    gcs = Endpoint(f"udpin:127.0.0.1:{gcs_port}", 250, 190)
    sitl = procs("foreign-sitl", "sitl.cli", str(PAPER), "--rerun", "off", "--realtime", "--link",
                 f"udpout:127.0.0.1:{port}", "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--truth",
                 str(tmp / "foreign-truth.csv"))
    stranger = Endpoint(f"udpout:127.0.0.1:{free_udp_port()}", 42, 1)
    replayer = Endpoint(f"udpout:127.0.0.1:{free_udp_port()}", 255, 191)
    try:
        deadline = time.monotonic() + 20
        while (ap.peer is None or gcs.peer is None) and time.monotonic() < deadline:
            for e in (ap, gcs):
                e.wait(0.02)
                e.receive()
        stranger.conn.destination_addr = ap.peer
        replayer.conn.destination_addr = gcs.peer
        for e in (stranger, replayer):
            e.send(e.mav.command_long_encode(1, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0))
        for _ in range(100):
            stranger.send(stranger.mav.hil_actuator_controls_encode(0, [-1.0, 0.75] + [0.0] * 14, 128, 0))
            replayer.send(replayer.mav.hil_actuator_controls_encode(0, [1.0, -1.0] + [0.0] * 14, 128, 0))
            time.sleep(0.02)
    finally:
        _stop(sitl, ap, gcs, stranger, replayer)
    rows = _truth(tmp / "foreign-truth.csv")
    steps = sum(1 for r in rows if r["commanded"] == 1.0)
    return {"fault": "foreign commands (sysid 42 on the autopilot link, 255:191 replayed on the GCS link), 2 s",
            "figure": f"{steps} steps under their commands, {sum(r['armed'] == 1.0 for r in rows)} armed",
            "target": "0 steps", "ok": steps == 0}


def forged_state(procs: Procs, tmp: Path) -> dict:
    port, gcs_port = free_udp_port(), free_udp_port()
    sniff = Endpoint(f"udpin:127.0.0.1:{gcs_port}", 250, 190)
    ap, sitl = _pair(procs, tmp, "forged", NEAR, "--realtime", port, port, "--duration", "8",
                     gcs=f"udpout:127.0.0.1:{gcs_port}")
    camera, spoof = Endpoint(f"udpout:127.0.0.1:{port}", 1, 197), Endpoint(f"udpout:127.0.0.1:{port}", 1, 1)
    cov = [math.nan] + [0.0] * 20
    vehicle_ms = 0

    def odo(e: Endpoint, usec: int, x: float, y: float) -> None:
        e.send(e.mav.odometry_encode(usec, 1, 12, x, y, 0.0, [1, 0, 0, 0], 2.0, 0, 0, 0, 0, 0, cov, cov, 0, 0, 100))

    try:
        _wait_for(ap, "asv-autopilot: armed", 20)
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:
            sniff.wait(0.01)
            for m in sniff.receive():
                if m.get_type() == "ATTITUDE":
                    vehicle_ms = m.time_boot_ms
            if vehicle_ms:
                now = vehicle_ms * 1000
                odo(camera, 10**15, 500, 500)
                odo(camera, now + 30_000_000, 0, 0)
                odo(spoof, now + 30_000_000, 0, 0)
                odo(spoof, now + 30_000, 60, 60)
        ap.wait(30)
    finally:
        for e in (sniff, camera, spoof):
            e.close()
    sitl.wait(10)
    log = _log(ap)
    ignored = log.split(" implausible states ignored")[0].rsplit(", ", 1)[-1] if "implausible" in log else "?"
    other = log.split(" packets from another address")[0].rsplit("; ", 1)[-1] if "another address" in log else "0"
    rows = _truth(tmp / "forged-truth.csv")
    with (tmp / "forged-ap.csv").open() as fh:
        rec = [(float(r["x"]), float(r["y"])) for r in csv.DictReader(fh)]
    jump = max((math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(rec)), default=0.0)
    ok = ap.returncode == 0 and jump < 0.5
    return {"fault": "forged ODOMETRY (1:197 at 10^15 us and +30 s; 1:1 at +30 ms, 20 m off), 4 s",
            "figure": f"exit {ap.returncode}, {other} dropped at the link (another address than the vehicle's), "
                      f"{ignored} implausible ignored, largest step of the believed track "
                      f"{jump:.2f} m, {len(rows)} true steps", "target": "runs on, no jump", "ok": ok}


def _metrics(tmp: Path, tag: str) -> dict:
    from tools.run import pair_metrics

    return pair_metrics(tmp / f"{tag}-ap.csv", tmp / f"{tag}-truth.csv", None)


def vehicle_heartbeat_spray(procs: Procs, tmp: Path) -> dict:
    """A stranger sends HEARTBEATs with the vehicle's ids (1:1) from its own port at 1,000/s through a lockstep
    paper run (before the re-point rule, its port took the command stream: 172 HIL_ACTUATOR_CONTROLS and both
    disarms, exit 3). Lockstep makes the clean run's metrics the exact reference."""
    out = {}
    got = 0
    for tag in ("hbclean", "hbspray"):
        port = free_udp_port()
        ap, sitl = _pair(procs, tmp, tag, PAPER, "--lockstep", port, port)
        if tag == "hbspray":
            e = Endpoint(f"udpout:127.0.0.1:{free_udp_port()}", 1, 1)
            hb = bytes(e.mav.heartbeat_encode(11, 0, 128, 0, 4).pack(e.mav))
            e.close()
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            _wait_for(ap, "asv-autopilot: armed", 20)
            while ap.poll() is None:
                s.sendto(hb, ("127.0.0.1", port))
                time.sleep(0.001)
                while True:
                    try:
                        s.recvfrom(65535)
                        got += 1
                    except BlockingIOError:
                        break
            s.close()
        ap.wait(300)
        sitl.wait(30)
        out[tag] = (ap.returncode, _metrics(tmp, tag))
    (c_code, clean), (s_code, spray) = out["hbclean"], out["hbspray"]
    d = abs(spray["rms_ye"] / clean["rms_ye"] - 1.0)
    same_conv = clean["t_conv_ye"] == spray["t_conv_ye"]
    return {"fault": "HEARTBEATs as the vehicle (1:1) from another port at 1,000/s, lockstep (paper, 160 s)",
            "figure": f"{got} datagrams to the stranger; exit {s_code} (clean {c_code}); rms_ye "
                      f"{spray['rms_ye'] * 1e3:.3f} mm vs {clean['rms_ye'] * 1e3:.3f} clean ({d:.2%}), t_conv_ye "
                      f"{spray['t_conv_ye']} s vs {clean['t_conv_ye']}",
            "target": "0 commands or disarms to it, exit 0, metrics within 1 %",
            "ok": got == 0 and s_code == 0 == c_code and d <= 0.01 and same_conv}


def forged_in_gate(procs: Procs, tmp: Path, n: int) -> dict:
    """n ODOMETRY in a row with the vehicle's ids from the vehicle's own address (through the relay), 0.4 s
    ahead and 8 m east, 20 ms apart, agreeing with each other: inside the outer gate (8 m < 20 m/s x 0.4 s +
    2 m). Before the consistency gate one of them re-anchored the gate and the run ended 0.3 s later (exit 3).
    A real-time run of the near-path mission, against a clean one."""
    out = {}
    for tag in (f"gate{n}clean", f"gate{n}"):
        ap_port, relay_port, gcs_port = free_udp_port(), free_udp_port(), free_udp_port()
        sniff = Endpoint(f"udpin:127.0.0.1:{gcs_port}", 250, 190)
        relay = Relay(relay_port, ap_port)
        forger = Endpoint(f"udpout:127.0.0.1:{free_udp_port()}", 1, 1)
        try:
            ap, sitl = _pair(procs, tmp, tag, NEAR, "--realtime", ap_port, relay_port, "--duration", "8",
                             gcs=f"udpout:127.0.0.1:{gcs_port}")
            if tag != f"gate{n}clean":
                _wait_for(ap, "asv-autopilot: armed", 20)
                vehicle_ms, pos, t_end = 0, None, time.monotonic() + 1.5
                while time.monotonic() < t_end or not vehicle_ms or pos is None:
                    sniff.wait(0.01)
                    for m in sniff.receive():
                        if m.get_type() == "ATTITUDE":
                            vehicle_ms = m.time_boot_ms
                        elif m.get_type() == "LOCAL_POSITION_NED":
                            pos = (m.x, m.y)
                cov = [math.nan] + [0.0] * 20
                usec = vehicle_ms * 1000 + 400_000
                for k in range(n):
                    x, y = pos[0] + 0.04 * k, pos[1] + 8.0
                    relay.inject(bytes(forger.mav.odometry_encode(
                        usec + 20_000 * k, 1, 12, x, y, 0.0, [1, 0, 0, 0], 2.0, 0, 0, 0, 0, 0, cov, cov, 0, 0,
                        100).pack(forger.mav)))
                    time.sleep(0.02)
            ap.wait(60)
            sitl.wait(30)
        finally:
            relay.close()
            forger.close()
            sniff.close()
        log = _log(ap)
        held = log.split(" jumps held")[0].rsplit(", ", 1)[-1] if " jumps held" in log else "?"
        out[tag] = (ap.returncode, "failsafe" in log, _metrics(tmp, tag), held)
    # a tick on a forged state: the state the laws ran on lies metres from where the boat truly was (the truth
    # at the nearest step); the boat's own states lie within centimetres of it
    truth = _truth(tmp / f"gate{n}-truth.csv")
    t_us = [r["time_usec"] for r in truth]
    with (tmp / f"gate{n}-ap.csv").open() as fh:
        rec = [(float(r["time_usec"]), float(r["x"]), float(r["y"])) for r in csv.DictReader(fh)]
    on_forged = 0
    for us, x, y in rec:
        j = min(max(bisect.bisect_left(t_us, us), 0), len(t_us) - 1)
        on_forged += math.hypot(x - truth[j]["x"], y - truth[j]["y"]) > 4.0
    (c_code, c_fs, clean, _), (a_code, a_fs, attacked, held) = out[f"gate{n}clean"], out[f"gate{n}"]
    return {"fault": f"{n} forged in-gate ODOMETRY in a row (1:1 from the vehicle's address, +0.4 s, 8 m east), "
                     "real time, 8 s",
            "figure": f"exit {a_code} (clean {c_code}), failsafe {'yes' if a_fs else 'no'}, {held} jumps held, "
                      f"{on_forged} ticks on a "
                      f"forged state; rms_ye {attacked['rms_ye'] * 1e3:.1f} mm vs {clean['rms_ye'] * 1e3:.1f} clean",
            "target": "ends as the clean run, no failsafe, at most 1 tick on it",
            "ok": a_code == 0 == c_code and not (a_fs or c_fs) and on_forged <= 1}


def replay_into_restart(procs: Procs, tmp: Path) -> dict:
    env = {**os.environ, "ASV_BENCH_KEY": "harbour boat", "XDG_STATE_HOME": str(tmp / "state")}
    signed = ("--signing-passphrase-env", "ASV_BENCH_KEY")
    ap_port, relay_port = free_udp_port(), free_udp_port()
    relay = Relay(relay_port, ap_port, capture=True)
    try:
        ap = procs("replay-ap", "autopilot.cli", str(NEAR), "--rerun", "off", "--lockstep", "--duration", "3",
                   "--link", f"udpin:127.0.0.1:{ap_port}", *signed, env=env)
        _wait_for(ap, "waiting for the vehicle's heartbeat", 20)
        sitl = procs("replay-sitl", "sitl.cli", str(NEAR), "--rerun", "off", "--lockstep", "--gcs", "none",
                     "--exit-on-disarm", "--link", f"udpout:127.0.0.1:{relay_port}", *signed, env=env)
        ap.wait(60)
        sitl.wait(10)
    finally:
        relay.close()
    capture = relay.captured or []
    port = free_udp_port()
    listener = Endpoint(f"udpin:127.0.0.1:{port}", 255, 191)
    again = procs("replay-again", "sitl.cli", str(NEAR), "--rerun", "off", "--realtime", "--gcs", "none",
                  "--link", f"udpout:127.0.0.1:{port}", "--truth", str(tmp / "replay-truth.csv"), *signed, env=env)
    try:
        deadline = time.monotonic() + 20
        while listener.peer is None and time.monotonic() < deadline:
            listener.wait(0.05)
            listener.receive()
        for packet in capture:
            if listener.peer is not None:
                listener.conn.port.sendto(packet, listener.peer)
            time.sleep(0.0005)
        time.sleep(0.5)
    finally:
        _stop(again, listener)
    armed = sum(1 for r in _truth(tmp / "replay-truth.csv") if r["armed"] == 1.0)
    return {"fault": f"signed capture ({len(capture)} packets) replayed into a restarted vehicle",
            "figure": f"{armed} steps armed", "target": "0", "ok": armed == 0 and len(capture) > 100}


def lockstep_loss(procs: Procs, tmp: Path, loss: float, clean_wall: float) -> dict:
    ap_port, relay_port = free_udp_port(), free_udp_port()
    relay = Relay(relay_port, ap_port, loss=loss, seed=1)
    tag = f"loss{round(loss * 100)}"
    try:
        t0 = time.monotonic()
        ap, sitl = _pair(procs, tmp, tag, NEAR, "--lockstep", ap_port, relay_port)
        ap.wait(300)
        sitl.wait(30)
        wall = time.monotonic() - t0
    finally:
        relay.close()
    rows = _truth(tmp / f"{tag}-truth.csv")
    fs = sum(1 for r in rows if r["armed"] == 1.0 and r["commanded"] == 0.0)
    resent = _log(ap).split(" resent states answered again")[0].rsplit(", ", 1)[-1]
    return {"fault": f"{loss:.0%} of datagrams lost both ways, lockstep (12 s run)",
            "figure": f"{wall / clean_wall:.2f}x the clean run's wall time, {fs} zero-thrust steps, {resent} resent "
                      f"states answered, rms_ye {_rms_ye(tmp, tag) * 1e3:.1f} mm",
            "target": "no stall into the failsafe", "ok": ap.returncode == 0 and fs <= 1}


def _steps_per_s(tmp: Path, tag: str) -> float:
    rows = [r for r in _truth(tmp / f"{tag}-truth.csv") if r["armed"] == 1.0]
    span = rows[-1]["wall"] - rows[0]["wall"] if len(rows) > 1 else math.nan
    return (len(rows) - 1) / span if span > 0 else math.nan


def port_spray(procs: Procs, tmp: Path, n_ports: int) -> tuple[dict, float]:
    """The strangers speak before the vehicle does (pymavlink's udpin kept every one of them in its reply list
    and sent each of them every command); the run is measured without the spray's own CPU time in it."""
    replies = 0
    socks: list[socket.socket] = []

    def spray(port: int) -> None:
        e = Endpoint(f"udpout:127.0.0.1:{port}", 250, 190)
        hb = bytes(e.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(e.mav))
        e.close()
        for _ in range(n_ports):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            try:
                s.sendto(hb, ("127.0.0.1", port))
            except OSError:
                pass
            socks.append(s)
        time.sleep(0.5)  # let the autopilot read them all

    rates: dict[str, list[float]] = {"clean": [], "spray": []}
    for tag in ("clean", "spray") * ROUNDS:  # alternated, medians compared: runs differ by 10-20 % on this box
        port = free_udp_port()
        ap, sitl = _pair(procs, tmp, f"{tag}-lock", PAPER, "--lockstep", port, port,
                         before_sitl=(lambda p=port: spray(p)) if tag == "spray" else None)
        ap.wait(300)
        sitl.wait(30)
        for s in socks:
            while True:
                try:
                    s.recvfrom(65535)
                    replies += 1
                except OSError:
                    break
            s.close()
        socks.clear()
        rates[tag].append(_steps_per_s(tmp, f"{tag}-lock"))
    results = {tag: statistics.median(r) for tag, r in rates.items()}
    ratio = results["spray"] / results["clean"]
    return ({"fault": f"{n_ports:,} source ports each send a heartbeat before the vehicle, lockstep (paper, 160 s)",
             "figure": f"median {results['spray']:.0f} steps/s vs {results['clean']:.0f} clean ({ratio:.0%}, "
                       f"{ROUNDS} runs each); {replies} replies to the strangers",
             "target": "within 10 %, 0 replies", "ok": ratio >= 0.9 and replies == 0}, results["clean"])


def flood(procs: Procs, tmp: Path) -> dict:
    p99 = {}
    code = {}
    for tag in ("clean", "flood"):
        port = free_udp_port()
        ap, sitl = _pair(procs, tmp, f"{tag}-rt", NEAR, "--realtime", port, port, "--duration", "8")
        if tag == "flood":
            _wait_for(ap, "asv-autopilot: armed", 20)
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setblocking(False)
            blob = os.urandom(65000)
            t_end = time.monotonic() + 6.0
            while time.monotonic() < t_end:
                for _ in range(4):
                    try:
                        s.sendto(blob, ("127.0.0.1", port))
                    except OSError:
                        pass
                time.sleep(0.01)
            s.close()
        ap.wait(60)
        sitl.wait(30)
        code[tag] = ap.returncode
        p99[tag] = json.loads((tmp / f"{tag}-rt-stats.json").read_text())["period_p99"]
    d = (p99["flood"] - p99["clean"]) * 1e3
    return {"fault": "65 kB random datagrams at 400/s (26 MB/s) for 6 s, real time",
            "figure": f"period p99 {p99['flood'] * 1e3:.2f} ms vs {p99['clean'] * 1e3:.2f} ms clean ({d:+.2f} ms), "
                      f"exit {code['flood']}", "target": "within 1 ms, runs to the end",
            "ok": d <= 1.0 and code["flood"] == 0}


def latency(procs: Procs, tmp: Path, delay_s: float, duration_s: float) -> dict:
    """The paper's mission in real time through a relay that delays each datagram delay_s each way (the
    robust autopilot's gap, measured here, not a target of this tool)."""
    from tools.run import pair_metrics

    ap_port, relay_port = free_udp_port(), free_udp_port()
    relay = Relay(relay_port, ap_port, delay_s=delay_s)
    tag = f"delay{round(delay_s * 1e3)}"
    try:
        ap, sitl = _pair(procs, tmp, tag, PAPER, "--realtime", ap_port, relay_port, "--duration", str(duration_s))
        ap.wait(400)
        sitl.wait(30)
    finally:
        relay.close()
    m = pair_metrics(tmp / f"{tag}-ap.csv", tmp / f"{tag}-truth.csv", None, nearest_us=0)
    conv = "never" if m["t_conv_ye"] is None else f"{m['t_conv_ye']:.1f} s"
    return {"fault": f"{delay_s * 1e3:g} ms each way through a relay (paper, real time, {duration_s:g} s)",
            "figure": f"t_conv_ye {conv}, rms_ye {m['rms_ye'] * 1e3:.1f} mm, "
                      f"chatter_tau_r {m['chatter_tau_r']:.1f} N m",
            "target": "measured only (robust-autopilot issue)", "ok": True}


def dead_peers(procs: Procs, tmp: Path) -> list[dict]:
    out = []
    port, gcs_port = free_udp_port(), free_udp_port()
    gcs = Endpoint(f"udpin:127.0.0.1:{gcs_port}", 250, 190)
    ap, sitl = _pair(procs, tmp, "deadap", PAPER, "--realtime", port, port, gcs=f"udpout:127.0.0.1:{gcs_port}")
    try:
        _wait_for(ap, "asv-autopilot: armed", 20)
        time.sleep(1.0)
        ap.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        said = math.nan
        while time.monotonic() - killed < 5 and math.isnan(said):
            gcs.wait(0.01)
            for m in gcs.receive():
                if m.get_type() == "STATUSTEXT" and "zero thrust" in m.text:
                    said = time.monotonic() - killed
    finally:
        _stop(sitl, gcs)
    out.append({"fault": "the autopilot killed (SIGKILL) while steering", "figure": f"SITL zero thrust after "
                f"{said:.2f} s", "target": "0.5 s command timeout", "ok": said <= 1.0})
    port = free_udp_port()
    ap, sitl = _pair(procs, tmp, "deadsitl", PAPER, "--realtime", port, port)
    _wait_for(ap, "asv-autopilot: armed", 20)
    time.sleep(1.0)
    sitl.send_signal(signal.SIGKILL)
    killed = time.monotonic()
    ap.wait(20)
    gone = time.monotonic() - killed
    out.append({"fault": "SITL killed (SIGKILL) while the autopilot steers", "figure": f"autopilot exit "
                f"{ap.returncode} after {gone:.2f} s", "target": "exit 5 after the 3 s lost timeout",
                "ok": ap.returncode == 5 and gone <= 4.0})
    return out


def missions(n: int) -> list[dict]:
    from tools.harness.mission_fuzz import mutate, outcome

    texts = [p.read_text() for p in sorted((ROOT / "mission" / "examples").glob("*.toml"))]
    rng = random.Random(20261215)
    counts: dict[str, int] = {}
    examples: list[str] = []
    ran = bad_runs = 0
    for _ in range(n):
        text = mutate(rng.choice(texts), rng)
        o = outcome(text)
        key = "traceback" if o.startswith("traceback") else o
        counts[key] = counts.get(key, 0) + 1
        if key == "traceback":
            examples.append(o)
        elif o == "ok":
            r = outcome(text, run_s=3.0)
            ran += 1
            if r.startswith("traceback"):
                bad_runs += 1
                examples.append(r)
    for e in examples[:5]:
        print(f"  {e}", file=sys.stderr)
    return [{"fault": f"{n:,} mutated mission files loaded", "figure": f"{counts.get('traceback', 0)} tracebacks "
             f"({counts.get('error', 0)} clean errors, {counts.get('ok', 0)} accepted)", "target": "0",
             "ok": counts.get("traceback", 0) == 0},
            {"fault": f"the {ran} accepted ones run for 3 s", "figure": f"{bad_runs} tracebacks", "target": "0",
             "ok": bad_runs == 0}]


def stranger_on_the_gcs_port(procs: Procs, tmp: Path) -> dict:
    """A stranger (sysid 42) on the ground station's port of a SITL vehicle the autopilot's system armed: 10
    MISSION_COUNTs, a CLEAR_ALL, 5 disarms, 12 stream requests at 1 us and a REQUEST_MESSAGE; what it got through
    (target 0), and the operator's upload beside it (the vehicle asks for its first item)."""
    from mission.mavlink.protocol import ACCEPTED as MISSION_ACCEPTED
    from mission.mavlink.protocol import DENIED as MISSION_DENIED
    from mission.mavlink.protocol import Item

    port, gcs_port = free_udp_port(), free_udp_port()
    ap = Endpoint(f"udpin:127.0.0.1:{port}", 1, 191)  # the autopilot's system, which may arm
    gcs = Endpoint(f"udpin:127.0.0.1:{gcs_port}", 255, 190)  # the operator's socket, the stranger's too
    sitl = procs("stranger-sitl", "sitl.cli", str(PAPER), "--rerun", "off", "--realtime", "--link",
                 f"udpout:127.0.0.1:{port}", "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--truth",
                 str(tmp / "stranger-truth.csv"))
    got: list = []

    def pump(seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            for e in (ap, gcs):
                e.wait(0.01)
                got.extend(m for m in e.receive() if e is gcs)

    def as_stranger(msg) -> None:
        gcs.mav.srcSystem = 42
        try:
            gcs.send(msg)
        finally:
            gcs.mav.srcSystem = 255

    try:
        deadline = time.monotonic() + 20
        while (ap.peer is None or gcs.peer is None) and time.monotonic() < deadline:
            pump(0.05)
        ap.send(ap.mav.command_long_encode(1, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0))  # armed by the autopilot's system
        pump(0.5)
        start = len(got)
        for _ in range(10):
            as_stranger(gcs.mav.mission_count_encode(1, 1, 4, 0))
            pump(0.1)
        as_stranger(gcs.mav.mission_clear_all_encode(1, 1, 0))
        for _ in range(5):
            as_stranger(gcs.mav.command_long_encode(1, 1, 400, 0, 0.0, 0, 0, 0, 0, 0, 0))
        for msg_id in (24, 30, 31, 32, 33, 1, 74, 62, 42, 147, 241, 0):
            as_stranger(gcs.mav.command_long_encode(1, 1, 511, 0, msg_id, 1.0, 0, 0, 0, 0, 0))
        as_stranger(gcs.mav.command_long_encode(1, 1, 512, 0, 33, 0, 0, 0, 0, 0, 0))
        pump(1.0)
        rate0 = len(got)
        pump(2.0)
        per_s = (len(got) - rate0) / 2.0
        gcs.mission_count((1, 1), 2, 0)  # the operator's upload, beside it: the vehicle asks for item 0
        home = Item(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 464500000, 65500000, 0.0)
        pump(0.5)
        asked = [m for m in got[start:] if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")]
        if asked:
            gcs.mission_item((1, 1), home)
        pump(0.5)
    finally:
        _stop(sitl, ap, gcs)
    after = got[start:]
    mission_acks = [int(m.type) for m in after if m.get_type() == "MISSION_ACK"]
    cmd_acks = [(int(m.command), int(m.result)) for m in after if m.get_type() == "COMMAND_ACK"]
    accepted = [a for a in cmd_acks if a[1] == 0]
    rows = _truth(tmp / "stranger-truth.csv")
    disarmed = any(r["armed"] == 0.0 for r in rows[len(rows) // 2:])
    taken = len(accepted) + mission_acks.count(MISSION_ACCEPTED) + int(disarmed)
    return {"fault": "a stranger (42) on the GCS port: 10 uploads begun, a clear, 5 disarms, 12 stream requests at "
                     "1 us, a request",
            "figure": f"{len(cmd_acks) - len(accepted)} commands DENIED, {len(accepted)} accepted; "
                      f"{mission_acks.count(MISSION_DENIED)} uploads DENIED; armed to the end: {not disarmed}; "
                      f"GCS link {per_s:.0f} messages/s after; the operator's upload asked for its items: "
                      f"{bool(asked)}",
            "target": "0 taken, the operator's upload served", "ok": taken <= 0 and bool(asked)}


def unannounced_speedup(procs: Procs, tmp: Path, starts: int) -> dict:
    """The Rover personality at --speedup 8, the autopilot not told: starts flown (exit 0, ticks run) of starts."""
    flown = 0
    for k in range(starts):
        port = free_udp_port()
        ap = procs(f"fast{k}-ap", "autopilot.cli", str(PAPER), "--vehicle", "ardupilot-rover", "--rerun", "off",
                   "--link", f"udpin:127.0.0.1:{port}", "--duration", "10")
        _wait_for(ap, "waiting for the vehicle's heartbeat", 20)
        sitl = procs(f"fast{k}-sitl", "sitl.cli", str(PAPER), "--personality", "ardupilot-rover", "--rerun", "off",
                     "--link", f"udpout:127.0.0.1:{port}", "--gcs", "none", "--speedup", "8", "--param",
                     "SCHED_LOOP_RATE=200")
        try:
            code = ap.wait(60)
        except subprocess.TimeoutExpired:
            code = None
        sitl.send_signal(signal.SIGINT)
        sitl.wait(10)
        log = _log(ap)
        flown += code == 0 and " 0 ticks in" not in log and "clock runs" in log
    return {"fault": f"a vehicle at --speedup 8, the autopilot not told, {starts} starts",
            "figure": f"{flown} of {starts} flown, the cause said", "target": f"{starts} of {starts}",
            "ok": flown == starts}


def posing_as_the_service(procs: Procs, tmp: Path) -> dict:
    """Heartbeats as the service (1:191) from the ground station's port at 20 Hz while the operator (255) sends 10
    MISSION_STARTs to the vehicle: how many the vehicle passed on to the real service on its autopilot link
    (target 10), and its "no autopilot is connected" answers (target 0)."""
    port, gcs_port = free_udp_port(), free_udp_port()
    service = Endpoint(f"udpin:127.0.0.1:{port}", 1, 191)
    gcs = Endpoint(f"udpin:127.0.0.1:{gcs_port}", 255, 190)
    sitl = procs("posing-sitl", "sitl.cli", str(PAPER), "--rerun", "off", "--realtime", "--link",
                 f"udpout:127.0.0.1:{port}", "--gcs", f"udpout:127.0.0.1:{gcs_port}")
    passed, rejected = 0, 0

    def pump(seconds: float) -> None:
        nonlocal passed, rejected
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            for e in (service, gcs):
                e.wait(0.005)
                for m in e.receive():
                    if e is service and m.get_type() == "COMMAND_LONG" and int(m.command) == 300:
                        passed += 1
                    if e is gcs and m.get_type() == "COMMAND_ACK" and int(m.command) == 300 and int(m.result) == 1:
                        rejected += 1

    try:
        deadline = time.monotonic() + 20
        while (service.peer is None or gcs.peer is None) and time.monotonic() < deadline:
            pump(0.05)
        service.send(service.mav.heartbeat_encode(18, 8, 0, 0, 3))  # the real service, heard on its link
        pump(0.3)
        for k in range(40):  # 2 s of the spoof; a start every 0.2 s
            gcs.mav.srcSystem, gcs.mav.srcComponent = 1, 191
            gcs.send(gcs.mav.heartbeat_encode(18, 8, 0, 0, 4))
            gcs.mav.srcSystem, gcs.mav.srcComponent = 255, 190
            if k % 4 == 0:
                gcs.send(gcs.mav.command_long_encode(1, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0))
            pump(0.05)
        pump(0.5)
    finally:
        _stop(sitl, service, gcs)
    return {"fault": "heartbeats as the service (1:191) from the GCS port at 20 Hz, 10 starts from the operator",
            "figure": f"{passed} of 10 passed on to the service, {rejected} 'no autopilot is connected'",
            "target": "10 of 10, 0", "ok": passed == 10 and rejected == 0}


def absurd_speeds() -> dict:
    """The repros' speeds, in DO_CHANGE_SPEED (Mission.speed_refusal, the operator's first check) and in a plan
    the SITL vehicle is given (sitl.plans.check_plan): how many are taken (target 0)."""
    from mission.load import load
    from mission.plan import items_from_wpl
    from sitl.plans import check_plan

    m = load("harbour")
    wpl = ROOT / "tests" / "missions" / "harbour6.waypoints"
    items = items_from_wpl(wpl.read_text(), wpl.name)
    commands = (1.4e-45, 1e-30, 0.001, 3.4e38, math.inf, math.nan)
    plans = (3.4e38, 1e-45)
    taken = sum(m.speed_refusal(u) is None for u in commands)
    taken += sum(check_plan(m, tuple(it._replace(param2=u) if it.command == 178 else it for it in items)) is None
                 for u in plans)
    return {"fault": "absurd speeds: DO_CHANGE_SPEED 1.4e-45, 1e-30, 0.001, 3.4e38, inf, nan; plans at 3.4e38, 1e-45",
            "figure": f"{taken} of {len(commands) + len(plans)} taken", "target": "0", "ok": taken == 0}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench.faults", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="1,000 ports and 2,000 missions instead of 5,000 and 10,000")
    args = p.parse_args(argv)
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="bench-faults-") as d:
        tmp = Path(d)
        procs = Procs(tmp)
        try:
            steps = [lambda: [foreign_commands(procs, tmp)], lambda: [forged_state(procs, tmp)],
                     lambda: [forged_in_gate(procs, tmp, 1)], lambda: [forged_in_gate(procs, tmp, 10)],
                     lambda: [vehicle_heartbeat_spray(procs, tmp)], lambda: [replay_into_restart(procs, tmp)],
                     lambda: [stranger_on_the_gcs_port(procs, tmp)], lambda: [posing_as_the_service(procs, tmp)],
                     lambda: [absurd_speeds()], lambda: [unannounced_speedup(procs, tmp, 10)]]
            for step in steps:
                rows += step()
                print(f"{rows[-1]['fault']}: {rows[-1]['figure']}", flush=True)
            spray, _ = port_spray(procs, tmp, 1000 if args.quick else 5000)
            t0 = time.monotonic()
            port = free_udp_port()
            ap, sitl = _pair(procs, tmp, "loss0", NEAR, "--lockstep", port, port)
            ap.wait(120)
            sitl.wait(30)
            clean_wall = time.monotonic() - t0
            print(f"clean lockstep 12 s run: {clean_wall:.2f} s wall, rms_ye {_rms_ye(tmp, 'loss0') * 1e3:.1f} mm",
                  flush=True)
            for loss in (0.01, 0.05):
                rows.append(lockstep_loss(procs, tmp, loss, clean_wall))
                print(f"{rows[-1]['fault']}: {rows[-1]['figure']}", flush=True)
            rows.append(spray)
            print(f"{spray['fault']}: {spray['figure']}", flush=True)
            rows.append(flood(procs, tmp))
            print(f"{rows[-1]['fault']}: {rows[-1]['figure']}", flush=True)
            rows += dead_peers(procs, tmp)
            rows.append(latency(procs, tmp, 0.02, 30.0 if args.quick else 60.0))
            print(f"{rows[-1]['fault']}: {rows[-1]['figure']}", flush=True)
        finally:
            procs.stop()
    rows += missions(2000 if args.quick else 10_000)
    print(f"\nmachine: {os.cpu_count()} cores; figures vary with its load\n")
    print("| fault | figure | target | met |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['fault']} | {r['figure']} | {r['target']} | {'yes' if r['ok'] else 'NO'} |")
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
