"""Flags that used to be taken without a word: bad hosts, a --speedup that did nothing, tcp retry noise."""

from __future__ import annotations

import argparse

import pytest

from mission.mavlink.endpoint import Endpoint, LinkError
from mission.runs.flags import add_mode_flags, link_url, resolve_mode
from tools.run import free_tcp_port


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("udpout:999.1.1.1:14550", "'999.1.1.1' is not an IPv4 address, in 'udpout:999.1.1.1:14550'"),
        ("udpin:1.2.3:14550", "'1.2.3' is not an IPv4 address"),
        ("udpout:no-such-host.invalid:14550", "cannot resolve host 'no-such-host.invalid'"),
    ],
)
def test_a_host_that_cannot_be_an_address_is_named(url: str, message: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match=message.replace("(", r"\(").replace(")", r"\)")):
        link_url(url)


def test_good_hosts_pass() -> None:
    for url in ("udpin:127.0.0.1:14540", "udpout:localhost:14550", "udpin:0.0.0.0:14550", "tcp:127.0.0.1:5760"):
        assert link_url(url) == url


def _mode(*argv: str, realtime_only: str | None = None) -> tuple[argparse.Namespace, str | None]:
    p = argparse.ArgumentParser()
    add_mode_flags(p)
    args = p.parse_args(list(argv))
    return args, resolve_mode(args, realtime_only)


def test_speedup_means_real_time_and_is_refused_with_lockstep() -> None:
    args, err = _mode("--speedup", "5")
    assert err is None and args.lockstep is False and args.speedup == 5.0  # it used to run lockstep, ignoring it
    args, err = _mode()
    assert err is None and args.lockstep is True and args.speedup == 1.0
    _, err = _mode("--lockstep", "--speedup", "5")
    assert err is not None and "--speedup 5: a speed-up is for real time" in err
    args, err = _mode(realtime_only="--vehicle ardupilot-rover")
    assert err is None and args.lockstep is False


def test_a_refused_tcp_link_is_one_clear_error_without_pymavlinks_noise(capfd: pytest.CaptureFixture) -> None:
    port = free_tcp_port()  # nothing listens there
    with pytest.raises(LinkError, match=rf"tcp:127.0.0.1:{port}'.*connection refused 5 times.*nothing listens"):
        Endpoint(f"tcp:127.0.0.1:{port}", 255, 190)
    out, err = capfd.readouterr()
    assert "sleeping" not in out + err and "Errno" not in out + err


def test_a_bad_ardupilot_binary_is_named_and_nothing_starts(tmp_path, capsys) -> None:
    from tools.run import main as run_main

    mission = str(tmp_path.parent)  # never reached: the flag is checked first
    not_exec = tmp_path / "ardurover"
    not_exec.write_text("#!/bin/sh\n")
    for path, message in ((str(tmp_path / "missing"), "--ardupilot: no such file"),
                          (str(not_exec), "is not executable")):
        assert run_main(["paper", "--vehicle", "ardupilot-rover", "--ardupilot", path, "--out",
                         str(tmp_path / "run"), "--rerun", "off"]) == 2
        assert message in capsys.readouterr().err
    assert run_main(["paper", "--ardupilot", path, "--out", str(tmp_path / "run2"), "--rerun", "off"]) == 2
    assert "--ardupilot needs --vehicle ardupilot-rover" in capsys.readouterr().err
    del mission


def test_a_bad_ardupilot_param_is_named_and_nothing_starts(tmp_path, capsys) -> None:
    from tools.ardupilot_sitl import ardupilot_param
    from tools.run import main as run_main

    for text, message in (("SIM_DRIFT_SPEED", "expected NAME=VALUE"), ("sim_drift=1", "expected NAME=VALUE"),
                          ("A_NAME_LONGER_THAN_16=1", "expected NAME=VALUE"), ("SIM_DRIFT_SPEED=nan", "not a finite"),
                          ("SIM_DRIFT_SPEED=fast", "SIM_DRIFT_SPEED: not a finite number: 'fast'")):
        with pytest.raises(SystemExit):
            run_main(["paper", "--ardupilot-param", text, "--rerun", "off"])
        assert message in capsys.readouterr().err, text
    assert run_main(["paper", "--ardupilot-param", "SIM_DRIFT_SPEED=0.05", "--out", str(tmp_path / "run"),
                     "--rerun", "off"]) == 2
    assert "--ardupilot-param sets a parameter of real ArduPilot SITL: give --ardupilot too" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()  # refused before anything was made
    assert ardupilot_param(" SIM_DRIFT_SPEED=0.05") == ("SIM_DRIFT_SPEED", 0.05)


def test_two_processes_never_claim_the_same_ardupilot_instance() -> None:
    """Two asv-runs started together (two terminals, two test workers) each get an instance of their own: the
    ports alone are free for both until ardurover binds them; the claim holds until given back."""
    import subprocess
    import sys

    from tools.ardupilot_sitl import free_ardupilot_instance, release_ardupilot_instance

    mine = free_ardupilot_instance()
    try:
        assert free_ardupilot_instance() != mine  # nor twice in one process
        release_ardupilot_instance()
        mine = free_ardupilot_instance()
        other = subprocess.run([sys.executable, "-c", "from tools.ardupilot_sitl import free_ardupilot_instance as f;"
                                "print(f())"], capture_output=True, text=True, timeout=60, check=True)
        assert int(other.stdout) != mine, (mine, other.stdout)
    finally:
        release_ardupilot_instance()
