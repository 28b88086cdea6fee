"""The ``two_inertia`` loop against independent references.

- its interconnected state matrix and closed-form characteristic polynomial
  against a sympy derivation from the loop equations, written out here (the
  Jacobian of the ODEs; ``K_tn J_m J_l det(sI - A)``), in 50-digit arithmetic;
- the generic report (Routh verdict, spectral abscissa) against numpy
  eigenvalues of the state matrix on 1e5 random points;
- the locked-joint limit against the ``rigid`` loop's closed-form poles;
- ``max_stable_K_p`` against a dense gain scan with numpy eigenvalues and
  bisection.
"""

import functools

import jax
import mpmath
import numpy as np
import pytest
import sympy as sp
from helpers import log_uniform, rel_root_error

import rtobjax as r
from rtobjax.analysis import generic
from rtobjax.loops.base import check_shapes, closed_loop, state_space
from rtobjax.loops.two_inertia import TWO_INERTIA, char_poly

S = sp.symbols("s")
NAMES = TWO_INERTIA.field_names
SYM = dict(zip(NAMES, sp.symbols(" ".join(NAMES), positive=True)))
N = 100_000


def _flat(p, n):
    return type(p)(*(np.broadcast_to(np.asarray(v, float), (n,)) for v in p))


def _cat(ps):
    return type(ps[0])(*(np.concatenate(cols) for cols in zip(*ps)))


def _points(n, seed=0):
    """Wide random points: log-uniform joint, environment, observers and gain,
    nominal J_n within 0.5..2 of J_m + J_l, K_tn within 0.8..1.25 of K_t."""
    rng = np.random.default_rng(seed)
    J_m = log_uniform(rng, 1e-4, 1e-2, n)
    J_l = log_uniform(rng, 1e-4, 1e-1, n)
    return _flat(
        TWO_INERTIA.params(
            J_m=J_m,
            J_l=J_l,
            K_s=log_uniform(rng, 1.0, 1e5, n),
            D_s=log_uniform(rng, 1e-4, 1.0, n),
            B_m=log_uniform(rng, 1e-4, 1e-2, n),
            B_l=log_uniform(rng, 1e-3, 1e-1, n),
            K_env=log_uniform(rng, 1.0, 1e4, n),
            K_tn=0.135 * log_uniform(rng, 0.8, 1.25, n),
            B_n=rng.uniform(0, 0.01, n),
            J_n=(J_m + J_l) * log_uniform(rng, 0.5, 2.0, n),
            g_d=log_uniform(rng, 10, 3000, n),
            g_r=log_uniform(rng, 10, 3000, n),
            K_p=log_uniform(rng, 1, 1e4, n),
        ),
        n,
    )


_A_BATCH = jax.jit(jax.vmap(lambda q: closed_loop(TWO_INERTIA, q).A))


def _eigs(p):
    return np.linalg.eigvals(np.asarray(_A_BATCH(p)))


def test_fields_presets_and_structure():
    check_shapes(TWO_INERTIA)
    generic.check_affine(TWO_INERTIA)
    p = TWO_INERTIA.params("hardest", J_l=0.002)
    assert (p.K_env, p.B_l) == (1000.0, 0.1)
    assert p.J_n == p.J_m + p.J_l and p.K_tn == p.K_t and p.B_n == 0.0
    assert TWO_INERTIA.params(J_n=0.001).J_n == 0.001
    assert TWO_INERTIA.signals == ("th_m", "w_m", "tau_env", "i", "tau_ext_hat", "tau_dis_hat")
    # tau_env = K_env th_l + B_l w_l, the force the environment receives
    _, _, C, d = state_space(TWO_INERTIA, p)
    np.testing.assert_array_equal(np.asarray(C[1]), [0, 0, p.K_env, p.B_l, 0, 0])
    assert float(d[1]) == 0.0


# --- sympy reference ----------------------------------------------------------


@functools.lru_cache
def _sym_state_matrix():
    """Jacobian of the loop's ODEs, typed from the equations (not from rtobjax)."""
    y = SYM
    thm, wm, thl, wl, xd, xr, tc = sp.symbols("th_m w_m th_l w_l x_d x_r tau_cmd")
    tau_dis_hat = xd - y["J_n"] * y["g_d"] * wm
    tau_ext_hat = xr - y["J_n"] * y["g_r"] * wm
    i = (y["J_n"] / y["K_tn"]) * y["K_p"] * (tc - tau_ext_hat) + tau_dis_hat / y["K_tn"]
    spring = y["K_s"] * (thm - thl) + y["D_s"] * (wm - wl)
    f = sp.Matrix(
        [
            wm,
            (y["K_t"] * i - y["B_m"] * wm - spring) / y["J_m"],
            wl,
            (spring - y["B_l"] * wl - y["K_env"] * thl) / y["J_l"],
            -y["g_d"] * xd + y["g_d"] * (y["K_tn"] * i + y["J_n"] * y["g_d"] * wm),
            -y["g_r"] * xr + y["g_r"] * (y["K_tn"] * i + y["J_n"] * y["g_r"] * wm - y["B_n"] * wm),
        ]
    )
    return f.jacobian(sp.Matrix([thm, wm, thl, wl, xd, xr]))


