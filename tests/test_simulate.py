"""Linear continuous trajectories against scipy.signal.lsim (an independent
expm-based FOH implementation) to RTOL_TRAJ = 1e-8 relative, the paper's
Fig. 8a/8b/8c and Fig. 9 behaviours, divergence vs the pole analysis on 1e4
random points, and bad input."""

import numpy as np
import pytest
import scipy.signal as ss
from helpers import RTOL_TRAJ, log_uniform

import rtobjax as r
from rtobjax.errors import InputError
from rtobjax.simulation.simulate import Command, command_signal, simulate, time_metrics


def _lsim(p, t, u):
    A, b, c, _ = (np.asarray(v) for v in r.state_space(p))
    sys = ss.StateSpace(A, b[:, None], c[None, :], np.zeros((1, 1)))
    _, y, x = ss.lsim(sys, u, t)
    return y, x


@pytest.mark.parametrize(
    "p, cmd",
    [
        (r.Params.preset("medium", K_p=400.0), Command()),
        (r.Params.preset("hard", K_p=1000.0, g_d=800.0), Command("ramp", 2.0, 0.01, 0.05)),
        (r.Params.preset("soft", J=0.0072, K_p=400.0), Command("sine", 0.5, 0.0, frequency=7.0, offset=0.2)),
        (r.Params.preset("hardest", J_n=0.0009, K_tn=0.12, B_n=0.005, K_p=300.0), Command("step", -1.5, 0.02)),
    ],
)
def test_linear_matches_lsim(p, cmd):
    tr = simulate(p, cmd, t_end=0.3, n_steps=1500)
    t = np.asarray(tr.t)
    u = np.asarray(tr.tau_cmd)
    np.testing.assert_allclose(u, np.asarray(command_signal(cmd, t)), rtol=1e-12, atol=1e-12 * abs(cmd.amplitude))
    y, x = _lsim(p, t, u)
    scale = np.max(np.abs(y))
    assert np.max(np.abs(np.asarray(tr.tau_ext_hat) - y)) <= RTOL_TRAJ * scale
    for k, j in (("theta", 0), ("omega", 1)):
        assert np.max(np.abs(np.asarray(getattr(tr, k)) - x[:, j])) <= RTOL_TRAJ * np.max(np.abs(x[:, j]))
    env = p.K_env * x[:, 0] + p.B * x[:, 1]
    assert np.max(np.abs(np.asarray(tr.tau_env) - env)) <= RTOL_TRAJ * np.max(np.abs(env))


def test_command_shapes():
    t = np.linspace(0, 0.2, 201)
    st = np.asarray(command_signal(Command("step", 2.0, 0.05), t))
    assert st[t < 0.05].max() == 0 and np.all(st[t >= 0.05] == 2.0)
    rp = np.asarray(command_signal(Command("ramp", 1.0, 0.0, 0.1), t))
    np.testing.assert_allclose(rp, np.clip(t / 0.1, 0, 1))
    sn = np.asarray(command_signal(Command("sine", 1.0, 0.0, frequency=5.0), t))
    np.testing.assert_allclose(sn, np.sin(2 * np.pi * 5 * t), atol=1e-15)


def test_batch_shape_and_current():
    p = r.Params.preset("medium", K_p=np.array([[100.0, 400.0, 1000.0]]), g_d=np.array([[200.0], [300.0]]))
    tr = simulate(p, t_end=0.1, n_steps=200, decimate=4)
    assert tr.tau_ext_hat.shape == (2, 3, 51) and tr.t.shape == (51,)
    # current law of the notes at one point, from the state
    q = r.Params.preset("medium", K_p=400.0, g_d=300.0)
    one = simulate(q, t_end=0.1, n_steps=200, decimate=4)
    np.testing.assert_allclose(np.asarray(tr.i)[1, 1], np.asarray(one.i), rtol=1e-12, atol=1e-12)


# Fig. 8 / Fig. 9 of the paper (parameters chosen from the pole analysis; the paper gives no horizon)
def _div(p, t_end=4.0, n=2000):
    return time_metrics(p, t_end=t_end, n_steps=n)


def _check(p, t_end=4.0, n=2000):
    m = _div(p, t_end, n)
    a = r.analyze(p)
    np.testing.assert_array_equal(np.asarray(m["diverged"]), ~np.asarray(a["stable"]))
    return m


