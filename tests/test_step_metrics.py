"""Step metrics against python-control's step_info (control 0.10) on the same
samples and on control's own LTI step response; diverged points are NaN."""

import control
import numpy as np
import pytest

import rtobjax as r
from rtobjax.simulation.simulate import simulate, time_metrics
from rtobjax.simulation.step_metrics import step_info

CASES = [
    r.Params.preset("medium", K_p=400.0),
    r.Params.preset("hard", K_p=1000.0),
    r.Params.preset("soft", K_p=1000.0),
    r.Params.preset("hardest", K_p=400.0, g_d=1000.0, g_r=150.0),
]
PAIRS = {
    "overshoot": "Overshoot",
    "undershoot": "Undershoot",
    "rise_time": "RiseTime",
    "settling_time": "SettlingTime",
    "peak_force": "Peak",
    "peak_time": "PeakTime",
}


@pytest.mark.parametrize("p", CASES)
def test_matches_control_step_info(p):
    assert bool(r.analyze(p)["stable"])
    t_end, n = 1.0, 4000
    tr = simulate(p, t_end=t_end, n_steps=n)
    t, y = np.asarray(tr.t), np.asarray(tr.tau_ext_hat)
    ref = control.step_info(y, T=t, yfinal=1.0)
    on_line = time_metrics(p, t_end=t_end, n_steps=n)
    off_line = step_info(t, y, 1.0)
    A, b, c, _ = (np.asarray(v) for v in r.state_space(p))
    lti = control.step_info(control.ss(A, b[:, None], c[None, :], 0), T=t)
    for ours, theirs in PAIRS.items():
        for got in (on_line[ours], off_line[ours]):
            if ours == "peak_time" and got is on_line[ours] and lti["Overshoot"] < 1e-3:
                # time_metrics' samples come from another compiled program and
                # differ from simulate()'s by rounding; on a flat peak (ties to
                # ~1e-15) the argmax is then either tie: check the value there
                kk = int(round(float(got) / (t[1] - t[0])))
                assert y.max() - y[kk] <= 1e-12 * abs(y.max()), ours
                continue
            np.testing.assert_allclose(float(got), ref[theirs], rtol=1e-9, atol=1e-12, err_msg=ours)
        if ours == "peak_time" and lti["Overshoot"] < 1e-3:
            continue  # a monotone response peaks where rounding says: not comparable
        np.testing.assert_allclose(float(on_line[ours]), lti[theirs], rtol=1e-6, atol=1e-7, err_msg=ours)
    assert abs(lti["SteadyStateValue"] - 1.0) < 1e-9  # DC gain 1: yfinal = command
    # steady-state error and IAE against numpy on the same samples
    np.testing.assert_allclose(float(on_line["steady_state_error"]), 1.0 - y[-1], atol=1e-12)
    np.testing.assert_allclose(float(on_line["iae"]), np.trapezoid(np.abs(1.0 - y), t), rtol=1e-10)
    np.testing.assert_allclose(float(on_line["peak_current"]), np.max(np.abs(np.asarray(tr.i))), rtol=1e-12)


def test_negative_step_and_overshoot():
    t = np.linspace(0, 1, 1001)
    y = -(1 - np.exp(-5 * t) * (np.cos(20 * t) + 0.25 * np.sin(20 * t)))
    ref = control.step_info(y, T=t, yfinal=-1.0)
    ours = step_info(t, y, -1.0, r=np.full_like(t, -1.0))
    for k, v in PAIRS.items():
        np.testing.assert_allclose(float(ours[k]), ref[v], rtol=1e-9, atol=1e-12, err_msg=k)
    assert ref["Overshoot"] > 10


def test_unsettled_and_unreached_are_nan():
    t = np.linspace(0, 1, 101)
    m = step_info(t, 0.05 * t, 1.0)  # never reaches 10 %
    assert np.isnan(float(m["rise_time"])) and np.isnan(float(m["settling_time"]))
    assert not bool(m["diverged"])


def test_diverged_is_nan_without_poisoning():
    p = r.Params.preset("hard", J=0.0072, K_p=np.array([400.0, 1e5, 100.0]), g_r=np.array([300.0, 3e4, 300.0]))
    m = time_metrics(p, t_end=1.0, n_steps=500)
    assert list(m["diverged"]) == [True, True, False]
    # the linear loop's solution is exact: no integrator step to flag
    assert not np.any(m["step_unstable"])
    for k, v in m.items():
        if k not in ("diverged", "step_unstable"):
            assert np.all(np.isnan(v[:2])) and np.isfinite(v[2]), k


def test_sine_has_no_step_metrics():
    from rtobjax.simulation.simulate import Command

    m = time_metrics(r.Params.preset("medium", K_p=400.0), Command("sine", 1.0, frequency=5.0), t_end=0.5, n_steps=500)
    assert np.isnan(m["overshoot"]) and np.isnan(m["rise_time"]) and np.isfinite(m["iae"]) and not m["diverged"]
