"""Nonlinear loop: equals the linear one with every effect off, RK4 converges
at 4th order on smooth cases and at >= 1st order with the kinks (clip,
contact), the effects do what they say, and a step outside RK4's stability
region is refined (time_metrics, simulate) or flagged (step_unstable), never
reported as a divergence."""

import numpy as np
import pytest

import rtobjax as r
from rtobjax.errors import InputError
from rtobjax.simulation.nonlinear import (
    Nonlinear,
    convergence_error,
    regime_eigenvalues,
    step_plan,
    step_unstable,
    substeps_needed,
)
from rtobjax.simulation.simulate import Command, Grid, simulate, time_metrics
from rtobjax.simulation.step_metrics import METRICS as STEP_METRICS

P = r.Params.preset("medium", K_p=400.0)


def _y(nl, p=P, t_end=0.2, n=400, cmd=None):
    return np.asarray(simulate(p, cmd, t_end=t_end, n_steps=n, nonlinear=nl).tau_ext_hat)


def test_all_off_equals_linear_4th_order():
    ref = np.asarray(simulate(P, t_end=0.2, n_steps=400).tau_ext_hat)
    errs = [np.max(np.abs(_y(Nonlinear(substeps=s)) - ref)) for s in (1, 2, 4)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.7), orders
    assert errs[-1] < 1e-7


@pytest.mark.slow  # 4 compiles (~45 s); the 4th order is checked by default in the all-off case above
def test_smooth_coulomb_4th_order():
    nl = lambda s: Nonlinear(tau_c=0.02, omega_s=0.5, substeps=s)  # noqa: E731
    ys = [_y(nl(s), cmd=Command("sine", 1.0, frequency=5.0)) for s in (1, 2, 4, 8)]
    d = [np.max(np.abs(a - b)) for a, b in zip(ys[:-1], ys[1:])]
    orders = np.log2(np.array(d[:-1]) / np.array(d[1:]))
    assert np.all(orders > 3.5), orders


@pytest.mark.slow  # ~40 s of compiles (one per refinement)
def test_kinks_converge():
    nl = lambda s: Nonlinear(i_max=4.0, theta_c=0.002, tau_c=0.01, substeps=s)  # noqa: E731
    ys = [_y(nl(s)) for s in (1, 2, 4, 8)]
    d = [np.max(np.abs(a - b)) for a, b in zip(ys[:-1], ys[1:])]
    assert d[-1] < 0.5 * d[0] and d[-1] < 2e-3
    est = convergence_error(P, Command(), Grid(0.2, 400), nl(4))
    assert float(est) < 2e-3


def test_saturation_limits_current():
    tr = simulate(P, t_end=0.2, n_steps=400, nonlinear=Nonlinear(i_max=2.0))
    assert np.max(np.abs(np.asarray(tr.i))) <= 2.0 + 1e-12
    lin = simulate(P, t_end=0.2, n_steps=400)
    assert np.max(np.abs(np.asarray(lin.i))) > 2.0


def test_unilateral_contact_only_pushes():
    tr = simulate(P, t_end=0.3, n_steps=600, nonlinear=Nonlinear(theta_c=0.005))
    th = np.asarray(tr.theta)
    env = np.asarray(tr.tau_env) - P.B * np.asarray(tr.omega)  # contact torque (B_env = 0)
    assert np.all(env[th <= 0.005] == 0) and np.all(env >= 0)
    assert th.max() > 0.005  # it reached the environment
    # with a negative command it moves away and never touches
    away = simulate(P, Command("step", -1.0), t_end=0.1, n_steps=200, nonlinear=Nonlinear(theta_c=0.005))
    assert np.all(np.asarray(away.theta) < 0.005)


def test_bad_input():
    with pytest.raises(InputError, match="i_max"):
        Nonlinear(i_max=0.0)
    with pytest.raises(InputError, match="i_max"):
        Nonlinear(i_max=-1.0)
    with pytest.raises(InputError, match="substeps"):
        Nonlinear(substeps=0)
    with pytest.raises(InputError, match="T_s"):
        simulate(P, T_s=1e-3, nonlinear=Nonlinear(theta_c=0.0))


# --------------------------------------------------------------------------- step size (stiff loops)

#: observers at 3e4 rad/s: h |lambda| = 3.75 with the default 4 substeps of the 0.5 ms grid,
#: outside RK4's stability region (2.785 on the real axis)
STIFF = r.Params.preset("medium", K_p=400.0, g_d=3e4, g_r=3e4)
T_END, N = 0.1, 200  # dt = 0.5 ms
#: a current limit that never binds: the nonlinear code path in its linear limit
LOOSE = 1e6


def _stable(p):
    A = np.asarray(r.closed_loop(r.RIGID, p).A)
    return np.max(np.linalg.eigvals(A).real) < 0


def _lsim(p, t):
    import scipy.signal

    A, b, c, _ = (np.asarray(v) for v in r.state_space(p))
    _, y, _ = scipy.signal.lsim((A, b[:, None], c[None, :], np.zeros((1, 1))), np.ones_like(t), t)
    return y


