"""The JSON physics under ArduPilot SITL: the packet contract (ArduPilot's libraries/SITL/examples/JSON), the
servo mapping through [actuator], frames resent and restarted, and bad datagrams."""

from __future__ import annotations

import json
import math
import random
import struct

import numpy as np
import pytest

from mission.geodesy import LOCATION_SCALING_FACTOR, geodetic_to_ned, sitl_home, sitl_home_text
from mission.load import load
from sitl.ardupilot_json import (
    MAGIC_16,
    MAGIC_32,
    JsonPhysics,
    ServoPacketError,
    SitlGps,
    gps_reported,
    parse_servo_packet,
    servo_forces,
)
from sitl.rover import forces


def _packet(count: int, pwm: list[int], rate: int = 400, magic: int = MAGIC_16) -> bytes:
    n = 16 if magic == MAGIC_16 else 32
    return struct.pack(f"<HHI{n}H", magic, rate, count, *(pwm + [0] * (n - len(pwm))))


def test_both_packet_forms_parse_and_bad_ones_are_named() -> None:
    f = parse_servo_packet(_packet(7, [1500, 0, 1600]))
    assert (f.frame_rate, f.frame_count, f.pwm[:3], len(f.pwm)) == (400, 7, (1500, 0, 1600), 16)
    assert len(parse_servo_packet(_packet(1, [1500], magic=MAGIC_32)).pwm) == 32
    for data, kind, text in ((b"\x1a\x48\x90\x01", "size", "4 bytes, shorter than the 8-byte header"),
                             (_packet(1, [1500])[:-2], "size", "38 bytes with magic 18458; that packet has 40"),
                             (struct.pack("<HHI16H", 1234, 400, 1, *[0] * 16), "magic", "magic 1234, not 18458"),
                             (_packet(1, [1500], rate=0), "frame_rate", "frame_rate 0 Hz")):
        with pytest.raises(ServoPacketError, match=text) as info:
            parse_servo_packet(data)
        assert info.value.kind == kind


def test_servos_map_through_the_actuator() -> None:
    paper, blueboat = load("paper"), load("blueboat")
    a = paper.actuator
    # scale: SERVO1 steering, SERVO3 throttle, by the channels' min/trim/max
    expect = forces(a, a.throttle.command(1700), a.steering.command(1300))
    assert servo_forces(a, tuple([1300, 0, 1700] + [0] * 13)) == pytest.approx(expect)
    assert servo_forces(a, tuple([0] * 16)) == (0.0, 0.0)  # no output: no force
    # skid-steer: SERVO1 and SERVO3 are the left and right thrusters
    b = blueboat.actuator
    left, right = b.throttle.command(1800), b.throttle.command(1600)
    tau_u, tau_r = servo_forces(b, tuple([1800, 0, 1600] + [0] * 13))
    assert tau_u > 0 and tau_r > 0  # the left one pushes harder: a turn to starboard, positive yaw (NED)
    assert (tau_u, tau_r) == pytest.approx(forces(b, 0.5 * (left + right), 0.5 * (left - right)))


def test_frames_step_resent_ones_do_not_and_a_restart_starts_over() -> None:
    said: list[str] = []
    ph = JsonPhysics(load("blueboat"), log=said.append)
    start = ph.sim.state
    neutral = [1500, 0, 1500]
    reply = json.loads(ph.handle(_packet(1, neutral)))
    assert set(reply) == {"timestamp", "imu", "position", "attitude", "velocity"}
    assert reply["position"][:2] == pytest.approx(ph.gps.position(start.x, start.y))  # the grid point by start
    assert reply["position"][:2] == pytest.approx([start.x, start.y], abs=0.012) and reply["imu"]["accel_body"][2] < -9.8
    assert ph.moored  # no force yet: the boat stays at the dock
    again = ph.handle(_packet(1, neutral))
    assert json.loads(again)["timestamp"] == reply["timestamp"]  # a resent frame: answered again, not stepped
    for k in range(2, 402):  # one second at 400 Hz, both thrusters ahead
        ph.handle(_packet(k, [1800, 0, 1800]))
    assert not ph.moored and ph.t == pytest.approx(1.0 + 1 / 400) and ph.sim.state.u > 0.1
    text = ph.handle(_packet(1, neutral)).decode()  # ArduPilot restarted
    assert ph.resets == 1 and ph.moored and any("restarted" in s for s in said)
    assert text.startswith("\n") and ": " not in text and ", " not in text  # compact: ArduPilot's parser wants it


def test_bad_datagrams_are_counted_and_said_once_per_kind() -> None:
    said: list[str] = []
    ph = JsonPhysics(load("paper"), log=said.append)
    for _ in range(5):
        assert ph.handle(b"not a servo packet at all, longer than eight") is None
    assert ph.handle(_packet(1, [1500])[:20]) is None
    assert ph.bad == {"magic": 5, "size": 1} and len(said) == 2 and ph.frames == 0


