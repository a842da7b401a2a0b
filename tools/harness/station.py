"""A scripted ground station, for the tests and benchmarks of the operator's service (docs/operator.md).

It listens where a vehicle streams (udpin), heartbeats as a ground station (MAV_TYPE_GCS, 1 Hz), keeps what it
hears (texts, acknowledgements, heartbeats, MISSION_CURRENT, MISSION_ITEM_REACHED, NAV_CONTROLLER_OUTPUT),
sends commands, and uploads and downloads plans with the protocol's own state machines (mission/mavlink/protocol.py),
as a stock station does. Not a product: the operator's stations are QGroundControl, MAVProxy, MAVSDK.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from mission.mavlink.endpoint import Endpoint
from mission.mavlink.protocol import Download, Item, Upload
from tools.run import free_udp_port

ROOT = Path(__file__).resolve().parents[2]

MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE = 6, 18, 8, 4


class GroundStation:
    """An operator's ground station on a port (udpin) where a vehicle streams: it heartbeats as MAV_TYPE_GCS
    (1 Hz, sysid 255 unless told), keeps what it hears, sends commands, and uploads and downloads plans with the
    protocol's state machines (mission/mavlink/protocol.py), as a stock station does."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190) -> None:
        self.ep = Endpoint(f"udpin:127.0.0.1:{port}", sysid, compid)
        self.me = (sysid, compid)
        self.lock = threading.Lock()
        self.texts: list[tuple[float, tuple[int, int], str]] = []
        self.acks: list[tuple[float, int, int, tuple[int, int]]] = []  # (time, command, result, from)
        self.heartbeats: list[tuple[float, tuple[int, int], int, int, int]] = []  # (t, src, type, mode, state)
        self.currents: list[tuple[float, int, int]] = []  # MISSION_CURRENT (time, seq, total) of the vehicle
        self.reached: list[tuple[float, int]] = []
        self.navs: list[tuple[float, float]] = []  # NAV_CONTROLLER_OUTPUT (time, xtrack_error)
        self.mission_acks: list[int] = []
        self._chunks: dict[tuple, list[str]] = {}
        self.transfer = None
        self.beating = True
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.beating and now >= next_hb:
                self.send(self.ep.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0,
                                                       MAV_STATE_ACTIVE))
                next_hb = now + 1.0
            self.ep.wait(0.02)
            with self.lock:
                msgs = self.ep.receive()
            now = time.monotonic()
            for m in msgs:
                self._take(m, now)
            t = self.transfer
            if t is not None and not t.done:
                t.tick(now)

    def _take(self, m, now: float) -> None:

        t, src = m.get_type(), (m.get_srcSystem(), m.get_srcComponent())
        if t == "HEARTBEAT":
            self.heartbeats.append((now, src, int(m.type), int(m.custom_mode), int(m.system_status)))
        elif t == "STATUSTEXT":
            text_id = int(getattr(m, "id", 0))
            if text_id == 0:
                self.texts.append((now, src, m.text))
                return
            parts = self._chunks.setdefault((src, text_id), [])
            parts.append(m.text)
            if len(m.text) < 50:
                self.texts.append((now, src, "".join(self._chunks.pop((src, text_id)))))
        elif t == "COMMAND_ACK":
            self.acks.append((now, int(m.command), int(m.result), src))
        elif t == "MISSION_CURRENT" and src[1] == 1:
            self.currents.append((now, int(m.seq), int(m.total)))
        elif t == "MISSION_ITEM_REACHED":
            self.reached.append((now, int(m.seq)))
        elif t == "NAV_CONTROLLER_OUTPUT":
            self.navs.append((now, float(m.xtrack_error)))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_COUNT", "MISSION_ITEM_INT"):
            if (int(m.target_system), int(m.target_component)) != self.me:
                return
            tr = self.transfer
            if t == "MISSION_ACK":
                self.mission_acks.append(int(m.type))
            if tr is None:
                return
            mt = int(getattr(m, "mission_type", 0))
            if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and hasattr(tr, "on_request"):
                tr.on_request(src, int(m.seq), mt, now)
            elif t == "MISSION_ACK":
                tr.on_ack(src, int(m.type), mt, now)
            elif t == "MISSION_COUNT" and hasattr(tr, "on_count"):
                tr.on_count(src, int(m.count), mt, now)
            elif t == "MISSION_ITEM_INT" and hasattr(tr, "on_item"):
                tr.on_item(src, Item(int(m.seq), int(m.frame), int(m.command), int(m.current), int(m.autocontinue),
                                     m.param1, m.param2, m.param3, m.param4, int(m.x), int(m.y), m.z, mt), now)

    # the protocol's Outbox, for mission.mavlink.protocol's clients: the endpoint's, under the station's lock
    def mission_count(self, peer, count, mission_type):
        with self.lock:
            self.ep.mission_count(peer, count, mission_type)

    def mission_request(self, peer, seq, mission_type):
        with self.lock:
            self.ep.mission_request(peer, seq, mission_type)

    def mission_item(self, peer, it):
        with self.lock:
            self.ep.mission_item(peer, it)

    def mission_ack(self, peer, result, mission_type):
        with self.lock:
            self.ep.mission_ack(peer, result, mission_type)

    def mission_request_list(self, peer, mission_type):
        with self.lock:
            self.ep.mission_request_list(peer, mission_type)

    def send(self, msg) -> None:
        with self.lock:
            self.ep.send(msg)

    def command(self, command: int, *params: float, target: tuple[int, int] = (1, 1)) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.send(self.ep.mav.command_long_encode(*target, command, 0, *p))

    def upload(self, items, timeout: float = 30.0, target: tuple[int, int] = (1, 1)):
        self.transfer = up = Upload(self, target, items, time.monotonic())
        deadline = time.monotonic() + timeout
        while not up.done and time.monotonic() < deadline:
            time.sleep(0.02)
        return up

    def download(self, mission_type: int = 0, timeout: float = 30.0, target: tuple[int, int] = (1, 1)):
        self.transfer = dl = Download(self, target, mission_type, time.monotonic())
        deadline = time.monotonic() + timeout
        while not dl.done and time.monotonic() < deadline:
            time.sleep(0.02)
        return dl

    def wait_text(self, text: str, timeout: float, since: float = 0.0) -> float:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, _src, s in list(self.texts):
                if t >= since and text in s:
                    return t
            time.sleep(0.02)
        raise AssertionError(f"no STATUSTEXT containing {text!r} in {timeout} s; got {[s for _, _, s in self.texts]}")

    def wait_ack(self, command: int, timeout: float, since: float = 0.0) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, c, r, _src in list(self.acks):
                if t >= since and c == command:
                    return r
            time.sleep(0.02)
        raise AssertionError(f"no COMMAND_ACK for {command} in {timeout} s; got {self.acks[-5:]}")

    def service_state(self) -> int | None:
        """The service's last heartbeat MAV_STATE (MAV_TYPE_ONBOARD_CONTROLLER, component 191)."""
        for _t, src, typ, _mode, state in reversed(self.heartbeats):
            if typ == MAV_TYPE_ONBOARD_CONTROLLER and src[1] == 191:
                return state
        return None

    def vehicle_mode(self) -> int | None:
        for _t, src, _typ, mode, _state in reversed(self.heartbeats):
            if src == (1, 1):
                return mode
        return None

    def close(self) -> None:
        self._stop.set()
        self._t.join(2)
        self.ep.close()


