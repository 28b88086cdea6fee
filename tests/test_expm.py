"""The hold-discretisation exponential against scipy.linalg.expm and mpmath.

Error measure of the stiff cases: ``F h = D B D^-1`` with ``D = diag(2^k)``
known by construction (states in units decades apart), so the reference is
the exponential of the well-scaled ``D^-1 M D`` (the same numbers, scaled
exactly), and the errors are taken in those coordinates, block by block:
``max|D^-1 (E - E_ref) D| / max|D^-1 E_ref D|`` and ``max|D^-1 (W - W_ref)| /
max|D^-1 W_ref|``. In the raw coordinates a max-entry error would only see
the largest entries."""

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
import scipy.linalg as sl
import scipy.signal as ss
import scipy.stats as st
from helpers import RTOL_TRAJ

import rtobjax as r
from rtobjax.numerics.expm import MAX_SQUARINGS, expm_hold
from rtobjax.simulation.simulate import discretize_foh, simulate, time_metrics

#: unit roundoff of float64
U = np.finfo(float).eps / 2

_expm_hold = jax.jit(expm_hold, static_argnums=3)


def _augmented(F, g, h, q):
    n = F.shape[0]
    M = np.zeros((n + q, n + q))
    M[:n, :n] = F * h
    M[:n, n] = g * h
    if q == 2:
        M[n, n + 1] = 1.0
    return M


@pytest.mark.parametrize("q", [1, 2])
def test_matches_scipy_on_random_stiff_matrices(q):
    rng = np.random.default_rng(3)
    worst = 0.0
    for trial in range(200):
        # entries spanning decades; half of them shifted to be stable (the
        # discretisations' use), half left with growing modes
        F = rng.standard_normal((4, 4)) * 10.0 ** rng.uniform(-2, 6) * 10.0 ** rng.uniform(-3, 0, (4, 4))
        if trial % 2:
            F = F - 1.1 * np.max(np.abs(np.linalg.eigvals(F))) * np.eye(4)
        g = rng.standard_normal(4) * 10.0 ** rng.uniform(-2, 3)
        h = 10.0 ** rng.uniform(-5, -2)
        ref = sl.expm(_augmented(F, g, h, q))
        if not np.all(np.isfinite(ref)):
            continue
        E, W = _expm_hold(jnp.asarray(F), jnp.asarray(g), h, q)
        got = np.concatenate([np.asarray(E), np.asarray(W)], axis=1)
        want = ref[:4, :]
        # norm-wise: scaling and squaring is backward stable in that sense
        worst = max(worst, np.max(np.abs(got - want)) / np.max(np.abs(want)))
    assert worst < 1e-10


def test_foh_of_the_loop_matches_scipy_under_vmap():
    # the loop's own matrices over the paper's environments, batched
    pts = [
        r.Params.preset("hardest", K_p=kp, g_d=gd)
        for kp, gd in zip(np.geomspace(1.0, 1e3, 7), np.geomspace(30.0, 3e3, 7))
    ]
    A = np.stack([np.asarray(r.state_space(q)[0]) for q in pts])
    b = np.stack([np.asarray(r.state_space(q)[1]) for q in pts])
    dt = 5e-4
    Ad, g0, g1 = jax.jit(jax.vmap(lambda a, bb: discretize_foh(a, bb, dt)))(jnp.asarray(A), jnp.asarray(b))
    for k in range(A.shape[0]):
        E = sl.expm(_augmented(A[k], b[k], dt, 2))
        np.testing.assert_allclose(np.asarray(Ad[k]), E[:4, :4], rtol=1e-12, atol=1e-14 * np.max(np.abs(E[:4, :4])))
        np.testing.assert_allclose(np.asarray(g1[k]), E[:4, 5], rtol=1e-10, atol=1e-14 * np.max(np.abs(E[:4, 5])))
        np.testing.assert_allclose(
            np.asarray(g0[k]), E[:4, 4] - E[:4, 5], rtol=1e-10, atol=1e-14 * np.max(np.abs(E[:4, 4]))
        )