@functools.lru_cache
def _sym_charpoly():
    """(coefficients s^6..s^0 of K_tn J_m J_l det(sI - A), and for each the sum
    of the absolute values of its monomials: the scale its rounding is judged by)."""
    y = SYM
    A = _sym_state_matrix()
    d = sp.expand(y["K_tn"] * y["J_m"] * y["J_l"] * (S * sp.eye(6) - A).det(method="berkowitz"))
    coefs = sp.Poly(d, S).all_coeffs()
    scales = []
    for c in coefs:
        poly = sp.Poly(c, *SYM.values())
        scales.append(sum(abs(k) * sp.Mul(*(v**e for v, e in zip(SYM.values(), m))) for m, k in poly.terms()))
    return coefs, scales


def _eval_all(exprs, p):
    """Evaluate sympy expressions at every point of ``p`` in 50-digit arithmetic."""
    fs = [sp.lambdify(list(SYM.values()), e, modules="mpmath") for e in exprs]
    n = len(p[0])
    out = np.empty((len(exprs), n))
    with mpmath.workdps(50):
        for k in range(n):
            args = [mpmath.mpf(float(getattr(p, name)[k])) for name in NAMES]
            out[:, k] = [float(f(*args)) for f in fs]
    return out


def test_state_matrix_matches_sympy_jacobian():
    p = _points(100, seed=3)
    ref = _eval_all(list(_sym_state_matrix()), p).T.reshape(-1, 6, 6)
    got = np.asarray(_A_BATCH(p))
    # each row is one state equation: judge an entry by its row's largest term
    scale = np.max(np.abs(ref), axis=2, keepdims=True)
    assert np.max(np.abs(got - ref) / scale) < 1e-13
    # the structurally zero entries are exactly zero
    np.testing.assert_array_equal(got[ref == 0], 0.0)


def test_char_poly_matches_sympy_det():
    p = _points(100, seed=4)
    coefs, scales = _sym_charpoly()
    ref, scale = _eval_all(coefs, p), _eval_all(scales, p)
    got = np.asarray(jax.vmap(char_poly)(p)).T
    assert got.shape == (7, 100)
    # within a few eps of the size of the terms each coefficient sums
    assert np.max(np.abs(got - ref) / scale) < 1e-14
    # and relative to the coefficient itself on nearly every point
    rel = np.abs(got - ref) / np.abs(ref)
    assert np.quantile(rel, 0.99) < 1e-12
    # a positive multiple of det(sI - A): the leading coefficient is K_tn J_m J_l
    np.testing.assert_allclose(got[0], p.K_tn * p.J_m * p.J_l, rtol=1e-15)


def test_char_poly_mismatch_terms_vanish_at_nominal():
    # at the nominal point (J_n = J_m + J_l, K_tn = K_t, B_n = 0) the gain
    # enters the s^5 coefficient only as -K_p g_r K_t (J_m + J_l) J_l^2, so
    # s^5 falls with K_p (the module's reason for a finite gain limit); and the
    # closed form agrees with sympy's there, where its mismatch terms vanish
    y = SYM
    coefs, _ = _sym_charpoly()
    nominal = {y["J_n"]: y["J_m"] + y["J_l"], y["K_tn"]: y["K_t"], y["B_n"]: 0}
    c5 = sp.expand(coefs[1].subs(nominal))
    assert sp.expand(c5.diff(y["K_p"]) + y["g_r"] * y["K_t"] * (y["J_m"] + y["J_l"]) * y["J_l"] ** 2) == 0
    p = TWO_INERTIA.params("hard")
    got = np.asarray(char_poly(p))
    ref = _eval_all([sp.expand(c.subs(nominal)) for c in coefs], _flat(p, 1))[:, 0]
    np.testing.assert_allclose(got, ref, rtol=1e-14)


# --- the generic report against numpy ----------------------------------------


def _gain_points():
    """A few points with a finite gain limit: the four presets, one with
    nominal/actual mismatch, one with a heavier load and a stiffer joint."""
    q = [TWO_INERTIA.params(k) for k in ("soft", "medium", "hard", "hardest")]
    q.append(TWO_INERTIA.params("medium", J_n=0.0012, K_tn=0.15, B_n=0.002, g_d=500.0, g_r=150.0))
    q.append(TWO_INERTIA.params("hard", J_l=0.003, K_s=200.0, D_s=0.05, g_d=100.0, g_r=800.0))
    return _cat([_flat(x, 1) for x in q])


