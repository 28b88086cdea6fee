"""Stability report of any loop through its state space (degree-n numerics).

Per point: the closed-loop matrix ``A`` of :func:`rtobjax.loops.closed_loop`,
its characteristic polynomial ``c`` (:func:`rtobjax.numerics.polynomial.charpoly`,
or the loop's closed form where it gives one), the Routh-Hurwitz verdict and
``marginal`` flag (:func:`~rtobjax.numerics.polynomial.routh`, relative
tolerance ``MARGINAL_RTOL = 1e-9``), the poles (Aberth-Ehrlich,
:func:`rtobjax.numerics.polyroots.roots`), the zeros of ``tau_ext_hat /
tau_cmd`` and the exact gain limit.

``max_stable_K_p``: the coefficients of a loop whose state matrix is affine
in its gain ``K`` are affine in ``K`` when ``dA/dK`` has rank one (a gain on
one scalar error, as every built-in loop has); :func:`check_affine` tests it
on the loop. ``c(K) = p + K q`` with ``p = c(0)`` and ``q`` from ``c`` at two
gains (:func:`gain_polys`); the limit is then
:func:`rtobjax.numerics.polyroots.max_stable_gain`.

``minimum_phase``: all zeros of ``tau_ext_hat / tau_cmd`` in the open left
half plane, by the Routh-Hurwitz test of the numerator
(:func:`~rtobjax.numerics.polynomial.ss_numerator`) after its leading
coefficients that are zero up to rounding are dropped: a coefficient is
dropped when it is below ``ZERO_RTOL = 1e-10`` of the largest coefficient
after scaling ``s`` by the poles' geometric-mean modulus, rounded to a power
of two (a zero that far out is at infinity to working precision).

Sparsity: the determinants behind ``c``, ``q`` and the numerators read the
loop's static pattern of structural non-zeros
(:func:`rtobjax.loops.base.structure`) and are expanded over it where that
is cheap (:mod:`rtobjax.numerics.minors`). A loop whose state space uses
non-analytic operations (``max``, ``abs``, a ``where`` on a traced value)
gets its pattern checked at each point (:func:`off_structure`); a point
where it fails is reported invalid, never computed with a wrong pattern.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.errors import InputError
from rtobjax.loops.base import Loop, state_space, structure
from rtobjax.numerics.bits import exponent, pow2
from rtobjax.numerics.fusion import fused
from rtobjax.numerics.polynomial import charpoly, routh, routh_stable, ss_numerator
from rtobjax.numerics.polyroots import max_stable_gain, roots
from rtobjax.numerics.roots import pow2_below_inverse, quartic_dominant

__all__ = [
    "char_poly",
    "analyze_point",
    "routh_point",
    "poles_point",
    "zeros_point",
    "gain_polys",
    "structural_zeros",
    "check_affine",
    "off_structure",
    "pattern_holds",
    "ZERO_RTOL",
]

ZERO_RTOL = 1e-10
#: relative rounding level below which a coefficient of P is taken as 0
GAIN_RTOL = 1e-13


def char_poly(loop: Loop, p, closed_form: bool = True):
    """``(n+1,)`` descending coefficients of the loop's characteristic
    polynomial at one point (leading coefficient > 0): the loop's closed form
    where it has one and ``closed_form``, else that of the state matrix."""
    if closed_form and loop.char_poly is not None:
        return jnp.asarray(loop.char_poly(p))
    A = state_space(loop, p)[0]
    return charpoly(A)


def _with_gain(loop: Loop, p, k):
    return p._replace(**{loop.gain: k})


def _rank_one(M, pattern):
    """``(u, v)`` with ``M = u v^T`` for a rank-one ``M`` (n, n) whose
    structural non-zeros are ``pattern`` (static bool (n, n)): the column and
    the scaled row through its largest entry. The pivot is chosen among the
    pattern's entries by elementwise compares and selects (under ``vmap`` an
    argmax or a sum over the matrix's axes is a reduction over a few elements
    per point, which XLA's CPU backend runs far slower)."""
    n = M.shape[0]
    cand = [(i, j) for i in range(n) for j in range(n) if pattern[i, j]]
    if not cand:
        return jnp.zeros((n,), M.dtype), jnp.zeros((n,), M.dtype)
    best, pick = jnp.abs(M[cand[0]]), jnp.zeros((), jnp.int32)
    for k, ij in enumerate(cand[1:], 1):
        better = jnp.abs(M[ij]) > best
        best, pick = jnp.where(better, jnp.abs(M[ij]), best), jnp.where(better, k, pick)
    rows, cols = {i for i, _ in cand}, {j for _, j in cand}

    def select(vals):  # the value of the picked candidate
        out = vals[0]
        for k, v in enumerate(vals[1:], 1):
            out = jnp.where(pick == k, v, out)
        return out

    piv = select([M[ij] for ij in cand])
    zero = jnp.zeros((), M.dtype)
    u = [select([M[r, j] for _, j in cand]) if r in rows else zero for r in range(n)]
    row = [select([M[i, c] for i, _ in cand]) if c in cols else zero for c in range(n)]
    inv = jnp.where(piv != 0, 1.0 / jnp.where(piv != 0, piv, 1.0), 0.0)
    return jnp.stack(u), jnp.stack([x * inv for x in row])