def test_non_finite_input_gives_nan_not_a_hang():
    F = jnp.array([[jnp.nan, 1.0], [0.0, -1.0]])
    E, W = _expm_hold(F, jnp.array([0.0, 1.0]), 1e-3, 1)
    assert np.all(np.isnan(np.asarray(E))) and np.all(np.isnan(np.asarray(W)))


def test_float32_input_stays_float32():
    q = r.Params.preset("hard", K_p=400.0)
    A, b = (np.asarray(v) for v in r.state_space(q)[:2])
    Ad64, g064, g164 = discretize_foh(jnp.asarray(A), jnp.asarray(b), 5e-4)
    out32 = jax.jit(lambda a, bb: discretize_foh(a, bb, 5e-4))(jnp.asarray(A, jnp.float32), jnp.asarray(b, jnp.float32))
    for got, want in zip(out32, (Ad64, g064, g164), strict=True):
        assert got.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-4, atol=1e-5 * np.max(np.abs(want)))


def _mp_expm(M, dps=40):
    # 40 digits: the balanced matrices below have condition numbers <= ~1e12
    with mpmath.workdps(dps):
        return np.array(mpmath.expm(mpmath.matrix(M.tolist())).tolist(), dtype=float)


def _stiff_case(rng, lo, top, spread):
    """``(F, g, h, d)``: ``F = D B D^-1 / h`` with ``D = diag(d)``, ``d =
    2^k``, ``k`` a permutation of ``spread * (-1, -1/3, 1/3, 1)`` (rounded),
    so units up to ``2^(2 spread)`` apart (the references take ``F * h`` as
    expm_hold forms it and rescale it exactly); ``B = Q L Q^T`` (``Q``
    random orthogonal) has eigenvalues ``-|lam| (0.05..1)``, ``|lam h|`` log-uniform on
    ``10^lo..10^top`` and the largest ``10^top``; half the cases have a
    complex pair (damping ratio >= ~0.02)."""
    n = 4
    mag = 10.0 ** np.concatenate([[top], rng.uniform(lo, top, n - 1)])
    L = np.diag(-mag * rng.uniform(0.05, 1.0, n))
    if rng.random() < 0.5:
        w = mag[0] * rng.uniform(0.1, 3.0)
        L[0, 1], L[1, 0] = w, -w
    Q = st.ortho_group.rvs(n, random_state=rng)
    d = 2.0 ** rng.permutation(np.round(spread * np.linspace(-1.0, 1.0, n)))
    h = 10.0 ** rng.uniform(-5, -2)
    F = (d[:, None] * (Q @ L @ Q.T)) / d[None, :] / h
    g = d * rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 3) / h
    return F, g, h, d


def _scaled(F, g, h, q, d):
    """The augmented matrix of ``(F h, g h)`` exactly as expm_hold forms it
    (``F * h`` in float64) and its exact rescaling ``T^-1 M T``, ``T =
    diag(d, 1)``."""
    M = _augmented(F, g, h, q)
    t = np.concatenate([d, np.ones(q)])
    return M, (M / t[:, None]) * t[None, :]


def _errors(E, W, ref_b, d):
    """Block errors in the scaled coordinates (module docstring)."""
    n = len(d)
    Eb = (np.asarray(E) / d[:, None]) * d[None, :]
    Wb = np.asarray(W) / d[:, None]
    eE = np.max(np.abs(Eb - ref_b[:n, :n])) / max(np.max(np.abs(ref_b[:n, :n])), 1e-300)
    eW = np.max(np.abs(Wb - ref_b[:n, n:])) / max(np.max(np.abs(ref_b[:n, n:])), 1e-300)
    return max(eE, eW)


