"""Read position and attitude from a vehicle with MAVSDK 4.x (ctypes API); print them as JSON.

    python tests/mavsdk_probe.py PORT

Run as its own process by tests/test_peers.py, so MAVSDK's C threads live
and die with it. Exits 3 when no autopilot shows up, 4 when no telemetry arrives.
"""

from __future__ import annotations

import json
import math
import sys
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.telemetry import Telemetry


def main() -> int:
    port = int(sys.argv[1])
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    with Mavsdk(cfg) as m:
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(timeout_s=10.0)
        if system is None:
            print("no autopilot", file=sys.stderr)
            return 3
        tel = Telemetry(system)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            pos, att = tel.position(), tel.attitude_euler()
            if all(math.isfinite(v) for v in (pos.latitude_deg, pos.longitude_deg, att.yaw_deg)):
                print(json.dumps({
                    "lat": pos.latitude_deg, "lon": pos.longitude_deg, "alt": pos.absolute_altitude_m,
                    "roll": att.roll_deg, "pitch": att.pitch_deg, "yaw": att.yaw_deg,
                }))
                return 0
            time.sleep(0.1)
        print("no telemetry", file=sys.stderr)
        return 4


if __name__ == "__main__":
    sys.exit(main())
