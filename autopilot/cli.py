"""asv-autopilot: the path-following autopilot as its own process, over MAVLink."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from autopilot.gain_policy import guided_refusal
from autopilot.loop import EXIT_INTERRUPTED, EXIT_OK, Autopilot, LoopConfig
from autopilot.mavlink_io import AutopilotLink
from autopilot.run import open_tick_record
from autopilot.vehicle import PROFILES, VEHICLES, Profile
from mission.load import load_for_cli, names_key
from mission.mavlink.endpoint import LinkError
from mission.mavlink.logs import TlogWriter
from mission.runs.flags import (
    add_mode_flags,
    add_set_flag,
    add_signing_flags,
    add_view_flags,
    link_url,
    open_view,
    positive_float,
    resolve_mode,
    signing_key_from_args,
    sysid,
)
from mission.schema import CONTROLLER_KINDS, FUSED_STATE_PRESET, Mission

EXIT_USAGE = 2
PR_SET_TIMERSLACK = 29


def reduce_timer_slack() -> None:
    """Ask Linux for 1 us timer slack (default 50 us) so that sleeps end when asked; elsewhere a no-op."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def status_writer(path: Path) -> Callable[[dict[str, object]], None]:
    """Writes each status atomically (a reader never sees half a file); a failing disk costs one warning."""
    tmp = path.with_name(path.name + ".part")
    failed = []

    def write(status: dict[str, object]) -> None:
        try:
            tmp.write_text(json.dumps(status, allow_nan=False, default=str))
            os.replace(tmp, path)
        except (OSError, ValueError) as exc:
            if not failed:
                failed.append(exc)
                print(f"asv-autopilot: warning: cannot write the status file {path}: {exc}", flush=True)

    return write


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="asv-autopilot",
        description=(
            "Steer a MAVLink boat along the mission's path with the finite-time LOS controller of "
            "Jin et al. (2024). --vehicle sitl (default): this project's SITL, ODOMETRY in, "
            "HIL_ACTUATOR_CONTROLS out. --vehicle ardupilot-rover: an ArduPilot Rover boat in MANUAL, "
            "LOCAL_POSITION_NED/GLOBAL_POSITION_INT + ATTITUDE in, RC_CHANNELS_OVERRIDE (or MANUAL_CONTROL) "
            "out through the mission's [actuator] allocation. --vehicle ardupilot-rover-guided: the same boat "
            "in GUIDED, velocity + yaw-rate targets out. Waits for the vehicle's heartbeat, sets the mode, "
            "arms, steers, and hands back (HOLD, disarm) at the end. See docs/real-boat.md."
        ),
        epilog=(
            "Failsafe: no vehicle state for --stale-timeout s -> zero thrust until states return; none for "
            "--lost-timeout s -> hand back and exit 5. Fence ([safety]) -> hand back and exit 6. Someone "
            "else changes the mode or disarms -> stop commanding at once and exit 7. Exit codes: 0 mission "
            "done, 1 failed, 2 bad mission or flags, 3 the run diverged (as asv-sim), 4 no vehicle, "
            "5 vehicle lost, 6 fence, 7 taken over, 130 interrupted. "
            "--standby: a long-lived service that an operator drives from a stock ground station: it waits, "
            "follows the vehicle's plan (or the mission's path) on MAV_CMD_MISSION_START (on ArduPilot also "
            "when the boat is put in AUTO), pauses (DO_PAUSE_CONTINUE 0, or HOLD), resumes, changes speed "
            "(DO_CHANGE_SPEED), jumps (DO_SET_MISSION_CURRENT), and goes back to standby after each run; each "
            "run gets a folder of its own under --runs. Ctrl-C or SIGTERM hands the boat back and exits (0 on "
            "SIGTERM, 130 on Ctrl-C). See docs/operator.md."
        ),
    )
    p.add_argument("mission", type=Path, help="mission file (TOML)")
    p.add_argument("--link", type=link_url, default="udpin:127.0.0.1:14540", metavar="URL",
                   help="link to the vehicle (default udpin:127.0.0.1:14540: listen, the vehicle speaks first)")
    p.add_argument("--vehicle", choices=VEHICLES, default="sitl",
                   help="what is at the other end (default sitl); the ArduPilot profiles run in real time")
    p.add_argument("--position", choices=("local", "global"), default="local",
                   help="ArduPilot: position from LOCAL_POSITION_NED (default) or GLOBAL_POSITION_INT")
    p.add_argument("--origin", choices=("auto", "mission", "ekf", "home"), default="auto",
                   help="ArduPilot: where the path's NED frame is anchored: the mission's [origin], the boat's "
                        "EKF origin (GPS_GLOBAL_ORIGIN) or HOME_POSITION (default auto: the mission's [origin] "
                        "if the file has one, else the EKF origin)")
    p.add_argument("--command", choices=("rc", "manual-control"), default="rc",
                   help="ArduPilot MANUAL: RC_CHANNELS_OVERRIDE ch1/ch3 PWM (default) or MANUAL_CONTROL y/z")
    p.add_argument("--max-yaw-rate", type=positive_float, default=1.0, metavar="RAD_S",
                   help="ArduPilot GUIDED: bound of the yaw-rate target [rad/s] (default 1)")
    p.add_argument("--allow-unstable-hull", action="store_true",
                   help="ArduPilot GUIDED: fly a hull that, at its u_d, departs from a straight run faster than "
                        "the boat's own yaw-rate loop can hold (over 0.15 1/s; the "
                        "paper's hull at 2 m/s: 2.64 1/s, diverged in 5 of 5 runs). Refused by default, and so is "
                        "a DO_CHANGE_SPEED that would make it so (docs/real-boat.md)")
    p.add_argument("--sysid", type=int, metavar="N",
                   help="our MAVLink system id (default: the vehicle's, learnt from its heartbeat, as a companion "
                        "computer's is; component 191)")
    p.add_argument("--rc-sysid", type=sysid, default=255, metavar="N",
                   help="ArduPilot MANUAL: the system id RC_CHANNELS_OVERRIDE and MANUAL_CONTROL go out under, the "
                        "boat's SYSID_MYGCS (default 255: ArduPilot takes overrides from that id only)")
    p.add_argument("--standby", action="store_true",
                   help="run as a service: wait for the operator's start, follow, pause, resume, and stand by again "
                        "after each run (real time only)")
    p.add_argument("--runs", type=Path, metavar="DIR",
                   help="--standby: the folder that gets a run folder per run (default asv-runs/)")
    p.add_argument("--gcs-sysid", type=sysid, default=255, metavar="N",
                   help="the ground station whose commands are obeyed (default 255, MAVProxy's and QGroundControl's "
                        "own); with signing on, any signed sender")
    p.add_argument("--gcs-timeout", type=positive_float, default=5.0, metavar="S",
                   help="no heartbeat from a ground station that was heard for S s while a run goes on -> pause "
                        "(HOLD on ArduPilot) (default 5, ArduPilot's FS_GCS_TIMEOUT in asv-boat.parm)")
    p.add_argument("--rate", type=positive_float, metavar="HZ", help="controller rate (default: [run] rate_hz)")
    p.add_argument("--controller", choices=CONTROLLER_KINDS, help="control law (default: [controller] kind)")
    add_mode_flags(p)
    p.add_argument("--duration", type=positive_float, metavar="S",
                   help="stop at this vehicle time [s] (default: [run] duration_s)")
    p.add_argument("--stale-timeout", type=positive_float, default=0.25, metavar="S",
                   help="zero thrust when no state arrived for S wall seconds (default 0.25)")
    p.add_argument("--lost-timeout", type=positive_float, default=3.0, metavar="S",
                   help="give up when no state arrived for S wall seconds (default 3)")
    p.add_argument("--connect-timeout", type=positive_float, default=30.0, metavar="S",
                   help="wait this long for the vehicle's heartbeat (default 30)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="real time only: run the loop with SCHED_FIFO priority N (1-99; needs CAP_SYS_NICE; "
                        "default 0 = normal scheduling). Refused: a warning, and the run goes on")
    p.add_argument("--tlog", type=Path, metavar="PATH", help="write all MAVLink traffic, both directions (.tlog)")
    p.add_argument("--record", type=Path, metavar="PATH", help="write the controller's diagnostics per tick (CSV)")
    add_signing_flags(p)
    add_set_flag(p)
    add_view_flags(p)
    p.add_argument("--status-file", type=Path, metavar="PATH",
                   help="rewrite a one-line JSON status (vehicle time, y_e, u, phase, state age) here twice a "
                        "second; asv-run shows it as a live status line")
    p.add_argument("--stats-json", type=Path, metavar="PATH",
                   help="write loop statistics at exit (ticks, overruns, period p50/p99/max) as JSON")
    return p


def fused_state_defaults(profile: Profile, mission: str, sets: list[str]) -> list[str]:
    """The vehicle's defaults for the mission: on ArduPilot in MANUAL (its EKF's fused state, this autopilot's
    laws on it), the controller preset FUSED_STATE_PRESET where the mission and its --set name none. GUIDED
    keeps the mission's: its yaw-rate target goes to ArduPilot's own loops, and it was not measured so."""
    if not profile.speaks_ardupilot or profile.vehicle_inner_loops or names_key(mission, sets, "controller", "preset"):
        return []
    return [f"controller.preset={FUSED_STATE_PRESET}"]


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    fused = fused_state_defaults(PROFILES[args.vehicle], args.mission, args.set)
    mission = load_for_cli(args.mission, "asv-autopilot", args.set, fused)
    if mission is None:
        return EXIT_USAGE
    if fused:
        print(f"asv-autopilot: {args.vehicle}: the boat's state is its navigation filter's (ArduPilot's EKF), and "
              f"the mission names no [controller] preset: \"{FUSED_STATE_PRESET}\" (docs/real-boat.md)",
              file=sys.stderr)
    rate = args.rate or mission.run.rate_hz
    if rate > 2000:
        print(f"asv-autopilot: --rate must be <= 2000 Hz, got {rate:g}", file=sys.stderr)
        return EXIT_USAGE
    profile = PROFILES[args.vehicle]
    mode_error = resolve_mode(args, None if profile.lockstep and not args.standby else
                              ("--standby" if args.standby else f"--vehicle {args.vehicle}"))
    if mode_error:
        print(f"asv-autopilot: {mode_error}", file=sys.stderr)
        return EXIT_USAGE
    if args.sysid is not None and not 1 <= args.sysid <= 255:
        print(f"asv-autopilot: --sysid must be in 1..255, got {args.sysid}", file=sys.stderr)
        return EXIT_USAGE
    if profile.speaks_ardupilot and rate < 10.0:
        print(f"asv-autopilot: --rate: ArduPilot needs commands at >= 10 Hz, got {rate:g}", file=sys.stderr)
        return EXIT_USAGE
    unstable = guided_refusal(mission.vessel, mission.u_d) if profile.vehicle_inner_loops else None
    if unstable is not None and not args.allow_unstable_hull:
        if not args.standby:  # the run is the file's: refused before a link is opened
            print(f"asv-autopilot: --vehicle {args.vehicle}: {unstable}; --allow-unstable-hull flies it anyway",
                  file=sys.stderr)
            return EXIT_USAGE
        print(f"asv-autopilot: warning: --vehicle {args.vehicle}: a start at the mission's u_d will be refused: "
              f"{unstable}", file=sys.stderr)  # an uploaded plan or a DO_CHANGE_SPEED may be slower
    if not args.standby and args.runs is not None:
        print("asv-autopilot: --runs is the folder of a service's run folders: give --standby too", file=sys.stderr)
        return EXIT_USAGE
    if args.standby and args.record is not None:
        print("asv-autopilot: --standby writes each run's record in its run folder (--runs), not to --record",
              file=sys.stderr)
        return EXIT_USAGE
    try:
        key = signing_key_from_args(args)
    except ValueError as exc:
        print(f"asv-autopilot: {exc}", file=sys.stderr)
        return EXIT_USAGE
    runs = (args.runs or Path("asv-runs")) if args.standby else None
    cfg = LoopConfig(
        rate_hz=rate, lockstep=args.lockstep, speedup=args.speedup,
        duration_s=args.duration if args.standby else (args.duration or mission.run.duration_s),
        connect_timeout_s=args.connect_timeout, stale_s=args.stale_timeout,
        lost_s=max(args.lost_timeout, args.stale_timeout), position=args.position, origin=args.origin,
        command=args.command, max_yaw_rate=args.max_yaw_rate, allow_unstable_hull=args.allow_unstable_hull,
        standby=args.standby, runs=runs,
        gcs_sysid=args.gcs_sysid, gcs_timeout_s=args.gcs_timeout,
    )
    tlog = recorder = link = None
    try:
        if runs is not None:
            runs.mkdir(parents=True, exist_ok=True)
        tlog = TlogWriter(args.tlog) if args.tlog else None
        recorder = open_tick_record(args.record) if args.record else None
        link = AutopilotLink(args.link, tlog, sysid=args.sysid, rc_sysid=args.rc_sysid,
                             vehicle_commands=profile.name == "sitl")
        if key is not None:
            link.enable_signing(key, state=args.signing_state)
    except (LinkError, OSError) as exc:
        print(f"asv-autopilot: {exc}", file=sys.stderr)
        for c in (tlog, recorder):
            if c is not None:
                c.close()
        return EXIT_USAGE
    if not 0 <= args.rt_priority <= 99:
        print(f"asv-autopilot: --rt-priority must be in 0..99, got {args.rt_priority}", file=sys.stderr)
        return EXIT_USAGE
    if not cfg.lockstep:
        reduce_timer_slack()
        if args.rt_priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
            except (OSError, AttributeError) as exc:
                print(f"asv-autopilot: warning: SCHED_FIFO priority {args.rt_priority} refused ({exc}); "
                      "running with normal scheduling", flush=True)
    view = None if args.standby else open_view(args, mission, "autopilot", "-autopilot")
    from mission.load import effective_toml
    from mission.runs.status import StatusLine

    line = StatusLine(None, enabled=sys.stdout.isatty() and args.status_file is None)  # a person watches
    status = status_writer(args.status_file) if args.status_file else (line.show if line.live else None)
    try:
        mission_text = effective_toml(args.mission, args.set) if args.standby else None
    except OSError:
        mission_text = None
    ap = Autopilot(mission, link, cfg, recorder, log=lambda s: print(s, flush=True), view=view, profile=profile,
                   status=status, controller_kind=args.controller, tlog=tlog,
                   view_for_run=run_view(args) if args.standby else None, mission_text=mission_text)

    def stop(signum: int, _frame: FrameType | None) -> None:
        ap.stop_requested = signum

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        code = ap.loop()
        line.close()
        if not cfg.lockstep and ap.life.last_run is not None and ap.life.last_run.periods and not args.standby:
            print(f"asv-autopilot: {ap.loop_stats_text()}", flush=True)
        life, gate = ap.life, ap.gate
        print(f"asv-autopilot: {life.ticks} ticks in {life.runs} run{'s' if life.runs != 1 else ''}, "
              f"{gate.implausible} implausible states ignored, {gate.jumps} jumps held, "
              f"{ap.supervisor.limit_cycles} limit cycles, {ap.inbound.resent} resent states answered again, "
              f"{link.dropped_text()}",
              flush=True)
    finally:
        line.close()
        link.close()
        if view is not None:
            from mission.runs.view import cost_text

            view.close()
            print(f"asv-autopilot: {cost_text(view, ap.life.ticks)}", flush=True)
        for c in (tlog, recorder):
            if c is not None:
                c.close()
    if args.stats_json is not None:
        try:
            args.stats_json.write_text(json.dumps(ap.stats(code), indent=2, allow_nan=False) + "\n")
        except OSError as exc:
            print(f"asv-autopilot: cannot write {args.stats_json}: {exc}", file=sys.stderr)
    if args.standby and code == EXIT_INTERRUPTED and ap.stop_requested == signal.SIGTERM:
        return EXIT_OK  # a service stopped (systemd's stop): handed back, done
    return code


def run_view(args: argparse.Namespace) -> Callable[[Path, Mission], object | None]:
    """A service's view of each run: saved in its run folder (``run.rrd``), or sent to the viewer that --rerun
    names, a recording per run."""
    from mission.runs.flags import ViewSpec, has_display

    spec = args.rerun
    if spec.mode == "auto":
        spec = ViewSpec("spawn") if has_display() else ViewSpec("save")

    def open_for(folder: Path, mission: Mission) -> object | None:
        if spec.mode == "off":
            return None
        from mission.runs.view import RunView

        here = ViewSpec("save", str(folder / "run.rrd")) if spec.mode == "save" else spec
        return RunView(here, mission, "autopilot")

    return open_for


if __name__ == "__main__":
    sys.exit(main())