def gain_polys(loop: Loop, p, closed_form: bool = True):
    """See :func:`gain_polys_raw`; a coefficient of ``P`` below ``GAIN_RTOL``
    of ``|P + K1 Q|`` at ``K1 = max(K, 1)`` is rounding and set to 0: a
    structural zero (``P``'s constant term when the loop has an integrator at
    ``K = 0``) must stay 0, or its spurious sign would change the verdict
    near ``K = 0``."""
    P, Q = gain_polys_raw(loop, p, closed_form)
    return structural_zeros(P, Q, getattr(p, loop.gain)), Q


def structural_zeros(P, Q, k):
    """``P`` with each coefficient at most ``GAIN_RTOL`` of ``|P + K1 Q|``,
    ``K1 = max(k, 1)``, set to 0 (see :func:`gain_polys`)."""
    return jnp.where(jnp.abs(P) <= GAIN_RTOL * jnp.abs(P + jnp.maximum(k, 1.0) * Q), 0.0, P)


def gain_polys_raw(loop: Loop, p, closed_form: bool = True):
    """``(P, Q)`` with ``c(K) = P + K Q`` (the loop's gain ``K``), each (n+1,).

    With the loop's closed-form polynomial: from ``c`` at two exact powers of
    two. Else from the state matrix ``A(K) = A0 + K u v^T`` (the gain on one
    scalar error: ``dA/dK`` has rank one, :func:`check_affine`):
    ``det(sI - A0 - K u v^T) = det(sI - A0) - K v^T adj(sI - A0) u``, so
    ``P = charpoly(A0)`` and ``Q = -ss_numerator(A0, u, v)`` (one determinant
    each; no difference of two polynomials, whose rounding would swamp the
    small coefficients of ``Q``)."""
    k = getattr(p, loop.gain)
    if closed_form and loop.char_poly is not None:
        k1 = 1.0 / pow2_below_inverse(jnp.maximum(k, 1.0))
        c1 = char_poly(loop, _with_gain(loop, p, k1), closed_form)
        c2 = char_poly(loop, _with_gain(loop, p, 2.0 * k1), closed_form)
        Q = (c2 - c1) / k1
        P = 2.0 * c1 - c2
    else:
        A0 = state_space(loop, _with_gain(loop, p, jnp.zeros_like(k)))[0]
        A1 = state_space(loop, _with_gain(loop, p, jnp.ones_like(k)))[0]
        st = structure(loop)
        u, v = _rank_one(A1 - A0, st.dA)
        P = charpoly(A0, pattern=st.A0)
        Q = -ss_numerator(A0, u, v, pattern=(st.A0, st.dA.any(1), st.dA.any(0), False))
    return P, Q


