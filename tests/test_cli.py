"""asv-sim: flags, JSON and CSV outputs, exit codes and messages."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from mission.analysis.metrics import METRIC_KEYS
from tools.sim import CSV_COLUMNS, main

PAPER = Path(__file__).resolve().parent.parent / "mission" / "examples" / "paper.toml"


def test_metrics_json_has_exactly_the_keys_and_csv_the_series(tmp_path: Path, capsys) -> None:
    js, cs = tmp_path / "m.json", tmp_path / "s.csv"
    code = main([str(PAPER), "--rerun", "off", "--rate", "20", "--duration", "10", "--metrics-json", str(js), "--csv", str(cs)])
    assert code == 0
    m = json.loads(js.read_text())
    assert tuple(m) == (*METRIC_KEYS, "ended_by", "loop")
    assert m["ended_by"] == "duration" and m["loop"] == "compiled"
    assert m["steps"] == 200 and m["sim_time"] == pytest.approx(10.0)
    with cs.open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == CSV_COLUMNS and len(rows) == 201
    out = capsys.readouterr().out
    assert "paper: ft at 20 Hz (implicit)" in out and "rms_ye" in out


def test_controller_flag_selects_the_law(tmp_path: Path, capsys) -> None:
    assert main([str(PAPER), "--rerun", "off", "--controller", "dsc", "--duration", "2"]) == 0
    assert "dsc at 50 Hz" in capsys.readouterr().out


def test_bad_mission_exits_2_with_the_place(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER.read_text().replace('y = "theta"', 'y = "thetaa"'))
    assert main([str(bad), "--rerun", "off"]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: [path].y: unknown name 'thetaa'" in err
    assert main([str(tmp_path / "missing.toml"), "--rerun", "off"]) == 2
    assert "no such mission file" in capsys.readouterr().err


def test_divergence_exits_3_and_keeps_what_ran(tmp_path: Path, capsys) -> None:
    js, cs = tmp_path / "m.json", tmp_path / "s.csv"
    assert main([str(PAPER), "--rerun", "off", "--discretization", "explicit", "--duration", "20",
                 "--metrics-json", str(js), "--csv", str(cs)]) == 3
    assert "run diverged" in capsys.readouterr().err
    # the diverged run is the one a user wants to look at: its series and metrics up to the end are written
    with cs.open() as fh:
        rows = list(csv.DictReader(fh))
    assert 10 < len(rows) < 1000  # diverges at about t = 1 s (50 Hz)
    m = json.loads(js.read_text())  # strict JSON: NaN would not parse with parse_constant
    assert m["steps"] == len(rows) and m["ended_by"].startswith("run diverged: ")
    json.loads(js.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in the metrics JSON"))


@pytest.mark.parametrize("flag", [["--rate", "0"], ["--rate", "nan"], ["--rate", "fast"], ["--duration", "-1"],
                                  ["--controller", "lqr"]])
def test_bad_flags_exit_2(flag: list[str], capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main([str(PAPER), "--rerun", "off", *flag])
    assert info.value.code == 2
    assert "asv-sim: error:" in capsys.readouterr().err


def test_rate_above_limit(capsys) -> None:
    assert main([str(PAPER), "--rerun", "off", "--rate", "5000"]) == 2
    assert "--rate must be <= 2000 Hz" in capsys.readouterr().err


def test_unwritable_output(tmp_path: Path, capsys) -> None:
    assert main([str(PAPER), "--rerun", "off", "--duration", "1", "--metrics-json", str(tmp_path / "no" / "m.json")]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_console_script_help() -> None:
    out = subprocess.run([sys.executable, "-m", "tools.sim", "--help"], capture_output=True, text=True, check=True)
    assert "--metrics-json" in out.stdout and "Exit codes" in out.stdout


@pytest.mark.parametrize("extra", [
    ["--vehicle", "ardupilot-rover", "--ardupilot", "/nonexistent/ardurover"],
    ["--vehicle", "ardupilot-rover", "--ardupilot", "README.md"],
    ["--ardupilot-physics", "motorboat"],
    ["--ardupilot", "ardurover"],
    ["--gcs-timeout", "3"],
    ["--vehicle", "ardupilot-rover-guided"],  # the paper's hull: autopilot.gain_policy.guided_refusal
])
def test_a_refused_asv_run_leaves_no_run_folder_and_says_only_why(tmp_path: Path, monkeypatch, capsys,
                                                                    extra: list[str]) -> None:
    from tools.run import main as run_main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "README.md").write_text("not a binary\n")
    assert run_main(["paper", *extra]) == 2
    out = capsys.readouterr()
    assert not (tmp_path / "asv-runs").exists()
    assert "output_delay_s" not in out.out and out.err.startswith("asv-run: "), out


def test_guided_on_the_papers_hull_is_refused_before_a_link_opens_and_flown_when_told(capsys) -> None:
    """asv-autopilot one-shot in GUIDED on the paper's hull (2.64 1/s at its 2 m/s, over GUIDED's 0.15): exit 2
    before any link, naming the rate and MANUAL; --allow-unstable-hull gets past the check (and, with no vehicle
    on the link, fails later for that reason instead)."""
    from autopilot.cli import main as ap_main
    from autopilot.exits import EXIT_NO_VEHICLE
    from tools.run import free_udp_port

    assert ap_main([str(PAPER), "--vehicle", "ardupilot-rover-guided"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("asv-autopilot: --vehicle ardupilot-rover-guided: this hull is directionally unstable at "
                          "u_d 2 m/s: left alone a straight run departs at 2.64 1/s"), err
    assert "Fly MANUAL (--vehicle ardupilot-rover)" in err and "--allow-unstable-hull flies it anyway" in err
    # the blueboat at its 1.5 m/s is stable, and a slow enough paper's hull is not refused: both get past the check
    for argv in (["--allow-unstable-hull"], ["--set", "speed.u_d=0.25"]):
        code = ap_main([str(PAPER), "--vehicle", "ardupilot-rover-guided", "--connect-timeout", "0.2", "--rerun", "off",
                        "--link", f"udpin:127.0.0.1:{free_udp_port()}", *argv])
        out = capsys.readouterr()
        assert code == EXIT_NO_VEHICLE, out
        assert "refus" not in out.err and "not starting" not in out.out + out.err, out


# ArduPilot SITL as a boot sees it: it loads every --defaults file from its own folder (the run folder's
# ardupilot/), and where one cannot be read it prints PANIC and hangs (4.6.2, measured); this one then exits 7
FAKE_ARDUROVER = """#!/bin/sh
while [ $# -gt 0 ]; do
  if [ "$1" = "--defaults" ]; then
    for f in $(echo "$2" | tr ',' ' '); do
      if [ ! -r "$f" ]; then echo "PANIC: Failed to load defaults from $2"; exec sleep 60; fi
    done
  fi
  shift
done
echo "booted"
exit 7
"""


def _fake_ardurover(tmp_path: Path, text: str = FAKE_ARDUROVER) -> Path:
    fake = tmp_path / "bin" / "ardurover"
    fake.parent.mkdir()
    fake.write_text(text)
    fake.chmod(0o755)
    return fake


@pytest.mark.parametrize("out", [None, "runs/mb-maneuvers"], ids=["default run folder", "relative --out"])
def test_the_firmware_finds_its_run_parm_from_a_users_folder(tmp_path: Path, out: str | None) -> None:
    """asv-run --ardupilot from a user's folder, with the default run folder and with a relative --out: the run
    folder's run.parm is given to ArduPilot by an absolute path (it runs in the run folder's ardupilot/, where a
    relative one is not found: it panicked, and asv-run waited out its 90 s connect timeout). Its exit is then
    said at once, with how long after the start and where its log is."""
    fake = _fake_ardurover(tmp_path)
    user = tmp_path / "user"
    user.mkdir()
    argv = [sys.executable, "-m", "tools.run", "paper", "--vehicle", "ardupilot-rover", "--ardupilot", str(fake),
            "--rerun", "off", *(["--out", out] if out else [])]
    done = subprocess.run(argv, cwd=user, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1, done
    assert "ArduPilot SITL exited (code 7) after" in done.stderr and "PANIC" not in done.stderr, done.stderr
    logs = list(user.glob("runs/mb-maneuvers/ardupilot.log" if out else "asv-runs/*-paper/ardupilot.log"))
    assert len(logs) == 1 and "booted" in logs[0].read_text(), logs
    assert f"its log: {logs[0].resolve()}" in done.stderr, done.stderr


def test_a_firmware_that_panics_is_said_at_once(tmp_path: Path) -> None:
    """ArduPilot SITL that panics does not exit (it hangs, dumping its stack): asv-run says so at once, with the
    PANIC line and the log, instead of waiting 90 s for a heartbeat."""
    fake = _fake_ardurover(tmp_path, "#!/bin/sh\necho 'PANIC: Failed to load defaults from x.parm'\nexec sleep 60\n")
    done = subprocess.run([sys.executable, "-m", "tools.run", "paper", "--vehicle", "ardupilot-rover", "--ardupilot",
                           str(fake), "--rerun", "off", "--out", str(tmp_path / "run")], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 1, done
    assert "ArduPilot SITL stopped after" in done.stderr, done.stderr
    assert "PANIC: Failed to load defaults from x.parm; its log: " in done.stderr, done.stderr


def _identify_folder(tmp_path: Path) -> Path:
    """A run folder with five minutes of the maneuvers on the paper's hull (a record asv-identify fits)."""
    import dataclasses

    from mission.schema import Plant, Vessel
    from tools.bench.identify import fly

    rec = fly(Plant(**dataclasses.asdict(Vessel())), noise=0.01)
    folder = tmp_path / "maneuvers"
    folder.mkdir()
    lines = ["time_usec,u,v,r,psi,tau_u,tau_r,age"]
    columns = (rec.t, rec.u, rec.v, rec.r, rec.psi, rec.tau_u, rec.tau_r)
    lines += [f"{round(t * 1e6)},{u!r},{v!r},{r!r},{p!r},{a!r},{b!r},0.0"
              for t, u, v, r, p, a, b in zip(*(c.tolist() for c in columns), strict=True)]
    (folder / "autopilot.csv").write_text("\n".join(lines) + "\n")
    return folder


