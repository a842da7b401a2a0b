"""Benchmark: the SITL pair over MAVLink/UDP, against the ceiling the wire sets.

    python -m tools.bench.wire lockstep [--steps N] [--repeats R]
    python -m tools.bench.wire budget [--seconds S] [--repeats R]
    python -m tools.bench.wire realtime [--seconds S] [--rates 50 100 200]

lockstep: the paper mission at 50 Hz through ``asv-run --lockstep``
(steps per wall second, simulated over wall time), beside a bare pymavlink
ping-pong of the same two messages (ODOMETRY out, HIL_ACTUATOR_CONTROLS
back, through the same :class:`mission.mavlink.endpoint.Endpoint`, no physics, no
control) between two processes, measured in the same run. Each is repeated
and the medians are compared: their ratio is the share of the wire's
ceiling the pair reaches.

budget: where a lockstep step's time goes, all on one CPU. Each process's
CPU per step (user + system, from /proc) and the steps per second, over S
seconds of a run's steady state (after its start), for: the ping-pong; this
project's vehicle against the ping-pong's answering side (the vehicle's own
cost); the pair with only what the loop needs ("core": no records, no
tlog, no ground station); and the pair as ``asv-run`` runs it. The sum of
the two processes' CPU per step is the step's cost on one CPU; the last
line says how far the pair is from 80% of the ping-pong.

realtime: ``asv-run --realtime`` for S seconds at each rate; the
autopilot's tick periods (from its record) give the period error |period -
1/rate| at p50, p99 and max, and the overrun count.

Prints a table, asserts nothing (targets: >= 5,000 steps/s and >= 80% of the
ping-pong in lockstep; p99 period error <= 1 ms and zero overruns at
100 Hz).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from mission.mavlink.endpoint import Endpoint
from tools.run import free_udp_port

PAPER = Path(__file__).resolve().parents[2] / "mission" / "examples" / "paper.toml"
NAN = float("nan")
COV = [NAN] + [0.0] * 20


WARMUP_USEC = 1 << 40  # a time_usec no real step uses


def pong(port: int) -> None:
    """The answering side: HIL_ACTUATOR_CONTROLS for every ODOMETRY, same time_usec; ends after 2 s of silence."""
    ep = Endpoint(f"udpin:127.0.0.1:{port}", 255, 191)
    controls = [0.1, -0.1] + [0.0] * 14
    while ep.wait(2.0):
        for msg in ep.receive():
            if msg.get_type() == "ODOMETRY":
                ep.send(ep.mav.hil_actuator_controls_encode(msg.time_usec, controls, 128, 1))
    ep.close()


def ping(port: int, steps: int) -> float:
    """The vehicle side: ODOMETRY k, wait for its answer, k + 1. Returns steps per second."""
    ep = Endpoint(f"udpout:127.0.0.1:{port}", 1, 1)
    q = (1.0, 0.0, 0.0, 0.0)

    def send(k: int) -> None:
        usec = WARMUP_USEC if k < 0 else k * 20000
        msg = ep.mav.odometry_encode(usec, 1, 12, 1.0, 2.0, 0.0, q, 2.0, 0.1, 0.0, 0.0, 0.0, 0.01, COV, COV, 0, 0, 100)
        ep.send(msg)

    # warm up until the answering side is there
    send(-1)
    while not any(m.get_type() == "HIL_ACTUATOR_CONTROLS" for m in ep.receive()):
        ep.wait(0.05)
        send(-1)
    t0 = time.perf_counter()
    for k in range(steps):
        send(k)
        want = k * 20000
        got = False
        while not got:
            if not ep.wait(1.0):
                send(k)  # lost: resend, as the vehicle does
            for m in ep.receive():
                if m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == want:
                    got = True
    rate = steps / (time.perf_counter() - t0)
    ep.close()
    return rate


@contextlib.contextmanager
def pong_child(cpu: int | None) -> Iterator[tuple[int, int]]:
    """A child process answering pings (``pong``); yields (its port, its pid). This process and the child are
    on ``cpu`` while it runs, when given (as asv-run pins the pair)."""
    port = free_udp_port()
    child = subprocess.Popen([sys.executable, "-m", "tools.bench.wire", "_pong", str(port)])
    before = os.sched_getaffinity(0)
    try:
        if cpu is not None:
            os.sched_setaffinity(child.pid, {cpu})
            os.sched_setaffinity(0, {cpu})
        time.sleep(0.3)
        yield port, child.pid
    finally:
        os.sched_setaffinity(0, before)
        try:
            child.wait(10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def pingpong(steps: int, cpu: int | None) -> float:
    """Ping-pong between this process and a child; both on ``cpu`` when given."""
    with pong_child(cpu) as (port, _):
        return ping(port, steps)


def run_cmd(duration: float, rate: float, lockstep: bool, out: Path, cpu: str = "auto",
            view: bool = False) -> list[str]:
    """asv-run on the paper mission, its metrics to out/m.json."""
    mode = ["--lockstep"] if lockstep else ["--realtime"]
    rerun = ["--rerun", f"save={out / 'run.rrd'}"] if view else ["--rerun", "off"]
    return [sys.executable, "-m", "tools.run", str(PAPER), *mode, "--duration", repr(duration),
            "--rate", repr(rate), "--out", str(out), "--metrics-json", str(out / "m.json"), "--cpu", cpu, *rerun]


def pair(duration: float, rate: float, lockstep: bool, out: Path, cpu: str = "auto", view: bool = False) -> dict:
    subprocess.run(run_cmd(duration, rate, lockstep, out, cpu, view), check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / "m.json").read_text())


def bench_lockstep(steps: int, repeats: int) -> None:
    rate = 50.0
    duration = steps / rate
    cpu = max(os.sched_getaffinity(0))
    print(f"lockstep, paper mission at {rate:g} Hz, {steps} steps x {repeats} repeats (medians)")
    print(f"machine: {os.cpu_count()} cores, {platform.machine()}, python {platform.python_version()}")
    print(f"{'placement':<24}{'ping-pong /s':>14}{'pair /s':>10}{'sim/wall':>10}{'pair/ping-pong':>16}")
    with tempfile.TemporaryDirectory() as tmp:
        for label, pin, flag in ((f"both on CPU {cpu}", cpu, str(cpu)), ("not pinned", None, "none")):
            pp, pr, sw = [], [], []
            for i in range(repeats):  # interleaved so machine load hits both alike
                pp.append(pingpong(steps, pin))
                m = pair(duration, rate, True, Path(tmp) / f"r{flag}{i}", flag)
                pr.append(m["steps"] / m["wall_time"])
                sw.append(m["sim_time"] / m["wall_time"])
            p_med, r_med = statistics.median(pp), statistics.median(pr)
            print(f"{label:<24}{p_med:>14.0f}{r_med:>10.0f}{statistics.median(sw):>9.1f}x{r_med / p_med:>16.1%}")


CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def cpu_s(pid: int) -> float:
    """A process's CPU time so far [s], user + system (/proc/PID/stat; 1/CLK_TCK resolution)."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def fresh_ticks(status: Path, last: str | None, timeout: float = 10.0) -> tuple[int, str]:
    """The autopilot's tick count as soon as its status file (rewritten every 0.5 s) changes from last."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            text = status.read_text()
            ticks = int(json.loads(text)["ticks"])
        except (OSError, ValueError, KeyError):
            text = None
        if text is not None and text != last:
            return ticks, text
        time.sleep(0.002)
    raise RuntimeError(f"{status} did not change in {timeout:g} s")


def pong_budget(seconds: float, cpu: int) -> dict:
    """This project's vehicle (sitl.cli, no ground station, no truth) against a pong in this process."""
    port = free_udp_port()
    ep = Endpoint(f"udpin:127.0.0.1:{port}", 255, 191)
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    warm, n = 3000, int(seconds * 20000)  # more than it can step in the window: it is stopped after it
    cmd = [sys.executable, "-m", "sitl.cli", str(PAPER), "--lockstep", "--rate", "50", "--link",
           f"udpout:127.0.0.1:{port}", "--gcs", "none", "--rerun", "off", "--duration", repr((warm + n) / 50.0 + 1.0)]
    veh = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    controls = [0.1, -0.1] + [0.0] * 14
    marks: list[tuple[int, float, float, float]] = []
    answered = 0
    try:
        os.sched_setaffinity(veh.pid, {cpu})
        t_end = None
        while ep.wait(5.0):
            for msg in ep.receive():
                if msg.get_type() == "ODOMETRY":
                    ep.send(ep.mav.hil_actuator_controls_encode(msg.time_usec, controls, 128, 1))
                    answered += 1
                    if answered == warm:
                        marks.append((answered, time.perf_counter(), own_cpu_s(), cpu_s(veh.pid)))
                        t_end = marks[0][1] + seconds
            if t_end is not None and time.perf_counter() >= t_end:
                marks.append((answered, time.perf_counter(), own_cpu_s(), cpu_s(veh.pid)))
                break
    finally:
        os.sched_setaffinity(0, before)
        ep.close()
        veh.terminate()
        veh.wait(10)
    if len(marks) < 2:
        raise RuntimeError("the vehicle stopped before the measurement ended")
    (k0, w0, a0, v0), (k1, w1, a1, v1) = marks
    k = k1 - k0
    return {"rate": k / (w1 - w0), "answering": (a1 - a0) / k, "vehicle": (v1 - v0) / k}


