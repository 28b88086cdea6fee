"""Polynomial roots in pure ``jnp`` (no LAPACK): runs under jit/vmap on any backend.

A real quartic is split into two real quadratic factors
``(s^2 + al1 s + be1)(s^2 + al2 s + be2)``:

1. scale ``s = rho t`` with ``rho`` the power of two just above the largest
   of ``|a_k/a_4|^(1/(4-k))`` (a bound on the root moduli within a factor 2),
   so all intermediate values are O(1), float32 cannot overflow, and the
   scaling itself is exact;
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
   ``iters = 3`` by default: with 2, one of the 3000 wide-span quartics of
   ``tests/test_roots.py`` kept a root at 2e-11 relative; 3 bring every
   root of that set to ~1e-16.

Performance notes (XLA CPU, measured on 2^20 points, 2 cores): XLA's CPU
loop fusion recomputes shared intermediates once per consumer (the compiled
``analyze`` held ~10 copies of the closed form's cosines where the traced
program has 2, 9030 HLO ops in all); the multi-output results here go
through :func:`rtobjax.fusion.fused`, which brings ``analyze`` to 2456 ops
and 2.2x the throughput. ``jnp.cbrt`` and (in float64) ``jnp.log`` are
scalar libm calls on XLA CPU; :func:`_cbrt` uses neither (frexp, a
polynomial and a Newton step). Intermediates the kernels share go through
one ``fused`` stage each, so the report runs as ~20 kernels per block
rather than ~35.

Everything is real arithmetic (XLA's complex kernels on CPU are several times
slower). ``tests/test_roots.py`` compares with ``np.roots`` over the
coefficient ranges of the paper's sweeps and far beyond.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.numerics.bits import layout, pow2
from rtobjax.numerics.fusion import fused

__all__ = [
    "QuadFactors",
    "cubic_max_real_root",
    "cubic_real_roots",
    "cubic_roots",
    "pow2",
    "pow2_below_inverse",
    "quadratic_roots",
    "quartic_dominant",
    "quartic_factors",
    "quartic_roots",
]


class QuadFactors(NamedTuple):
    """``a4 (s^2 + al1 s + be1)(s^2 + al2 s + be2)`` (unscaled, real)."""

    al1: jnp.ndarray
    be1: jnp.ndarray
    al2: jnp.ndarray
    be2: jnp.ndarray


def _cbrt_coefficients(deg: int = 8) -> tuple[float, ...]:
    # power-basis coefficients in t = 4m - 3 of the Chebyshev interpolant of
    # m^(1/3) on m in [0.5, 1]: relative error 5.3e-9 at degree 8, squared
    # by the Newton step of _cbrt to below float64's eps
    n = deg + 1
    t = np.cos(np.pi * (np.arange(n) + 0.5) / n)
    c = np.polynomial.chebyshev.chebfit(t, np.cbrt(0.75 + 0.25 * t), deg)
    return tuple(float(v) for v in np.polynomial.chebyshev.cheb2poly(c))


_CBRT = _cbrt_coefficients()
_CBRT2 = (1.0, 2.0 ** (1.0 / 3.0), 2.0 ** (2.0 / 3.0))


def _cbrt(x):
    """Real cube root in vectorisable arithmetic (float32 or float64), with
    the sign of ``x``: ``|x| = m 2^e`` (``frexp``, ``m`` in [0.5, 1)), ``e =
    3q + r``, so ``cbrt|x| = cbrt(m) 2^(r/3) 2^q`` with ``cbrt(m)`` from a
    degree-8 polynomial (5.3e-9 relative) and one Newton step ``y - (y -
    |x|/y^2)/3`` (error squared: ~1 ulp). No transcendental function at all:
    ``jnp.cbrt`` is a scalar libm call on XLA CPU that keeps LLVM from
    vectorising the fused loop around it, and so is ``jnp.log`` in float64
    (an earlier ``exp(log|x|/3)`` version left 4 scalar ``log`` calls per
    point in ``analyze``'s quartic kernel, seen in the object code of an
    ``--xla_dump_to`` dump)."""
    ax = jnp.abs(x)
    dt = ax.dtype
    m, e = jnp.frexp(ax)
    ef = e.astype(dt)
    # floor(e/3) with a margin of 1/6 against rounding of the product
    q = jnp.floor((ef + 0.5) * (1.0 / 3.0))
    r = ef - 3.0 * q
    t = 4.0 * m - 3.0
    y = _CBRT[-1]
    for ck in reversed(_CBRT[:-1]):
        y = y * t + ck
    y = y * jnp.where(r == 0, _CBRT2[0], jnp.where(r == 1, _CBRT2[1], _CBRT2[2])) * pow2(q.astype(jnp.int32), dt)
    y = y - (y - ax / (y * y)) / 3.0
    y = jnp.where((ax == 0) | jnp.isinf(ax), ax, y)
    return jnp.where(x < 0, -y, y)


def _cos_acos_third_coefficients(deg: int = 18) -> tuple[float, ...]:
    # Chebyshev interpolant, at the Chebyshev points, of t(u) = cos(2/3 arccos u)
    # on u in [0, 1] (mapped to x = 2u - 1). t(u) is analytic on [0, 1], its
    # nearest singularity the branch point u = -1 (x = -3), so the coefficients
    # fall like (3 + sqrt 8)^-k: degree 18 reaches ~1e-15 (tests/test_roots.py)
    n = deg + 1
    x = np.cos(np.pi * (np.arange(n) + 0.5) / n)
    c = np.polynomial.chebyshev.chebfit(x, np.cos(np.arccos(0.5 * (x + 1.0)) * (2.0 / 3.0)), deg)
    return tuple(float(v) for v in c)


_COS_ACOS_THIRD = _cos_acos_third_coefficients()


def _cos_acos_third(c):
    """``cos(arccos(c) / 3)`` for ``c`` in [-1, 1] (the trigonometric form of
    the cubic, A&S 3.8.2) in vectorisable arithmetic: with ``c = cos(phi)``,
    ``u = sqrt((1 + c)/2) = cos(phi/2)`` and the value is ``cos(2/3 arccos
    u)``, a smooth function of ``u`` evaluated by its Chebyshev series
    (Clenshaw). Absolute error ~1e-15; the roots built from it are Newton-
    polished afterwards. ``jnp.arccos`` and ``jnp.cos`` are scalar libm calls
    on XLA CPU: the pair cost 10.8 ns per point against ~1 ns for this."""
    u = jnp.sqrt(jnp.maximum(0.5 * (1.0 + c), 0.0))
    x = 2.0 * u - 1.0
    b1, b2 = 0.0, 0.0
    for a in reversed(_COS_ACOS_THIRD[1:]):
        b1, b2 = a + 2.0 * x * b1 - b2, b1
    return _COS_ACOS_THIRD[0] + x * b1 - b2


def pow2_below_inverse(x):
    """``2^-floor(log2 x)`` for positive normal ``x`` (float32 or float64),
    exact, from the exponent bits alone (so ``x * pow2_below_inverse(x)`` is
    in [1, 2)); clipped to the smallest normal power of two for ``x >=
    2^(emax)``; meaningless for 0, subnormal, inf and NaN (mask those). Four
    integer operations, where ``frexp`` followed by :func:`pow2` takes ~20
    (subnormal handling, special values)."""
    itype, bias, mant = layout(x.dtype)
    biased = jax.lax.bitcast_convert_type(x, itype) >> mant
    return jax.lax.bitcast_convert_type(jnp.maximum(2 * bias - biased, 1) << mant, x.dtype)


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
    # (Q = 0 takes the + sign: one cube root, not a second for that case)
    A = jnp.where(Q > 0, -1.0, 1.0) * _cbrt(jnp.abs(Q) / 2.0 + jnp.sqrt(jnp.maximum(disc, 0.0)))
    x1 = A - _safe_div(P, 3.0 * A)
    # three real roots: trigonometric form, k = 0 is the largest
    m = jnp.sqrt(jnp.maximum(-P / 3.0, 0.0))
    cos_arg = jnp.clip(_safe_div(-Q / 2.0, m**3), -1.0, 1.0)
    x3 = 2.0 * m * _cos_acos_third(cos_arg)
    z = jnp.where(disc > 0, x1, x3) - a / 3.0
    f = ((z + a) * z + b) * z + c
    df = (3.0 * z + 2.0 * a) * z + b
    step = _safe_div(f, df)
    return z - jnp.where(jnp.isfinite(step), step, 0.0)


def cubic_real_roots(a, b, c, d, newton: int = 2):
    """Real roots of ``a k^3 + b k^2 + c k + d`` (see :func:`_cubic_real_roots`).
    Differentiable by implicit differentiation: a simple finite root ``r``
    moves by ``-(da r^3 + db r^2 + dc r + dd) / p'(r)``; a missing root
    (``inf``) and a multiple one get tangent 0."""
    return _cubic_real_roots_diff(newton, a, b, c, d)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _cubic_real_roots_diff(newton, a, b, c, d):
    return _cubic_real_roots(a, b, c, d, newton)


@_cubic_real_roots_diff.defjvp
def _cubic_real_roots_jvp(newton, primals, tangents):
    a, b, c, d = primals
    da, db, dc, dd = tangents
    out = _cubic_real_roots_diff(newton, a, b, c, d)
    dots = []
    for r in out:
        ok = jnp.isfinite(r)
        z = jnp.where(ok, r, 0.0)
        dp = ((da * z + db) * z + dc) * z + dd
        dpz = (3.0 * a * z + 2.0 * b) * z + c
        dots.append(jnp.where(ok, -_safe_div(dp, dpz), 0.0))
    return out, tuple(dots)


def _cubic_real_roots(a, b, c, d, newton: int = 2):
    """Real roots of ``a k^3 + b k^2 + c k + d`` (real scalars) as three arrays;
    a root that does not exist or is not real is ``inf``.

    Robust to roots that span many decades (a leading coefficient ``a`` tiny
    against the others: one root near ``-b/a``, far from the other two). The
    closed form (A&S 3.8.2: cancellation-free Cardano for one real root, the
    trigonometric form for three) is accurate only for the root of largest
    modulus among the real ones; the others lose their digits to the ``-b/(3a)``
    shift. So only that *dominant* root ``r`` is taken from it, polished by
    ``newton`` Newton steps on the unnormalised cubic, and deflated: the other
    two are the roots of ``k^2 + e k + f``, from the lower coefficients
    (``f = -d/(a r)``, ``e = (f - c/a)/r``; stable when ``r`` is not the
    smallest root, ``|r|^3 >= |d/a|``) or else from the upper ones
    (``e = b/a + r``, ``f = c/a + r e``; the one-real-root case with a complex
    pair larger than ``r``), solved cancellation-free and polished by ``newton``
    Newton steps on the cubic. Where ``b/a`` etc. overflow, or ``r`` is not
    finite, or ``a == 0``, the quadratic ``b k^2 + c k + d`` is used (its
    roots are the cubic's finite ones in that limit; ``a == b == 0``: linear).
    Used by ``max_stable_K_p`` on the Hurwitz determinant ``Delta3(K_p)``.
    """
    r, e, f, ok = _cubic_dominant(a, b, c, d, newton)
    q = _quadratic_real_roots(jnp.ones_like(e), e, f)
    out = (r, _polish3(a, b, c, d, q[0], newton), _polish3(a, b, c, d, q[1], newton))
    # degenerate / overflowing cubic: b k^2 + c k + d
    ql = _quadratic_real_roots(b, c, d)
    return fused(
        (
            jnp.where(ok, out[0], ql[0]),
            jnp.where(ok, out[1], ql[1]),
            jnp.where(ok, out[2], jnp.inf),
        )
    )


def _polish3(a, b, c, d, z, newton):
    for _ in range(newton):
        f = ((a * z + b) * z + c) * z + d
        df = (3.0 * a * z + 2.0 * b) * z + c
        step = _safe_div(f, df)
        z = z - jnp.where(jnp.isfinite(step), step, 0.0)
    return z


def _cubic_dominant(a, b, c, d, newton):
    """The dominant real root ``r`` of ``a k^3 + b k^2 + c k + d`` (polished)
    and the deflated monic quadratic ``k^2 + e k + f``, with ``ok`` false
    where the cubic is degenerate or overflows (see :func:`_cubic_real_roots`)."""
    cubic = a != 0
    a_ = jnp.where(cubic, a, 1.0)
    ia = 1.0 / a_  # one division, not three (the roots are Newton-polished on the unnormalised cubic)
    A, B, C = b * ia, c * ia, d * ia
    P = B - A * A / 3.0
    Q = 2.0 * A**3 / 27.0 - A * B / 3.0 + C
    disc = (Q / 2.0) ** 2 + (P / 3.0) ** 3
    three = disc <= 0
    sq = jnp.sqrt(jnp.where(three, 0.0, disc))
    U = -jnp.where(Q >= 0, 1.0, -1.0) * _cbrt(jnp.abs(Q) / 2.0 + sq)
    x1 = U - _safe_div(P, 3.0 * U)
    m = jnp.sqrt(jnp.maximum(-P / 3.0, 0.0))
    ct = _cos_acos_third(jnp.clip(_safe_div(-Q / 2.0, m**3), -1.0, 1.0))
    st = jnp.sqrt(jnp.maximum(1.0 - ct * ct, 0.0))
    h = 0.8660254037844386 * st  # sqrt(3)/2 sin(t): cos(t -+ 2 pi/3) = -cos(t)/2 +- that
    sh = A / 3.0
    # three real roots 2m cos(t - 2 pi j/3) - sh; the dominant one has the
    # largest |.|, i.e. the cosine term of the sign opposite to sh
    t_hi = 2.0 * m * ct - sh
    t_lo = m * (-ct - 2.0 * h) - sh
    t_dom = jnp.where(jnp.abs(t_hi) >= jnp.abs(t_lo), t_hi, t_lo)
    r = _polish3(a, b, c, d, jnp.where(three, t_dom, x1 - sh), newton)
    # deflation a (k - r)(k^2 + e k + f)
    back = (r != 0) & (jnp.abs(r) * r * r >= jnp.abs(C))  # |r| >= |C|^(1/3), no cube root
    ir = 1.0 / jnp.where(r != 0, r, 1.0)
    f_b = -C * ir
    e_b = (f_b - B) * ir
    e_f = A + r
    f_f = B + r * e_f
    e = jnp.where(back, e_b, e_f)
    f = jnp.where(back, f_b, f_f)
    ok = cubic & jnp.isfinite(r) & jnp.isfinite(e) & jnp.isfinite(f)
    return r, e, f, ok


def cubic_roots(a, b, c, d, newton: int = 2):
    """All three roots of the real cubic ``a k^3 + b k^2 + c k + d`` as
    ``(re, im)``, two lists of 3 scalars; a root lost to a degree drop is
    ``inf``. The dominant real root and the deflated quadratic of
    :func:`_cubic_real_roots` (accurate when the roots span decades), the
    quadratic's roots in closed form, real or a conjugate pair
    (:func:`quadratic_roots`; a real pair is Newton-polished on the cubic).
    Where the cubic degenerates (``a == 0``, or overflow), the roots of
    ``b k^2 + c k + d`` (linear if ``b == 0``). Not differentiable (used on
    ``stop_gradient`` inputs: callers polish what they keep)."""
    r, e, f, ok = _cubic_dominant(a, b, c, d, newton)
    re1, im1, re2, im2 = quadratic_roots(e, f)
    real = im1 == 0
    re1 = jnp.where(real, _polish3(a, b, c, d, re1, newton), re1)
    re2 = jnp.where(real, _polish3(a, b, c, d, re2, newton), re2)
    # degenerate: b k^2 + c k + d, monic after one division; linear where b == 0
    quad = b != 0
    ib = 1.0 / jnp.where(quad, b, 1.0)
    l1, li1, l2, li2 = quadratic_roots(c * ib, d * ib)
    lin = jnp.where(c != 0, -d / jnp.where(c != 0, c, 1.0), jnp.inf)
    inf = jnp.full_like(r, jnp.inf)
    zero = jnp.zeros_like(r)
    re = [
        jnp.where(ok, r, jnp.where(quad, l1, lin)),
        jnp.where(ok, re1, jnp.where(quad, l2, inf)),
        jnp.where(ok, re2, inf),
    ]
    im = [
        jnp.where(ok, zero, jnp.where(quad, li1, zero)),
        jnp.where(ok, im1, jnp.where(quad, li2, zero)),
        jnp.where(ok, im2, zero),
    ]
    return fused((re, im))


def _quadratic_real_roots(a, b, c):
    # real roots of a k^2 + b k + c (a may be 0, then the linear root); non-real -> inf
    disc = b * b - 4.0 * a * c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    q = -0.5 * (b + jnp.where(b >= 0, 1.0, -1.0) * sq)
    lin = jnp.where(b != 0, -c / jnp.where(b != 0, b, 1.0), jnp.inf)
    r1 = jnp.where(a != 0, q / jnp.where(a != 0, a, 1.0), lin)
    r2 = jnp.where((q != 0) & (a != 0), c / jnp.where(q != 0, q, 1.0), jnp.inf)
    bad = (disc < 0) & (a != 0)
    return jnp.where(bad, jnp.inf, r1), jnp.where(bad, jnp.inf, r2)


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


def _closed_form(c3, c2, c1, c0):
    """Descartes/Ferrari factors of monic ``t^4 + c3 t^3 + c2 t^2 + c1 t + c0``."""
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
    return 2.0 * sh + u, sh * sh + u * sh + v, 2.0 * sh - u, sh * sh - u * sh + w


def _refits(a1, b1, a2, b2, cs):
    """The factorisation itself, and each factor kept with its partner refitted
    from the upper (``c3, c2``) or the lower (``c1, c0``) coefficients
    (Strobach 2010, sec. 3): a factor the closed form got right then fixes the
    other even when the other lost all its digits to cancellation."""
    c3, c2, c1, c0 = cs
    out = [(a1, b1, a2, b2)]
    for A, Bq in ((a1, b1), (a2, b2)):
        iB = _safe_div(1.0, Bq)  # one division for the two quotients
        B_lo = c0 * iB
        out.append((A, Bq, (c1 - A * B_lo) * iB, B_lo))
        A_up = c3 - A
        out.append((A, Bq, A_up, c2 - Bq - A * A_up))
    return out


def _splits(cs):
    """Factorisations read off the coefficients when the roots fall into groups
    of very different moduli (the Newton polygon of ``log|c_k|``, Bini 1996):
    two large and two small roots, ``(t^2 + c3 t + c2)(t^2 + (c1/c2) t + c0/c2)``;
    one large, two middle and one small, ``(t + c3)(t + c0/c1)`` times
    ``t^2 + (c2/c3) t + c1/c3``. Each is exact to first order in the ratio of
    the groups' moduli, so Newton then converges in a few steps where the
    closed form, forward and reverse, has lost the middle roots to cancellation
    (poles spanning ~13 decades, or a root at 0)."""
    c3, c2, c1, c0 = cs
    i2, i3, i1 = _safe_div(1.0, c2), _safe_div(1.0, c3), _safe_div(1.0, c1)
    small = c0 * i1
    out = []
    for f in ((c3, c2, c1 * i2, c0 * i2), (c3 + small, c3 * small, c2 * i3, c1 * i3)):
        # one Newton step before the selection: a split is only first-order
        # accurate, and a candidate of smaller initial backward error can be
        # one whose Newton steps then stall (two close roots in different
        # factors), e.g. roots 4e5, 18.4, 17.9, 1e-8
        d = _factor_solve(*f, *_residual(*f, *cs))
        out.append(tuple(x + dx for x, dx in zip(f, d, strict=True)))
    return out


def quartic_factors(a4, a3, a2, a1, a0, iters: int = 3) -> QuadFactors:
    """Real quadratic factors of ``a4 s^4 + ... + a0`` (see :func:`_quartic_factors`).

    Differentiable (``jax.grad``, ``jax.jacfwd``) by implicit differentiation:
    the factors satisfy ``a4 prod(factors) = a``, so their tangent solves
    ``J d(factors) = d(a / a4)`` with ``J`` the Jacobian of the product (the
    closed-form solve of the Newton step). The solver's scalings, bit tricks
    and candidate selection are then never differentiated. Where the factors
    share a root (``J`` singular) the tangent is 0; the roots are not
    differentiable there."""
    return QuadFactors(*_quartic_factors_diff(iters, a4, a3, a2, a1, a0))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _quartic_factors_diff(iters, a4, a3, a2, a1, a0):
    return tuple(_quartic_factors(a4, a3, a2, a1, a0, iters))


@_quartic_factors_diff.defjvp
def _quartic_factors_jvp(iters, primals, tangents):
    a4, a3, a2, a1, a0 = primals
    f = _quartic_factors_diff(iters, *primals)
    da4, da3, da2, da1, da0 = tangents
    ia4 = 1.0 / a4
    # tangent of the monic coefficients b_k = a_k / a4
    db = [(dak - ak * ia4 * da4) * ia4 for ak, dak in ((a3, da3), (a2, da2), (a1, da1), (a0, da0))]
    return f, _factor_solve(*f, *db)


def _quartic_factors(a4, a3, a2, a1, a0, iters: int = 3) -> QuadFactors:
    """Real quadratic factors of ``a4 s^4 + a3 s^3 + a2 s^2 + a1 s + a0``
    (real scalars, ``a4 != 0``). See the module docstring for the method.

    Initial factorisation: the closed form applied to the quartic (accurate for
    the roots of large modulus) and to its reverse ``t^4 p(1/t)`` (accurate for
    the small ones), each with the refits of :func:`_refits`; of these ten
    candidates the one of least backward error starts the Newton steps. With
    the reverse the failure rate on quartics whose roots span 1e-3..1e6 (both
    half planes) drops from ~5 % to 0 in 3000 (``tests/test_roots.py``).
    """
    ia4 = 1.0 / a4
    b3, b2, b1, b0 = a3 * ia4, a2 * ia4, a1 * ia4, a0 * ia4
    # rho: the power of two just above max(|b3|, |b2|^(1/2), |b1|^(1/3),
    # |b0|^(1/4)) (|b1|^(1/3) rounded up to a power of two from its exponent:
    # no cube root), so the scaling below is exact
    dt = jnp.result_type(b1)
    _, e1 = jnp.frexp(jnp.abs(b1))
    # ceil(e1 / 3) in float arithmetic (margin 1/6; an integer floor-divide
    # compiles to separate, unvectorised kernels on XLA CPU)
    r1 = pow2(jnp.floor((e1.astype(dt) + 2.5) * (1.0 / 3.0)).astype(jnp.int32), dt)
    bound = jnp.maximum(
        jnp.maximum(jnp.abs(b3), jnp.sqrt(jnp.abs(b2))),
        jnp.maximum(jnp.where(b1 != 0, r1, 0.0), jnp.sqrt(jnp.sqrt(jnp.abs(b0)))),
    )
    _, e = jnp.frexp(bound)
    rho, inv = pow2(e, dt), pow2(-e, dt)
    inv2 = inv * inv
    cs = (b3 * inv, b2 * inv2, b1 * inv2 * inv, b0 * inv2 * inv2)
    # reverse: roots 1/t, monic after dividing by c0 (c0 = 0 leaves garbage
    # candidates that the backward-error selection discards)
    ic0 = _safe_div(1.0, cs[3])
    weights = tuple(1.0 / (jnp.abs(ck) + 1e-300) for ck in cs)
    # one kernel for the scaled coefficients and their reciprocals: XLA does
    # not duplicate divisions into several consumers, so without this each
    # became a kernel of its own (7 fewer kernels per block in analyze)
    cs, rho, ic0, weights = fused((cs, rho, ic0, weights))
    c3, c2, c1, c0 = cs
    cands = _refits(*_closed_form(*cs), cs)
    g1, h1, g2, h2 = _closed_form(c1 * ic0, c2 * ic0, c3 * ic0, ic0)
    # factor t'^2 + g t' + h of the reverse is t^2 + (g/h) t + 1/h here
    ih1, ih2 = _safe_div(1.0, h1), _safe_div(1.0, h2)
    cands += _refits(g1 * ih1, ih1, g2 * ih2, ih2, cs)
    cands += _splits(cs)
    best = cands[0]
    err = _backward_error(_residual(*best, *cs), weights)
    for cand in cands[1:]:
        e = _backward_error(_residual(*cand, *cs), weights)
        m = e < err
        best = tuple(jnp.where(m, x, y) for x, y in zip(cand, best, strict=True))
        err = jnp.where(m, e, err)
    al1, be1, al2, be2 = best
    for _ in range(iters):
        al1, be1, al2, be2, err = _newton_factors(al1, be1, al2, be2, err, cs, weights)
    # one fusion for the four factors (rtobjax.fusion): without it XLA's CPU
    # backend recomputes the whole factorisation once per consumer
    rho2 = rho * rho
    return QuadFactors(*fused((al1 * rho, be1 * rho2, al2 * rho, be2 * rho2)))


def _residual(a1, b1, a2, b2, c3, c2, c1, c0):
    # (t^2 + a1 t + b1)(t^2 + a2 t + b2) - (t^4 + c3 t^3 + c2 t^2 + c1 t + c0)
    return (
        c3 - (a1 + a2),
        c2 - (b1 + b2 + a1 * a2),
        c1 - (a1 * b2 + a2 * b1),
        c0 - b1 * b2,
    )


def _backward_error(res, inv):
    # coefficient-wise relative backward error: small coefficients fix small
    # roots, so an absolute measure would not see them (inv = 1/|c_k|, precomputed)
    err = 0.0
    for rk, ik in zip(res, inv, strict=True):
        err = err + jnp.abs(rk) * ik
    return jnp.where(jnp.isfinite(err), err, jnp.inf)


def _newton_factors(a1, b1, a2, b2, err, cs, inv):
    """One safeguarded Newton step on the factorisation; ``err`` is the
    backward error of the current factors, returned updated."""
    r1, r2, r3, r4 = _residual(a1, b1, a2, b2, *cs)
    d1, e1, d2, e2 = _factor_solve(a1, b1, a2, b2, r1, r2, r3, r4)
    n1, m1, n2, m2 = a1 + d1, b1 + e1, a2 + d2, b2 + e2
    # safeguard: an ill-conditioned Jacobian (nearly shared roots) can throw the
    # step far off; keep it only if it does not raise the backward error
    e = _backward_error(_residual(n1, m1, n2, m2, *cs), inv)
    better = e <= err
    return (
        jnp.where(better, n1, a1),
        jnp.where(better, m1, b1),
        jnp.where(better, n2, a2),
        jnp.where(better, m2, b2),
        jnp.minimum(e, err),
    )


def _factor_solve(a1, b1, a2, b2, r1, r2, r3, r4):
    """The change ``(d al1, d be1, d al2, d be2)`` of the factors that changes
    the monic product's coefficients ``(c3, c2, c1, c0)`` by ``(r1..r4)`` to
    first order: the Jacobian of the product solved in closed form (sympy);
    its determinant is the resultant of the two factors (0 where they share a
    root: the change is then 0, not inf)."""
    det = a1 * a1 * b2 - a1 * a2 * b1 - a1 * a2 * b2 + a2 * a2 * b1 + (b1 - b2) ** 2
    x1 = (
        a1 * a1 * b2 * r1
        - a1 * a2 * b1 * r1
        - a1 * b2 * r2
        + a1 * r4
        + a2 * b1 * r2
        - a2 * r4
        + b1 * b1 * r1
        - b1 * b2 * r1
        - b1 * r3
        + b2 * r3
    )
    y1 = (
        a1 * a1 * r4
        - a1 * a2 * r4
        + a1 * b1 * b2 * r1
        - a1 * b1 * r3
        - a2 * b1 * b1 * r1
        + a2 * b1 * r3
        + b1 * b1 * r2
        - b1 * b2 * r2
        - b1 * r4
        + b2 * r4
    )
    y2 = (
        -a1 * a2 * r4
        - a1 * b2 * b2 * r1
        + a1 * b2 * r3
        + a2 * a2 * r4
        + a2 * b1 * b2 * r1
        - a2 * b2 * r3
        - b1 * b2 * r2
        + b1 * r4
        + b2 * b2 * r2
        - b2 * r4
    )
    idet = _safe_div(1.0, det)
    x1 = x1 * idet
    return x1, y1 * idet, r1 - x1, y2 * idet


def quartic_roots(a4, a3, a2, a1, a0, iters: int = 3):
    """The four roots of a real quartic as a (4,) complex array, sorted by
    descending real part (ties: ascending imaginary part)."""
    f = quartic_factors(a4, a3, a2, a1, a0, iters=iters)
    re1, im1, re2, im2 = quadratic_roots(f.al1, f.be1)
    re3, im3, re4, im4 = quadratic_roots(f.al2, f.be2)
    z = jnp.stack([re1 + 1j * im1, re2 + 1j * im2, re3 + 1j * im3, re4 + 1j * im4])
    key = jnp.lexsort((jnp.imag(z), -jnp.real(z)))
    return z[key]


def quartic_dominant(a4, a3, a2, a1, a0, iters: int = 3):
    """``(spectral_abscissa, damping_ratio, natural_frequency)`` of a real
    quartic's roots, from its two quadratic factors
    (:func:`quartic_factors`): the largest real part, the least damping
    ``-Re z / |z|`` over the roots (``-sign(Re z)`` for ``z = 0``), and the
    modulus of the root with the largest real part. A complex pair shares
    its modulus ``sqrt(be)`` and damping ``-re / sqrt(be)``; a real root has
    modulus ``|re|`` and damping ``-sign(re)`` (what ``-re / |re|`` rounds
    to): one square root and one division per factor."""
    f = quartic_factors(a4, a3, a2, a1, a0, iters=iters)
    best_re, zeta, wn = -jnp.inf, jnp.inf, jnp.nan
    for al, be in ((f.al1, f.be1), (f.al2, f.be2)):
        re1, im1, re2, _ = quadratic_roots(al, be)
        cplx = im1 != 0
        m_c = jnp.sqrt(jnp.abs(be))
        z_c = jnp.where(m_c > 0, -re1 / jnp.where(m_c > 0, m_c, 1.0), 0.0)
        for re in (re1, re2):
            mod = jnp.where(cplx, m_c, jnp.abs(re))
            z = jnp.where(cplx, z_c, -jnp.sign(re))
            zeta = jnp.minimum(zeta, z)
            wn = jnp.where(re > best_re, mod, wn)
            best_re = jnp.maximum(best_re, re)
    return best_re, zeta, wn
