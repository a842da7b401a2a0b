"""The Rerun view: recordings read back hold the expected entities and values; no viewer is no problem."""

from __future__ import annotations

import csv
import itertools
import math
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from conftest import NEAR, PAPER

from mission.load import load
from mission.runs.flags import ViewSpec, default_view, view_spec
from mission.runs.view import RunView
from tools.render import vulkan_driver
from tools.sim import CSV_COLUMNS
from tools.sim import main as sim_main


def read_rrd(path: Path) -> dict[str, list]:
    """Entity/component columns of a recording on the sim_time timeline, with its times."""
    with rr.server.Server(datasets={"run": [str(path)]}) as server:
        client = server.client()  # must outlive the query: the reader runs through it
        df = client.get_dataset("run").reader(index="sim_time").to_pandas()
        del client
    out: dict[str, list] = {"sim_time": list(df["sim_time"])}
    for col in df.columns:
        if col.startswith("/"):
            out[col] = list(df[col])
    return out


def read_events(path: Path) -> list[tuple[float, str]]:
    """(sim_time [s], text) of every event, in order (on the events' own timeline, so none at the same
    sim_time is merged away)."""
    with rr.server.Server(datasets={"run": [str(path)]}) as server:
        client = server.client()
        df = client.get_dataset("run").reader(index="event").to_pandas()
        del client
    col = "/events:TextLog:text"
    rows = df[df[col].notna()].sort_values("event")
    return [(t.total_seconds(), str(np.asarray(v).ravel()[0])) for t, v in zip(rows["sim_time"], rows[col], strict=True)]


def _present(values: list) -> list:
    return [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]


def _point(v: object) -> np.ndarray:
    """One logged Points2D position (an array of one 2-vector) as a flat float array."""
    return np.concatenate([np.asarray(p, dtype=float).ravel() for p in v])  # type: ignore[attr-defined]


def test_asv_sim_recording_holds_the_track_and_the_series(tmp_path: Path) -> None:
    rrd, series = tmp_path / "sim.rrd", tmp_path / "sim.csv"
    assert sim_main([str(NEAR), "--rerun", f"save={rrd}", "--csv", str(series)]) == 0
    data = read_rrd(rrd)
    track = _present(data["/map/track:Points2D:positions"])
    with series.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(track) == len(rows) == 600  # one track point per tick: 12 s at 50 Hz
    last = rows[-1]
    # the last track point is the last state, drawn as (east, -north)
    assert np.allclose(_point(track[-1]), [float(last["y"]), -float(last["x"])], atol=1e-4)
    for entity in ("/series/errors/y_e:Scalars:scalars", "/series/disturbance/d_r/true:Scalars:scalars",
                   "/series/disturbance/d_r/estimate:Scalars:scalars", "/series/tau_r/max:Scalars:scalars",
                   "/map/hull:LineStrips2D:strips", "/map/psi_d:Arrows2D:vectors", "/series/theta:Scalars:scalars",
                   "/map/boat:LineStrips2D:strips", "/series/heading/error:Scalars:scalars",
                   "/series/period/period_ms:Scalars:scalars", "/series/compute/compute_us:Scalars:scalars"):
        assert _present(data[entity]), entity
    # decorations are decimated to 10 Hz of simulated time
    assert 110 <= len(_present(data["/map/hull:LineStrips2D:strips"])) <= 121
    y_e = [float(np.asarray(v).ravel()[0]) for v in _present(data["/series/errors/y_e:Scalars:scalars"])]
    assert y_e[-1] == pytest.approx(float(rows[-1]["y_e"]), abs=1e-6)
    assert set(CSV_COLUMNS) >= {"x", "y", "y_e"}


