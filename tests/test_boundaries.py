"""Architecture: autopilot and sitl never import each other; pymavlink and rerun stay at the edges.

Walks every module's AST (imports inside functions included), as
python-control's docstrings_test walks its package.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("autopilot", "sitl", "mission", "tools")

# which top-level packages each package may import (besides the standard library and numpy/scipy)
FORBIDDEN = {
    "autopilot": {"sitl", "tools"},
    "sitl": {"autopilot", "tools"},
    "mission": {"autopilot", "sitl", "tools"},
    "tools": set(),
}
# the only modules that may import pymavlink or rerun
EDGE = {"pymavlink": {"link.py"}, "rerun": {"view.py"}}
# pure math must not touch the world
PURE = {
    "autopilot": {"angles.py", "discrete.py", "guidance.py", "observer.py", "differentiator.py", "heading.py",
                  "surge.py", "baselines.py", "controller.py", "allocation.py", "safety.py", "vehicle.py",
                  "divergence.py", "plans.py", "operator.py", "supervisor.py", "handshake.py", "modes/base.py",
                  "modes/standby.py", "modes/preparing.py", "modes/following.py", "modes/paused.py",
                  "modes/handed_back.py"},
    "sitl": {"vessel.py", "environment.py", "rover.py"},
    "mission": {"protocol.py"},
}
IMPURE = {"socket", "time", "logging", "pymavlink", "rerun", "threading", "asyncio"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def _modules(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_import_boundaries(pkg: str) -> None:
    assert _modules(pkg), f"no modules found under {pkg}/"
    for path in _modules(pkg):
        bad = _imports(path) & FORBIDDEN[pkg]
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_pymavlink_and_rerun_only_in_edge_modules() -> None:
    for pkg in PACKAGES:
        for path in _modules(pkg):
            for lib, allowed in EDGE.items():
                if lib in _imports(path):
                    assert path.name in allowed, f"{path.relative_to(ROOT)} imports {lib}"


def test_math_modules_are_pure() -> None:
    for pkg, names in PURE.items():
        for name in names:
            path = ROOT / pkg / name
            assert path.exists(), path
            bad = _imports(path) & IMPURE
            assert not bad, f"{pkg}/{name} imports {sorted(bad)}"


def test_the_walker_sees_a_violation(tmp_path: Path) -> None:
    bad = tmp_path / "m.py"
    bad.write_text("def f():\n    from sitl.vessel import VesselSim\n    import pymavlink.mavutil\n")
    assert {"sitl", "pymavlink"} <= _imports(bad)


def test_a_mission_without_a_spline_loads_without_scipy_interpolate() -> None:
    """Loading any mission imports mission/shapes.py; scipy.interpolate (0.4-0.7 s to import, measured) is for
    splines only, so the paper's formula path and the circle never import it, and the harbour's plan does."""
    code = ("import sys; from mission.load import load; load('paper'); load('circle'); "
            "print('scipy.interpolate' in sys.modules); load('harbour'); print('scipy.interpolate' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split() == ["False", "True"], out.stderr


def test_the_vehicle_process_starts_without_scipy_signal() -> None:
    """scipy.signal takes a second or more to import (measured: 3.8 of the vehicle's 5.9 s start-up on a busy
    machine); only gusts need it, so a mission without them never imports it."""
    code = ("import sys, sitl.cli; from mission.load import load; from sitl.environment import Environment; "
            "m = load('paper'); Environment(m.disturbance, m.plant); print('scipy.signal' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "False", out.stderr
