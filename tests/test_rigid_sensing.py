"""``rigid_sensing`` (pseudo-differentiated velocity, first-order current loop,
Pade input delay) against references built here, not from rtobjax:

- ``_sym_pade``: the ``[N/N]`` Pade approximant of ``e^{-x}`` solved from its
  defining series condition ``e^{-x} Q(x) - P(x) = O(x^{2N+1})`` (sympy,
  exact rationals), and its error constant ``(N!)^2 / ((2N)! (2N+1)!)``;
- ``_sym_ode``: the loop's ODEs (orders 0 and 1, the order-1 delay in the
  textbook form ``y' = (2/T)(i_ref - y)``, ``i_d = 2 y - i_ref``) and their
  Jacobian, entry by entry against :func:`closed_loop`;
- ``_sym_laplace``: the loop as a polynomial-matrix system ``M(s) u = r
  tau_cmd`` in the Laplace domain, the delay ``Nd/Qd`` left as two free
  values: solved (numpy) for every signal's transfer from ``tau_cmd`` with the
  Pade formula or the exact ``e^{-s T_d}``, and ``det M(s)`` for the
  characteristic polynomial;
- numpy eigenvalues of the interconnected state matrix (``analyze``) and the
  ``rigid`` loop's own poles (the limits).
"""

import functools
import math

import jax
import numpy as np
import pytest
import sympy as sp
from helpers import log_uniform

import rtobjax as r
from rtobjax.analysis import generic
from rtobjax.errors import InputError
from rtobjax.loops import RIGID, check_shapes, closed_loop
from rtobjax.loops.rigid_sensing import RIGID_SENSING, pade_coefficients, pade_realisation, rigid_sensing

S, X = sp.symbols("s x")
NAMES = "J J_n K_t K_tn B B_n K_env g_d g_r K_p g_v g_i T_d"
SYM = sp.symbols(NAMES, positive=True)
J, J_n, K_t, K_tn, B, B_n, K_env, g_d, g_r, K_p, g_v, g_i, T_d = SYM
#: closed_loop's signals in order (plant outputs, then controller outputs)
SIGNALS = ("theta", "omega", "i", "tau_env", "i_ref", "tau_ext_hat", "tau_dis_hat", "omega_hat")


# ---- references ------------------------------------------------------------------


@functools.cache
def _sym_pade(n):
    """(P, Q) ascending rational coefficients of the [n/n] Pade of e^{-x}, Q(0) = 1."""
    q = [sp.Integer(1)] + list(sp.symbols(f"q1:{n + 1}"))
    p = list(sp.symbols(f"p0:{n + 1}"))
    ser = sp.series(sp.exp(-X), X, 0, 2 * n + 1).removeO()
    err = sp.expand(ser * sum(c * X**k for k, c in enumerate(q)) - sum(c * X**k for k, c in enumerate(p)))
    eqs = [err.coeff(X, k) for k in range(2 * n + 1)]
    sol = sp.solve(eqs, q[1:] + p, dict=True)[0]
    return [sp.nsimplify(c.subs(sol)) for c in p], [sp.nsimplify(c.subs(sol)) for c in q]


def _pade_value(n, x):
    """[n/n] Pade of e^{-x} at (complex, array) x, from _sym_pade."""
    P, Q = _sym_pade(n)
    num = sum(float(c) * x**k for k, c in enumerate(P))
    den = sum(float(c) * x**k for k, c in enumerate(Q))
    return num / den


