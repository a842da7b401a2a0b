"""Command-line flags shared by the processes (asv-sitl, asv-autopilot, asv-run).

One place validates link URLs and timing flags, so every command says the
same thing about the same mistake, e.g.
``--link: port must be in 1..65535, got 'udpin:127.0.0.1:99999'``.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mission.runs.viewspec import VIEW_MODES, ViewSpec, default_view, has_display, new_recording_id, view_spec

__all__ = ["VIEW_MODES", "ViewSpec", "default_view", "has_display", "new_recording_id", "view_spec"]  # (re-exported)



def link_url(text: str) -> str:
    """A mavutil connection URL: udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT,
    tcp:HOST:PORT, tcpin:HOST:PORT, or a serial device /dev/NAME[,BAUD]."""
    if text.startswith("/dev/"):
        _, _, baud = text.partition(",")
        if baud and not (baud.isdigit() and int(baud) > 0):
            raise argparse.ArgumentTypeError(f"serial baud rate must be a positive integer, got {text!r}")
        return text
    scheme, sep, rest = text.partition(":")
    if not sep or scheme not in ("udpin", "udpout", "udp", "tcp", "tcpin"):
        raise argparse.ArgumentTypeError(
            f"expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or /dev/DEVICE[,BAUD], got {text!r}"
        )
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected {scheme}:HOST:PORT, got {text!r}")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"port must be in 1..65535, got {text!r}")
    problem = host_problem(host)
    if problem:
        raise argparse.ArgumentTypeError(f"{problem}, in {text!r}")
    return text


def host_problem(host: str) -> str | None:
    """Why HOST cannot be an address to send to or listen on, or None: a dotted quad that is no IPv4 address
    (999.1.1.1), or a name that does not resolve."""
    import ipaddress
    import socket

    if all(c.isdigit() or c == "." for c in host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return f"{host!r} is not an IPv4 address"
        return None
    try:
        socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        return f"cannot resolve host {host!r} ({exc})"
    return None


def optional_link_url(text: str) -> str | None:
    """A link URL, or 'none' to disable the link."""
    return None if text.lower() == "none" else link_url(text)


def _finite_float(text: str, zero_ok: bool) -> float:
    """A finite number > 0 (or >= 0 with zero_ok); argparse's error naming the value."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and (value >= 0 if zero_ok else value > 0)):
        raise argparse.ArgumentTypeError(f"must be a finite number {'>=' if zero_ok else '>'} 0, got {text!r}")
    return value


def positive_float(text: str) -> float:
    return _finite_float(text, zero_ok=False)


def non_negative_float(text: str) -> float:
    return _finite_float(text, zero_ok=True)


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def sysid(text: str) -> int:
    """A MAVLink system id, 1..255."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"a MAVLink system id is in 1..255, got {text!r}")
    return value


def add_mode_flags(p: argparse.ArgumentParser) -> None:
    """--lockstep | --realtime, and --speedup X (real time only)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--lockstep", dest="lockstep", action="store_true", default=None,
                   help="step only when the other side answers (deterministic, faster than real time; the "
                        "default with this project's SITL)")
    g.add_argument("--realtime", dest="lockstep", action="store_false",
                   help="run against the wall clock and hold the last command")
    p.add_argument("--speedup", type=positive_float, default=None, metavar="X",
                   help="run in real time, X times faster than the wall clock (default 1; implies --realtime)")


def resolve_mode(args: argparse.Namespace, realtime_only: str | None = None) -> str | None:
    """Settle the --lockstep / --realtime flags of :func:`add_mode_flags` in args.

    Lockstep unless asked otherwise (--realtime, or a --speedup); with ``realtime_only`` (what runs in
    real time only, e.g. "--vehicle ardupilot-rover"), real time, and an explicit --lockstep is the error
    returned, as is --speedup with --lockstep. Sets args.speedup (1 when not given).
    """
    if args.lockstep and args.speedup is not None:
        return f"--speedup {args.speedup:g}: a speed-up is for real time; lockstep already runs as fast as it can"
    if args.lockstep is None:
        args.lockstep = realtime_only is None and args.speedup is None  # --speedup alone means real time
    if args.speedup is None:
        args.speedup = 1.0
    if args.lockstep and realtime_only is not None:
        return f"--lockstep: {realtime_only} runs in real time only"
    return None


def add_set_flag(p: argparse.ArgumentParser) -> None:
    """--set SECTION.KEY=VALUE (repeatable): override a mission key, validated as the file would be."""
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a mission key, with the file's own checks (repeatable; e.g. "
                        "sensors.latency_s=0.04, plant.m11=33.5, controller.ft.k2=20, sensors.preset=rtk)")