def read_or_empty(path: Path) -> str:
    """A file a process is still writing, or "" before it exists."""
    try:
        return path.read_text()
    except OSError:
        return ""


class Service:
    """``asv-run MISSION --standby`` started here in a session of its own, stopped by its pid (SIGINT: the
    autopilot hands back, then the vehicle stops), with a ground station on its --gcs port. ``runs()``: its run
    folders."""

    def __init__(self, tmp: Path, mission: str | Path, *extra: str, speedup: float = 4.0, gcs_port: int | None = None,
                 station_port: int | None = None, station: bool = True) -> None:
        """gcs_port: where the vehicle streams to (default a free one); the test's GroundStation listens there, or
        on station_port (where another ground station, MAVProxy, forwards); station False: none."""
        self.out = tmp / "service"
        self.gcs_port = gcs_port or free_udp_port()
        self.log = (tmp / "asv-run.log").open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tools.run", str(mission), "--standby", "--speedup", f"{speedup:g}", "--rerun",
             "off", "--gcs", f"udpout:127.0.0.1:{self.gcs_port}", "--out", str(self.out), *extra],
            cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)
        self.gcs = GroundStation(station_port or self.gcs_port) if station else None  # type: ignore[assignment]

    def autopilot_log(self) -> str:
        return read_or_empty(self.out / "autopilot.log")

    def wait_log(self, text: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                log = read_or_empty(Path(self.log.name))
                raise AssertionError(f"the service exited ({self.proc.returncode}): {log}")
            if text in self.autopilot_log():
                return
            time.sleep(0.1)
        raise AssertionError(f"{text!r} not in the autopilot's log within {timeout} s:\n{self.autopilot_log()[-3000:]}")

    def stop(self) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        if self.gcs is not None:
            self.gcs.close()
        self.log.close()
        return self.proc.returncode

    def wait(self, cond: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return
            if self.proc.poll() is not None:
                raise AssertionError(f"the service exited ({self.proc.returncode}) waiting for {what}")
            time.sleep(0.02)
        raise AssertionError(f"not within {timeout:g} s: {what}")

    def autopilot_pid(self) -> int | None:
        """The autopilot process's pid, as asv-run printed it."""
        for word in read_or_empty(Path(self.log.name)).split(","):
            if "autopilot pid" in word:
                return int(word.split()[-1])
        return None

    def runs(self) -> list[Path]:
        return sorted(p for p in (self.out / "runs").glob("*") if p.is_dir())