#: ``A(1) - A(0)`` off the gain's pattern is rounding below this, relative to
#: the entries: XLA may round the same expression differently at the two gains
OFF_RTOL = 1e-12


def off_structure(loop: Loop, p, rows=(0,)):
    """True where the loop's closed-loop matrices at this point have a
    non-zero entry outside :func:`~rtobjax.loops.base.structure` where the
    sparse determinants read them (the point is then flagged invalid):
    ``A`` at the gain 0 and at the point's gain, ``b`` and the rows ``rows``
    of ``C`` and ``d`` (indices into the loop's outputs) must be exactly 0
    outside their patterns, and ``A(1) - A(0)`` (the gain's rank-one factor)
    within ``OFF_RTOL`` of ``|A(0)| + |A(1)|`` outside the gain's pattern."""
    st = structure(loop)
    k = getattr(p, loop.gain)
    A0 = state_space(loop, _with_gain(loop, p, jnp.zeros_like(k)))[0]
    A1 = state_space(loop, _with_gain(loop, p, jnp.ones_like(k)))[0]
    A, b, C, d = state_space(loop, p)
    dA = jnp.abs(A1 - A0) - OFF_RTOL * (jnp.abs(A0) + jnp.abs(A1))
    pairs = [(A0, st.A0), (A, st.A), (b, st.b)] + [(C[i], st.C[i]) for i in rows] + [(d[i], st.d[i]) for i in rows]
    # elementwise ors: one XLA fusion (a reduction over a stack of them is a
    # concatenation the CPU backend materialises first)
    off = [x.reshape(-1)[i] != 0 for x, pat in pairs for i in np.flatnonzero(~np.reshape(pat, -1))]
    off += [dA.reshape(-1)[i] > 0 for i in np.flatnonzero(~np.reshape(st.dA, -1))]
    return functools.reduce(jnp.logical_or, off, jnp.array(False))


def pattern_holds(loop: Loop, p, closed_form: bool = True, rows=(0,)):
    """False where a sparse determinant of :func:`gain_polys_raw` or
    :func:`output_numerators` (outputs ``rows``) would read this point's
    state space through a pattern that does not hold there
    (:func:`off_structure`); True without a check where no determinant reads
    the state space or the loop's state space is analytic (its pattern then
    holds everywhere, with probability one)."""
    if closed_form and loop.char_poly is not None and loop.fast_path("numerators") is not None:
        return jnp.array(True)
    if structure(loop).analytic:
        return jnp.array(True)
    return ~off_structure(loop, p, rows)


def check_affine(loop: Loop, samples: int = 4, rtol: float = 1e-8) -> None:
    """Raise :class:`InputError` unless the loop's characteristic polynomial
    is affine in its gain (checked at the default point and at gains over
    decades around it: ``c(K) = P + K Q`` to ``rtol`` relative to ``|P| + K |Q|``)."""
    p = loop.params()
    P, Q = (np.asarray(x) for x in gain_polys(loop, p))
    for k in np.geomspace(1e-2, 1e4, samples) * max(float(getattr(p, loop.gain)), 1.0):
        c = np.asarray(char_poly(loop, _with_gain(loop, p, k)))
        err = np.abs(c - (P + k * Q))
        if np.any(err > rtol * (np.abs(P) + k * np.abs(Q)) + 1e-300):
            raise InputError(
                f"loop {loop.name}: its characteristic polynomial is not affine in the gain {loop.gain} "
                "(max_stable_K_p needs the gain on one scalar error: dA/dK of rank one)",
                field=loop.gain,
            )


