"""What a command's --rerun flag asks for (mission/runs/flags.py parses it; view.py opens it), without rerun.

Apart from both so that neither imports the other at load: flags.py opens a view only when asked (it imports
mission.runs.view then), and view.py needs only these.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import uuid
from dataclasses import dataclass

VIEW_MODES = ("spawn", "connect", "serve", "save", "off")


@dataclass(frozen=True)
class ViewSpec:
    """--rerun: a mode and its argument (a URL for connect, a path for save)."""

    mode: str
    arg: str | None = None

    def __str__(self) -> str:
        return self.mode if self.arg is None else f"{self.mode}={self.arg}"


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform == "darwin"


def default_view(stem: str | None = None, headless: str = "save") -> ViewSpec:
    """Spawn the viewer where there is a display; else save stem.rrd (default: asv-<time>.rrd here), or with
    headless "off" show nothing."""
    if has_display():
        return ViewSpec("spawn")
    if headless == "off":
        return ViewSpec("off")
    return ViewSpec("save", f"{stem or 'asv-' + time.strftime('%Y%m%d-%H%M%S')}.rrd")


def view_spec(text: str) -> ViewSpec:
    """spawn | connect[=URL] | serve | save=PATH | off | auto."""
    mode, sep, arg = text.partition("=")
    if mode == "auto" and not sep:
        return ViewSpec("auto")
    if mode not in VIEW_MODES:
        raise argparse.ArgumentTypeError(f"expected auto, spawn, connect[=URL], serve, save=PATH or off, got {text!r}")
    if mode == "save" and not arg:
        raise argparse.ArgumentTypeError(f"save needs a path (save=PATH), got {text!r}")
    if mode in ("spawn", "serve", "off") and sep:
        raise argparse.ArgumentTypeError(f"{mode} takes no argument, got {text!r}")
    return ViewSpec(mode, arg or None)


def new_recording_id() -> str:
    return str(uuid.uuid4())


