"""Missions from the real world: shapes in mission files, planner imports, checks, safe input."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import pytest
from conftest import ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission.geodesy import geodetic_to_ned
from mission.load import MissionError, load, loads
from mission.plan import PlanError, read_plan
from mission.shapes import ArcPath, LemniscatePath, SegmentsPath, SplinePath
from tools.mission_cli import main as mission_main
from tools.sim import simulate

EXAMPLES = ROOT / "mission" / "examples"
BASE = """
[start]
x = 0.0
y = 0.0
psi = 0.0
u = 2.0
"""


@pytest.mark.slow
@pytest.mark.parametrize(("name", "rms_max"), [
    ("paper", 0.01), ("paper-robust", 0.01), ("circle", 0.01), ("lemniscate", 0.01), ("harbour", 0.01),
    # the gains for real boats, k1 scaled to its yaw authority (0.87), and the rtk filter: 13.2 mm in its gusts,
    # where the paper's gains give 2.4 mm here but 67.8 mm in its realistic world (docs/performance.md, "Gains for real boats")
    ("blueboat", 0.02),
])
def test_every_example_runs_and_converges(name: str, rms_max: float) -> None:
    assert {p.stem for p in EXAMPLES.glob("*.toml")} == {"paper", "paper-robust", "circle", "lemniscate", "harbour",
                                                          "blueboat", "maneuvers", "motorboat-maneuvers",
                                                          "motorboat"}  # the next tests
    m = simulate(load(EXAMPLES / f"{name}.toml"), rate_hz=50.0).metrics()
    assert m["t_conv_ye"] is not None and m["t_conv_ye"] < 40.0
    assert m["rms_ye"] < rms_max


@pytest.mark.slow
@pytest.mark.parametrize(("name", "seconds"), [("maneuvers", 300.0), ("motorboat-maneuvers", 240.0)])
def test_the_maneuvers_examples_fly_their_program_to_the_end(name: str, seconds: float) -> None:
    """Open loop: it follows no path, so the run is only asked to last, braking and turning included."""
    m = simulate(load(EXAMPLES / f"{name}.toml"), rate_hz=50.0).metrics()
    assert m["steps"] == round(50 * seconds) and m["sim_time"] == pytest.approx(seconds), m


@pytest.mark.slow
def test_the_motorboat_example_runs_to_its_end_on_its_first_guess_hull() -> None:
    """Its [vessel] is a guess for ArduPilot's motorboat, to be replaced by asv-identify's and asv-tune's; on
    this project's vessel with that guess it must at least fly its path to the end, near it."""
    m = simulate(load(EXAMPLES / "motorboat.toml"), rate_hz=50.0).metrics()
    assert m["sim_time"] == pytest.approx(160.0) and m["rms_ye"] < 0.5, m


def test_shape_kinds_load() -> None:
    circle = loads(BASE + '[path]\nkind = "circle"\ncenter = [10.0, 0.0]\nradius = 80\ndirection = "ccw"\n', "c.toml")
    assert isinstance(circle.path.path, ArcPath) and circle.path.path.sgn == -1.0
    assert circle.path.theta_max is None and circle.theta_start() < circle.path.path.period
    lem = loads(BASE + '[path]\nkind = "lemniscate"\na = 60\n', "l.toml")
    assert isinstance(lem.path.path, LemniscatePath)
    spline = loads(BASE + '[path]\nkind = "spline"\nwaypoints = [[0, 0], [50, 10], [100, 0]]\n', "s.toml")
    assert isinstance(spline.path.path, SplinePath)
    assert (spline.path.theta_min, spline.path.theta_max) == spline.path.path.theta_range  # the run ends at the end
    segs = loads(BASE + """
[path]
kind = "segments"
[[path.segments]]
kind = "line"
start = [0, 0]
heading_deg = 0
length = 30
[[path.segments]]
kind = "arc"
center = [30, 70]
radius = 70
start_deg = -90
sweep_deg = 90
""", "g.toml")
    assert isinstance(segs.path.path, SegmentsPath)


