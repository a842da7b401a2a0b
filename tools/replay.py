"""asv-replay: turn a .tlog (this project's, or a real boat's) into a Rerun recording.

    asv-replay RUN.tlog [--mission MISSION] [-o OUT.rrd | --rerun SPEC]

The vehicle's state comes from ODOMETRY (this SITL, PX4) or from
LOCAL_POSITION_NED + ATTITUDE (ArduPilot). Body velocities are rotated out
of NED. Commands come from HIL_ACTUATOR_CONTROLS, or, with ``--mission``,
from an ArduPilot run's RC_CHANNELS_OVERRIDE turned into forces through the
mission's [actuator]. Events come from STATUSTEXT, the vehicle's armed bit
and ArduPilot's mode changes. With ``--mission`` the path is drawn, and
the controller is run again on the logged states. The laws are
deterministic, so for a run of this autopilot it regenerates exactly what
the autopilot computed (x_e, y_e, psi_d, theta, d_hat). Without a mission,
those series are absent and the map shows the track, the hull and the
commands. The true disturbance is not in a tlog; it lives in a SITL run's
truth.csv.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from autopilot.allocation import allocation_for
from mission.load import MissionError, load
from mission.mavlink.ardupilot import rover_mode_name, rover_outputs
from mission.mavlink.logs import TlogError, read_tlog
from mission.mavlink.wire import quaternion_to_yaw
from mission.runs.flags import ViewSpec, interruptible, view_spec
from mission.runs.sink import ViewSink
from mission.schema import Mission

MAV_AUTOPILOT_ARDUPILOTMEGA = 3  # HEARTBEAT.autopilot

NAN = math.nan


def states(records: list[tuple[float, dict]]) -> list[tuple[float, float, float, float, float, float, float]]:
    """(t, x, y, psi, u, v, r) per vehicle state in the log, in order, from ODOMETRY or LOCAL_POSITION_NED."""
    odometry = [r for _, r in records if r["type"] == "ODOMETRY" and r["src"][1] == 1]
    out = []
    if odometry:
        last = -1
        for r in odometry:
            if r["time_usec"] <= last:
                continue  # a re-sent state (lockstep) or an old one
            last = r["time_usec"]
            psi = quaternion_to_yaw(r["q"])
            if r["child_frame_id"] == 1:  # velocities in NED
                c, s = math.cos(psi), math.sin(psi)
                u, v = c * r["vx"] + s * r["vy"], -s * r["vx"] + c * r["vy"]
            else:
                u, v = r["vx"], r["vy"]
            out.append((r["time_usec"] * 1e-6, r["x"], r["y"], psi, u, v, r["yawspeed"]))
        return out
    psi = r_rate = NAN
    last_ms = -1
    for _, r in records:
        if r["type"] == "ATTITUDE":
            psi, r_rate = r["yaw"], r["yawspeed"]
        elif r["type"] == "LOCAL_POSITION_NED" and math.isfinite(psi) and r["time_boot_ms"] > last_ms:
            last_ms = r["time_boot_ms"]
            c, s = math.cos(psi), math.sin(psi)
            u, v = c * r["vx"] + s * r["vy"], -s * r["vx"] + c * r["vy"]
            out.append((r["time_boot_ms"] * 1e-3, r["x"], r["y"], psi, u, v, r_rate))
    return out


def replay(records: list[tuple[float, dict]], mission: Mission | None, view: ViewSink) -> int:
    """Feed the view; returns the number of states replayed."""
    sts = states(records)
    commands = commands_of(records, mission)
    rc_commands = any(rec["type"] == "RC_CHANNELS_OVERRIDE" for _, rec in records)
    ctrl = None
    if mission is not None:
        from autopilot.controller import PathFollowingController

        ctrl = PathFollowingController(mission)
    prev_t = NAN
    held = (0.0, 0.0)  # before its first command the vehicle applies none; between commands it holds the last
    for t, x, y, psi, u, v, yaw_rate in sts:
        diag = (NAN,) * 5
        d_hat = (NAN,) * 3
        r_cmd = NAN
        tau_u, tau_r = held = commands.get(round(t * 1e6), held)
        if ctrl is not None:
            ctrl.step(t, x, y, psi, u, v, yaw_rate)
            if rc_commands:
                ctrl.set_applied(tau_u, tau_r)  # as the autopilot told its observer (autopilot/vehicle.py)
            dg = ctrl.diag
            diag = (dg.theta, dg.x_e, dg.y_e, dg.psi_d, dg.psi_F)
            d_hat = (dg.d_hat_u, dg.d_hat_v, dg.d_hat_r)
            r_cmd = dg.beta1
        period = t - prev_t if math.isfinite(prev_t) else NAN
        prev_t = t
        view.autopilot_tick((t, x, y, psi, u, v, yaw_rate, *diag[:3], diag[3], diag[4], r_cmd,
                             tau_u, tau_r, *d_hat, period, NAN))
    armed = mode = None
    t = sts[0][0] if sts else 0.0
    for _, rec in records:
        t = vehicle_time(rec, t)  # events go on the vehicle's clock (lockstep runs far faster than the wall)
        if rec["type"] == "STATUSTEXT":
            view.event(t, f"vehicle: {rec['text']}")
        elif rec["type"] == "HEARTBEAT" and rec["src"] == (1, 1):
            now = bool(rec["base_mode"] & 128)
            if armed is not None and now != armed:
                view.event(t, "armed" if now else "disarmed")
            armed = now
            if rec["autopilot"] == MAV_AUTOPILOT_ARDUPILOTMEGA:
                if mode is not None and rec["custom_mode"] != mode:
                    view.event(t, f"mode {rover_mode_name(rec['custom_mode'])}")
                mode = rec["custom_mode"]
    return len(sts)


def vehicle_time(rec: dict, last: float) -> float:
    """The vehicle time [s] a record stamps, from the vehicle's own state messages; else the last one seen."""
    if rec["src"][1] != 1:
        return last
    if rec["type"] == "ODOMETRY":
        return max(last, rec["time_usec"] * 1e-6)
    if rec["type"] in ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT"):
        return max(last, rec["time_boot_ms"] * 1e-3)
    return last


