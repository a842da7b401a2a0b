"""The live status line: what it says, and that asv-run's autopilot writes the file it reads."""

from __future__ import annotations

import json
from pathlib import Path

from conftest import NEAR

from mission.runs.status import status_text
from tools.run import main as run_main


def test_the_status_line_says_time_error_speed_phase_and_link() -> None:
    line = status_text({"t": 12.345, "y_e": -0.5, "u": 2.0, "phase": "steering", "mode": "MANUAL",
                        "state_age": 0.02, "ticks": 617, "overruns": 3})
    assert line == "t    12.3 s | y_e   -0.500 m | u  2.00 m/s | steering (MANUAL) | link ok | 617 ticks, 3 overruns"
    assert "no state for 1.5 s" in status_text({"phase": "failsafe", "state_age": 1.5})
    assert "no state yet" in status_text({"phase": "starting"})


def test_asv_run_leaves_the_autopilots_last_status(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert run_main([str(NEAR), "--out", str(out), "--duration", "4", "--rerun", "off", "--gcs", "none"]) == 0
    st = json.loads((out / "status.json").read_text())
    # its last word, at the end (the hand-back's zero command may step the boat once more: 4.02 s)
    assert st["phase"] == "ended" and 3.9 < st["t"] <= 4.1 and st["ticks"] == 200
