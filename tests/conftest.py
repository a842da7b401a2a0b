"""Shared fixtures: real processes on loopback, cleaned up by the pids the test started."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "mission" / "examples" / "paper.toml"
NEAR = ROOT / "tests" / "missions" / "near_path.toml"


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
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def log_of(p: subprocess.Popen) -> str:
    return p.log_path.read_text()  # type: ignore[attr-defined]


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Spawner]:
    s = Spawner(tmp_path)
    yield s
    s.stop()