@pytest.fixture(scope="module")
def report():
    # one analyze call (one compilation) for the random points and the gain points
    p, g = _points(N, seed=1), _gain_points()
    out = r.analyze(_cat([p, g]), TWO_INERTIA)
    out = {k: np.asarray(v) for k, v in out.items()}
    return p, {k: v[:N] for k, v in out.items()}, g, {k: v[N:] for k, v in out.items()}


@pytest.mark.heavy
def test_analyze_against_numpy_eigenvalues(report):
    p, out, _, _ = report
    ev = _eigs(p)
    absc = ev.real.max(axis=1)
    scale = np.abs(ev).max(axis=1)
    st = out["stable"]
    assert 0.05 < st.mean() < 0.95  # both verdicts occur
    assert out["valid"].all()
    # outside the marginal band the verdicts agree; a numpy abscissa within
    # rounding of 0 (1e-9 of the pole scale) cannot decide either
    clear = ~out["marginal"] & (np.abs(absc) > 1e-9 * scale)
    assert clear.mean() > 0.99
    np.testing.assert_array_equal(st[clear], (absc < 0)[clear])
    assert np.max(np.abs(out["spectral_abscissa"] - absc) / scale) < 1e-9


# --- the locked-joint limit ---------------------------------------------------


def test_stiff_joint_tends_to_rigid():
    # K_s -> inf at a constant modal damping ratio of the joint (D_s ~ sqrt(K_s);
    # with D_s ~ K_s one root of the joint mode would stay at -K_s/D_s)
    base = TWO_INERTIA.params("hard", K_p=150.0, J_n=0.0016, g_d=400.0, g_r=250.0)
    J_m, J_l = base.J_m, base.J_l
    rig = r.Params(
        J=J_m + J_l,
        J_n=base.J_n,
        K_t=base.K_t,
        K_tn=base.K_tn,
        B=base.B_m + base.B_l,
        B_n=base.B_n,
        K_env=base.K_env,
        g_d=base.g_d,
        g_r=base.g_r,
        K_p=base.K_p,
    )
    slow_ref = np.sort_complex(np.asarray(r.poles(rig)))
    K = np.geomspace(1e3, 1e9, 7)
    D = 2 * 0.1 * np.sqrt(K * J_m * J_l / (J_m + J_l))
    errs, fast = [], []
    for k, dk in zip(K, D):
        A = np.asarray(closed_loop(TWO_INERTIA, base._replace(K_s=k, D_s=dk)).A)
        with mpmath.workdps(40):  # exact eigenvalues of A: numpy's are eps ||A|| off
            ev = np.array([complex(x) for x in mpmath.eig(mpmath.matrix(A.tolist()), left=False, right=False)])
        ev = ev[np.argsort(np.abs(ev))]
        errs.append(rel_root_error(ev[:4], slow_ref))
        fast.append(np.min(np.abs(ev[4:])))
    errs, fast = np.asarray(errs), np.asarray(fast)
    # the joint pair: |s| grows like sqrt(K_s (1/J_m + 1/J_l))
    np.testing.assert_allclose(fast / np.sqrt(K * (1 / J_m + 1 / J_l)), 1.0, rtol=0.2)
    assert np.all(np.diff(fast) > 0)
    # the four slow poles converge to rigid's, the error falling with K_s
    assert np.all(np.diff(errs) < 0), errs
    assert errs[-1] < 1e-6, errs
    # first order in the joint's compliance: a decade of K_s, a decade of error
    np.testing.assert_allclose(errs[3:] / errs[2:-1], 0.1, rtol=0.1)


# --- max_stable_K_p -----------------------------------------------------------


def _abscissa(q, ks):
    return _eigs(_flat(q._replace(K_p=ks), len(ks))).real.max(axis=1)


@pytest.mark.heavy
def test_max_stable_K_p_by_scan_and_bisection(report):
    _, _, g, out = report
    got = out["max_stable_K_p"]
    ks = np.geomspace(1e-2, 1e7, 3000)
    for j in range(len(got)):
        q = type(g)(*(float(v[j]) for v in g))
        stable = _abscissa(q, ks) < 0
        assert stable[0] and not stable[-1], j  # a finite limit
        last = np.nonzero(stable)[0].max()
        lo, hi = ks[last], ks[last + 1]
        for _ in range(60):  # bisection on numpy's verdict
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _abscissa(q, np.array([mid]))[0] < 0 else (lo, mid)
        ref = 0.5 * (lo + hi)
        assert abs(got[j] - ref) <= 1e-8 * ref, (j, got[j], ref)
        # just below is stable, just above is not
        around = _abscissa(q, np.array([ref * (1 - 1e-6), ref * (1 + 1e-6)]))
        assert around[0] < 0 < around[1]
