"""Command-line flags shared by the processes (asv-sitl, asv-autopilot, asv-run).

One place validates link URLs and timing flags, so every command says the
same thing about the same mistake, e.g.
``--link: port must be in 1..65535, got 'udpin:127.0.0.1:99999'``.
"""

from __future__ import annotations

import argparse
import math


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
    return text


def optional_link_url(text: str) -> str | None:
    """A link URL, or 'none' to disable the link."""
    return None if text.lower() == "none" else link_url(text)


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def add_mode_flags(p: argparse.ArgumentParser) -> None:
    """--lockstep | --realtime, and --speedup X (real time only)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                   help="step only when the other side answers (deterministic, faster than real time; default)")
    g.add_argument("--realtime", dest="lockstep", action="store_false",
                   help="run against the wall clock and hold the last command")
    p.add_argument("--speedup", type=positive_float, default=1.0, metavar="X",
                   help="real time only: run X times faster than the wall clock (default 1)")