@pytest.mark.parametrize("q", [1, 2])
def test_badly_scaled_cases_match_scipy_from_1e_minus3_to_1e11(q):
    # well-conditioned dynamics (|lam h| <= 1e2) in states whose units are up to
    # 2^40 apart: ||F h||_1 from ~1e-3 to beyond 1e11, as large observer
    # cut-offs make it in the loops. The reference is scipy.linalg.expm of the
    # exactly rescaled matrix, itself checked against mpmath.
    rng = np.random.default_rng(11 + q)
    worst, worst_ref, norms = 0.0, 0.0, []
    for trial in range(80):
        # the largest |lam h| from 1e-4 to 1e2, units up to 2^0 .. 2^40 apart
        F, g, h, d = _stiff_case(rng, -6.0, -4.0 + 6.0 * trial / 79, (8 * trial) % 21)
        M, Mb = _scaled(F, g, h, q, d)
        norms.append(np.max(np.sum(np.abs(M[:4, :4]), axis=0)))
        ref_b = sl.expm(Mb)
        E, W = _expm_hold(jnp.asarray(F), jnp.asarray(g), h, q)
        worst = max(worst, _errors(E, W, ref_b, d))
        if trial % 8 == 0:
            worst_ref = max(worst_ref, _errors(ref_b[:4, :4], ref_b[:4, 4:], _mp_expm(Mb), np.ones(4)))
    assert min(norms) < 1e-3 and max(norms) > 1e11  # the range the test is about
    assert worst_ref < 1e-13  # the reference: scipy on a well-scaled matrix, kappa u ~ 1e-14
    # the condition numbers of these cases are <= ~1e2, so 1e-12 leaves ~100x
    # room over the ~1e-14 measured; 29a624d (no balancing): 1e-6 .. 1e15
    assert worst <= 1e-12


def test_stiff_eigenvalues_up_to_1e11_within_their_conditioning():
    # eigenvalues spread over up to 14 decades (|lam h| 1e-3 .. 1e11) and badly
    # scaled states. The normwise relative condition number kappa of expm
    # (scipy.linalg.expm_cond, Frobenius norm) of such a matrix grows like
    # ||B h||: no float64 method gets closer than ~kappa u to the exact
    # exponential of the rounded data (Higham, Functions of Matrices, 10.1),
    # so that is the bound: 20 kappa u (the norms differ by <= sqrt(24)), plus
    # 1e-14 for kappa ~ 1; the errors measured stay below 0.1 of it.
    # Reference: mpmath, 40 digits.
    rng = np.random.default_rng(7)
    ratio, norms = [], []
    for trial in range(60):
        q = 1 + trial % 2
        # the largest |lam h| from 1e-1 to 1e11, the smallest down to 1e-3
        F, g, h, d = _stiff_case(rng, -3.0, -1.0 + 12.0 * trial / 59, int(rng.integers(0, 21)))
        M, Mb = _scaled(F, g, h, q, d)
        norms.append(np.max(np.sum(np.abs(Mb[:4, :4]), axis=0)))
        E, W = _expm_hold(jnp.asarray(F), jnp.asarray(g), h, q)
        err = _errors(E, W, _mp_expm(Mb), d)
        ratio.append(err / (1e-14 + 20 * sl.expm_cond(Mb) * U))
    assert max(norms) > 1e10  # genuinely stiff, not only badly scaled
    # 29a624d: ratios up to ~1e21
    assert max(ratio) <= 1.0