@pytest.mark.parametrize(
    ("path_table", "message"),
    [
        ('kind = "spiral"', "[path].kind: must be one of formula, line, arc"),
        ('kind = "circle"\ncenter = [0, 0]', "[path].radius: missing (needed by kind = 'circle')"),
        ('kind = "circle"\nradius = 70\ncenter = [0]', "[path].center: must be [north, east] in m (two numbers), got [0]"),
        ('kind = "circle"\nradius = 70\ndirection = "left"', "[path].direction: must be 'cw' or 'ccw', got 'left'"),
        ('kind = "circle"\nradius = -1', "[path]: an arc needs radius > 0"),
        ('kind = "spline"\nwaypoints = [[0, 0]]', "[path]: a spline needs at least 2 waypoints"),
        ('kind = "spline"\nwaypoints = [[0, 0], [0, nan]]', "[path].waypoints[1]: must be finite"),
        ('kind = "spline"\nwaypoints = [[0, 0], [1, 1], [1, 1]]', "[path]: waypoints 1 and 2 coincide"),
        ('kind = "line"\nheading_deg = 0\nlength = 10\nradius = 3', "[path]: unknown key 'radius'"),
        ('kind = "segments"\n[[path.segments]]\nkind = "circle"\nradius = 3',
         "[path.segments[0]].kind: a segment is 'line', 'arc' or 'spline', got 'circle'"),
        ('kind = "segments"\n[[path.segments]]\nkind = "line"\nheading_deg = 0\nlength = 30\n'
         '[[path.segments]]\nkind = "line"\nstart = [30, 0]\nheading_deg = 90\nlength = 10',
         "[path]: segment 2: the tangent jumps by 90 deg at the joint with segment 1"),
        ('kind = "lissajous"\nA = 10\nB = 10\na = 1\nb = 1\ntheta0 = 0.5',
         "[path]: path is degenerate"),  # x = y = 10 sin t: p' = 0 at t = pi/2, on the range
        ('kind = "plan"\nfile = "nope.plan"', "[path].file: "),
    ],
)
def test_path_errors_name_the_key(path_table: str, message: str) -> None:
    with pytest.raises(MissionError, match=re.escape(message)):
        loads(BASE + "[path]\n" + path_table + "\n", "m.toml")


def test_plan_import_uses_the_planned_home_and_skips_other_commands() -> None:
    plan = read_plan(EXAMPLES / "harbour.plan")
    assert len(plan.waypoints) == 8 and plan.skipped == 0 and plan.speed == 2.0  # its DO_CHANGE_SPEED is u_d
    m = load(EXAMPLES / "harbour.toml")
    assert (m.origin.lat, m.origin.lon) == pytest.approx(plan.home[:2])
    first = geodetic_to_ned(*plan.waypoints[0][:2], *plan.home[:2])
    assert m.path.path.point(0.0) == (pytest.approx(first[0]), pytest.approx(first[1]))
    # the file's home is 10 m S, 5 m W, as written with the WGS-84 radii; ArduPilot's sphere reads 0.18 % more
    assert first == (pytest.approx(10.0, abs=0.03), pytest.approx(5.0, abs=0.03))


def test_a_given_origin_wins_over_the_plans(tmp_path: Path) -> None:
    shutil.copy(EXAMPLES / "harbour.plan", tmp_path / "h.plan")
    text = BASE + '[origin]\nlat = 46.449\nlon = 6.55\n[path]\nkind = "plan"\nfile = "h.plan"\n'
    (tmp_path / "m.toml").write_text(text)
    m = load(tmp_path / "m.toml")
    assert m.origin.lat == 46.449
    assert m.path.path.point(0.0)[0] == pytest.approx(111.2 + 0.0, abs=1.0)  # the first waypoint is 0.001 deg N