def pingpong_budget(steps: int, cpu: int) -> dict:
    """The ping-pong, with each side's CPU per step."""
    with pong_child(cpu) as (port, pid):
        ping(port, 500)  # both warm
        a0, c0 = own_cpu_s(), cpu_s(pid)
        rate = ping(port, steps)
        a1, c1 = own_cpu_s(), cpu_s(pid)
    return {"rate": rate, "answering": (c1 - c0) / steps, "vehicle": (a1 - a0) / steps}


def pair_budget(seconds: float, cpu: int, out: Path, core: bool) -> dict:
    """The pair in lockstep, both on cpu: core (the two CLIs with no records, tlog or ground station) or as
    asv-run runs it; CPU per step of each over seconds of steady state."""
    out.mkdir(parents=True, exist_ok=True)
    status = out / "status.json"
    duration = 100.0 * (seconds + 10.0)  # [s] vehicle time: at up to 100x real time it outlasts the window
    procs: list[subprocess.Popen] = []
    try:
        if core:
            port = free_udp_port()
            common = [str(PAPER), "--lockstep", "--rate", "50", "--rerun", "off"]
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "autopilot.cli", *common, "--link", f"udpin:127.0.0.1:{port}",
                 "--duration", repr(duration), "--status-file", str(status)],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            os.sched_setaffinity(procs[0].pid, {cpu})
            time.sleep(0.3)
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "sitl.cli", *common, "--link", f"udpout:127.0.0.1:{port}", "--gcs", "none",
                 "--exit-on-disarm"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            os.sched_setaffinity(procs[1].pid, {cpu})
            ap_pid, veh_pid = procs[0].pid, procs[1].pid
        else:
            run = subprocess.Popen(run_cmd(duration, 50.0, True, out, str(cpu)), stdout=subprocess.PIPE,
                                   stderr=subprocess.DEVNULL, text=True)
            procs.append(run)
            line = ""
            while "autopilot pid" not in line:
                line = run.stdout.readline()
                if not line:
                    raise RuntimeError("asv-run ended before it started the pair")
            words = line.replace(",", " ").split()
            ap_pid, veh_pid = int(words[words.index("autopilot") + 2]), int(words[words.index("sitl") + 2])
        ticks, text = fresh_ticks(status, None, 60.0)
        time.sleep(1.0)  # past the start
        ticks, text = fresh_ticks(status, text)
        k0, w0, a0, v0 = ticks, time.perf_counter(), cpu_s(ap_pid), cpu_s(veh_pid)
        time.sleep(seconds)
        ticks, text = fresh_ticks(status, text)
        k1, w1, a1, v1 = ticks, time.perf_counter(), cpu_s(ap_pid), cpu_s(veh_pid)
    finally:
        for p in procs:  # the autopilot (or asv-run) first: it hands back, then the vehicle ends
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
            try:
                p.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
    k = k1 - k0
    return {"rate": k / (w1 - w0), "answering": (a1 - a0) / k, "vehicle": (v1 - v0) / k}