@pytest.mark.slow  # ~25 s
def test_stiff_stable_loop_is_not_reported_diverged():
    assert _stable(STIFF)  # independently of rtobjax: numpy's eigenvalues
    exact = time_metrics(STIFF, t_end=T_END, n_steps=N)
    assert not exact["diverged"] and not exact["step_unstable"]
    # default options: the step is refined for this point (16 substeps), the answer is right
    assert substeps_needed(STIFF, Grid(T_END, N), Nonlinear()) == 16
    steps, bad = step_plan(r.Params(*(np.array([a, b], float) for a, b in zip(P, STIFF))), Grid(T_END, N), Nonlinear())
    assert list(steps) == [4, 16] and not bad.any()
    steps, bad = step_plan(STIFF, Grid(T_END, N), Nonlinear(max_substeps=4))
    assert steps == 4 and bad and bool(step_unstable(STIFF, Nonlinear(), T_END / N / 4))
    m = time_metrics(STIFF, t_end=T_END, n_steps=N, nonlinear=Nonlinear(i_max=LOOSE))
    assert not m["diverged"] and not m["step_unstable"]
    for k in ("overshoot", "peak_force", "steady_state_error", "iae", "peak_current"):
        np.testing.assert_allclose(m[k], exact[k], rtol=1e-6, atol=1e-9, err_msg=k)
    # a fixed step that is too long: flagged, NaN, and not a divergence
    fixed = Nonlinear(i_max=LOOSE, max_substeps=4)
    m = time_metrics(STIFF, t_end=T_END, n_steps=N, nonlinear=fixed)
    assert bool(m["step_unstable"]) and not bool(m["diverged"])
    assert all(np.isnan(m[k]) for k, kind in STEP_METRICS.items() if kind == "float")
    # the same point in the default loop is fine at that step
    m = time_metrics(P, t_end=T_END, n_steps=N, nonlinear=fixed)
    assert not m["step_unstable"] and not m["diverged"] and np.isfinite(m["iae"])


def test_sweep_group_flags_the_step():
    # the time group (traced parameters) runs its fixed substeps and flags
    import jax

    from rtobjax.metrics.time import TIME

    opts = {"t_end": T_END, "n_steps": N, "i_max": LOOSE}
    run = jax.jit(jax.vmap(lambda q: TIME.fn(r.RIGID, q, opts)))
    out = run(r.Params(*(np.array([a, b], float) for a, b in zip(P, STIFF))))
    assert list(np.asarray(out["step_unstable"])) == [False, True]
    assert list(np.asarray(out["diverged"])) == [False, False]
    assert np.isfinite(out["iae"][0]) and np.isnan(out["iae"][1])
    assert "step_unstable" in r.METRIC_REGISTRY and r.METRIC_REGISTRY["step_unstable"].kind == "bool"


@pytest.mark.parametrize("p", [P, STIFF], ids=["medium", "stiff"])
def test_linear_limit_matches_lsim(p):
    # every effect off: RK4 on the linear loop against scipy's exact FOH recursion
    tr = simulate(p, t_end=T_END, n_steps=N, nonlinear=Nonlinear())
    assert not np.any(tr.step_unstable)
    assert tr.rk4_substeps == (16 if p is STIFF else 4)
    y = _lsim(p, np.asarray(tr.t))
    np.testing.assert_allclose(np.asarray(tr.tau_ext_hat), y, rtol=0, atol=1e-6)
    # with the step held at 4 substeps the stiff loop is flagged
    fixed = simulate(p, t_end=T_END, n_steps=N, nonlinear=Nonlinear(max_substeps=4))
    assert bool(np.all(fixed.step_unstable)) == (p is STIFF)


def test_step_check_is_rk4_stability_region():
    # the flag switches where h |lambda| crosses RK4's real-axis limit, for a fastest pole on the real axis
    limit = 2.785293563405282  # -x for the real root x < 0 of R(x) = 1, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24
    p = r.Params.preset("medium", K_p=0.0, g_d=1e4, g_r=2e3)
    re, im = (np.asarray(v) for v in regime_eigenvalues(p, Nonlinear()))
    fast = np.argmax(np.hypot(re, im))
    assert im[fast] == 0 and re[fast] < 0
    ref = np.linalg.eigvals(np.asarray(r.closed_loop(r.RIGID, p).A))
    np.testing.assert_allclose(np.sort(re + 1j * im), np.sort(ref), rtol=1e-9)
    h = limit / abs(re[fast])
    assert not step_unstable(p, Nonlinear(), 0.999 * h) and step_unstable(p, Nonlinear(), 1.001 * h)
    # physically growing modes are not a step failure
    grow = r.Params.preset("hard", J=0.0072, K_p=400.0)
    assert not _stable(grow)
    assert np.max(np.asarray(regime_eigenvalues(grow, Nonlinear())[0])) > 0
    assert not step_unstable(grow, Nonlinear(), 0.5e-3 / 4)