def _ode(order):
    """State equations f, states x, input tau_cmd and the signal expressions."""
    th, w, i, xv, xd, xr, y, tc = sp.symbols("theta omega i x_v x_d x_r y tau_cmd")
    w_hat = g_v * (th - xv)  # state of g_v/(s + g_v) theta is x_v
    tdis = xd - J_n * g_d * w_hat
    text = xr - J_n * g_r * w_hat
    i_ref = (J_n / K_tn) * K_p * (tc - text) + tdis / K_tn
    if order == 0:
        i_d, delay_eq, delay_x = i_ref, [], []
    else:  # order 1, textbook form of (1 - sT/2)/(1 + sT/2)
        i_d, delay_eq, delay_x = 2 * y - i_ref, [(2 / T_d) * (i_ref - y)], [y]
    f = [
        w,
        (K_t * i - B * w - K_env * th) / J,
        g_i * (i_d - i),
        *delay_eq,
        g_v * (th - xv),
        -g_d * xd + g_d * (K_tn * i_ref + J_n * g_d * w_hat),
        -g_r * xr + g_r * (K_tn * i_ref + J_n * g_r * w_hat - B_n * w_hat),
    ]
    x = [th, w, i, *delay_x, xv, xd, xr]
    sig = [th, w, i, K_env * th + B * w, i_ref, text, tdis, w_hat]
    return sp.Matrix(f), sp.Matrix(x), tc, sp.Matrix(sig)


@functools.cache
def _sym_ode(order):
    f, x, tc, sig = _ode(order)
    # expanded: terms that cancel symbolically are not left to rounding
    mats = [m.applyfunc(sp.expand) for m in (f.jacobian(x), f.diff(tc), sig.jacobian(x), sig.diff(tc))]
    return tuple(sp.lambdify(SYM, m, modules="numpy") for m in mats)


@functools.cache
def _sym_laplace():
    """The loop as a polynomial-matrix system ``M(s) u = r tau_cmd`` in the
    unknowns ``u = (Theta, I, Omega_hat, I_ref, Tau_dis_hat, Tau_ext_hat)``,
    the delay ``Nd/Qd`` (values, not polynomials): ``(M, r)`` lambdified in
    ``(SYM, s, Nd, Qd)`` and ``(SYM, s)``."""
    Th, Cur, Wh, Ir, Tdis, Te, Tc, Nd, Qd = sp.symbols("Th I Wh Ir Tdis Te Tc Nd Qd")
    unk = [Th, Cur, Wh, Ir, Tdis, Te]
    # motor, current loop after the delay Nd/Qd, pseudo-differentiation, control
    # law, DOB and RTOB (multiplied out by their denominators)
    eqs = [
        (J * S**2 + B * S + K_env) * Th - K_t * Cur,
        (S + g_i) * Qd * Cur - g_i * Nd * Ir,
        (S + g_v) * Wh - g_v * S * Th,
        K_tn * Ir - J_n * K_p * (Tc - Te) - Tdis,
        (S + g_d) * (Tdis + J_n * g_d * Wh) - g_d * (K_tn * Ir + J_n * g_d * Wh),
        (S + g_r) * (Te + J_n * g_r * Wh) - g_r * (K_tn * Ir + J_n * g_r * Wh - B_n * Wh),
    ]
    M = sp.Matrix([[sp.expand(e).coeff(u) for u in unk] for e in eqs])
    rhs = sp.Matrix([-sp.expand(e).subs({u: 0 for u in unk}).coeff(Tc) for e in eqs])
    return (
        sp.lambdify((*SYM, S, Nd, Qd), M.tolist(), modules="numpy"),
        sp.lambdify((*SYM, S), rhs.tolist(), modules="numpy"),
    )


def _laplace_matrix(args, s, Nd, Qd):
    """M(s) (..., 6, 6) and r (..., 6) at the points ``args`` (each broadcast with ``s``)."""
    fM, fr = _sym_laplace()
    shape = np.broadcast_shapes(s.shape, *(np.shape(a) for a in args))
    Mm = np.empty(shape + (6, 6), complex)
    rr = np.empty(shape + (6,), complex)
    for i, row in enumerate(fM(*args, s, Nd, Qd)):
        for j, e in enumerate(row):
            Mm[..., i, j] = e
    for i, (e,) in enumerate(fr(*args, s)):
        rr[..., i] = e
    return Mm, rr


def _laplace_signals(args, s, delay):
    """Every signal of SIGNALS over tau_cmd, (..., 8), with the delay's value ``delay``."""
    Mm, rr = _laplace_matrix(args, s, delay, np.ones_like(delay))
    th, i, wh, ir, tdis, te = np.moveaxis(np.linalg.solve(Mm, rr[..., None])[..., 0], -1, 0)
    K_env_, B_ = args[6], args[4]
    return np.stack([th, s * th, i, (K_env_ + B_ * s) * th, ir, te, tdis, wh], axis=-1)


