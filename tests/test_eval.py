"""asv-eval (tools/eval.py) and campaign files (tools/campaign.py): runs on a local Ray, a table with one row
per run, a resume that computes nothing twice, and clear errors for bad campaigns."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission.load import load
from tools import campaign as cp

# one local Ray at a time (under pytest-xdist, these run on one worker): two would each take every core
pytestmark = pytest.mark.xdist_group("ray")


HERE = Path(__file__).resolve().parent
SMALL = HERE / "campaigns" / "small.toml"
VOLATILE = ("wall_time", "run_wall_s")  # the only columns allowed to differ between two runs of a campaign


def _campaign(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text('missions = ["paper"]\n' + body)
    return p


@pytest.mark.parametrize(("body", "named"), [
    ('colour = "red"\n', "colour: unknown key"),
    ('[[factor]]\nkey = "sensors.latency_s"\ngrid = []\n', "sensors.latency_s.grid: must be a non-empty list"),
    ('[[factor]]\nkey = "plant.m11"\ndist = "gaussian"\nmean = 1\nsd = 1\n', "plant.m11.dist: must be one of"),
    ('[[factor]]\nkey = "plant.m11"\ndist = "uniform"\nlow = 5\nhigh = 1\n', "plant.m11.high: must be above low"),
    ('[[factor]]\nkey = "plant.m11"\ndist = "normal"\nmean = 1\n', "needs mean, sd; 'sd' is missing"),
    ('[[factor]]\nkey = "plant.m11"\ndist = "loguniform"\nlow = 0\nhigh = 1\n', "plant.m11.low: must be > 0"),
    ('[[factor]]\nkey = "plant.wings"\ngrid = [1, 2]\n', "[plant]: unknown key 'wings'"),
    ('[[factor]]\nkey = "sensors.latency_s"\ngrid = [0.0, -3.0]\n', "latency_s"),
    ('runs = 0\n', "runs: must be an integer in [1"),
    ('controllers = ["lqr"]\n', "controllers: must be a non-empty list of ft, dsc, pid"),
])
def test_a_bad_campaign_is_named_by_file_key_and_value(tmp_path: Path, body: str, named: str) -> None:
    path = _campaign(tmp_path, body)
    with pytest.raises(cp.CampaignError) as err:
        cp.read(path)
    assert str(err.value).startswith(str(path)) and named in str(err.value), str(err.value)


def test_grids_cross_and_draws_repeat_with_the_seed() -> None:
    a, b = cp.read(SMALL), cp.read(SMALL)
    assert len(a.specs) == 2 * 1 * 2 * 5  # controllers x grid points x runs
    assert [s.sets for s in a.specs] == [s.sets for s in b.specs]  # the same seed, the same campaign
    masses = [s.factors["plant.m11"] for s in a.specs]
    assert len(set(masses)) == len(masses) and all(23.0 <= m <= 29.0 for m in masses)
    seeds = [next(x for x in s.sets if x.startswith("sensors.seed=")) for s in a.specs]
    assert len(set(seeds)) == len(seeds)  # every run its own noise
    assert {s.factors["sensors.latency_s"] for s in a.specs} == {0.0, 0.04}
    assert a.specs[3].replay().startswith("asv-sim ") and "--controller ft" in a.specs[3].replay()


def test_a_monte_carlo_whose_runs_cannot_differ_says_so_and_how_to_seed_one() -> None:
    """Asv-eval paper --runs 20 gave 20 equal rows (p50 = p95 = max) without a word."""
    assert cp.monte_carlo("paper", 20, 0, []).note == (
        "paper.toml has no random part (ideal sensors, no gusts): 20 identical runs; seed one, e.g. --set "
        "sensors.preset=rtk or --set disturbance.gust.sigma_r=0.5")
    for seeded in (["sensors.preset=rtk"], ["disturbance.gust.sigma_r=0.5"], ["sensors.dropout=0.1"]):
        assert cp.monte_carlo("paper", 20, 0, seeded).note == "", seeded
    assert cp.monte_carlo("paper", 1, 0, []).note == ""  # one run is not a Monte-Carlo of equal rows
    assert cp.random_parts(load("harbour")) == ["gusts"]  # its [sensors] are ideal; its gusts are seeded


def _eval(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tools.eval", str(SMALL), "--out", str(out), "--workers", "2",
                             "--no-progress", *extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)  # its own process group: Ray's processes go with it


def _finish(proc: subprocess.Popen, timeout: float = 600.0) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        _kill_group(proc)
    return out


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # the group is the process's own pid (start_new_session)
    except ProcessLookupError:
        pass
    proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()


def _table(out: Path) -> list[dict]:
    import pyarrow.parquet as pq

    rows = pq.read_table(out / "results.parquet").to_pylist()
    return [{k: (None if v != v else v) for k, v in r.items() if k not in VOLATILE} for r in rows]  # NaN: None


@pytest.mark.slow
def test_a_small_campaign_on_ray_and_a_killed_one_resumed_give_the_same_table(tmp_path: Path) -> None:
    whole = tmp_path / "whole"
    text = _finish(_eval(whole))
    rows = _table(whole)
    assert len(rows) == 20 and [r["run"] for r in rows] == list(range(20)), text
    assert {r["controller"] for r in rows} == {"ft", "dsc"}
    late_ft = [r for r in rows if r["controller"] == "ft" and r["factor:sensors.latency_s"] == 0.04]
    assert all(r["ok"] and r["error"] == "" for r in late_ft), late_ft  # measured age: converges
    assert all(r["rms_ye"] is not None for r in rows)  # a number in every row
    for name in ("results.csv", "summary.md", "cdf-rms_ye.png", "success-map.png"):
        assert (whole / name).stat().st_size > 0, name
    summary = (whole / "summary.md").read_text()
    assert "| ft | 10 |" in summary and "asv-sim " in summary

    # the same campaign, killed (its whole process group) after some runs were stored, then started again
    cut = tmp_path / "cut"
    proc = _eval(cut)
    deadline = time.monotonic() + 300
    runs = cut / "runs.jsonl"
    while time.monotonic() < deadline and proc.poll() is None:
        if runs.exists() and len(runs.read_text().splitlines()) >= 3:
            break
        time.sleep(0.05)
    _kill_group(proc)
    stored = len(runs.read_text().splitlines()) if runs.exists() else 0
    with runs.open("a") as fh:
        fh.write('{"digest": "cut short by the kil')  # what a kill during a write leaves
    text = _finish(_eval(cut))
    assert _table(cut) == rows, text
    lines = [json.loads(x) for x in runs.read_text().splitlines() if x.endswith("}")]
    assert (len({r["row"]["run"] for r in lines}) == 20 and len(lines) == 20) or stored == 20, (stored, len(lines))


def test_an_out_folder_of_another_campaign_is_refused(tmp_path: Path) -> None:
    from tools.eval import main

    out = tmp_path / "out"
    out.mkdir()
    (out / "campaign.json").write_text(json.dumps({"name": "other", "runs": 3, "digests": ["a", "b", "c"]}))
    assert main([str(SMALL), "--out", str(out), "--no-progress"]) == 2


def test_a_monte_carlo_names_a_bad_mission_or_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tools.eval import main

    assert main(["no-such-mission", "--runs", "3", "--out", str(tmp_path / "o")]) == 2
    assert "no-such-mission" in capsys.readouterr().err
    assert main(["paper", "--runs", "3", "--set", "plant.wings=2", "--out", str(tmp_path / "o")]) == 2
    assert "wings" in capsys.readouterr().err
    assert main([str(SMALL), "--runs", "3", "--out", str(tmp_path / "o")]) == 2
    assert "--runs, --set and --controller are for a Monte-Carlo" in capsys.readouterr().err


def test_the_papers_section_5_is_reproduced_as_figures_and_a_report(tmp_path: Path) -> None:
    from tools.eval import main

    out = tmp_path / "paper"
    assert main(["--paper", "--out", str(out)]) == 0
    figures = sorted(p.name for p in out.glob("fig*.png"))
    assert figures == ["fig02-path.png", "fig03-x_e.png", "fig04-y_e.png", "fig05-heading-error.png",
                       "fig06-tau_u.png", "fig07-tau_r.png", "fig08-d_u.png", "fig09-d_v.png", "fig10-d_r.png"]
    report = (out / "report.md").read_text()
    # the measured verdicts (docs/paper.md): precision and the observer reproduce; speed and smoothness do not
    assert '"Higher tracking precision": reproduced.** rms_ye 1.17 mm for FT against 32.4 mm for DSC (28x)' in report
    assert '"Faster convergence rate" / "better transient": not seen' in report
    assert "smoother variation\" (Figures 6-7): not seen" in report
    assert "(Figures 8-10): reproduced" in report
    with pytest.raises(SystemExit) as err:
        main(["paper", "--paper", "--out", str(out)])
    assert err.value.code == 2


@pytest.mark.slow
def test_ctrl_c_says_what_is_stored_and_the_same_command_resumes(tmp_path: Path) -> None:
    out = tmp_path / "mc"
    cmd = [sys.executable, "-m", "tools.eval", "paper", "--runs", "400", "--out", str(out), "--no-progress",
           "--workers", "1", "--set", "sensors.preset=rtk"]  # not compiled: slow enough to interrupt
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120.0
        while not ((out / "runs.jsonl").exists() and len((out / "runs.jsonl").read_text().splitlines()) >= 2):
            assert time.monotonic() < deadline and p.poll() is None, p.communicate()
            time.sleep(0.2)
        p.send_signal(signal.SIGINT)
        # Ray's shutdown after the interrupt took over 60 s once in a full run beside two benchmarks (12.7 s
        # alone): a bound for a hang, not a measure of time
        _, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()  # its pipes closed here, not left to a later test's garbage collection
    assert p.returncode == 130, err
    assert "Traceback" not in err and "the same command resumes" in err, err
    stored = int(err.split("interrupted; ")[1].split(" runs")[0])
    assert stored >= 2
    again = subprocess.run([*cmd[:5], "3", *cmd[6:]], capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "holds another campaign" in again.stderr  # a different campaign: refused
    resumed = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = resumed.stdout.readline()
    finally:  # interrupted as a user would, so that it stops its own Ray
        resumed.send_signal(signal.SIGINT)
        try:
            resumed.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            resumed.kill()
            resumed.communicate()
    assert first.startswith(f"asv-eval: resuming {out}: ") and "of 400 runs already stored" in first, first


def test_the_papers_figures_show_the_converged_part_and_keep_legends_off_the_curves(monkeypatch) -> None:
    """Fig02 and fig04 drew the three controllers on a 0-22 m scale (1.17 mm against 32.4 mm unseen),
    fig07's range was PID's first-tick -150 N m, fig08's legend covered the curves."""
    import matplotlib

    matplotlib.use("Agg")
    from tools import paper_report as pr

    kept: dict[str, object] = {}
    monkeypatch.setattr(pr, "_save", lambda fig, path, plt: kept.setdefault(path.name, fig) and path)
    pr.figures(pr.runs(), Path("."))
    (inset,) = kept["fig02-path.png"].axes[0].child_axes
    assert "[mm]" in inset.get_title()  # the inset, in mm about the path
    assert inset.get_xlim() == (-100.0, 100.0) and len(inset.lines) == 4  # the path and the three tracks
    ye = kept["fig04-y_e.png"].axes
    assert len(ye) == 2 and ye[1].get_ylabel() == "y_e [mm]" and ye[1].get_xlim()[0] >= 55.0
    lo, hi = kept["fig07-tau_r.png"].axes[0].get_ylim()
    assert -100.0 < lo < -60.0 and hi < 60.0  # set by the commands after the first second, not -150 N m
    assert any("clipped" in t.get_text() for t in kept["fig07-tau_r.png"].axes[0].texts)
    for name in ("fig03-x_e.png", "fig08-d_u.png", "fig10-d_r.png"):
        ax = kept[name].axes[0]
        legend = ax.get_legend()
        kept[name].canvas.draw()
        assert legend.get_window_extent().x0 >= ax.get_window_extent().x1, name  # beside the axes
    import matplotlib.pyplot as plt

    plt.close("all")


def test_the_campaign_cdfs_name_their_units(tmp_path: Path, monkeypatch) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tools.eval import SHOWN, write_figures

    labels: dict[str, str] = {}
    monkeypatch.setattr(plt.Figure, "savefig", lambda fig, path, **kw: labels.__setitem__(
        Path(path).name, fig.axes[0].get_xlabel()))
    rows = [{"controller": "ft", "ok": True, **{k: 0.1 * (i + 1) for k in SHOWN}} for i in range(3)]
    write_figures(cp.Campaign("c", "paper", (), (), None), rows, tmp_path)
    assert labels["cdf-rms_ye.png"] == "rms_ye [m]" and labels["cdf-t_conv_ye.png"] == "t_conv_ye [s]"
    assert labels["cdf-chatter_tau_r.png"] == "chatter_tau_r [N m]" and labels["cdf-sat_frac.png"] == "sat_frac"