def bench_budget(seconds: float, repeats: int) -> None:
    cpu = max(os.sched_getaffinity(0))
    print(f"budget of a lockstep step, paper mission at 50 Hz, all on CPU {cpu}, {seconds:g} s of steady state x "
          f"{repeats} repeats (medians); CPU per step from /proc, user + system")
    print(f"machine: {os.cpu_count()} cores, {platform.machine()}, python {platform.python_version()}")
    rows: dict[str, list[dict]] = {"ping-pong": [], "vehicle against the pong": [], "pair, core": [],
                                   "pair, as asv-run runs it": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):  # interleaved so machine load hits all alike
            rows["ping-pong"].append(pingpong_budget(int(seconds * 6000), cpu))
            rows["vehicle against the pong"].append(pong_budget(seconds, cpu))
            rows["pair, core"].append(pair_budget(seconds, cpu, Path(tmp) / f"core{i}", True))
            rows["pair, as asv-run runs it"].append(pair_budget(seconds, cpu, Path(tmp) / f"run{i}", False))
    print(f"{'':<28}{'steps/s':>9}{'answering us':>14}{'vehicle us':>12}{'sum us':>9}")
    med = {}
    for label, rs in rows.items():
        m = {k: statistics.median(r[k] for r in rs) for k in ("rate", "answering", "vehicle")}
        med[label] = m
        print(f"{label:<28}{m['rate']:>9,.0f}{m['answering'] * 1e6:>14.0f}{m['vehicle'] * 1e6:>12.0f}"
              f"{(m['answering'] + m['vehicle']) * 1e6:>9.0f}")
    print("(answering: the autopilot, or the ping-pong's answering side; vehicle: the vehicle, or the side that pings)")
    pp, full = med["ping-pong"]["rate"], med["pair, as asv-run runs it"]["rate"]
    print(f"80% of the ping-pong is {0.8 * pp:,.0f} steps/s, {1e6 / (0.8 * pp):.0f} us a step; the pair takes "
          f"{1e6 / full:.0f} us ({full / pp:.0%} of the ping-pong)")


