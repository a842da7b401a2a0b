"""Drive a boat with MAVSDK 4.x's Action and MissionRaw plugins (ctypes API), step by step, printing each result.

    python tests/mavsdk_action.py PORT STEP [STEP ...]

STEP: start (MissionRaw.start_mission), hold (Action.hold), rtl (Action.return_to_launch), or waitN (sleep N
seconds). Each result goes out as a JSON line {"step": ..., "result": ...}. Run as its own process by
tests/test_operator.py, so MAVSDK's C threads live and die with it. Exits 3 when no autopilot shows up.
"""

from __future__ import annotations

import json
import sys
import time

from mavsdk import Configuration, Mavsdk
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.mission_raw import MissionRaw, MissionRawError


def main() -> int:
    port, steps = int(sys.argv[1]), sys.argv[2:]
    # a ground station's own id, 250: 255 is the id the autopilot sends its RC overrides under (SYSID_MYGCS)
    cfg = Configuration.create_manual(250, 190, True)
    with Mavsdk(cfg) as m:
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(timeout_s=15.0)
        if system is None:
            print("no autopilot", file=sys.stderr)
            return 3
        raw, action = MissionRaw(system), Action(system)
        calls = {"start": raw.start_mission, "hold": action.hold, "rtl": action.return_to_launch}
        for step in steps:
            if step.startswith("wait"):
                time.sleep(float(step[4:]))
                continue
            try:
                calls[step]()
                result = "SUCCESS"
            except (ActionError, MissionRawError) as exc:
                result = str(exc).split(";")[0]
            print(json.dumps({"step": step, "result": result}), flush=True)
        return 0


if __name__ == "__main__":
    sys.exit(main())