@pytest.mark.slow  # 80 s of compiles; the default suite differentiates expm_hold in tests/test_grad_time.py
def test_grad_and_jacfwd_match_central_differences():
    # a stiff, badly scaled FOH case (~30 squarings) and a mild one under one
    # vmap, so the two points take different numbers of squarings
    rng = np.random.default_rng(5)
    cases = [_stiff_case(rng, -1.0, 7.0, 12), _stiff_case(rng, -2.0, 0.0, 0)]
    Fs, gs, hs, ds = (np.stack([c[k] for c in cases]) for k in range(4))
    refs = [sl.expm(_scaled(Fs[k], gs[k], hs[k], 2, ds[k])[1])[:4] for k in range(2)]
    wn = np.array([1.0 / np.max(np.abs(ref[:, 4:])) for ref in refs])
    hold = jax.vmap(lambda a, b, c: expm_hold(a, b, c, 2))

    def total(F, g, h, w):
        # a smooth scalar of both blocks in the scaled coordinates (entries O(1))
        E, W = hold(F, g, h)
        Eb = E / ds[:, :, None] * ds[:, None, :]
        Wb = W / ds[:, :, None] * wn[:, None, None]
        return jnp.sum(w * jnp.tanh(jnp.concatenate([Eb, Wb], axis=2)))

    w = rng.standard_normal((2, 4, 6))
    grad_fn = jax.jit(jax.grad(total, argnums=(0, 1, 2)))
    grad = grad_fn(Fs, gs, hs, w)
    jac = jax.jit(jax.jacfwd(total, argnums=(0, 1, 2)))(Fs, gs, hs, w)
    # the two modes round differently (the h derivative of the stiff point
    # cancels most): agreement to 1e-8; the checks below are the independent ones
    for a, b in zip(grad, jac, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-8, atol=0)
    # F: central differences with steps 1e-6 relative; truncation and rounding
    # are ~1e-9 of the scalar's scale, so 1e-6 of the derivative's own scale
    # (|df / dlog F_ij|, largest over the entries)
    f64 = jax.jit(total)
    for k in range(2):
        scale = np.max(np.abs(np.asarray(grad[0][k]) * Fs[k]))
        for i, j in ((0, 1), (1, 3), (2, 2), (3, 0)):
            step = 1e-6 * abs(Fs[k, i, j])
            Fp, Fm = Fs.copy(), Fs.copy()
            Fp[k, i, j] += step
            Fm[k, i, j] -= step
            fd = float(f64(Fp, gs, hs, w) - f64(Fm, gs, hs, w)) / (2 * step)
            assert abs(float(grad[0][k, i, j]) - fd) * abs(Fs[k, i, j]) <= 1e-6 * scale, (k, i, j)
    # h: d/dh expm(F h) = F expm(F h) (the stiff point's differences in h are
    # too curved for a plain central difference), with expm from scipy on the
    # scaled matrix and weights on the E block only
    wE = w.copy()
    wE[:, :, 4:] = 0.0
    dh = np.asarray(grad_fn(Fs, gs, hs, wE)[2])
    for k in range(2):
        Fb, Eb = _scaled(Fs[k], gs[k], hs[k], 2, ds[k])[1][:4, :4] / hs[k], refs[k][:, :4]
        sech2 = 1.0 / np.cosh(Eb) ** 2
        want = np.sum(wE[k, :, :4] * sech2 * (Fb @ Eb))
        # errors ~1e-14 |F| |E| (a backward-stable expm, times F)
        bound = 1e-10 * np.sum(np.abs(wE[k, :, :4]) * (np.abs(Fb) @ np.abs(Eb)))
        assert abs(dh[k] - want) <= bound, k
    # reverse mode needs no while loop: the differentiated path is the fixed-length scan
    assert "while[" not in str(jax.make_jaxpr(jax.grad(total))(Fs, gs, hs, w))


def test_runs_on_a_gpu_as_is():
    # no LAPACK custom call and no host callback, values and gradients
    F = jnp.ones((8, 4, 4))
    g = jnp.ones((8, 4))
    f = jax.vmap(lambda a, b: expm_hold(a, b, 1e-3, 2))
    texts = [
        jax.jit(f).lower(F, g).as_text(),
        jax.jit(jax.grad(lambda a, b: jnp.sum(f(a, b)[0]))).lower(F, g).as_text(),
    ]
    for text in texts:
        assert "custom_call" not in text and "callback" not in text


def test_float32_stiff_case_stays_finite_and_accurate():
    # float32 input over the same badly scaled, stiff range: no overflow in the
    # scalings (they stay within 2^+-60), and float32 accuracy in the scaled
    # coordinates (kappa <= ~1e3 here and float32's u = 6e-8: ~1e-4 expected)
    rng = np.random.default_rng(3)
    worst = 0.0
    for trial in range(20):
        q = 1 + trial % 2
        F, g, h, d = _stiff_case(rng, -3.0, 3.0, 18)
        F32, g32 = F.astype(np.float32), g.astype(np.float32)
        E, W = jax.jit(expm_hold, static_argnums=3)(jnp.asarray(F32), jnp.asarray(g32), np.float32(h), q)
        assert E.dtype == jnp.float32 and W.dtype == jnp.float32
        # reference: the float32 data, exactly, in float64
        _, Mb = _scaled(F32.astype(float), g32.astype(float), float(np.float32(h)), q, d)
        worst = max(worst, _errors(E, W, sl.expm(Mb), d))
    assert worst < 1e-3