def test_a_truthful_world_shows_the_true_track_beside_the_believed_one(tmp_path: Path) -> None:
    rrd, series = tmp_path / "gnss.rrd", tmp_path / "gnss.csv"
    assert sim_main([str(NEAR), "--rerun", f"save={rrd}", "--csv", str(series), "--set", "sensors.preset=gnss",
                     "--set", "sensors.latency_s=0.04", "--set", "sensors.dropout=0.1"]) == 0
    data = read_rrd(rrd)
    with series.open() as fh:
        rows = list(csv.DictReader(fh))
    truth = _present(data["/map/true_track:Points2D:positions"])
    believed = _present(data["/map/track:Points2D:positions"])
    assert len(truth) == len(believed) == len(rows)  # one of each per controller tick (10 % of states lost)
    assert len(rows) < 0.95 * 600
    assert np.allclose(_point(truth[-1]), [float(rows[-1]["y"]), -float(rows[-1]["x"])], atol=1e-4)
    assert not np.allclose(_point(believed[-1]), _point(truth[-1]), atol=0.05)  # the fix is metres off
    age = [float(np.asarray(v).ravel()[0]) for v in _present(data["/series/state_age/age_ms:Scalars:scalars"])]
    assert age and all(a == pytest.approx(40.0, abs=1e-6) for a in age)
    lost = [float(np.asarray(v).ravel()[0]) for v in _present(data["/series/states_lost/count:Scalars:scalars"])]
    assert lost[-1] > 30


def test_pair_recording_merges_both_processes(tmp_path_factory: pytest.TempPathFactory) -> None:
    from tools.run import main as run_main

    out = tmp_path_factory.mktemp("pairview")
    assert run_main([str(NEAR), "--lockstep", "--out", str(out), "--rerun", f"save={out / 'run.rrd'}",
                     "--duration", "6"]) == 0
    assert not (out / "autopilot.rrd").exists() and not (out / "sitl.rrd").exists()  # merged into run.rrd
    for name in ("autopilot", "sitl"):  # the logs that named the parts say where they went
        assert (out / f"{name}.log").read_text().rstrip().endswith(f"{name}.rrd merged into {out / 'run.rrd'} "
                                                                   "(and removed)")
    data = read_rrd(out / "run.rrd")
    track = _present(data["/map/track:Points2D:positions"])
    true_d = _present(data["/series/disturbance/d_u/true:Scalars:scalars"])  # from the vehicle process
    est_d = _present(data["/series/disturbance/d_u/estimate:Scalars:scalars"])  # from the autopilot process
    assert len(track) == 300 and len(est_d) == 300 and len(true_d) >= 300
    # the track line is logged once a second of sim time, although lockstep sends the 6 s in one or two batches
    line_times = [t.total_seconds() for t, v in zip(data["sim_time"], data["/map/track_line:LineStrips2D:strips"],
                                                    strict=True) if v is not None and not isinstance(v, float)]
    assert len(line_times) >= 5 and max(b - a for a, b in itertools.pairwise([0.0, *line_times])) <= 1.1, line_times
    with (out / "truth.csv").open() as fh:
        truth = {int(float(r["time_usec"])): r for r in csv.DictReader(fh)}
    last = truth[round(5.98 * 1e6)]  # the last state the vehicle sent and the autopilot answered
    assert np.allclose(_point(track[-1]), [float(last["y"]), -float(last["x"])], atol=1e-4)


def test_view_without_a_viewer_warns_and_never_stalls() -> None:
    mission = load(PAPER)
    t0 = time.monotonic()
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        view = RunView(ViewSpec("connect", "rerun+http://127.0.0.1:9/proxy"), mission, "autopilot", log=lambda s: None)
        for k in range(2000):
            view.autopilot_tick((k * 0.02, 0, 25, 0, 2, 0, 0, 5.4, 0, 22, -0.6, 0.5, 0, 1, 1, 0, 0, 0, 0.02, 1e-5))
        view.close(timeout_s=1.0)
    assert time.monotonic() - t0 < 6.0  # a dead viewer costs at most the flush timeout, not a hang


