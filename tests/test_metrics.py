"""Metric definitions (docs/design.md §7) on signals whose answers are known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.analysis.metrics import METRIC_KEYS, centred_moving_average, compute


def _run(n: int = 1001, h: float = 0.01, **over: np.ndarray) -> dict:
    t = np.arange(n) * h
    zeros = np.zeros(n)
    sig = dict(x_e=zeros, y_e=zeros, heading_err=zeros, tau_u=zeros, tau_r=zeros)
    sig.update(over)
    return compute(t, sig["x_e"], sig["y_e"], sig["heading_err"], sig["tau_u"], sig["tau_r"],
                   over.get("d", np.zeros((n, 3))), over.get("d_hat", np.zeros((n, 3))), wall_time=0.5)


def test_keys_exactly() -> None:
    assert tuple(_run()) == METRIC_KEYS


def test_convergence_time_is_the_last_entry_into_the_band() -> None:
    n, h = 1001, 0.01
    t = np.arange(n) * h
    y_e = np.where(t < 3.0, 1.0, 0.05)
    y_e[500] = 0.2  # one excursion at t = 5 s
    m = _run(y_e=y_e)
    assert m["t_conv_ye"] == pytest.approx(5.01)
    assert _run(y_e=np.full(n, 0.5))["t_conv_ye"] is None


def test_rms_over_the_last_half_and_peaks() -> None:
    n = 1001
    x_e = np.concatenate([np.full(500, 100.0), np.full(501, 0.3)])
    tau_u = np.linspace(-7.0, 3.0, n)
    m = _run(x_e=x_e, tau_u=tau_u)
    assert m["rms_xe"] == pytest.approx(0.3)
    assert m["peak_tau_u"] == pytest.approx(7.0)
    assert (m["sim_time"], m["steps"], m["wall_time"]) == (pytest.approx(10.01), 1001, 0.5)


def test_chatter_ignores_smooth_signals_and_sees_alternation() -> None:
    n, h = 2001, 0.01
    t = np.arange(n) * h
    smooth = 5.0 * np.sin(0.3 * t)
    assert _run(n=n, tau_r=smooth)["chatter_tau_r"] < 1e-3
    alternating = smooth + 0.2 * (-1.0) ** np.arange(n)
    assert _run(n=n, tau_r=alternating)["chatter_tau_r"] == pytest.approx(0.2, rel=0.05)


def test_disturbance_error_metrics() -> None:
    n = 1001
    d = np.tile([1.0, 2.0, 3.0], (n, 1))
    d_hat = d.copy()
    d_hat[:200] = 0.0  # wrong for the first 2 s
    d_hat[:, 2] += 0.05  # a constant bias inside the band on r
    m = _run(d=d, d_hat=d_hat)
    assert m["t_conv_d"] == pytest.approx(2.0)
    assert (m["rms_d_err_u"], m["rms_d_err_v"]) == (0.0, 0.0)
    assert m["rms_d_err_r"] == pytest.approx(0.05)


def test_centred_moving_average() -> None:
    x = np.array([0.0, 0.0, 3.0, 0.0, 0.0])
    assert np.allclose(centred_moving_average(x, 3), [0.0, 1.0, 1.0, 1.0, 0.0])
    assert math.isclose(centred_moving_average(np.arange(7.0), 5)[3], 3.0)


def test_the_terminal_table_has_units_and_the_reason_and_json_has_no_nan() -> None:
    import json
    import math

    from mission.analysis.metrics import format_table, to_json

    m = {"t_conv_ye": None, "rms_ye": 0.0012, "steps": 8000, "period_p50": 0.02, "overruns": 0,
         "ended_by": "duration reached (t = 160.00 s)"}
    table = format_table(m, "paper")
    assert "t_conv_ye               never\n" in table + "\n"  # no unit after "never"
    assert "rms_ye                 0.0012 m" in table
    assert "steps                   8,000 ticks" in table
    assert "period_p50             20.000 ms" in table  # stored in s, shown in ms
    assert table.endswith("ended by: duration reached (t = 160.00 s)")
    assert json.loads(to_json({"rms_ye": math.nan, "peak": math.inf})) == {"rms_ye": None, "peak": None}
