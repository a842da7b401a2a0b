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

from autopilot.controller import PathFollowingController
from autopilot.link import AutopilotLink
from autopilot.loop import EXIT_INTERRUPTED, AutopilotLoop, LoopConfig, Recorder
from autopilot.vehicle import PROFILES, VEHICLES
from mission.flags import (
    add_mode_flags,
    add_set_flag,
    add_signing_flags,
    add_view_flags,
    link_url,
    open_view,
    positive_float,
    resolve_mode,
    signing_key_from_args,
)
from mission.link import LinkError
from mission.load import load_for_cli
from mission.schema import CONTROLLER_KINDS
from mission.wire import TlogWriter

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
            "5 vehicle lost, 6 fence, 7 taken over, 130 interrupted."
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
    p.add_argument("--sysid", type=int, default=255, metavar="N",
                   help="our MAVLink system id (default 255; ArduPilot takes overrides only from SYSID_MYGCS)")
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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    mission = load_for_cli(args.mission, "asv-autopilot", args.set)
    if mission is None:
        return EXIT_USAGE
    rate = args.rate or mission.run.rate_hz
    if rate > 2000:
        print(f"asv-autopilot: --rate must be <= 2000 Hz, got {rate:g}", file=sys.stderr)
        return EXIT_USAGE
    profile = PROFILES[args.vehicle]
    mode_error = resolve_mode(args, None if profile.lockstep else f"--vehicle {args.vehicle}")
    if mode_error:
        print(f"asv-autopilot: {mode_error}", file=sys.stderr)
        return EXIT_USAGE
    if not 1 <= args.sysid <= 255:
        print(f"asv-autopilot: --sysid must be in 1..255, got {args.sysid}", file=sys.stderr)
        return EXIT_USAGE
    if profile.drive_mode is not None and rate < 10.0:
        print(f"asv-autopilot: --rate: ArduPilot needs commands at >= 10 Hz, got {rate:g}", file=sys.stderr)
        return EXIT_USAGE
    try:
        key = signing_key_from_args(args)
    except ValueError as exc:
        print(f"asv-autopilot: {exc}", file=sys.stderr)
        return EXIT_USAGE
    cfg = LoopConfig(
        rate_hz=rate, lockstep=args.lockstep, speedup=args.speedup,
        duration_s=args.duration or mission.run.duration_s, connect_timeout_s=args.connect_timeout,
        stale_s=args.stale_timeout, lost_s=max(args.lost_timeout, args.stale_timeout),
        position=args.position, origin=args.origin, command=args.command, max_yaw_rate=args.max_yaw_rate,
    )
    tlog = recorder = link = None
    try:
        tlog = TlogWriter(args.tlog) if args.tlog else None
        recorder = Recorder(args.record) if args.record else None
        link = AutopilotLink(args.link, tlog, sysid=args.sysid)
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
    ctrl = PathFollowingController(mission, kind=args.controller, rate_hz=rate,
                                   vehicle_inner_loops=profile.vehicle_inner_loops)
    view = open_view(args, mission, "autopilot", "-autopilot")
    from mission.status import StatusLine

    line = StatusLine(None, enabled=sys.stdout.isatty() and args.status_file is None)  # a person watches
    status = status_writer(args.status_file) if args.status_file else (line.show if line.live else None)
    loop = AutopilotLoop(mission, ctrl, link, cfg, recorder, log=lambda s: print(s, flush=True), view=view,
                         profile=profile, status=status)

    def stop(signum: int, _frame: FrameType | None) -> None:
        loop.stop_requested = signum

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        code = loop.run()
        line.close()
        print(f"asv-autopilot: {loop.ticks} ticks, {loop.implausible} implausible states ignored, "
              f"{loop.resent} resent states answered again, {link.dropped_text()}", flush=True)
    finally:
        line.close()
        link.close()
        if view is not None:
            from mission.view import cost_text

            view.close()
            print(f"asv-autopilot: {cost_text(view, loop.ticks)}", flush=True)
        for c in (tlog, recorder):
            if c is not None:
                c.close()
    if args.stats_json is not None:
        stats = {"exit_code": code, "ended_by": loop.ended_by, "ticks": loop.ticks, "lockstep": cfg.lockstep,
                 "vehicle": profile.name, "rejected": link.rejected, "implausible_states": loop.implausible,
                 "resent_states": loop.resent, "foreign": sum(link.foreign.values()), **loop.loop_stats()}
        try:
            args.stats_json.write_text(json.dumps(stats, indent=2, allow_nan=False) + "\n")
        except OSError as exc:
            print(f"asv-autopilot: cannot write {args.stats_json}: {exc}", file=sys.stderr)
    if code == EXIT_INTERRUPTED and loop.stop_requested == 0:
        return EXIT_INTERRUPTED
    return code


if __name__ == "__main__":
    sys.exit(main())