def _args(q):
    """The 13 field values of a rigid_sensing point (T_d = 0 stands for 'none')."""
    return [np.asarray(getattr(q, n, 0.0 * np.asarray(q.J))) for n in NAMES.split()]


# ---- points ----------------------------------------------------------------------


def _flat(p, n):
    return type(p)(*(np.broadcast_to(np.asarray(v, float), (n,)) for v in p))


def _points(n, seed=0, loop=RIGID_SENSING, mismatch=True):
    rng = np.random.default_rng(seed)
    J_ = log_uniform(rng, 1e-4, 1e-2, n)
    kw = dict(
        J=J_,
        B=log_uniform(rng, 1e-3, 1e-1, n),
        K_env=log_uniform(rng, 1.0, 1e4, n),
        g_d=log_uniform(rng, 10, 3000, n),
        g_r=log_uniform(rng, 10, 3000, n),
        K_p=log_uniform(rng, 1, 1e4, n),
        g_v=log_uniform(rng, 300, 3e4, n),
        g_i=log_uniform(rng, 1e3, 5e4, n),
    )
    if "T_d" in loop.field_names:
        kw["T_d"] = log_uniform(rng, 1e-5, 1e-3, n)
    if mismatch:
        kw.update(
            J_n=J_ * log_uniform(rng, 0.5, 2.0, n),
            K_tn=0.135 * log_uniform(rng, 0.8, 1.25, n),
            B_n=rng.uniform(0, 0.01, n),
        )
    return _flat(loop.params(**kw), n)


def _at(p, k):
    return type(p)(*(float(v[k]) for v in p))


@functools.cache
def _cl_fn(loop):
    return jax.jit(jax.vmap(lambda q: closed_loop(loop, q)))


def _cl(loop, p):
    """closed_loop's (A, b, C, d) at every point of flat ``p``, as numpy."""
    return tuple(np.asarray(x) for x in _cl_fn(loop)(p))


def _freq_response(A, b, C, d, s):
    """C (sI - A)^-1 b + d for each point (leading axis) and each s (last axis)."""
    n = A.shape[-1]
    eye = np.eye(n)
    M = s[:, :, None, None] * eye - A[:, None]
    x = np.linalg.solve(M, np.broadcast_to(b[:, None, :, None], M.shape[:-1] + (1,)))[..., 0]
    return np.einsum("pkn,pwn->pkw", C, x) + d[:, :, None]


# ---- the loop's description -------------------------------------------------------


def test_fields_names_presets_and_shapes():
    L = RIGID_SENSING
    assert L.name == "rigid_sensing" and rigid_sensing() is L and rigid_sensing(2) is L
    assert [rigid_sensing(k).name for k in (0, 1, 3)] == [f"rigid_sensing_pade{k}" for k in (0, 1, 3)]
    assert L.field_names == RIGID.field_names + ("g_v", "g_i", "T_d")
    assert rigid_sensing(0).field_names == RIGID.field_names + ("g_v", "g_i")
    for f in RIGID.fields:
        assert L.field(f.name) == f
    assert L.units["g_v"] == L.units["g_i"] == "rad s-1" and L.units["T_d"] == "s"
    assert L.defaults()["g_v"] == 2000.0 and L.defaults()["g_i"] == 6000.0 and L.defaults()["T_d"] == 2e-4
    assert L.preset_table == RIGID.preset_table and set(L.preset_table) == {"soft", "medium", "hard", "hardest"}
    assert L.states == ("theta", "omega", "i", "z_1", "z_2", "x_v", "x_d", "x_r")
    assert L.measurements == ("theta",) and L.outputs == ("tau_ext_hat", "tau_env")
    assert L.signals == SIGNALS
    for k in range(6):
        check_shapes(rigid_sensing(k))
        assert rigid_sensing(k).n_states == 6 + k
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="pade_order"):
            rigid_sensing(bad)
    # T_d = 0 is outside the bound (no finite realisation); order 0 is the undelayed loop
    with pytest.raises(InputError, match="T_d"):
        L.validate(L.params(T_d=0.0))
    assert not bool(L.valid(L.params(T_d=0.0)))
    assert "equations:" in L.describe() and "Pade" in L.describe()