def add_signing_flags(p: argparse.ArgumentParser) -> None:
    """--signing-key FILE | --signing-passphrase-env VAR | --signing-passphrase TEXT (MAVLink 2 signing)."""
    g = p.add_argument_group(
        "MAVLink 2 signing",
        "Sign everything sent and drop every packet that is unsigned or wrongly signed. Both ends need the "
        "same key. Default: no signing.",
    )
    m = g.add_mutually_exclusive_group()
    m.add_argument("--signing-key", metavar="FILE",
                   help="the 32-byte key: a file of 32 raw bytes or 64 hex digits")
    m.add_argument("--signing-passphrase-env", metavar="VAR",
                   help="the key is SHA-256 of the passphrase in environment variable VAR (as MAVProxy's "
                        "'signing setup PASSPHRASE')")
    m.add_argument("--signing-passphrase", metavar="TEXT",
                   help="the same from the command line (visible to other users in ps: prefer the env form)")
    g.add_argument("--signing-state", type=Path, metavar="FILE",
                   help="where the newest accepted signing timestamps are kept between runs, so that a packet "
                        "captured before a restart is refused after it (default: $XDG_STATE_HOME, or "
                        "~/.local/state, /asv/signing-<key id>.json)")


def signing_key_from_args(args: argparse.Namespace) -> bytes | None:
    """The 32-byte key the signing flags name, or None when signing is off.

    Raises ValueError (mission.mavlink.endpoint.SigningError for a bad key file) naming the flag or file."""
    from mission.mavlink.signing import signing_key

    passphrase, key_file = signing_args(args)
    return signing_key(passphrase, key_file) if (passphrase or key_file) else None


def signing_args(args: argparse.Namespace) -> tuple[str | None, str | None]:
    """(passphrase, key_file) from the signing flags; (None, None) when signing is off.

    Raises ValueError naming the flag when the environment variable is unset or empty."""
    if args.signing_passphrase_env:
        value = os.environ.get(args.signing_passphrase_env)
        if not value:
            raise ValueError(f"--signing-passphrase-env: environment variable {args.signing_passphrase_env} "
                             "is not set or empty")
        return value, None
    if args.signing_passphrase is not None:
        return args.signing_passphrase, None
    return None, args.signing_key


def add_view_flags(p: argparse.ArgumentParser, headless: str = "save") -> None:
    """--rerun SPEC and --rerun-recording-id ID, the same on every command (headless: what auto does without a
    display, as open_view is told)."""
    otherwise = "else save a timestamped .rrd" if headless == "save" else "else none"
    p.add_argument(
        "--rerun", type=view_spec, default=ViewSpec("auto"), metavar="SPEC",
        help="live view in Rerun: spawn (open a viewer), connect[=URL] (a running viewer), serve (gRPC server), "
             f"save=PATH (.rrd), off; default auto: spawn where a display exists, {otherwise}",
    )
    p.add_argument("--rerun-recording-id", metavar="ID",
                   help="join this recording (processes of one run share it; default: a new one)")


def resolve_view(spec: ViewSpec, stem: str, headless: str = "save") -> ViewSpec:
    return default_view(stem, headless) if spec.mode == "auto" else spec


def open_view(args: argparse.Namespace, mission: Any, role: str, suffix: str = "", headless: str = "save") -> Any:
    """The view a command's --rerun flags ask for (a mission.runs.view.RunView), or None for off.

    The default (auto) without a display: the recording goes to asv-runs/<time>-<mission><suffix>.rrd, or with
    headless "off" there is none. rerun is imported only when the view is on.
    """
    stem = f"asv-runs/{time.strftime('%Y%m%d-%H%M%S')}-{mission.name}{suffix}"
    spec = resolve_view(args.rerun, stem, headless)
    if spec.mode == "off":
        return None
    from mission.runs.view import RunView

    return RunView(spec, mission, role, args.rerun_recording_id)


EXIT_INTERRUPTED = 130  # every command's exit on Ctrl-C (SIGINT), as a shell's 128 + 2


def ctrl_c_interrupts() -> None:
    """Ctrl-C (SIGINT) raises KeyboardInterrupt here, as the command's stop-and-say-what-is-stored expects, even
    where this process was started with SIGINT ignored: Python installs its handler only when it finds the
    default, and a shell's background job (``asv-eval ... &``) or a test runner's worker hands down SIG_IGN, so
    ``kill -INT`` did nothing and the campaign ran to its end (measured under pytest-xdist)."""
    signal.signal(signal.SIGINT, signal.default_int_handler)


def interruptible(command: str, kept: str) -> Callable[[Callable[..., int]], Callable[..., int]]:
    """A command's main that Ctrl-C ends with exit 130 and a line saying what was kept (no traceback)."""
    def wrap(main: Callable[..., int]) -> Callable[..., int]:
        @functools.wraps(main)
        def run(*args: object, **kwargs: object) -> int:
            ctrl_c_interrupts()
            try:
                return main(*args, **kwargs)
            except KeyboardInterrupt:
                print(f"\n{command}: interrupted (Ctrl-C); {kept}", file=sys.stderr)
                return EXIT_INTERRUPTED
        return run
    return wrap