def output_numerators(loop: Loop, p, c, rows=(0, 1), closed_form: bool = True) -> list:
    """Numerators ``N_i`` ((n+1,) descending) of ``outputs[i] / tau_cmd =
    N_i / (c / c[0])`` for each ``i`` in ``rows``, at one point; ``c`` the
    loop's characteristic polynomial (:func:`char_poly`). The loop's closed
    form (its ``"numerators"`` fast path, over ``c``) where it has one and
    ``closed_form``, else :func:`~rtobjax.numerics.polynomial.ss_numerator`
    of the closed state space (one Hessenberg reduction per output)."""
    fast = loop.fast_path("numerators") if closed_form and loop.char_poly is not None else None
    if fast is not None:
        N = fast(p)
        return [N[i] / c[0] for i in rows]
    A, b, C, d = state_space(loop, p)
    st = structure(loop)
    return [ss_numerator(A, b, C[i], d[i], pattern=(st.A, st.b, st.C[i], st.d[i])) for i in rows]


def _scaled(num, c):
    """``num[k] rho^(n-k)``, ``rho`` the power of two nearest the poles'
    geometric-mean modulus ``|c_n / c_0|^(1/n)`` (within a factor 2^(1/2 + 1/n);
    from the exponent bits: a float64 power is two scalar libm calls on XLA
    CPU); ``rho = 1`` where ``c_n / c_0`` is 0 or not finite."""
    n = len(num) - 1
    ratio = jnp.abs(c[n] / c[0])
    ok = jnp.isfinite(ratio) & (ratio > 0)
    e = exponent(jnp.where(ok, ratio, 1.0))
    # round(e / n) by integer arithmetic (floor division rounds toward -inf)
    k = jnp.where(ok, (2 * e + n) // (2 * n), 0)
    return [num[j] * pow2(k * (n - j), c.dtype) for j in range(n + 1)]


def _zeros_lhp(num, c):
    """Routh test of the numerator with leading near-zero coefficients dropped
    (see the module docstring)."""
    n = num.shape[0] - 1
    # the numerator and c in one kernel, computed once: each Routh test below
    # would otherwise recompute them (XLA CPU duplicates shared producers)
    num, c = fused((num, c))
    num = [num[k] for k in range(n + 1)]
    w = [jnp.abs(x) for x in _scaled(num, c)]
    big = functools.reduce(jnp.maximum, w)
    # the first kept coefficient (a sum of masks, not argmax: elementwise)
    lead, run = jnp.zeros((), jnp.int32), jnp.ones((), bool)
    for k in range(n):
        run = run & ~(w[k] > ZERO_RTOL * big)
        lead = lead + run
    lead, *num = fused([lead] + num)
    num = jnp.stack(num)
    ok = jnp.array(False)
    for j in range(n):  # degree n - j numerator
        sub = num[j:]
        sgn = jnp.sign(sub[0])
        # one zero -b/a: in the open left half plane iff a, b share their sign
        # the verdict alone (routh's, bit for bit) without routh's marginal band
        st = (sub[0] * sub[1] > 0) if n - j == 1 else routh_stable(sub * sgn)
        ok = jnp.where(lead == j, st, ok)
    # a numerator with only a constant left has no finite zeros
    return jnp.where(lead == n, jnp.abs(num[n]) > 0, ok)


def analyze_point(p, loop: Loop, closed_form: bool = True) -> dict[str, jnp.ndarray]:
    """The generic stability report of one point (scalar fields): ``stable``,
    ``spectral_abscissa`` [1/s], ``damping_ratio``, ``natural_frequency``
    [rad/s], ``marginal``, ``max_stable_K_p``, ``first_unstable_K_p``,
    ``minimum_phase``, ``valid``. ``closed_form=False`` ignores the loop's
    closed-form polynomial (the state-space path throughout). Invalid points give NaN and ``False``,
    never an exception."""
    valid = loop.valid(p)
    q = jax.tree.map(lambda v: jnp.where(valid, v, 1.0), p)  # keep the numerics finite
    # the determinants below expand the state space over its static pattern
    valid = valid & pattern_holds(loop, q, closed_form)
    P0, Q = gain_polys_raw(loop, q, closed_form)
    if closed_form and loop.char_poly is not None:
        c = char_poly(loop, q, closed_form)
    else:
        # c(K) = P + K Q from the two determinants the gain limit needs anyway
        # (no third reduction of A); P unrounded here, see gain_polys
        c = P0 + getattr(q, loop.gain) * Q
    r = routh(c)
    if c.shape[-1] == 5:
        # a quartic (c[0] > 0: monic, or the loop's positive multiple) splits
        # into two quadratics in closed form, polished by Newton steps
        # (rtobjax.numerics.roots): ~10x cheaper than the Aberth iteration
        abscissa, zeta, wn = quartic_dominant(*c, iters=3)
    else:
        re, im = roots(c)
        re, im = [re[k] for k in range(re.shape[0])], [im[k] for k in range(im.shape[0])]
        mag = [jnp.sqrt(x * x + y * y) for x, y in zip(re, im)]
        # a min over the n roots as elementwise minima (a reduction over n
        # elements per point is slow on XLA CPU)
        zeta = functools.reduce(
            jnp.minimum, [jnp.where(m > 0, -x / jnp.where(m > 0, m, 1.0), -jnp.sign(x)) for x, m in zip(re, mag)]
        )
        abscissa, wn = re[0], mag[0]
    P = structural_zeros(P0, Q, getattr(q, loop.gain))
    limits = max_stable_gain(P, Q)
    (num,) = output_numerators(loop, q, c, (0,), closed_form)
    # the zeros' scale |c_n / c_0|^(1/n) is the same for any positive multiple of c
    mp = _zeros_lhp(num, c)
    nan = jnp.nan
    out = {
        "stable": r.stable & valid,
        "spectral_abscissa": jnp.where(valid, abscissa, nan),
        "damping_ratio": jnp.where(valid, zeta, nan),
        "natural_frequency": jnp.where(valid, wn, nan),
        "marginal": r.marginal & valid,
        "max_stable_K_p": jnp.where(valid, limits.sup_stable, nan),
        "first_unstable_K_p": jnp.where(valid, limits.first_unstable, nan),
        "minimum_phase": mp & valid,
        "valid": valid,
    }
    return out


def routh_point(p, loop: Loop) -> dict[str, jnp.ndarray]:
    """The ``routh`` group of one point: ``stable``, ``marginal``, ``valid``."""
    valid = loop.valid(p)
    q = jax.tree.map(lambda v: jnp.where(valid, v, 1.0), p)
    r = routh(char_poly(loop, q))
    return {"stable": r.stable & valid, "marginal": r.marginal & valid, "valid": valid}


def zeros_point(p, loop: Loop, output: str):
    """Zeros of ``output / tau_cmd`` at one point: complex (n,), by descending
    real part; a numerator of lower degree gives ``inf`` for the missing zeros
    (as do leading coefficients below ``ZERO_RTOL`` of the scaled numerator)."""
    A, b, C, d = closed_loop_rows(loop, p, output)
    num = ss_numerator(A, b, C, d)
    c = charpoly(A)
    w = jnp.abs(jnp.stack(_scaled(num, c)))
    num = jnp.where(w > ZERO_RTOL * jnp.max(w), num, 0.0)
    re, im = roots(num)
    return re + 1j * im


def closed_loop_rows(loop: Loop, p, output: str):
    """``(A, b, c, d)`` of the SISO channel ``tau_cmd -> output`` at one point."""
    from rtobjax.loops.base import closed_loop

    cl = closed_loop(loop, p)
    k = loop.signals.index(output)
    return cl.A, cl.b, cl.C[k], cl.d[k]


def poles_point(p, loop: Loop, closed_form: bool = True):
    """Closed-loop poles of one point: complex (n,), by descending real part."""
    re, im = roots(char_poly(loop, p, closed_form))
    return re + 1j * im