def test_char_poly_is_affine_in_the_gain():
    generic.check_affine(RIGID_SENSING)
    # every order: dA/dK_p has rank one (a gain on one scalar error), so
    # det(sI - A) is affine in K_p; checked at random points
    for order in range(6):
        loop = rigid_sensing(order)
        p = _points(50, seed=40 + order, loop=loop)
        A0 = _cl(loop, p._replace(K_p=0.0 * p.K_p))[0]
        A1 = _cl(loop, p)[0]
        A2 = _cl(loop, p._replace(K_p=2.0 * p.K_p))[0]
        np.testing.assert_allclose(A2 - A1, A1 - A0, rtol=1e-12, atol=1e-12 * np.max(np.abs(A1)))
        sv = np.linalg.svd(A1 - A0, compute_uv=False)
        assert np.all(sv[:, 1] < 1e-12 * sv[:, 0]) and np.all(sv[:, 0] > 0)


# ---- the Pade approximant ---------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
def test_pade_coefficients_and_realisation_against_the_series_condition(n):
    P, Q = _sym_pade(n)
    # the closed form c_k against the series solution (exact rationals, to rounding)
    np.testing.assert_allclose(pade_coefficients(n), [float(c) for c in Q], rtol=1e-15)
    assert all(sp.simplify(P[k] - (-1) ** k * Q[k]) == 0 for k in range(n + 1))  # P(x) = Q(-x)
    # the realisation's transfer at many complex x, against P/Q
    A0, B0, C0, D0 = pade_realisation(n)
    assert A0.shape == (n, n) and np.max(np.abs(A0)) < 10.0 * n * n  # moderate entries (no (2N)!/N!)
    x = np.concatenate([1j * np.geomspace(1e-3, 1e3, 200), np.geomspace(1e-3, 1e3, 50) * np.exp(0.7j)])
    got = np.array([C0 @ np.linalg.solve(xi * np.eye(n) - A0, B0) + D0 for xi in x])
    # atol: C (xI - A)^-1 B + D sums terms of modulus ~1 (D = (-1)^n), whose
    # rounding is absolute; off the axis at |x| >~ 10 the transfer falls to
    # ~1e-3 and that rounding is above 1e-13 of it (1.2e-13 seen for n = 6
    # on an AMD EPYC with numpy 2.4's LAPACK)
    np.testing.assert_allclose(got, _pade_value(n, x), rtol=1e-13, atol=1e-15)
    # all-pass: unit gain on the imaginary axis; poles in the left half plane
    np.testing.assert_allclose(np.abs(got[:200]), 1.0, rtol=1e-14)
    assert np.max(np.linalg.eigvals(A0).real) < 0


@pytest.mark.parametrize("n", [1, 2])
def test_pade_realisation_symbolic(n):
    A0, B0, C0, D0 = pade_realisation(n)
    rho = sp.root(sp.factorial(2 * n) / sp.factorial(n), n)
    ex = lambda v: sp.nsimplify(v, [rho], tolerance=1e-12)  # noqa: E731
    A, b, c = sp.Matrix(A0.tolist()).applyfunc(ex), sp.Matrix(B0.tolist()).applyfunc(ex), sp.Matrix([C0.tolist()])
    c = c.applyfunc(ex)
    tf = (c * (X * sp.eye(n) - A).inv() * b)[0, 0] + int(D0)
    P, Q = _sym_pade(n)
    ref = sum(v * X**k for k, v in enumerate(P)) / sum(v * X**k for k, v in enumerate(Q))
    assert sp.simplify(tf - ref) == 0