def _plan(items: list, home: list | None = None) -> str:
    mission: dict = {"items": items, "version": 2}
    if home is not None:
        mission["plannedHomePosition"] = home
    return json.dumps({"fileType": "Plan", "mission": mission})


def _wp(lat: float | None, lon: float) -> dict:
    return {"type": "SimpleItem", "command": 16, "params": [0, 0, 0, 0, lat, lon, 0]}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{ not json", "h.plan: not valid JSON: "),
        ('{"fileType": "Mission"}', "h.plan: not a QGroundControl plan"),
        (_plan([_wp(46.45, 6.55)]), "h.plan: 1 waypoint item(s) (NAV_WAYPOINT, NAV_SPLINE_WAYPOINT); a path needs at least 2"),
        (_plan([_wp(46.45, 6.55), {"type": "ComplexItem", "complexItemType": "survey"}]),
         "h.plan: mission.items[1]: complex item 'survey' is not supported"),
        (_plan([_wp(46.45, 6.55), _wp(None, 6.55)]), "h.plan: mission.items[1]: position must be numbers"),
        (_plan([_wp(46.45, 6.55), _wp(95.0, 6.55)]), "h.plan: mission.items[1]: latitude/longitude out of range"),
        (_plan([_wp(46.45, 6.55), _wp(0.0, 0.0)]), "h.plan: mission.items[1]: position (0, 0) is not a real position"),
        (_plan([_wp(46.45, 6.55), _wp(46.46, 6.55)], home=[1, 2]), "h.plan: mission.plannedHomePosition: expected"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t46.45\t6.55\t0\t1\n1\t0\t3\t16\t0\t0\t0\t0\t46.45\t6.56\n",
         "h.plan: line 3: expected 12 fields, got 10"),
        ("QGC WPL 110\nx\t0\t3\t16\t0\t0\t0\t0\t46.45\t6.55\t0\t1\n", "h.plan: line 2: index and command must be integers"),
        ("QGC WPL 100\n", "h.plan: line 1: expected the header 'QGC WPL 110'"),
    ],
)
def test_bad_waypoint_files_name_the_place(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "h.plan"
    p.write_text(text)
    with pytest.raises(PlanError, match=re.escape(message)):
        read_plan(p)


def test_wpl_file_with_home_as_item_zero(tmp_path: Path) -> None:
    p = tmp_path / "r.waypoints"
    p.write_text("QGC WPL 110\n"
                 "0\t1\t0\t16\t0\t0\t0\t0\t46.4500000\t6.5500000\t372\t1\n"
                 "1\t0\t3\t16\t0\t0\t0\t0\t46.4504500\t6.5500000\t0\t1\n"
                 "2\t0\t3\t178\t1\t2\t-1\t0\t0\t0\t0\t1\n"
                 "3\t0\t3\t16\t0\t0\t0\t0\t46.4504500\t6.5506500\t0\t1\n")
    plan = read_plan(p)
    assert plan.home == (46.45, 6.55, 372.0) and len(plan.waypoints) == 2 and plan.speed == 2.0
    n, e = geodetic_to_ned(*plan.waypoints[1][:2], *plan.home[:2])
    assert (n, e) == (pytest.approx(50.0, abs=0.1), pytest.approx(49.8, abs=0.2))


def test_convert_writes_a_mission_that_loads_and_runs(tmp_path: Path, capsys) -> None:
    out = tmp_path / "harbour_run.toml"
    assert mission_main(["convert", str(EXAMPLES / "harbour.plan"), "-o", str(out)]) == 0
    m = load(out)
    # the gains for real boats and the rtk filter, written out where the user sees them
    assert 'preset = "real-boat"' in out.read_text() and 'sensors = "rtk"' in out.read_text()
    assert (m.controller.preset, m.controller.ft.k1, m.estimator.sensors) == ("real-boat", 6.0, "rtk")
    plan = read_plan(EXAMPLES / "harbour.plan")
    for (la, lo, _), k in zip(plan.waypoints, m.path.path.knots, strict=True):
        n, e = geodetic_to_ned(la, lo, *plan.home[:2])
        assert m.path.path.point(k) == (pytest.approx(n, abs=2e-3), pytest.approx(e, abs=2e-3))
    metrics = simulate(m, rate_hz=50.0).metrics()
    assert metrics["rms_ye"] < 0.01
    assert mission_main(["convert", str(EXAMPLES / "harbour.plan"), "-o", str(out)]) == 2  # no silent overwrite
    assert "exists; --force overwrites it" in capsys.readouterr().err


def test_check_reports_and_warns(tmp_path: Path, capsys) -> None:
    assert mission_main(["check", str(EXAMPLES / "paper.toml")]) == 0
    out = capsys.readouterr().out
    assert "valid" in out and "R_min = m11 u_d / d22 = 60.0 m" in out and "0 warnings" in out
    assert ("straight-line stability at u_d: unstable, a straight run departs at 2.64 1/s (d22 d33 + m11 (m11 - m22) "
            "u_d^2 = -824); over GUIDED's 0.15 1/s: --vehicle ardupilot-rover-guided refuses it (below 0.26 m/s it "
            "would not), MANUAL flies it") in out, out
    # the dry run's figures, the delay margin and the noise sensitivity of the paper's gains (docs/performance.md, "The robust autopilot")
    assert "dry run (asv-sim, 160 s, its own world): converged 33.8 s, rms_ye 1.17 mm" in out, out
    assert "delay margin: an untold state age of 0 ms (fails at 20 ms)" in out, out
    assert "noise (rtk sensors): rms_ye 58.6 mm" in out, out
    # the paper's gains on a boat that says it has rtk sensors: warned
    rtk = tmp_path / "rtk.toml"
    rtk.write_text((EXAMPLES / "paper.toml").read_text() + '\n[estimator]\nsensors = "rtk"\n')
    assert mission_main(["check", str(rtk)]) == 0
    out = capsys.readouterr().out
    assert "warning: with the rtk sensors [estimator] names, the gains do not hold" in out, out
    # a 60 ms latency the autopilot takes as fresh (state_age_s 0) is past the real-boat gains' 40 ms margin
    late = tmp_path / "late.toml"
    late.write_text((EXAMPLES / "harbour.toml").read_text().replace('file = "harbour.plan"', f'file = "{EXAMPLES / "harbour.plan"}"')
                    + "\n[sensors]\nlatency_s = 0.06\n[estimator]\nstate_age_s = 0.0\n")
    assert mission_main(["check", str(late)]) == 0
    out = capsys.readouterr().out
    assert "warning: [estimator] state_age_s is 60 ms short of [sensors] latency_s, past the gains' delay margin " \
           "(40 ms)" in out, out
    tight = tmp_path / "tight.toml"
    tight.write_text((EXAMPLES / "circle.toml").read_text().replace("radius = 80.0", "radius = 40.0"))
    assert mission_main(["check", str(tight)]) == 3  # the warning came true: its dry run diverges
    out = capsys.readouterr().out
    assert "the hull cannot hold that turn" in out and "cannot run" in out and "diverges" in out
    bad = tmp_path / "bad.toml"
    bad.write_text('[path]\nx = "theta.__class__"\ny = "0"\n')
    assert mission_main(["check", str(bad)]) == 2
    assert "bad.toml: [path].x: attribute access is not allowed at column 6" in capsys.readouterr().err


def test_show_draws_a_png(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    png = tmp_path / "p.png"
    assert mission_main(["show", str(EXAMPLES / "lemniscate.toml"), "-o", str(png)]) == 0
    head = png.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and int.from_bytes(head[16:20], "big") == 800
    # without -o: NAME.png in the current folder, never beside the shipped example
    before = set(EXAMPLES.iterdir())
    monkeypatch.chdir(tmp_path)
    assert mission_main(["show", str(EXAMPLES / "lemniscate.toml")]) == 0
    assert (tmp_path / "lemniscate.png").is_file() and set(EXAMPLES.iterdir()) == before


def test_hostile_formulas_are_refused_quickly() -> None:
    for text, message in (
        ("(" * 500 + "theta" + ")" * 500, "nested deeper than"),
        ("theta+" * 2000 + "1", "longer than"),
        ("9**9**9**9", "too large"),
        ("__import__(1)", "calling '__import__' is not allowed"),
        ("exp(exp(exp(theta)))", "path cannot be evaluated"),  # overflows on the range: an error, not a hang
    ):
        with pytest.raises(MissionError, match=re.escape(message)):
            loads(f'[path]\nx = "{text}"\ny = "theta"\n', "h.toml")


SEEDS = [(EXAMPLES / f).read_text() for f in ("paper.toml", "circle.toml", "lemniscate.toml")]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.sampled_from(SEEDS), edits=st.lists(
    st.tuples(st.floats(0, 1), st.sampled_from(["delete", "insert", "replace"]),
              st.text(alphabet='abcxyz0123456789.-+*/()[]="\n#_ e', min_size=1, max_size=4)),
    min_size=1, max_size=6))
def test_mutated_mission_texts_give_a_mission_or_a_mission_error(seed: str, edits: list) -> None:
    """Random edits of real missions: the loader answers with a Mission or a MissionError, nothing else."""
    text = seed
    for where, op, chunk in edits:
        i = int(where * len(text))
        if op == "delete":
            text = text[:i] + text[i + len(chunk):]
        elif op == "insert":
            text = text[:i] + chunk + text[i:]
        else:
            text = text[:i] + chunk + text[i + len(chunk):]
    try:
        m = loads(text, "fuzz.toml")
    except MissionError as exc:
        assert str(exc).startswith("fuzz.toml")
        return
    assert math.isfinite(m.theta_start())


def _qgc_plan_with_everything() -> str:
    """Waypoints of both kinds, a speed change, a loiter, a survey with its generated items, a geofence."""
    def item(cmd: int, lat: float = 0.0, lon: float = 0.0, p2: float = 0.0) -> dict:
        return {"type": "SimpleItem", "command": cmd, "params": [1, p2, -1, 0, lat, lon, 0]}

    survey = {"type": "ComplexItem", "complexItemType": "survey",
              "TransectStyleComplexItem": {"Items": [item(16, 46.4510, 6.5510), item(206), item(16, 46.4515, 6.5510)]}}
    items = [item(16, 46.4500, 6.5500), item(178, p2=1.5), item(82, 46.4505, 6.5505), item(19, 46.4505, 6.5505),
             survey, item(178, p2=3.0)]
    doc = {"fileType": "Plan", "mission": {"items": items, "plannedHomePosition": [46.4499, 6.5499, 0]},
           "geoFence": {"version": 2, "circles": [
               {"circle": {"center": [46.4499, 6.5499], "radius": 400.0}, "inclusion": True, "version": 1},
               {"circle": {"center": [46.4520, 6.5520], "radius": 5.0}, "inclusion": False, "version": 1}]}}
    return json.dumps(doc)


def test_qgc_import_names_every_item_it_skips_and_uses_speed_and_fence(tmp_path: Path, capsys) -> None:
    (tmp_path / "q.plan").write_text(_qgc_plan_with_everything())
    plan = read_plan(tmp_path / "q.plan")
    assert len(plan.waypoints) == 4  # NAV_WAYPOINT, NAV_SPLINE_WAYPOINT, and the survey's two generated ones
    assert plan.speed == 1.5
    text = "\n".join(plan.notes)
    # the loiter on the waypoint before it: a hold there, no point of its own (and each NAV_WAYPOINT's param1,
    # 1 here, is its hold time, as ArduPilot reads it)
    (stop,) = [st for st in plan.stops if st.where == "q.plan: mission.items[3]"]
    assert stop.kind == "hold" and stop.index == 1 and stop.seconds == 1.0, stop
    assert [st.index for st in plan.stops] == [0, 1, 2, 3], plan.stops
    assert "mission.items[4] (survey).TransectStyleComplexItem.Items[1]: MAV_CMD 206 (DO_SET_CAM_TRIGG_DIST)" in text
    assert "mission.items[5]: MAV_CMD 178 (DO_CHANGE_SPEED) to 3 m/s skipped: a mission has one desired speed" in text
    # a mission on the plan takes its speed and its fence
    (tmp_path / "m.toml").write_text('[path]\nkind = "plan"\nfile = "q.plan"\n[start]\nx = -10.0\ny = -10.0\n')
    m = load(tmp_path / "m.toml")
    assert m.u_d == 1.5 and m.safety.max_range_m == pytest.approx(400.0, abs=0.01)
    assert any("exclusion circle not enforced" in n for n in m.notes)
    # its stops are the mission's, made on the file's path as on an upload (each waypoint's 1 s, the loiter's)
    assert [(st.waypoint, st.action, st.hold_s) for st in m.stops] == [(0, "hold", 1.0), (1, "hold", 1.0),
                                                                         (2, "hold", 1.0), (3, "hold", 1.0)]
    assert mission_main(["check", str(tmp_path / "m.toml")]) in (0, 3)
    out = capsys.readouterr().out
    assert "stops: waypoint 0: hold 1 s (q.plan: mission.items[0]); " in out, out
    assert "waypoint 1: hold 1 s (q.plan: mission.items[3])" in out, out
    assert "its hold is made" not in out
    assert "from the plan: q.plan: u_d = 1.5 m/s from its DO_CHANGE_SPEED" in out
    # convert writes the speed, the fence's range and the stops, as [[stop]] tables at their waypoints
    assert mission_main(["convert", str(tmp_path / "q.plan"), "-o", str(tmp_path / "c.toml")]) == 0
    err = capsys.readouterr().err
    assert "mission.items[3]" not in err, err  # made, not warned
    c = load(tmp_path / "c.toml")
    assert c.u_d == 1.5 and c.safety.max_range_m == pytest.approx(400.0, abs=0.1)
    assert [(st.waypoint, st.action, st.hold_s, st.theta) for st in c.stops] == [
        (st.waypoint, st.action, st.hold_s, pytest.approx(st.theta, abs=1e-3)) for st in m.stops]
    assert "[[stop]]                 # q.plan: mission.items[3]\nwaypoint = 1\nhold_s = 1\n" in (
        tmp_path / "c.toml").read_text()


def test_check_names_a_circle_as_one_and_its_laps(capsys) -> None:
    """Check called the circle an "arc", its start "theta 8.429e-08" and the run's 640.1 m its length."""
    assert mission_main(["check", str(EXAMPLES / "circle.toml"), "--no-margins"]) == 0
    out = capsys.readouterr().out
    assert "path: circle, radius 80 m, 502.7 m round, theta 0 to 640" in out, out
    assert "length followed: 640.1 m, 1.27 times round" in out, out


def test_check_counts_a_lemniscates_laps_in_its_own_theta(capsys) -> None:
    """A lemniscate's theta is an angle, its period 2 pi: the laps are the theta span over it (2.21 for the shipped
    one's 800 m), not the metres over 2 pi (it said "127.35 times round")."""
    import math

    from mission.load import load as load_mission

    m = load_mission(EXAMPLES / "lemniscate.toml")
    assert mission_main(["check", str(EXAMPLES / "lemniscate.toml"), "--no-margins"]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if "times round" in x)
    laps = float(line.split(", ")[1].split()[0])
    assert m.path.path.period == pytest.approx(2 * math.pi) and 1.5 < laps < 3.0, line


def test_check_refuses_a_mission_that_cannot_run(tmp_path: Path, capsys) -> None:
    far = tmp_path / "far.toml"
    far.write_text('[path]\nkind = "line"\nstart = [0.0, 0.0]\nheading_deg = 0\nlength = 100\n'
                   "[start]\nx = 600.0\ny = 0.0\n")
    assert mission_main(["check", str(far)]) == 3
    out = capsys.readouterr().out
    assert "far: cannot run" in out and "nothing to follow" in out and "past [run] max_cross_track_m" in out
    assert mission_main(["check", str(EXAMPLES / "paper.toml")]) == 0
    out = capsys.readouterr().out
    assert "paper: valid" in out and "Path" not in out and "e-1" not in out  # no class names, no float dust


def test_convert_finds_a_shipped_plan_by_name_as_check_does(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # not the examples' folder: the name alone
    assert mission_main(["convert", "harbour.plan", "-o", str(tmp_path / "h.toml")]) == 0
    assert len(load(tmp_path / "h.toml").path.path.knots) == 8  # the plan's 8 waypoints


def test_a_misspelled_mission_name_gets_a_suggestion() -> None:
    from mission.load import MissionError

    with pytest.raises(MissionError, match=r"papr: no such mission file \(did you mean paper\?"):
        load("papr")
    with pytest.raises(MissionError) as info:
        load("zzzz")
    assert "did you mean" not in str(info.value)


def test_a_run_folders_mission_loads_on_its_own_with_its_waypoint_file(tmp_path: Path) -> None:
    """asv-run keeps the effective mission in its run folder; a plan mission's named harbour.plan beside it, and
    there was none there, so the folder's mission.toml did not load ("no such waypoint file")."""
    from mission.load import keep_mission

    written = keep_mission("harbour", ["speed.u_d=1.5"], tmp_path)
    assert (tmp_path / "harbour.plan").read_bytes() == (EXAMPLES / "harbour.plan").read_bytes()
    kept, want = load(written), load(EXAMPLES / "harbour.toml", ["speed.u_d=1.5"])
    assert kept.u_d == 1.5 and kept.path.path.knots == want.path.path.knots
    assert kept.path.path.coef == want.path.path.coef
    paper = tmp_path / "paper"
    paper.mkdir()
    keep_mission("paper", [], paper)  # no waypoint file: the mission alone
    assert [p.name for p in paper.iterdir()] == ["mission.toml"]


def test_shows_north_arrow_stands_in_the_margin_off_the_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The north arrow covered the paper path's end marker (top right): it stands right of the plot now."""
    import matplotlib.pyplot as plt

    kept: list = []
    monkeypatch.setattr(plt, "close", kept.append)
    assert mission_main(["show", str(EXAMPLES / "paper.toml"), "-o", str(tmp_path / "p.png")]) == 0
    (fig,) = kept
    (north,) = [t for t in fig.axes[0].texts if t.get_text() == "N"]
    assert north.xy[0] > 1.0 and north.xyann[0] > 1.0  # axes fraction: past the right edge, where no path is


def test_check_says_which_preset_ardupilot_takes_and_measures_it_on_an_ekfs_state(capsys) -> None:
    """A mission that names no [controller] preset flies "real-boat" here and "ekf" on ArduPilot in MANUAL
    (autopilot/cli.py): check says both, and measures the second on an EKF-like state (sensors preset "ekf")."""
    assert mission_main(["check", "blueboat"]) == 0
    out = capsys.readouterr().out
    assert 'controller: ft, preset "real-boat", [estimator] sensors "rtk"; on ArduPilot in MANUAL, preset "ekf"' in out
    line = next(s for s in out.splitlines() if "an EKF's state): " in s)
    assert "rms_ye" in line and "delay margin" in line and "limit cycles" in line, line
    assert float(line.split("rms_ye ")[1].split(" mm")[0]) < 10.0, line
    assert mission_main(["check", "paper", "--no-margins"]) == 0
    out = capsys.readouterr().out
    assert 'preset "paper", [estimator] sensors "none"\n' in out and "on ArduPilot in MANUAL" not in out