def bench_realtime(seconds: float, rates: list[float], view: bool = False) -> None:
    print(f"real time, paper mission, {seconds:g} s per rate, Rerun view {'on (saving .rrd)' if view else 'off'}")
    print(f"machine: {os.cpu_count()} cores, {platform.machine()}, python {platform.python_version()}")
    print(f"{'rate Hz':>8}{'err p50 ms':>12}{'err p99 ms':>12}{'err max ms':>12}{'overruns':>10}{'ticks':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for rate in rates:
            out = Path(tmp) / f"rt{rate:g}"
            m = pair(seconds, rate, False, out, view=view)
            if view:
                for line in (out / "autopilot.log").read_text().splitlines():
                    if "sender thread" in line:
                        print(f"{'':>8}{line.split('rerun: ', 1)[-1]}")
            with (out / "autopilot.csv").open() as fh:
                rows = list(csv.DictReader(fh))
            nominal = 1.0 / rate
            errs = sorted(abs(float(r["period"]) - nominal) for r in rows[1:] if float(r["period"]) > 0)
            p50 = errs[len(errs) // 2]
            p99 = errs[min(len(errs) - 1, int(0.99 * len(errs)))]
            print(f"{rate:>8g}{p50 * 1e3:>12.3f}{p99 * 1e3:>12.3f}{errs[-1] * 1e3:>12.3f}"
                  f"{int(m.get('overruns') or 0):>10}{len(rows):>8}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["_pong"]:
        pong(int(argv[1]))
        return 0
    p = argparse.ArgumentParser(prog="bench.wire", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    lk = sub.add_parser("lockstep")
    lk.add_argument("--steps", type=int, default=8000)
    lk.add_argument("--repeats", type=int, default=3)
    bd = sub.add_parser("budget")
    bd.add_argument("--seconds", type=float, default=4.0)
    bd.add_argument("--repeats", type=int, default=3)
    rt = sub.add_parser("realtime")
    rt.add_argument("--seconds", type=float, default=30.0)
    rt.add_argument("--rates", type=float, nargs="+", default=[50.0, 100.0, 200.0])
    rt.add_argument("--view", action="store_true", help="with the Rerun view on (saving a recording)")
    args = p.parse_args(argv)
    if args.what == "lockstep":
        bench_lockstep(args.steps, args.repeats)
    elif args.what == "budget":
        bench_budget(args.seconds, args.repeats)
    else:
        bench_realtime(args.seconds, args.rates, args.view)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