def test_pade_phase_at_low_frequency():
    # the phase of the approximant against -w T: its error is
    # (N!)^2/((2N)!(2N+1)!) (wT)^(2N+1) (1 + O((wT)^2)) (the x^(2N+1) term of
    # e^{-x} - P(x) is imaginary at x = j w T, the x^(2N+2) term real);
    # frequencies where that error is 1e-11 .. 1e-8 (above rounding)
    T = 2e-4
    for n in range(1, 5):
        k = math.factorial(n) ** 2 / (math.factorial(2 * n) * math.factorial(2 * n + 1))
        wT = (1e-11 / k) ** (1 / (2 * n + 1)) * np.array([2.0, 1.4, 1.0])
        A0, B0, C0, D0 = pade_realisation(n)
        A, Bv = A0 / T, B0 / T  # the plant's scaling
        P = np.array([C0 @ np.linalg.solve(1j * (x / T) * np.eye(n) - A, Bv) + D0 for x in wT])
        err = np.abs(np.angle(P * np.exp(1j * wT)))
        ratio = err / (k * wT ** (2 * n + 1))
        assert np.all(np.abs(ratio - 1) < 0.2 * wT**2 + 1e-4), (n, ratio)


# ---- the state space against the ODEs and the Laplace-domain loop ------------------


@pytest.mark.parametrize("order", [0, 1])
def test_state_space_is_the_sympy_jacobian(order):
    loop = rigid_sensing(order)
    p = _points(100, seed=3 + order, loop=loop)
    A, b, C, d = _cl(loop, p)
    fA, fb, fC, fd = _sym_ode(order)
    for k in range(p.J.shape[0]):
        q = _at(p, k)
        args = [getattr(q, n, 1.0) for n in NAMES.split()]
        refs = [np.asarray(f(*args), float).reshape(x[k].shape) for f, x in zip((fA, fb, fC, fd), (A, b, C, d))]
        for got, ref in zip((A[k], b[k], C[k], d[k]), refs):
            scale = np.max(np.abs(ref), axis=-1, keepdims=True) if ref.ndim > 1 else np.max(np.abs(ref))
            bad = np.abs(got - ref) > 1e-13 * np.abs(ref) + 1e-14 * scale
            assert not bad.any(), (k, np.argwhere(bad), got[bad], ref[bad])


@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_transfer_functions_against_the_laplace_domain_loop(order):
    loop = rigid_sensing(order)
    p = _points(60, seed=10 + order, loop=loop)
    A, b, C, d = _cl(loop, p)
    scale = np.max(np.abs(np.linalg.eigvals(A)), axis=1)
    w = np.geomspace(1e-2, 1e1, 25)[None, :] * scale[:, None]
    s = 1j * w
    got = _freq_response(A, b, C, d, s)
    Td = p.T_d[:, None] if order else np.zeros_like(s.real)
    x = s * Td
    P = _pade_value(order, x) if order else np.ones_like(s)
    args = [np.asarray(v)[:, None] for v in _args(p)]
    ref = np.moveaxis(_laplace_signals(args, s, P), -1, 1)
    # relative to each signal's peak over the frequencies (a transfer can pass near 0)
    peak = np.max(np.abs(ref), axis=2, keepdims=True)
    err = np.abs(got - ref) / peak
    assert np.max(err) < 1e-9, np.max(err)


@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_char_poly_against_polynomial_matrix_determinant(order):
    # det(sI - A) / det M(s) is the same constant at 2n points: both are
    # polynomials of degree n in s, so they are proportional
    loop = rigid_sensing(order)
    p = _points(60, seed=20 + order, loop=loop)
    A, *_ = _cl(loop, p)
    n = A.shape[1]
    ev = np.linalg.eigvals(A)
    rng = np.random.default_rng(order)
    lo, hi = np.min(np.abs(ev), axis=1), np.max(np.abs(ev), axis=1)
    mag = np.exp(rng.uniform(np.log(lo / 3), np.log(hi * 3), (2 * n, lo.size))).T
    s = mag * np.exp(1j * rng.uniform(-1.2, 1.2, mag.shape))  # right half plane, off the real axis
    s = s + (np.max(ev.real, axis=1, keepdims=True).clip(0) * 1.5)  # right of every pole
    dA = np.linalg.det(s[:, :, None, None] * np.eye(n) - A[:, None])
    x = s * (p.T_d[:, None] if order else 0.0)
    c = pade_coefficients(order) if order else np.ones(1)
    Nd = sum(ck * (-x) ** k for k, ck in enumerate(c))
    Qd = sum(ck * x**k for k, ck in enumerate(c))
    args = [np.asarray(v)[:, None] for v in _args(p)]
    dM = np.linalg.det(_laplace_matrix(args, s, Nd, Qd)[0])
    ratio = dA / dM
    spread = np.abs(ratio / ratio[:, :1] - 1)
    assert np.max(spread) < 1e-10, np.max(spread)


