"""Upload a plan with MAVSDK 4.x's mission_raw plugin (ctypes API), download it again, and print both as JSON.

    python tests/mavsdk_mission.py PORT ITEMS.json

ITEMS.json: a list of MISSION_ITEM_INT field dicts. Run as its own process by tests/test_operator.py, so MAVSDK's
C threads live and die with it. Exits 3 when no autopilot shows up, 4 when the upload or download fails.
"""

from __future__ import annotations

import json
import sys

from mavsdk import Configuration, Mavsdk
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw, MissionRawError

FIELDS = ("seq", "frame", "command", "current", "autocontinue", "param1", "param2", "param3", "param4", "x", "y",
          "z", "mission_type")


def main() -> int:
    port, path = int(sys.argv[1]), sys.argv[2]
    items = [MissionItem(**d) for d in json.loads(open(path).read())]
    # the boat's operator: its ground station's system id, 255 (MAVSDK's own default, 245, is a stranger to this
    # vehicle, as to an ArduPilot with SYSID_ENFORCE: uploads and clears refused)
    cfg = Configuration.create_manual(255, 190, True)
    with Mavsdk(cfg) as m:
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(timeout_s=15.0)
        if system is None:
            print("no autopilot", file=sys.stderr)
            return 3
        raw = MissionRaw(system)
        try:
            raw.upload_mission(items)
            got = raw.download_mission()
        except MissionRawError as exc:
            print(f"mission_raw: {exc}", file=sys.stderr)
            return 4
        print(json.dumps([{f: getattr(it, f) for f in FIELDS} for it in got]))
        return 0


if __name__ == "__main__":
    sys.exit(main())
