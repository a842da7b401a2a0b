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
# the only modules that may import pymavlink or rerun, by their path (a file's name alone proves nothing: any
# module could be called mavlink_io.py)
EDGE = {"pymavlink": {"mission/mavlink/endpoint.py", "mission/mavlink/signing.py", "mission/mavlink/logs.py",
                      "autopilot/mavlink_io.py", "sitl/mavlink_io.py"},
        "rerun": {"mission/runs/view.py"}}
# pure math must not touch the world
PURE = {
    "autopilot": {"angles.py", "discrete.py", "guidance.py", "observer.py", "differentiator.py", "heading.py",
                  "surge.py", "baselines.py", "controller.py", "allocation.py", "safety.py", "vehicle.py",
                  "divergence.py", "plans.py", "operator.py", "supervisor.py", "handshake.py", "modes/base.py",
                  "modes/standby.py", "modes/preparing.py", "modes/following.py", "modes/paused.py",
                  "modes/handed_back.py"},
    "sitl": {"vessel.py", "environment.py", "rover.py"},
    "mission": {"mavlink/protocol.py", "mavlink/wire.py"},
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
                    assert path.relative_to(ROOT).as_posix() in allowed, f"{path.relative_to(ROOT)} imports {lib}"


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


def _module_graph() -> dict[str, set[str]]:
    """The project's modules and the project modules each imports at run time (inside functions too; a typing-only
    import under ``if TYPE_CHECKING:`` is not one)."""
    mods = {}
    for pkg in PACKAGES:
        for path in _modules(pkg):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            mods[name.removesuffix(".__init__")] = path

    def typing_only(node: ast.AST) -> bool:
        return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)

    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        deps: set[str] = set()
        todo = list(ast.parse(path.read_text()).body)
        while todo:
            node = todo.pop()
            if typing_only(node):
                continue
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                deps.update(f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in mods else node.module
                            for a in node.names)
            todo.extend(ast.iter_child_nodes(node))
        graph[name] = {d for d in deps if d in mods and d != name}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle, or None (depth-first search, grey and black marks)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                return [*stack[stack.index(d):], d]
            if d not in state and (found := visit(d)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_no_module_imports_itself_round_a_circle() -> None:
    """Mission/runs/flags.py and mission/runs/view.py imported each other (one inside a function); the modes and
    the supervisor imported the loop for its exit codes. A circle makes the layers unreadable and the order of
    imports matter."""
    assert _cycle(_module_graph()) is None, " -> ".join(_cycle(_module_graph()) or [])
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]  # the search sees one


def _mode_context_members() -> set[str]:
    tree = ast.parse((ROOT / "autopilot/modes/base.py").read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "ModeContext")
    names = {n.target.id for n in cls.body if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name)}
    return names | {n.name for n in cls.body if isinstance(n, ast.FunctionDef)}


def _ap_uses(path: Path) -> tuple[set[str], list[str]]:
    """The ModeContext names a mode's file reads through ``ap`` / ``self.ap``, and what it assigns through them."""
    used: set[str] = set()
    assigned: list[str] = []

    def root(node: ast.AST) -> str | None:
        """The first attribute after ap (ap.X... or self.ap.X...), or None."""
        chain = []
        while isinstance(node, ast.Attribute):
            chain.append(node.attr)
            node = node.value
        if isinstance(node, ast.Name) and node.id == "ap" and chain:
            return chain[-1]
        if isinstance(node, ast.Name) and node.id == "self" and len(chain) >= 2 and chain[-1] == "ap":
            return chain[-2]
        return None

    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute) and (r := root(node)) is not None:
            used.add(r)
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
            node, (ast.AugAssign, ast.AnnAssign)) else []
        for tg in targets:
            for t in (tg.elts if isinstance(tg, ast.Tuple) else [tg]):
                if isinstance(t, (ast.Attribute, ast.Subscript)) and root(t.value if isinstance(t, ast.Subscript)
                                                                          else t) is not None:
                    assigned.append(f"line {t.lineno}: {ast.unparse(t)}")
    return used, assigned


@pytest.mark.parametrize("path", sorted((ROOT / "autopilot/modes").glob("*.py")), ids=lambda p: p.name)
def test_a_mode_goes_through_its_one_door_and_assigns_nothing_of_the_autopilots(path: Path) -> None:
    """A mode sees the autopilot through ModeContext (autopilot/modes/base.py), as a Rover mode sees rover's
    set_mode, wp_nav and little else; it asks for changes and makes none behind the parts' doors."""
    used, assigned = _ap_uses(path)
    assert used <= _mode_context_members(), f"{path.name} reaches past its context: {sorted(used - _mode_context_members())}"
    assert assigned == [], f"{path.name} assigns autopilot state: {assigned}"


def test_the_mode_walker_sees_an_assignment_and_a_reach(tmp_path: Path) -> None:
    bad = tmp_path / "m.py"
    bad.write_text("def f(ap, self):\n    ap.gate.armed = False\n    self.ap.exit_code = 3\n    ap.latest.x\n")
    used, assigned = _ap_uses(bad)
    assert "latest" in used and len(assigned) == 2, (used, assigned)


def test_the_house_keeps_its_shape() -> None:
    """The checks that catch a relapse of the house: no class in the product over 300 lines, no process plumbing
    at mission/'s top level (the format only), a README of at most 450 lines, and no dates or issue numbers in
    code (they belong to docs/)."""
    import ast
    import re

    root = Path(__file__).resolve().parent.parent
    product = [p for pkg in ("autopilot", "sitl", "mission", "tools") for p in (root / pkg).rglob("*.py")]
    big = []
    for path in product:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > 300:  # type: ignore[operator]
                big.append(f"{path.relative_to(root)}:{node.name}")
    assert not big, big
    top = {p.name for p in (root / "mission").glob("*.py")}
    assert top == {"__init__.py", "expr.py", "geodesy.py", "load.py", "paths.py", "plan.py", "schema.py",
                   "shapes.py"}, top
    assert len((root / "README.md").read_text().splitlines()) <= 450
    dated = re.compile(r"\bissues? \d+\b|\(issue\b|\b20\d\d-[01]\d-[0-3]\d\b", re.I)
    found = [f"{p.relative_to(root)}:{k + 1}" for p in [*product, *(root / "tests").glob("*.py")]
             for k, line in enumerate(p.read_text().splitlines())
             if dated.search(line) and "2015-01-01" not in line and p.name != "test_boundaries.py"]
    assert not found, found