# ---- analyze against numpy -------------------------------------------------------


@pytest.mark.heavy
def test_analyze_against_numpy_eigenvalues():
    p = _points(100_000, seed=1)
    out = r.analyze(p, RIGID_SENSING)
    ev = np.linalg.eigvals(_cl(RIGID_SENSING, p)[0])
    assert ev.shape[1] == 8
    absc = ev.real.max(axis=1)
    scale = np.abs(ev).max(axis=1)
    st = np.asarray(out["stable"])
    assert 0.05 < st.mean() < 0.95  # both verdicts occur
    clear = ~np.asarray(out["marginal"]) & (np.abs(absc) > 1e-9 * scale)
    assert clear.mean() > 0.99
    np.testing.assert_array_equal(st[clear], (absc < 0)[clear])
    assert np.max(np.abs(np.asarray(out["spectral_abscissa"]) - absc) / scale) < 1e-9


# ---- limits and the delay --------------------------------------------------------


@pytest.mark.parametrize("preset", ["soft", "medium", "hard", "hardest"])
def test_fast_sensing_tends_to_rigid(preset):
    # g_v, g_i -> inf and T_d -> 0: the four slow poles tend to rigid's, at first order
    kw = dict(K_p=400.0, J_n=0.0009)
    slow = np.sort_complex(np.asarray(r.poles(r.Params.preset(preset, **kw))))
    errs = []
    for lam in (1.0, 10.0, 100.0, 1000.0):
        q = RIGID_SENSING.params(preset=preset, g_v=2000.0 * lam, g_i=6000.0 * lam, T_d=2e-4 / lam, **kw)
        ev = np.linalg.eigvals(np.asarray(closed_loop(RIGID_SENSING, q).A))
        near = np.sort_complex(ev[np.argsort(np.abs(ev))[:4]])
        errs.append(np.max(np.abs(near - slow)) / np.max(np.abs(slow)))
        assert np.min(np.abs(ev[np.argsort(np.abs(ev))[4:]])) > 300.0 * lam  # the others are fast
    errs = np.array(errs)
    assert errs[-1] < 3e-4, errs
    rate = errs[1:] / errs[:-1]  # first order in 1/lam
    assert np.all(rate < 0.2), errs


@pytest.mark.parametrize("order", [1, 2, 3])
def test_loop_frequency_response_against_the_exact_delay(order):
    # tau_cmd -> (tau_ext_hat, tau_env) with the Pade delay against the same loop with e^{-s T_d}
    loop = rigid_sensing(order)
    q = loop.params(preset="medium", K_p=100.0)
    _flat1 = type(q)(*(np.array([v], float) for v in q))
    A, b, C, d = _cl(loop, _flat1)
    T = q.T_d
    wT = np.geomspace(1e-4, 0.3, 30)
    s = (1j * wT / T)[None, :]
    got = _freq_response(A, b, C, d, s)[0]
    args = [np.asarray(v) for v in _args(q)]
    exact = _laplace_signals(args, s[0], np.exp(-s[0] * T)).T
    rows = [SIGNALS.index(o) for o in ("tau_ext_hat", "tau_env")]
    rel = np.max(np.abs(got[rows] - exact[rows]) / np.abs(exact[rows]), axis=0)
    # the Pade error of the delay, (N!)^2/((2N)!(2N+1)!) (wT)^(2N+1), times the
    # loop's sensitivity to it (measured: 0.2 .. 2.3 here), above rounding
    k = math.factorial(order) ** 2 / (math.factorial(2 * order) * math.factorial(2 * order + 1))
    bound = 10.0 * k * wT ** (2 * order + 1) + 1e-13
    assert np.all(rel < bound), (rel / bound).max()
    assert np.max(rel[wT < 0.02]) < 1e-6