def test_the_boot_outputs_do_not_cast_the_boat_off() -> None:
    """ArduRover 4.6.2 at boot (measured, 1200 frames/s): its trims from the first frame, then at 1.87 s, as its
    parameters apply, 1000 us on SERVO1 and SERVO3 for 24 frames (20 ms), then the trims again. The boat stays
    moored through that kick (before: the trims counted as the neutral output a force had to follow, and the
    kick cast the boat off 40 s before the run); a force that holds 0.1 s casts it off."""
    ph = JsonPhysics(load("blueboat"), log=lambda _s: None)
    start = ph.sim.state
    frames = [[1500, 1500, 1500, 1500]] * 2240 + [[1000, 0, 1000, 0]] * 24 + [[1500, 0, 1500, 0]] * 100
    for k, pwm in enumerate(frames):
        ph.handle(_packet(k, pwm, rate=1200))
    assert ph.moored and ph.sim.state == start and ph.tau == (0.0, 0.0)
    k = len(frames)
    while ph.moored and k < len(frames) + 1200:
        ph.handle(_packet(k, [1700, 0, 1700], rate=1200))  # the autopilot's first command, held
        k += 1
    assert not ph.moored and (k - len(frames)) / 1200 == pytest.approx(0.1, abs=2 / 1200)


def _sitl_fix(home_lat: int, home_lon: int, north: float, east: float) -> tuple[int, int]:
    """ArduPilot SITL's GPS fix [1e-7 degree] for a JSON position north, east [m] about home: Location::offset
    (AP_Common/Location.cpp: the offset times the float LOCATION_SCALING_FACTOR_INV, truncated to int32 steps,
    east scaled by the float cosine of home's latitude plus half the north steps), then the simulator's
    double degrees packed by the GPS as int32(degrees * 1e7)."""
    inv = float(np.float32(1.0 / LOCATION_SCALING_FACTOR))
    dlat = int(north * inv)
    lat_rad = float(np.float32((home_lat + int(dlat / 2)) * float(np.float32(1e-7 * math.pi / 180.0))))
    scale = max(float(np.float32(math.cos(lat_rad))), 0.01)
    return gps_reported(home_lat + dlat), gps_reported(home_lon + int(east * inv / scale))


def test_home_text_lands_on_the_grid_point_nearest_the_origin() -> None:
    # ArduPilot keeps int32(strtod(text) * 1e7) of --home: a plain 46.4500001 keeps 464500000
    assert int(float(f"{46.4500001:.8f}") * 1e7) == 464500000
    for lat, lon in ((46.45, 6.55), (46.4500001, -122.0800351), (-35.36326149, 149.16523)):
        text_lat, text_lon = (float(v) for v in sitl_home_text(lat, lon).split(","))
        assert (int(text_lat * 1e7), int(text_lon * 1e7)) == sitl_home(lat, lon) == (round(lat * 1e7), round(lon * 1e7))


@pytest.mark.parametrize("lat0, lon0", [(46.45, 6.55), (46.4512345678, -122.0800351), (-35.363261, 149.16523)])
def test_the_sitl_gps_reports_the_boat_without_bias(lat0: float, lon0: float) -> None:
    """Sent as they are, positions come back from SITL's GPS 4 mm short of the boat on average at 46.45 deg N,
    up to two steps (22 mm) off; sent through SitlGps, within one step and without bias."""
    gps = SitlGps(lat0, lon0)
    home_lat, home_lon = sitl_home(lat0, lon0)
    home_n, home_e = geodetic_to_ned(home_lat * 1e-7, home_lon * 1e-7, lat0, lon0)  # home about the origin
    rng = random.Random(7)
    errors: dict[str, list[tuple[float, float]]] = {"raw": [], "sent": []}
    for _ in range(4000):
        x, y = rng.uniform(-300.0, 300.0), rng.uniform(-300.0, 300.0)
        for kind, (n, e) in (("raw", (x - home_n, y - home_e)), ("sent", gps.position(x, y))):
            lat, lon = _sitl_fix(home_lat, home_lon, n, e)
            fn, fe = geodetic_to_ned(lat * 1e-7, lon * 1e-7, lat0, lon0)
            errors[kind].append((fn - x, fe - y))
    raw, sent = np.array(errors["raw"]), np.array(errors["sent"])
    step_n = LOCATION_SCALING_FACTOR
    assert np.abs(sent.mean(axis=0)).max() < 0.05 * step_n  # no bias
    assert np.abs(sent).max() <= 1.001 * step_n  # at most a step (where no grid point reports the nearest)
    assert np.sqrt((sent**2).mean(axis=0)).max() < 0.45 * step_n
    assert np.abs(raw).max() > 1.5 * step_n  # what the two truncations make of the raw position
    if lat0 == 46.45:
        assert raw.mean(axis=0)[0] < -0.3 * step_n
