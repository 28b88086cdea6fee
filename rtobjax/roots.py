"""Polynomial roots in pure ``jnp`` (no LAPACK): runs under jit/vmap on any backend.

A real quartic is split into two real quadratic factors
``(s^2 + al1 s + be1)(s^2 + al2 s + be2)``:

1. scale ``s = rho t`` with ``rho`` the largest of ``|a_k/a_4|^(1/(4-k))`` (a
   bound on the root moduli within a factor 2), so all intermediate values are
   O(1) and float32 cannot overflow;
2. the classic closed form (Descartes/Ferrari): depress the quartic, take the
   largest real root of the resolvent cubic (always >= 0 for real
   coefficients; Cardano or the trigonometric form, Abramowitz & Stegun 3.8.2),
   which fixes the two factors;
3. polish the factorisation with ``iters`` Newton steps on the four equations
   that equate the product of the factors with the *original* scaled
   coefficients (Strobach, "The fast quartic solver", J. Comput. Appl. Math.
   234 (2010)). The closed form alone loses digits to cancellation in the
   depressed quartic when the roots span decades; the Newton steps, quadratic
   in convergence, bring it back to a few ulps. The Jacobian's determinant is
   the resultant of the two factors; where it vanishes (a root shared by both
   factors) the step is skipped and that double root keeps the closed form's
   ~sqrt(eps) accuracy, as it would with any solver.

Everything is real arithmetic (XLA's complex kernels on CPU are several times
slower). ``tests/test_roots.py`` compares with ``np.roots`` over the
coefficient ranges of the paper's sweeps and far beyond.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

__all__ = ["QuadFactors", "quartic_factors", "quartic_roots", "quadratic_roots", "cubic_max_real_root"]


class QuadFactors(NamedTuple):
    """``a4 (s^2 + al1 s + be1)(s^2 + al2 s + be2)`` (unscaled, real)."""

    al1: jnp.ndarray
    be1: jnp.ndarray
    al2: jnp.ndarray
    be2: jnp.ndarray


def _safe_div(a, b):
    ok = b != 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def cubic_max_real_root(a, b, c):
    """Largest real root of monic real ``z^3 + a z^2 + b z + c`` (A&S 3.8.2),
    refined by one Newton step."""
    P = b - a * a / 3.0
    Q = 2.0 * a**3 / 27.0 - a * b / 3.0 + c
    disc = (Q / 2.0) ** 2 + (P / 3.0) ** 3
    # one real root: cancellation-free Cardano
    A = -jnp.sign(Q) * jnp.cbrt(jnp.abs(Q) / 2.0 + jnp.sqrt(jnp.maximum(disc, 0.0)))
    A = jnp.where(Q == 0, jnp.cbrt(jnp.sqrt(jnp.maximum(disc, 0.0))), A)
    x1 = A - _safe_div(P, 3.0 * A)
    # three real roots: trigonometric form, k = 0 is the largest
    m = jnp.sqrt(jnp.maximum(-P / 3.0, 0.0))
    cos_arg = jnp.clip(_safe_div(-Q / 2.0, m**3), -1.0, 1.0)
    x3 = 2.0 * m * jnp.cos(jnp.arccos(cos_arg) / 3.0)
    z = jnp.where(disc > 0, x1, x3) - a / 3.0
    f = ((z + a) * z + b) * z + c
    df = (3.0 * z + 2.0 * a) * z + b
    step = _safe_div(f, df)
    return z - jnp.where(jnp.isfinite(step), step, 0.0)


def quadratic_roots(al, be):
    """Roots of real monic ``s^2 + al s + be`` as ``(re1, im1, re2, im2)``
    (``im1 >= 0``, ``im2 = -im1``), cancellation-free (Numerical Recipes 5.6)."""
    disc = al * al - 4.0 * be
    sq = jnp.sqrt(jnp.abs(disc))
    real = disc >= 0
    q = -0.5 * (al + jnp.where(al >= 0, 1.0, -1.0) * sq)
    r1 = q
    r2 = _safe_div(be, q)
    re1 = jnp.where(real, r1, -0.5 * al)
    re2 = jnp.where(real, r2, -0.5 * al)
    im = jnp.where(real, 0.0, 0.5 * sq)
    return re1, im, re2, -im


def quartic_factors(a4, a3, a2, a1, a0, iters: int = 2) -> QuadFactors:
    """Real quadratic factors of ``a4 s^4 + a3 s^3 + a2 s^2 + a1 s + a0``
    (real scalars, ``a4 != 0``). See the module docstring for the method."""
    b3, b2, b1, b0 = a3 / a4, a2 / a4, a1 / a4, a0 / a4
    rho = jnp.maximum(
        jnp.maximum(jnp.abs(b3), jnp.sqrt(jnp.abs(b2))),
        jnp.maximum(jnp.cbrt(jnp.abs(b1)), jnp.sqrt(jnp.sqrt(jnp.abs(b0)))),
    )
    rho = jnp.where(rho > 0, rho, 1.0)
    c3 = b3 / rho
    c2 = b2 / rho**2
    c1 = b1 / rho**3
    c0 = b0 / rho**4
    # depressed quartic t = y - sh: y^4 + p y^2 + q y + r
    sh = c3 / 4.0
    p = c2 - 6.0 * sh**2
    q = c1 - 2.0 * c2 * sh + 8.0 * sh**3
    r = c0 - c1 * sh + c2 * sh**2 - 3.0 * sh**4
    # Descartes: (y^2 + u y + v)(y^2 - u y + w), z = u^2 >= 0 root of the resolvent
    z = jnp.maximum(cubic_max_real_root(2.0 * p, p * p - 4.0 * r, -(q * q)), 0.0)
    u = jnp.sqrt(z)
    qu = _safe_div(q, u)
    # u = 0 (q = 0): biquadratic, y^4 + p y^2 + r = (y^2 + v)(y^2 + w)
    d = jnp.sqrt(jnp.maximum(p * p - 4.0 * r, 0.0))
    bq = (u == 0) & (p * p - 4.0 * r >= 0)
    v = jnp.where(bq, 0.5 * (p - d), 0.5 * (p + z - qu))
    w = jnp.where(bq, 0.5 * (p + d), 0.5 * (p + z + qu))
    # back to t: (t + sh)^2 +- u (t + sh) + v|w
    al1, be1 = 2.0 * sh + u, sh * sh + u * sh + v
    al2, be2 = 2.0 * sh - u, sh * sh - u * sh + w
    for _ in range(iters):
        al1, be1, al2, be2 = _newton_factors(al1, be1, al2, be2, c3, c2, c1, c0)
    return QuadFactors(al1 * rho, be1 * rho**2, al2 * rho, be2 * rho**2)


def _residual(a1, b1, a2, b2, c3, c2, c1, c0):
    # (t^2 + a1 t + b1)(t^2 + a2 t + b2) - (t^4 + c3 t^3 + c2 t^2 + c1 t + c0)
    return (
        c3 - (a1 + a2),
        c2 - (b1 + b2 + a1 * a2),
        c1 - (a1 * b2 + a2 * b1),
        c0 - b1 * b2,
    )


def _backward_error(res, cs):
    # coefficient-wise relative backward error: small coefficients fix small
    # roots, so an absolute measure would not see them
    err = 0.0
    for rk, ck in zip(res, cs):
        err = err + jnp.abs(rk) / (jnp.abs(ck) + 1e-300)
    return jnp.where(jnp.isfinite(err), err, jnp.inf)


def _newton_factors(a1, b1, a2, b2, c3, c2, c1, c0):
    cs = (c3, c2, c1, c0)
    r1, r2, r3, r4 = res = _residual(a1, b1, a2, b2, *cs)
    # Jacobian solve in closed form (sympy); det = resultant of the factors
    det = a1 * a1 * b2 - a1 * a2 * b1 - a1 * a2 * b2 + a2 * a2 * b1 + (b1 - b2) ** 2
    x1 = (
        a1 * a1 * b2 * r1 - a1 * a2 * b1 * r1 - a1 * b2 * r2 + a1 * r4 + a2 * b1 * r2
        - a2 * r4 + b1 * b1 * r1 - b1 * b2 * r1 - b1 * r3 + b2 * r3
    )
    y1 = (
        a1 * a1 * r4 - a1 * a2 * r4 + a1 * b1 * b2 * r1 - a1 * b1 * r3 - a2 * b1 * b1 * r1
        + a2 * b1 * r3 + b1 * b1 * r2 - b1 * b2 * r2 - b1 * r4 + b2 * r4
    )
    y2 = (
        -a1 * a2 * r4 - a1 * b2 * b2 * r1 + a1 * b2 * r3 + a2 * a2 * r4 + a2 * b1 * b2 * r1
        - a2 * b2 * r3 - b1 * b2 * r2 + b1 * r4 + b2 * b2 * r2 - b2 * r4
    )
    inv = _safe_div(1.0, det)
    x1 = x1 * inv
    n1, m1, n2, m2 = a1 + x1, b1 + y1 * inv, a2 + (r1 - x1), b2 + y2 * inv
    # safeguard: an ill-conditioned Jacobian (nearly shared roots) can throw the
    # step far off; keep it only if it lowers the backward error
    better = _backward_error(_residual(n1, m1, n2, m2, *cs), cs) <= _backward_error(res, cs)
    return (
        jnp.where(better, n1, a1),
        jnp.where(better, m1, b1),
        jnp.where(better, n2, a2),
        jnp.where(better, m2, b2),
    )


def quartic_roots(a4, a3, a2, a1, a0, iters: int = 2):
    """The four roots of a real quartic as a (4,) complex array, sorted by
    descending real part (ties: ascending imaginary part)."""
    f = quartic_factors(a4, a3, a2, a1, a0, iters=iters)
    re1, im1, re2, im2 = quadratic_roots(f.al1, f.be1)
    re3, im3, re4, im4 = quadratic_roots(f.al2, f.be2)
    z = jnp.stack([re1 + 1j * im1, re2 + 1j * im2, re3 + 1j * im3, re4 + 1j * im4])
    key = jnp.lexsort((jnp.imag(z), -jnp.real(z)))
    return z[key]
