"""Render a saved run (.rrd) to PNG with Rerun's headless viewer.

    python -m tools.render RUN.rrd -o picture.png [--time S]

Needs a Vulkan driver; without a GPU, Mesa's lavapipe (Debian:
``apt-get install mesa-vulkan-drivers``) works, with WGPU_BACKEND=vulkan
(set here for the viewer it starts). The viewer opens the recording with its
default blueprint, the time cursor goes to --time (default: the end of the
run), and the whole window is saved once the picture stops changing
(--timeout bounds the wait). The viewer listens on 127.0.0.1 only; its own
log goes to --viewer-log (default: discarded). This made the screenshot in
README.md (docs/paper-run.png).
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
from pathlib import Path

# where the Vulkan loader looks for drivers (ICD manifests) on Linux, beside $VK_ICD_FILENAMES/$VK_DRIVER_FILES
ICD_DIRS = ("/usr/share/vulkan/icd.d", "/usr/local/share/vulkan/icd.d", "/etc/vulkan/icd.d")
NO_DRIVER = ("no Vulkan driver found (no ICD manifest in " + ", ".join(ICD_DIRS) + "); the headless viewer needs "
             "one: without a GPU, Mesa's lavapipe works (Debian/Ubuntu: apt-get install mesa-vulkan-drivers)")


def vulkan_driver() -> bool:
    """Is there a Vulkan driver for the headless viewer? (A manifest named by the environment, or in ICD_DIRS.)"""
    for var in ("VK_ICD_FILENAMES", "VK_DRIVER_FILES"):
        if any(Path(f).exists() for f in os.environ.get(var, "").split(os.pathsep) if f):
            return True
    return any(glob.glob(os.path.join(d, "*.json")) for d in ICD_DIRS)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="render", description=__doc__.split("\n\n")[0])
    p.add_argument("rrd", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True)
    p.add_argument("--time", type=float, metavar="S", help="sim_time to show [s] (default: the end)")
    p.add_argument("--timeout", type=float, default=90.0, metavar="S",
                   help="wait at most this long for the picture to settle [s] (default 90)")
    p.add_argument("--viewer-log", type=Path, metavar="PATH", help="keep the headless viewer's own log here")
    args = p.parse_args(argv)
    if not args.rrd.exists():
        print(f"render: no such recording: {args.rrd}", file=sys.stderr)
        return 2
    if not vulkan_driver():
        print(f"render: {NO_DRIVER}", file=sys.stderr)
        return 2
    os.environ.setdefault("WGPU_BACKEND", "vulkan")  # for the viewer process this command starts
    from mission.runs.view import render_png

    try:
        t = render_png(args.rrd, args.output, args.time, args.timeout, args.viewer_log)
    except (RuntimeError, TimeoutError, OSError) as exc:
        log = f" (its log: {args.viewer_log})" if args.viewer_log else " (--viewer-log PATH keeps its log)"
        print(f"render: the headless viewer failed: {exc}{log}", file=sys.stderr)
        return 1
    print(f"render: {args.output} at sim_time {t:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
