"""Shared fixtures: real processes on loopback, cleaned up by the pids the test started."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import settings
from pymavlink.dialects.v20 import common as mavlink2

from mission.mavlink.endpoint import Endpoint

# the operator's ground station and service, and reading a file a process is still writing, for the tests
from tools.harness.station import GroundStation, Service, read_or_empty

__all__ = ["GroundStation", "Service", "read_or_empty"]

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "mission" / "examples" / "paper.toml"
NEAR = ROOT / "tests" / "missions" / "near_path.toml"

# Hypothesis fails an example slower than 200 ms by default: on this shared machine a first example that loads a
# mission took 250-480 ms under load and failed a correct test. The suite asserts behaviour, never time.
settings.register_profile("suite", deadline=None)
settings.load_profile("suite")


class Spawner:
    """Starts `python -m MODULE ARGS` processes and stops exactly those at teardown."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []

    def __call__(self, module: str, *args: str, name: str | None = None) -> subprocess.Popen:
        log = (self.tmp / f"{name or module}.log").open("w")
        p = subprocess.Popen([sys.executable, "-m", module, *args], stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
        p.log_path = Path(log.name)  # type: ignore[attr-defined]
        log.close()
        self.procs.append(p)
        return p

    def stop(self) -> None:
        from tools.harness.relay import stop_processes

        stop_processes(self.procs)


class Station:
    """A MAVLink peer on a port (udpin): keeps heartbeats and STATUSTEXT, sends what a test asks."""

    def __init__(self, port: int, sysid: int) -> None:
        self.ep = Endpoint(f"udpin:127.0.0.1:{port}", sysid, 190)
        self.heartbeats: list[tuple[float, int, bool]] = []  # (time, custom_mode, armed)
        self.texts: list[tuple[float, str]] = []
        self.acks: list[tuple[int, int]] = []
        self._chunks: dict[int, list[str]] = {}
        self.vehicle_ms = 0
        self.position = (0.0, 0.0)
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.ep.wait(0.02)
            with self.lock:
                msgs = self.ep.receive()
            now = time.monotonic()
            for m in msgs:
                t = m.get_type()
                if t == "HEARTBEAT" and m.type == mavlink2.MAV_TYPE_SURFACE_BOAT:
                    self.heartbeats.append((now, int(m.custom_mode),
                                            bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)))
                elif t == "STATUSTEXT":  # a long text comes in chunks of 50 with one id (MAVLink 2)
                    text_id = int(getattr(m, "id", 0))
                    if text_id == 0:
                        self.texts.append((now, m.text))
                        continue
                    parts = self._chunks.setdefault(text_id, [])
                    parts.append(m.text)
                    if len(m.text) < 50:
                        self.texts.append((now, "".join(self._chunks.pop(text_id))))
                elif t == "ATTITUDE":
                    self.vehicle_ms = int(m.time_boot_ms)  # the vehicle's clock, as its telemetry shows it
                elif t == "LOCAL_POSITION_NED":
                    self.position = (float(m.x), float(m.y))  # where the vehicle says it is
                elif t == "COMMAND_ACK":
                    self.acks.append((int(m.command), int(m.result)))

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        with self.lock:
            self.ep.send(msg)

    def command(self, command: int, *params: float) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.send(self.ep.mav.command_long_encode(1, 1, command, 0, *p))

    def wait_heartbeat(self, mode: int, armed: bool, timeout: float) -> float:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, m, a in list(self.heartbeats):
                if m == mode and a == armed:
                    return t
            time.sleep(0.02)
        raise AssertionError(f"no heartbeat with mode {mode}, armed {armed} in {timeout} s: {self.heartbeats[-3:]}")

    def wait_text(self, text: str, timeout: float) -> float:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, s in list(self.texts):
                if text in s:
                    return t
            time.sleep(0.02)
        raise AssertionError(f"no STATUSTEXT containing {text!r} in {timeout} s; got {self.texts}")

    def close(self) -> None:
        self._stop.set()
        self._t.join(1)
        self.ep.close()




def malformed(log: str, prog: str) -> int:
    """The count in PROG's exit line "N malformed datagrams dropped" (every exit line has one, so a test
    that only looks for the words checks nothing)."""
    import re

    counts = [int(m.group(1)) for m in re.finditer(rf"{prog}: .*?(\d+) malformed datagrams dropped", log)]
    assert counts, f"no exit line of {prog} with a malformed count in:\n{log}"
    return counts[-1]


def log_of(p: subprocess.Popen) -> str:
    return p.log_path.read_text()  # type: ignore[attr-defined]


@pytest.fixture(autouse=True, scope="session")
def _signing_state_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Signing timestamps (mission.mavlink.endpoint.SigningStore) go to a folder of the test session, not the user's."""
    import os

    old = os.environ.get("XDG_STATE_HOME")
    os.environ["XDG_STATE_HOME"] = str(tmp_path_factory.mktemp("state"))
    yield
    if old is None:
        os.environ.pop("XDG_STATE_HOME", None)
    else:
        os.environ["XDG_STATE_HOME"] = old


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Spawner]:
    s = Spawner(tmp_path)
    yield s
    s.stop()


# The suite's longest tests (real firmware in real time, the identify fits, Ray campaigns: minutes each, measured
# with --durations), started first: under pytest-xdist the last long test to start sets the suite's wall time.
LONG_FIRST = ("test_ardupilot_sitl.py", "test_operator_ardupilot.py", "test_eval.py", "test_identify.py",
              "test_rover_pair.py", "test_operator.py", "test_tune.py")
LONGEST = ("test_maneuvers_on_ardupilots_own_motorboat",)  # 4 minutes of ArduPilot at x4, then two fits


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: (not item.name.startswith(LONGEST), rank.get(item.path.name, len(LONG_FIRST))))
    # (sorted is stable: the rest keep their order)


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """``-n auto`` (pyproject's addopts): one worker more than the cores. Half the suite's time is real-time runs
    waiting on a clock, so a third worker on this 2-core machine took the suite from 14:11 to 10:29-10:58
    (measured, quiet), every test passing."""
    return (os.cpu_count() or 1) + 1


# The suite leaves nothing in the checkout: what it writes goes to its temporary folders. The controller (not an
# xdist worker) lists the files git ignores outside the caches before and after, and fails the session on any new
# one (a command run with its default --rerun auto saved asv-runs/<time>-paper-autopilot.rrd here, one a run).
CACHES = ("__pycache__/", ".pytest_cache/", ".hypothesis/", ".ruff_cache/", ".venv/", ".egg-info/")
_LEFT = pytest.StashKey[set[str]]()  # what was there before the session


def _left_in_checkout() -> set[str]:
    try:
        listed = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--ignored", "--untracked-files=all"],
                                capture_output=True, text=True, timeout=30, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return set()  # not a git checkout (an unpacked release): nothing to compare
    return {line[3:] for line in listed.splitlines()
            if line[:2] in ("!!", "??") and not any(c in line for c in CACHES)}


def pytest_sessionstart(session: pytest.Session) -> None:
    if not hasattr(session.config, "workerinput"):
        session.config.stash[_LEFT] = _left_in_checkout()


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if hasattr(session.config, "workerinput") or _LEFT not in session.config.stash:
        return
    new = sorted(_left_in_checkout() - session.config.stash[_LEFT])
    if new:
        print(f"\nthe suite left {len(new)} file(s) in the checkout: {', '.join(new[:10])}", file=sys.stderr)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED

