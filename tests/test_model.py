"""The closed-loop model against an independent sympy derivation.

References, all built here from the loop equations (not from rtobjax):

- ``_sym_state_matrix``: the state equations of the loop (motor, DOB eq. (1),
  RTOB, current reference) written as ODEs; ``A`` is their Jacobian.
- ``_sym_transfer``: the same loop solved in the Laplace domain as a linear
  system in (theta, i, tau_dis_hat, tau_ext_hat); gives tau_ext_hat/tau_cmd.
- the paper's eq. (4) coefficients and eq. (3) f1, typed from the paper.
"""

import functools

import mpmath
import numpy as np
import pytest
import sympy as sp
from helpers import RTOL_COEF, log_uniform

from rtobjax import Params, analyze, char_poly, numerator, state_space
from rtobjax.loops.rigid.model import char_poly_kp, env_numerator

S = sp.symbols("s")
SYM = sp.symbols("J J_n K_t K_tn B B_n K_env g_d g_r K_p", positive=True)
J, J_n, K_t, K_tn, B, B_n, K_env, g_d, g_r, K_p = SYM


@functools.lru_cache
def _sym_state_matrix():
    th, w, xd, xr, tc = sp.symbols("theta omega x_d x_r tau_cmd")
    tau_dis_hat = xd - J_n * g_d * w
    tau_ext_hat = xr - J_n * g_r * w
    i = (J_n / K_tn) * K_p * (tc - tau_ext_hat) + tau_dis_hat / K_tn
    f = sp.Matrix(
        [
            w,
            (K_t * i - B * w - K_env * th) / J,
            -g_d * xd + g_d * (K_tn * i + J_n * g_d * w),
            -g_r * xr + g_r * (K_tn * i + J_n * g_r * w - B_n * w),
        ]
    )
    x = sp.Matrix([th, w, xd, xr])
    A = f.jacobian(x)
    b = f.diff(tc)
    c = sp.Matrix([[sp.diff(tau_ext_hat, v) for v in x]])
    return A, b, c


@functools.lru_cache
def _sym_charpoly():
    """Coefficients (s^4 .. s^0) of J det(sI - A)."""
    A, _, _ = _sym_state_matrix()
    d = sp.expand(J * (S * sp.eye(4) - A).det())
    return [sp.simplify(c) for c in sp.Poly(d, S).all_coeffs()]


@functools.lru_cache
def _sym_transfer(output="tau_ext_hat"):
    """(num, den) of ``output``/tau_cmd (``tau_ext_hat`` or ``tau_env = (K_env
    + B s) theta``) from the Laplace-domain loop, with den's s^4 coefficient
    normalised to J."""
    th, i, td, te, tc = sp.symbols("Theta I T_d T_e T_c")
    w = S * th
    eqs = [
        sp.Eq(J * S**2 * th, K_t * i - (K_env + B * S) * th),
        sp.Eq(i, (J_n / K_tn) * K_p * (tc - te) + td / K_tn),
        sp.Eq(td, g_d / (S + g_d) * (K_tn * i + J_n * g_d * w) - J_n * g_d * w),
        sp.Eq(te, g_r / (S + g_r) * (K_tn * i + J_n * g_r * w - B_n * w) - J_n * g_r * w),
    ]
    sol = sp.solve(eqs, [th, i, td, te], dict=True)[0]
    y = sol[te] if output == "tau_ext_hat" else (K_env + B * S) * sol[th]
    num, den = sp.fraction(sp.cancel(sp.together(y / tc)))
    dp, npol = sp.Poly(den, S), sp.Poly(num, S)
    lead = dp.all_coeffs()[0]
    dc = [sp.simplify(c * J / lead) for c in dp.all_coeffs()]
    nc = [sp.simplify(c * J / lead) for c in npol.all_coeffs()]
    return nc, dc


def _points(n=200, seed=1, mismatch=True):
    rng = np.random.default_rng(seed)
    J_ = log_uniform(rng, 1e-5, 1e-1, n)
    K_t_ = log_uniform(rng, 1e-2, 10, n)
    kw = dict(
        J=J_,
        K_t=K_t_,
        B=log_uniform(rng, 1e-4, 1.0, n),
        K_env=log_uniform(rng, 1e-1, 1e5, n),
        g_d=log_uniform(rng, 1.0, 1e4, n),
        g_r=log_uniform(rng, 1.0, 1e4, n),
        K_p=log_uniform(rng, 1e-2, 1e4, n),
    )
    if mismatch:
        kw.update(
            J_n=J_ * log_uniform(rng, 0.2, 5.0, n),
            K_tn=K_t_ * log_uniform(rng, 0.5, 2.0, n),
            B_n=log_uniform(rng, 1e-4, 1.0, n),
        )
    return Params(**kw)


def _eval_all(exprs, p: Params):
    """Evaluate sympy expressions at every point of p in 50-digit arithmetic."""
    fs = [sp.lambdify(SYM, e, modules="mpmath") for e in exprs]
    cols = {s.name: np.broadcast_to(np.asarray(getattr(p, s.name), float), p.shape) for s in SYM}
    out = np.empty((len(exprs), p.shape[0]))
    mpmath.mp.dps = 50
    for k in range(p.shape[0]):
        args = [mpmath.mpf(float(cols[s.name][k])) for s in SYM]
        out[:, k] = [float(f(*args)) for f in fs]
    return out


def _at(p: Params, k: int) -> Params:
    return Params(*(float(np.broadcast_to(np.asarray(v, float), p.shape)[k]) for v in p))


def test_char_poly_general_matches_sympy_det():
    ref = _eval_all(_sym_charpoly(), _points())
    got = np.array(char_poly(_points()))
    np.testing.assert_allclose(got, ref, rtol=RTOL_COEF, atol=0)


def test_char_poly_kp_is_affine_split():
    p = _points()
    P, Q = char_poly_kp(p)
    c = char_poly(p)
    for pk, qk, ck in zip(P, Q, c):
        np.testing.assert_allclose(np.asarray(pk) + p.K_p * np.asarray(qk), ck, rtol=RTOL_COEF)
    # and P is the loop without force feedback
    np.testing.assert_allclose(np.array(P), np.array(char_poly(p._replace(K_p=0.0 * p.K_p))), rtol=0)


def test_mismatch_s3_coefficient_from_note():
    # the note's s^3 coefficient, re-derived: B + J g_r + J_n kappa g_d + J_n K_p g_r (J - J_n kappa)
    a3 = _sym_charpoly()[1]
    kappa = K_t / K_tn
    note = B + J * g_r + J_n * kappa * g_d + J_n * K_p * g_r * (J - J_n * kappa)
    assert sp.simplify(a3 - note) == 0


def test_transfer_denominator_equals_det():
    _, den = _sym_transfer()
    for d, c in zip(den, _sym_charpoly()):
        assert sp.simplify(d - c) == 0


def test_numerator_matches_sympy_transfer():
    num, _ = _sym_transfer()
    num = [0] * (4 - len(num)) + list(num)  # pad to (n3, n2, n1, n0)
    p = _points(seed=2)
    ref = _eval_all(num, p)
    got = np.array(numerator(p))
    np.testing.assert_allclose(got, ref, rtol=RTOL_COEF, atol=0)


def test_env_numerator_matches_sympy_transfer():
    num, den = _sym_transfer("tau_env")
    for d, c in zip(den, _sym_charpoly()):  # over the same denominator
        assert sp.simplify(d - c) == 0
    num = [0] * (4 - len(num)) + list(num)
    p = _points(seed=3)
    np.testing.assert_allclose(np.array(env_numerator(p)), _eval_all(num, p), rtol=RTOL_COEF, atol=0)


# ---- the paper's case: J_n = J, K_tn = K_t, B_n = 0 -------------------------------


def _paper_eq4():
    a = B * g_r * J * K_p
    b = g_r * J * K_p * (B * g_d + K_env)
    c = g_d * g_r * J * K_env * K_p
    A_ = J
    B_ = B + g_d * J + g_r * J
    C_ = B * g_r + g_d * g_r * J + K_env + B * g_r * J * K_p
    D_ = g_r * K_env + B * g_d * g_r * J * K_p + g_r * J * K_env * K_p
    E_ = g_d * g_r * J * K_env * K_p
    return [a, b, c], [A_, B_, C_, D_, E_]


def _paper_eq3():
    return (
        (B + g_d * J) * (B * g_r + g_r * (g_d + g_r) * J + K_env) + g_r * J * (B**2 + B * g_r * J - J * K_env) * K_p
    ) / (B + g_d * J + g_r * J)


PAPER_SUB = {J_n: J, K_tn: K_t, B_n: 0}


def test_paper_case_symbolic_det_is_eq4():
    _, den4 = _paper_eq4()
    for d, e in zip(_sym_charpoly(), den4):
        assert sp.simplify(d.subs(PAPER_SUB) - e) == 0


def test_paper_case_symbolic_numerator_is_eq4():
    num, _ = _sym_transfer()
    num3, _ = _paper_eq4()
    num = [sp.simplify(n.subs(PAPER_SUB)) for n in num]
    num = [n for n in num if n != 0]
    assert len(num) == 3
    for n, e in zip(num, num3):
        assert sp.simplify(n - e) == 0


def test_paper_eq3_is_routh_s2_element():
    _, (A_, B_, C_, D_, _) = _paper_eq4()
    assert sp.simplify(_paper_eq3() - (B_ * C_ - A_ * D_) / B_) == 0


def test_paper_case_numeric_coefficients_and_f1():
    p = _points(seed=3, mismatch=False)
    num3, den4 = _paper_eq4()
    ref_den = _eval_all(den4, p)
    ref_num = _eval_all(num3, p)
    ref_f1 = _eval_all([_paper_eq3()], p)[0]
    np.testing.assert_allclose(np.array(char_poly(p)), ref_den, rtol=RTOL_COEF, atol=0)
    n3, *n210 = numerator(p)
    np.testing.assert_array_equal(np.asarray(n3), 0.0)
    np.testing.assert_allclose(np.array(n210), ref_num, rtol=RTOL_COEF, atol=0)
    f1 = np.asarray(analyze(p)["f1"])
    # f1 = B'C/B' - A D/B': a difference, so compare against the scale of its terms
    scale = np.abs(ref_den[1] * ref_den[2]) / ref_den[1] + np.abs(ref_den[0] * ref_den[3]) / ref_den[1]
    assert np.max(np.abs(f1 - ref_f1) / scale) < RTOL_COEF


@functools.lru_cache
def _sym_estimate_realisation():
    """``_sym_state_matrix`` moved to the states ``(theta, omega, tau_dis_hat,
    tau_ext_hat)`` by the exact similarity ``z = T x`` (``tau_dis_hat = x_d -
    J_n g_d omega``, ``tau_ext_hat = x_r - J_n g_r omega``): the realisation
    ``state_space`` returns."""
    A, b, c = _sym_state_matrix()
    T = sp.eye(4)
    T[2, 1] = -J_n * g_d
    T[3, 1] = -J_n * g_r
    Ti = T.inv()
    return (T * A * Ti).applyfunc(sp.simplify), (T * b).applyfunc(sp.simplify), (c * Ti).applyfunc(sp.simplify)


def test_estimate_realisation_keeps_the_transfer_function():
    # the similarity leaves c (sI - A)^-1 b unchanged, and tau_ext_hat is the last state
    A, b, c = _sym_state_matrix()
    A2, b2, c2 = _sym_estimate_realisation()
    assert list(c2) == [0, 0, 0, 1]
    g = (c * (S * sp.eye(4) - A).inv() * b)[0]
    g2 = (c2 * (S * sp.eye(4) - A2).inv() * b2)[0]
    assert sp.simplify(g - g2) == 0


@pytest.mark.parametrize("mismatch", [False, True])
def test_state_space_matches_sympy(mismatch):
    A, b, c = _sym_estimate_realisation()
    p = _points(n=20, seed=4, mismatch=mismatch)
    # 50-digit reference: sympy's expanded entries cancel in float64
    ref = _eval_all(list(A) + list(b) + list(c), p)
    for k in range(20):
        Ag, bg, cg, dg = (np.asarray(x) for x in state_space(_at(p, k)))
        got = np.concatenate([Ag.ravel(), bg, cg])
        np.testing.assert_allclose(got, ref[:, k], rtol=1e-14, atol=0)
        assert dg == 0


def test_state_space_charpoly_matches_char_poly():
    # numpy's characteristic polynomial of the state matrix, times J
    p = _points(n=50, seed=5)
    c = np.array(char_poly(p))
    for k in range(50):
        q = _at(p, k)
        A = np.asarray(state_space(q)[0])
        ref = q.J * np.poly(A)
        # np.poly goes through eigenvalues: accurate to ~eps * |A|^k per coefficient
        np.testing.assert_allclose(c[:, k], ref, rtol=1e-6)