@pytest.mark.slow
@pytest.mark.parametrize("command", ["asv-sim", "asv-identify", "asv-mission check"])
def test_ctrl_c_ends_a_command_with_130_and_says_what_was_kept(tmp_path: Path, command: str) -> None:
    """Ctrl-C (SIGINT) in the middle of a command's work: exit 130 (not death by the signal), no traceback, and a
    line saying what was kept, as asv-run, asv-eval and asv-tune already did."""
    import signal
    import time

    argv = {"asv-sim": ["tools.sim", "paper", "--interpreted", "--duration", "20000"],
            "asv-identify": ["tools.identify", "--no-progress", "--lag", "--quadratic"],
            "asv-mission check": ["tools.mission_cli", "check", "paper"]}[command]
    if command == "asv-identify":
        argv.insert(1, str(_identify_folder(tmp_path)))
    if command == "asv-mission check":  # at 500 Hz with a position lag (the interpreted loop) check takes 15 s
        argv[2] = str(tmp_path / "slow.toml")
        text = PAPER.read_text()
        assert "rate_hz = 50.0" in text and "[sensors]" not in text
        (tmp_path / "slow.toml").write_text(text.replace("rate_hz = 50.0", "rate_hz = 500.0")
                                            + "\n[sensors]\nposition_lag_s = 0.03\n")
    proc = subprocess.Popen([sys.executable, "-m", *argv], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(6.0)  # past the imports, in the command's work (each takes 15 s or more)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (proc.returncode, out, err)
    assert "Traceback" not in err and f"{command.split()[0]}: interrupted (Ctrl-C); " in err, err


def test_a_metric_reads_as_the_terminal_shows_it() -> None:
    """The standby summary printed "t_conv_ye 33.09997100000001 s": every summary goes through value_text."""
    from mission.analysis.metrics import value_text

    assert value_text("t_conv_ye", 33.09997100000001) == "33.1"
    assert value_text("t_conv_ye", None) == "never" and value_text("rms_ye", float("nan")) == "n/a"
    assert value_text("steps", 8000) == "8,000"


@pytest.mark.slow
def test_a_maneuvers_run_says_its_path_errors_are_no_tracking(tmp_path: Path) -> None:
    """asv-run maneuvers ended with "rms_ye 27.06 m, t_conv never", which reads as a failure: it says the program
    was flown open loop and what the log is for."""
    done = subprocess.run([sys.executable, "-m", "tools.run", "maneuvers", "--rerun", "off", "--duration", "20",
                           "--out", str(tmp_path / "m")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done
    assert "(maneuvers: flown open loop in thrust and moment" in done.stdout, done.stdout
    assert f"asv-identify {tmp_path / 'm'}" in done.stdout, done.stdout


@pytest.mark.parametrize("module", ["autopilot.cli", "sitl.cli"])
def test_ctrl_c_on_the_two_processes_exits_130_without_a_traceback(module: str) -> None:
    """asv-autopilot waiting for its vehicle and asv-sitl waiting for its autopilot: Ctrl-C ends each with 130 and
    its exit line (what it ran), no traceback."""
    import signal
    import time

    from tools.run import free_udp_port

    link = f"udp{'in' if module == 'autopilot.cli' else 'out'}:127.0.0.1:{free_udp_port()}"
    proc = subprocess.Popen([sys.executable, "-m", module, str(PAPER), "--rerun", "off", "--link", link,
                             *(["--gcs", "none"] if module == "sitl.cli" else [])],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(4.0)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 130, out
    assert "Traceback" not in out and ("0 ticks in 0 runs" in out or "stopped after" in out), out


def test_a_second_autopilot_on_a_taken_port_refuses_to_start(tmp_path: Path) -> None:
    """Two asv-autopilot ... --link udpin:127.0.0.1:PORT both started (pymavlink binds with SO_REUSEADDR), and one
    SITL was armed and flown by each in turn: the second now exits 2, naming the port."""
    import signal
    import time

    from tools.run import free_udp_port

    link = f"udpin:127.0.0.1:{free_udp_port()}"
    first = subprocess.Popen([sys.executable, "-m", "autopilot.cli", str(PAPER), "--rerun", "off", "--link", link],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(2.0)
        assert first.poll() is None
        second = subprocess.run([sys.executable, "-m", "autopilot.cli", str(PAPER), "--rerun", "off", "--link", link],
                                capture_output=True, text=True, timeout=30)
        assert second.returncode == 2, second
        assert f"UDP port {link.rsplit(':', 1)[1]} is in use" in second.stderr, second.stderr
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=30)


def test_a_second_run_on_one_ground_station_port_is_warned(tmp_path: Path) -> None:
    """Two asv-runs both streamed to the ground-station port as system 1, and a ground station mixed the two boats
    into one without a word: the second is warned, naming the port and how to give it its own."""
    from tools.run import claim_gcs_target
    from tools.run import free_udp_port as port_

    gcs = f"udpout:127.0.0.1:{port_()}"
    assert claim_gcs_target(gcs) is None  # this run's now
    said = claim_gcs_target(gcs)  # another run's claim of the same port
    assert said is not None and f"another asv-run already streams to {gcs} as system 1" in said
    assert "--gcs udpout:127.0.0.1:14560" in said and claim_gcs_target("none") is None