def test_fig8a_raising_Kp_destabilises():
    m = _check(r.Params.preset("hard", J=0.0072, K_p=np.array([0.1, 100.0, 400.0, 1000.0])))
    assert list(m["diverged"]) == [False, False, True, True]


def test_fig8b_raising_inertia_destabilises():
    m = _check(r.Params.preset("hard", K_p=400.0, J=np.array([0.00072, 0.0072])))
    assert list(m["diverged"]) == [False, True]
    assert m["settling_time"][0] < 0.2


def test_fig8c_stiffer_environment_destabilises():
    m = _check(r.Params(J=0.005, K_p=250.0, B=0.01, K_env=np.array([10.0, 1000.0])))
    assert list(m["diverged"]) == [False, True]


def test_fig9_separate_cutoffs_restabilise():
    base = r.Params.preset("soft", J=0.0072, K_p=400.0)
    ps = r.Params.preset(
        "soft", J=0.0072, K_p=400.0, g_d=np.array([300.0, 100.0, 300.0]), g_r=np.array([300.0, 300.0, 1000.0])
    )
    assert not bool(r.analyze(base)["stable"])
    m = _check(ps)
    assert list(m["diverged"]) == [True, False, False]


@pytest.mark.slow  # ~20 s
def test_diverged_matches_pole_analysis_random():
    rng = np.random.default_rng(7)
    n = 30000
    p = r.Params(
        J=log_uniform(rng, 3e-4, 2e-2, n),
        B=log_uniform(rng, 1e-3, 0.3, n),
        K_env=log_uniform(rng, 1.0, 3000.0, n),
        g_d=log_uniform(rng, 10.0, 3000.0, n),
        g_r=log_uniform(rng, 10.0, 3000.0, n),
        K_p=log_uniform(rng, 0.1, 3000.0, n),
    )
    t_end = 4.0
    sa = np.asarray(r.analyze(p)["spectral_abscissa"])
    keep = (sa < -5.0 / t_end) | (sa > 20.0 / t_end)
    q = r.Params(*(np.broadcast_to(np.asarray(v, float), (n,))[keep] for v in p))
    assert keep.sum() >= 10000
    m = time_metrics(q, t_end=t_end, n_steps=2000)
    stable = np.asarray(r.analyze(q)["stable"])
    assert stable.sum() > 1000 and (~stable).sum() > 1000
    np.testing.assert_array_equal(m["diverged"], ~stable)
    # diverged points are NaN, the others finite: no poisoning
    assert np.all(np.isnan(m["iae"][~stable])) and np.all(np.isfinite(m["iae"][stable]))


def test_bad_input():
    with pytest.raises(InputError, match="shape"):
        Command("square")
    with pytest.raises(InputError, match="duration"):
        Command("ramp", duration=0.0)
    with pytest.raises(InputError, match="t_end"):
        simulate(r.Params(), t_end=-1.0)
    with pytest.raises(InputError, match="n_steps"):
        simulate(r.Params(), n_steps=3)
    with pytest.raises(InputError, match="decimate"):
        simulate(r.Params(), n_steps=100, decimate=0)


@pytest.mark.heavy
@pytest.mark.parametrize("kw", [{}, {"T_s": 1e-3}])
def test_worker_threads_do_not_change_results(kw):
    # blocks run on one thread per core; results must not depend on it, nor on
    # the block size (the kernels are elementwise over points)
    rng = np.random.default_rng(4)
    p = r.Params.preset("medium", K_p=rng.uniform(50.0, 1000.0, 300), g_d=rng.uniform(100.0, 1000.0, 300))
    one = time_metrics(p, t_end=0.2, n_steps=200, workers=1, block=64, **kw)
    two = time_metrics(p, t_end=0.2, n_steps=200, workers=2, block=64, **kw)
    big = time_metrics(p, t_end=0.2, n_steps=200, workers=2, **kw)
    for k in one:
        np.testing.assert_array_equal(one[k], two[k], err_msg=k)
        np.testing.assert_array_equal(one[k], big[k], err_msg=k)
    with pytest.raises(InputError, match="workers"):
        time_metrics(p, t_end=0.2, n_steps=200, workers=0)


def test_no_points_gives_empty_metrics():
    m = time_metrics(r.Params(g_d=np.zeros(0) + 300.0), t_end=0.05, n_steps=50)
    assert m["diverged"].shape == (0,) and m["diverged"].dtype == bool
    assert m["overshoot"].shape == (0,) and "settling_time" in m