def commands_of(records: list[tuple[float, dict]], mission: Mission | None) -> dict[int, tuple[float, float]]:
    """(tau_u [N], tau_r [N m]) per answered state time [us].

    HIL_ACTUATOR_CONTROLS carry the state's time_usec and tau / tau_max. An ArduPilot run's
    RC_CHANNELS_OVERRIDE (ch1 steering, ch3 throttle) answers the state that arrived just before it;
    its PWM becomes forces through the mission's [actuator], so it needs the mission.
    """
    tau_u_max = mission.vessel.tau_u_max if mission else 1.0
    tau_r_max = mission.vessel.tau_r_max if mission else 1.0
    out: dict[int, tuple[float, float]] = {}
    alloc = allocation_for(mission.actuator) if mission is not None else None
    pending: int | None = None
    for _, rec in records:
        typ = rec["type"]
        if typ == "HIL_ACTUATOR_CONTROLS":
            out[rec["time_usec"]] = (rec["controls"][0] * tau_u_max, rec["controls"][1] * tau_r_max)
        elif typ == "LOCAL_POSITION_NED" and rec["src"][1] == 1:
            pending = rec["time_boot_ms"] * 1000
        elif typ == "RC_CHANNELS_OVERRIDE" and pending is not None and alloc is not None and mission is not None:
            steer, thr = rec["chan1_raw"], rec["chan3_raw"]
            if steer in (0, 65535) or thr in (0, 65535):
                continue  # a release or a channel left alone: no command
            a = mission.actuator
            out.setdefault(pending, alloc.forces(*rover_outputs(a, thr, steer)))  # as the servos put them out
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="asv-replay", description=__doc__.split("\n\n")[0])
    p.add_argument("tlog", type=Path, help="a MAVLink telemetry log (.tlog)")
    p.add_argument("--mission", type=Path, help="the mission flown: draws the path and regenerates the diagnostics")
    g = p.add_mutually_exclusive_group()
    g.add_argument("-o", "--output", type=Path, metavar="OUT.rrd", help="where to save (default: the tlog with .rrd)")
    g.add_argument("--rerun", type=view_spec, metavar="SPEC", help="or send it elsewhere: spawn, connect[=URL], ...")
    return p


@interruptible("asv-replay", "the recording holds what was replayed until then")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    mission = None
    if args.mission:
        try:
            mission = load(args.mission)
        except MissionError as exc:
            print(f"asv-replay: {exc}", file=sys.stderr)
            return 2
    try:
        records = read_tlog(str(args.tlog))
    except TlogError as exc:
        print(f"asv-replay: {exc}", file=sys.stderr)
        return 2
    spec = args.rerun or ViewSpec("save", str(args.output or args.tlog.with_suffix(".rrd")))
    from mission.runs.view import RunView

    view = RunView(spec, mission, "replay")
    n = replay(records, mission, view)
    view.close()
    print(f"asv-replay: {len(records)} packets, {n} vehicle states replayed")
    return 0 if n else 1


if __name__ == "__main__":
    sys.exit(main())