def test_beyond_the_squaring_range_gives_nan():
    # a balanced ||M||_1 >= 2^MAX_SQUARINGS is refused, not silently wrong
    F = jnp.array([[-(2.0 ** (MAX_SQUARINGS + 1)), 0.0], [0.0, -1.0]])
    E, W = _expm_hold(F, jnp.array([1.0, 1.0]), 1.0, 1)
    assert np.all(np.isnan(np.asarray(E))) and np.all(np.isnan(np.asarray(W)))
    E, W = _expm_hold(F / 4.0, jnp.array([1.0, 1.0]), 1.0, 1)
    assert np.all(np.isfinite(np.asarray(E)))


#: the stiff rigid-loop point of issue 15 (large RTOB cut-off): stable
STIFF_POINT = {"J": 0.227, "g_r": 2.18e5, "K_p": 2.8e4}


def _filter_realisation(p):
    """The loop in the paper's filter states ``(theta, omega, x_d, x_r)``, from
    the float64 estimates' realisation by the exact inverse similarity
    (mpmath, 50 digits, then rounded): the ill-conditioned form
    ``state_space`` returned before issue 15 (entries ~1e13 at the stiff
    point that cancel to eigenvalues ~1e5)."""
    A, b, c, _ = (np.asarray(v) for v in r.state_space(p))
    with mpmath.workdps(50):
        Ti = mpmath.eye(4)  # x = Ti z
        Ti[2, 1] = mpmath.mpf(float(p.J_n)) * mpmath.mpf(float(p.g_d))
        Ti[3, 1] = mpmath.mpf(float(p.J_n)) * mpmath.mpf(float(p.g_r))
        T = Ti**-1
        rnd = lambda X: np.array(X.tolist(), dtype=float)  # noqa: E731
        A2 = rnd(Ti * mpmath.matrix(A.tolist()) * T)
    return A2


def test_estimate_realisation_is_well_conditioned_at_the_stiff_point():
    # the reason for the estimates' states: the same loop in the filter
    # states has an exponential ~1e12 times worse conditioned there (measured
    # 2.6e4 against 5.1e16)
    # (scipy's expm_cond: the relative Frobenius-norm condition number, from
    # the Kronecker form of the Frechet derivative; Higham 2008, eq. 3.17)
    p = r.RIGID.params(**STIFF_POINT)
    h = 1.0 / 2000  # the default grid
    assert sl.expm_cond(np.asarray(r.state_space(p)[0]) * h) < 1e5
    assert sl.expm_cond(_filter_realisation(p) * h) > 1e12


@pytest.mark.slow  # ~17 s
def test_stiff_loop_point_is_stable_in_the_simulation():
    p = r.RIGID.params(**STIFF_POINT)
    assert bool(r.analyze(p)["stable"])
    m = time_metrics(p)
    assert not bool(m["diverged"])
    tr = simulate(p)
    assert np.all(np.isfinite(np.asarray(tr.tau_ext_hat)))


def test_stiff_loop_point_matches_lsim_to_rtol_traj():
    # README: "matches scipy.signal.lsim to 1e-8", at the stiff point (it
    # failed on 2a3d475's filter-state realisation, by ~1e-3)
    p = r.RIGID.params(**STIFF_POINT)
    tr = simulate(p)
    A, b, c, _ = (np.asarray(v) for v in r.state_space(p))
    t, u = np.asarray(tr.t), np.asarray(tr.tau_cmd)
    _, y, _ = ss.lsim(ss.StateSpace(A, b[:, None], c[None, :], np.zeros((1, 1))), u, t)
    assert np.max(np.abs(np.asarray(tr.tau_ext_hat) - y)) <= RTOL_TRAJ * np.max(np.abs(y))