def test_unwritable_recording_turns_the_view_off_with_a_warning(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    said: list[str] = []
    with pytest.warns(RuntimeWarning, match="rerun view off"):
        view = RunView(ViewSpec("save", str(blocker / "sub" / "x.rrd")), load(PAPER), "autopilot", log=said.append)
    assert not view.enabled and said
    view.autopilot_tick(tuple(range(20)))  # still callable, does nothing
    view.close()


def test_tick_cost_is_an_append() -> None:
    """The loop-side cost of the view: appends only (measured, not asserted against a time)."""
    view = RunView(ViewSpec("off"), load(PAPER), "autopilot")
    view.autopilot_tick(tuple(range(20)))
    assert not view.enabled and view._rows == []


def test_view_flags() -> None:
    assert view_spec("save=a.rrd") == ViewSpec("save", "a.rrd")
    assert view_spec("connect") == ViewSpec("connect")
    assert view_spec("connect=rerun+http://h:1/proxy") == ViewSpec("connect", "rerun+http://h:1/proxy")
    for bad, msg in (("save", "save needs a path"), ("spawn=1", "takes no argument"), ("web", "expected auto")):
        with pytest.raises(Exception, match=msg):
            view_spec(bad)
    spec = default_view("asv-runs/20261220-063000-paper")
    assert spec.mode in ("spawn", "save")
    if spec.mode == "save":  # the stem's one timestamp, not a second (once: ...063000-paper-20261220-063000.rrd)
        assert spec.arg == "asv-runs/20261220-063000-paper.rrd"
    assert default_view(None, headless="off").mode in ("spawn", "off")


def test_replay_turns_a_tlog_into_the_same_entities(tmp_path: Path) -> None:
    from tools.replay import main as replay_main
    from tools.run import main as run_main

    out = tmp_path / "run"
    assert run_main([str(NEAR), "--lockstep", "--out", str(out), "--duration", "4", "--rerun", "off"]) == 0
    with_mission, bare = tmp_path / "with.rrd", tmp_path / "bare.rrd"
    assert replay_main([str(out / "autopilot.tlog"), "--mission", str(NEAR), "-o", str(with_mission)]) == 0
    assert replay_main([str(out / "autopilot.tlog"), "-o", str(bare)]) == 0
    data = read_rrd(with_mission)
    with (out / "autopilot.csv").open() as fh:
        rec = list(csv.DictReader(fh))
    track = _present(data["/map/track:Points2D:positions"])
    assert len(track) >= len(rec) == 200  # every state the autopilot answered (and the last ones it did not)
    # the controller replayed on the logged states regenerates what the autopilot computed
    y_e = [float(np.asarray(v).ravel()[0]) for v in _present(data["/series/errors/y_e:Scalars:scalars"])]
    assert y_e[len(rec) - 1] == pytest.approx(float(rec[-1]["y_e"]), abs=1e-9)
    assert _present(data["/map/path:LineStrips2D:strips"])
    # events on the vehicle's clock: in lockstep 4 s of vehicle time pass in a fraction of a wall second
    events = read_events(with_mission)
    disarmed = [t for t, text in events if "disarmed" in text]
    assert disarmed and disarmed[0] >= 3.9, events  # the hand-back at the end of the 4 s run
    bare_data = read_rrd(bare)
    assert len(_present(bare_data["/map/track:Points2D:positions"])) == len(track)
    assert "/map/path:LineStrips2D:strips" not in bare_data  # no mission, no path: nothing invented


@pytest.mark.slow
def test_replay_of_an_ardupilot_run_has_its_commands_and_modes(tmp_path: Path) -> None:
    from tools.replay import main as replay_main
    from tools.run import main as run_main

    out = tmp_path / "run"
    assert run_main([str(PAPER), "--vehicle", "ardupilot-rover", "--speedup", "5", "--duration", "10",
                     "--out", str(out), "--rerun", "off"]) == 0
    rrd = tmp_path / "rover.rrd"
    assert replay_main([str(out / "autopilot.tlog"), "--mission", str(PAPER), "-o", str(rrd)]) == 0
    data = read_rrd(rrd)
    tau_r = [float(np.asarray(v).ravel()[0]) for v in _present(data["/series/tau_r/tau_r:Scalars:scalars"])]
    with (out / "autopilot.csv").open() as fh:
        rec = list(csv.DictReader(fh))
    assert len(tau_r) >= 0.95 * len(rec) and max(abs(x) for x in tau_r) > 10.0  # from the PWM, via [actuator]
    assert all(math.isfinite(x) for x in tau_r)  # before the first command none (0), between commands the last
    events = read_events(rrd)
    texts = [text for _, text in events]
    assert "mode MANUAL" in texts and "mode HOLD" in texts, events  # from the heartbeat, not the STATUSTEXT
    # on the vehicle's clock: the hand-back (HOLD) comes at the end of the 10 s run, not seconds into it
    assert [t for t, text in events if text == "mode HOLD"][-1] >= 9.5, events


def test_replay_rejects_what_is_not_a_tlog(tmp_path: Path, capsys) -> None:
    from tools.replay import main as replay_main

    junk = tmp_path / "x.tlog"
    junk.write_bytes(bytes(range(256)) * 10)
    assert replay_main([str(junk)]) == 2
    assert "not a MAVLink telemetry log" in capsys.readouterr().err
    assert replay_main([str(tmp_path / "missing.tlog")]) == 2


def test_render_without_a_vulkan_driver_says_what_to_install_at_once(tmp_path: Path, capsys, monkeypatch) -> None:
    """Without a driver the headless viewer ran 12 s and ended in a raw 'transport error' traceback."""
    import tools.render as render

    rrd = tmp_path / "run.rrd"
    rrd.write_bytes(b"")
    monkeypatch.setattr(render, "ICD_DIRS", (str(tmp_path / "none"),))
    for var in ("VK_ICD_FILENAMES", "VK_DRIVER_FILES"):
        monkeypatch.delenv(var, raising=False)
    assert render.main([str(rrd), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "no Vulkan driver found" in err and "apt-get install mesa-vulkan-drivers" in err
    monkeypatch.setenv("VK_ICD_FILENAMES", str(rrd))  # a manifest named by the environment counts
    assert render.vulkan_driver()


@pytest.mark.skipif(not vulkan_driver(), reason="no Vulkan driver (apt-get install mesa-vulkan-drivers)")
def test_render_a_saved_run_to_png(tmp_path: Path) -> None:
    import subprocess
    import sys

    def headless_viewers() -> set[int]:
        out = set()
        for proc in Path("/proc").glob("[0-9]*"):
            try:
                if b"--headless" in (proc / "cmdline").read_bytes() and b"rerun" in (proc / "cmdline").read_bytes():
                    out.add(int(proc.name))
            except OSError:
                pass
        return out

    rrd = tmp_path / "sim.rrd"
    assert sim_main([str(NEAR), "--rerun", f"save={rrd}", "--duration", "4"]) == 0
    png = tmp_path / "run.png"
    before = headless_viewers()
    r = subprocess.run([sys.executable, "-m", "tools.render", str(rrd), "-o", str(png)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    # the viewer it started is gone with it (the native viewer under `python -m rerun` used to stay behind)
    assert headless_viewers() - before == set()
    assert len(r.stderr.splitlines()) < 5, r.stderr[-2000:]  # the viewer's own log does not flood the terminal
    head = png.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    assert (width, height) == (1920, 1080)


def test_the_default_layout_fits_the_run_and_shows_it_whole() -> None:
    from mission.runs.view import SERIES_PANELS, blueprint, map_bounds, nice_step

    m = load(PAPER)
    x0, x1, y0, y1 = map_bounds(m)
    # the start (22 m off the path, where the old view cut the track) and the path's far end are inside
    assert x0 < m.start.y < x1 and y0 < -m.start.x < y1
    from tools.sim import simulate

    track = simulate(m, record=True).array()  # where the boat really goes, to the end of the run
    assert all(x0 < e < x1 and y0 < -n < y1 for n, e in track[:, 1:3])
    assert nice_step(265.0) == 50.0 and nice_step(12.0) == 2.0 and nice_step(0.7) == 0.1
    for _origin, title in SERIES_PANELS:  # one unit per panel: radians apart from metres, ms apart from us
        assert title.count("[") == 1, title
    bp = blueprint((x0, x1, y0, y1))
    def walk(node: object) -> list:
        return [node] + [x for c in getattr(node, "contents", []) for x in walk(c)]

    series = [v for v in walk(bp.root_container) if type(v).__name__ == "TimeSeriesView"]
    assert len(series) == len(SERIES_PANELS)
    assert all("TimeAxis" in v.properties for v in series)  # the whole run on the x axis, not a 30 s window
