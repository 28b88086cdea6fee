"""Roots of real polynomials and gain limits of affine polynomial families, in pure jnp.

Model-independent numerics for the closed-loop characteristic polynomials of
control loops. Conventions: a polynomial of static degree ``n`` is the array
``c`` of shape (n+1,) in descending order (numpy's ``np.roots``: ``c[0]`` the
leading coefficient, ``c[n]`` the constant term). Every public function works
on ONE point; batch with :func:`jax.vmap`. Python loops run only over the
static degree or fixed iteration counts; the code lowers to elementwise XLA ops
(no ``jnp.linalg``, no LAPACK custom calls, no host callbacks) and is jit-,
vmap- and grad-friendly. Real and imaginary parts are separate float arrays
(XLA's CPU kernels vectorise real arithmetic far better than complex).
Dtype-generic; tuned and tested in float64.

:func:`roots` -- Aberth-Ehrlich simultaneous iteration (Aberth 1973, Ehrlich
1967; initialisation and stopping after Bini, "Numerical computation of
polynomial zeros by means of Aberth's method", Numer. Algorithms 13, 1996):

1. Exact zeros. ``m`` trailing zero coefficients are shifted out: those ``m``
   roots are exactly ``+0.0`` (no iteration touches them). ``l`` leading zero
   coefficients (degree drop) give ``l`` roots reported as ``+inf``.
2. Starting points. The upper convex hull (Newton polygon) of the points
   ``(k, log2|a_k|)`` (``a_k`` the coefficient of ``s^k``) gives each root slot
   ``k`` the radius ``2^-slope`` of the hull over ``[k, k+1]``, computed as a
   min over ``i <= k`` of a max over ``j > k`` of chord slopes (O(n^2), no
   branching; log2 read off the exponent bits to within 0.09, radii rounded to
   powers of two). Slots with equal radius share a circle and are spread over
   it at angles ``2 pi j / m + 2 pi start / n + 0.7`` (Bini's offsets; they
   also break the conjugate symmetry, which a real polynomial would otherwise
   preserve and stall on). This is essential for closed-loop polynomials whose
   roots span 10+ decades (e.g. -5.8e7, -2.37, -0.825, -1.1e-6 in one quartic).
3. Scaling. ``s = 2^e t`` with ``2^e`` the largest starting radius, and the
   coefficients divided by a power of two that puts the leading one in [1, 2):
   exact, and every iterate then has ``|t| <~ n``, so nothing overflows.
4. Iteration. ``ITERATIONS[n]`` Jacobi sweeps of ``z_i -= w_i``,
   ``w_i = p / (p' - p S_i)``, ``S_i = sum_{j != i} 1/(z_i - z_j)`` (one
   reciprocal per pair, one division per root). ``p`` and ``p'`` come from
   Knuth's evaluation of a real polynomial at a complex point by division by
   ``t^2 - 2 Re(z) t + |z|^2`` (TAOCP vol. 2, 4.6.4): 4 multiply-adds per
   degree, half of complex Horner. A root is frozen (never updated again) once
   its step satisfies ``|w| <= 16 eps |z|``; a non-finite step is skipped.
   Sweep counts: the least count that met the accuracy target below on 1000
   random polynomials per degree, plus 2 (clusters of roots of similar modulus
   converge linearly at first; they set the count, not the typical case,
   which converges in 4-7 sweeps). Over a batch, the last ``_LATE_SWEEPS``
   sweeps run only on the points with a root not yet frozen, gathered, when
   they are at most 1/8 of the batch (else on all of it): frozen roots never
   move, so every point gets the same sweeps, and the same roots, either way.
   Points still not frozen after that (tight clusters, e.g. four real roots
   within 1.6 %) get up to ``2 n`` more sweeps, two at a time until every
   root is frozen: gathered again (at most 1/8 of the batch, the first ones
   where there are more), or all points of a batch below ``_COMPACT_MIN``
   points; a batch whose points all converged skips this stage. Not for
   :func:`raw_roots`, whose callers refine each root on its own condition.
5. Polish. One more Aberth step for every root, unfrozen, and the error
   bound ``b = eps sum|a_k||z|^k / |p'(z)|`` (first-order bound for
   coefficient perturbations of one ulp; Higham, Accuracy and Stability of
   Numerical Algorithms, 2002, sec. 5.1).
6. Real-coefficient symmetry. Each root is averaged with the conjugate of the
   root nearest to its own conjugate (itself for a root near the real axis:
   its imaginary part becomes exactly 0), when that distance is within
   ``90 sqrt(b^2 + (eps |z|)^2)``. A real root within its bound of the axis
   so comes out with ``im == 0`` exactly, and a pair comes out as exact
   conjugates. Two real roots closer than their error bounds may come out as
   a conjugate pair, which is as accurate.
7. Sorting: descending real part, ties by descending imaginary part
   (Batcher's odd-even merge network, unrolled: compares and selects only).

Accuracy (float64, see tests/test_polyroots.py): on random polynomials of
degree 2..12 built from random real roots and conjugate pairs whose moduli
span up to 13 decades, with exact zero roots mixed in, every root is within
``max(1e-9 |r|, 100 b(r))`` of the 50-digit root ``r`` (``b`` the bound above,
evaluated at ``r``); measured worst ratio ~2e-3 of that limit over 1000 cases
per degree. Derivatives (:func:`roots` has a custom JVP: implicit
differentiation of ``p(z) = 0``) are those of simple roots, ``dz = -dp(z) /
p'(z)`` with ``dp`` the polynomial of the tangent coefficients; a root with
``p'(z) = 0`` gets a zero tangent. The rule is itself differentiable, so
``jax.hessian`` works; the bit-level power-of-two scalings enter through
``stop_gradient`` (they are exact constant scales).

Speed notes (XLA CPU). XLA has no multi-output loop fusion: each stage's
outputs go through :func:`_fused` (a variadic reduce), stages are cut where a
value would feed more than ``_SINKS`` outputs, and every shared quotient or
square root passes through :func:`_one_use` (see both). The sweep loop runs
two sweeps per trip (the second writes the loop buffers in place, no
copies). Under :func:`jax.vmap`, :func:`roots` (a ``custom_vmap``) runs the
batch in ``_BLOCK``-point pieces so that the loop's working set stays in the
caches, on (n+1, N) coefficient rows with the solver's own elementwise code
(not a batching pass over a one-point trace: tracing is what a warm compile
cache leaves of a kernel's start-up); :func:`roots_of_rows` does the same for
a caller that is vmapped over points and solves several polynomials each.
(XLA splits the loop body's kernels over the cores: a 16384-point degree-6
block took 15.1 ms on one core and 8.0 ms on two, jax 0.10.2.)

:func:`max_stable_gain` -- the Hurwitz verdict of ``c(K) = p + K q`` can only
change at ``K > 0`` where the leading or the constant coefficient vanishes or
where ``c(jw, K) = 0`` for some ``w > 0``. With ``P(jw) = E_p(x) + jw O_p(x)``,
``x = w^2`` (even and odd parts), the last condition is ``E_p + K E_q = 0 =
O_p + K O_q``; eliminating ``K`` leaves ``R(x) = O_p E_q - E_p O_q = 0``
(degree <= n-1; ``w R(w^2) = Im(P conj Q)``), whose positive real roots give
``K = -Re(P conj Q) / |Q|^2`` (the roots of ``R``: the cubic in closed form,
:func:`rtobjax.numerics.roots.cubic_roots`; higher degrees by
:func:`raw_roots`, the Aberth iterates without the final stages). Each
candidate ``(x, K)`` is polished by two Newton steps on the two equations
(kept where they lower the residual) so that cancellation in ``R``'s
coefficients does not limit the accuracy. The candidates are sorted, and one
Routh-Hurwitz test (:func:`rtobjax.numerics.polynomial.routh_stable`) per
interval decides it.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from .bits import exponent as _expo
from .bits import layout as _layout
from .bits import pow2 as _pow2
from .fusion import fused
from .polynomial import routh_stable
from .roots import cubic_roots
from .xpoly import conv, even_odd, polyval_d

__all__ = [
    "GainLimits",
    "ITERATIONS",
    "damping_and_frequency",
    "jw_crossing_poly",
    "jw_crossings",
    "max_stable_gain",
    "raw_roots",
    "raw_roots_of_rows",
    "roots",
    "roots_of_rows",
    "spectral_abscissa",
]

#: Aberth sweeps per degree (see the module docstring, step 4).
ITERATIONS = {1: 4, 2: 10, 3: 12, 4: 14, 5: 14, 6: 14, 7: 16, 8: 16, 9: 18, 10: 18, 11: 20, 12: 20}
_SIGMA = 0.7  # angular offset of the starting circles (Bini 1996)
_BLOCK = 8192  # points per block under vmap
_REAL_TOL = 0.25  # |Im x| / Re x up to which a root x of R is taken as real
_SINKS = 14  # most outputs one fused value may feed (see _fused)
#: degrees whose near-double stage (C') is cut from the polish stage after it:
#: measured per degree (BENCHMARKS.md, 2026-12-22): degree 7 then runs 4-5x
#: faster (0.23 -> 0.9-1.3 M roots/s), 3-6, 8 and 9 are unchanged and 10-12
#: slower (XLA's fusion of the two stages is a heuristic, not a rule)
_CUT_NEAR_DOUBLE = frozenset({7})
#: from this degree up, each Aberth sweep materialises its pair sums before the
#: updates (one fusion, :func:`_fused`), instead of one loop body fusing both:
#: degree 11 0.14 -> 0.28, 12 0.12 -> 0.20, 14 0.012 -> 0.056, 16 0.005 -> 0.034
#: M roots/s, degree 10 slower (0.43 -> 0.32), BENCHMARKS.md, 2026-12-22
_CUT_PAIRS = 11
#: the last sweeps run only on the points not yet converged, gathered, when
#: they are at most 1/_COMPACT of a batch of at least _COMPACT_MIN points
#: (measured on 16384 random points: after all but 6 sweeps, 3.5 % of
#: two_inertia's degree-6 and 4.2 % of filtered8's degree-8 characteristic
#: polynomials have a root not yet frozen, BENCHMARKS.md)
_LATE_SWEEPS = 6
_COMPACT = 8
_COMPACT_MIN = 1024
#: most sweeps after ``ITERATIONS[n]``, ``_EXTRA * n``, for points with a root
#: still not frozen (the gathered late points, and batches below _COMPACT_MIN
#: points): a cluster of four real roots within 1.6 % (degree 8,
#: tests/test_polyroots.py) needs 20 sweeps where 16 meet the target on random
#: polynomials
_EXTRA = 2


def _times_pow2(x, k):
    """``x * 2**k`` for integer ``k`` in twice the exponent range (two exact steps)."""
    h = k >> 1
    return x * _pow2(h, x.dtype) * _pow2(k - h, x.dtype)


def _log2_rough(x):
    """``log2 |x|`` to within 0.09 (the bit pattern read as a number); -4*bias for 0.
    Only for starting points: not differentiated (``stop_gradient``)."""
    itype, bias, mant = _layout(x.dtype)
    b = lax.bitcast_convert_type(jnp.abs(lax.stop_gradient(x)), itype).astype(x.dtype)
    return jnp.where(x == 0, -4.0 * bias, b * (2.0**-mant) - bias)


def _cis(theta):
    """``(cos, sin)`` of ``theta`` in [-pi, pi] to ~3e-5 (half-angle Taylor series)."""
    h = 0.5 * theta
    h2 = h * h
    c = 1 + h2 * (-1 / 2 + h2 * (1 / 24 + h2 * (-1 / 720 + h2 * (1 / 40320))))
    s = h * (1 + h2 * (-1 / 6 + h2 * (1 / 120 + h2 * (-1 / 5040 + h2 * (1 / 362880)))))
    return c * c - s * s, 2 * c * s


def _fused(xs):
    """``xs`` (a list of arrays of one shape) unchanged, computed in one XLA fusion.

    XLA's CPU backend has no multi-output loop fusion: each output of a kernel
    would recompute the work it shares with the others. A variadic ``reduce``
    (``max`` over two copies of each value, bitwise the value itself) is the one
    fusion with several results (:func:`rtobjax.numerics.fusion.fused`, whose
    JVP is the identity, so derivatives of any order pass through). The fusion
    pass still refuses to fuse a value that feeds more than 15 outputs ("code
    duplication too high") and any producer of a divide or sqrt with several
    users, so stages are cut at most ``_SINKS`` outputs wide and every shared
    quotient goes through :func:`_one_use`."""
    if len(xs) < 2:
        return list(xs)
    return list(fused([jnp.asarray(x) for x in xs]))


def _one_use(x):
    """``x >= 0`` through a cheap unary op, so that the divide or sqrt producing
    it has a single user (see :func:`_fused`)."""
    return jnp.maximum(x, 0)


def _batcher_layers(n: int) -> list[list[tuple[int, int]]]:
    """Comparator layers of Batcher's odd-even merge sort for ``n`` keys (the
    network for the next power of two, comparators touching the padding
    dropped: the padding would sort last and never move)."""
    size, layers, p = 1 << max(n - 1, 0).bit_length(), [], 1
    while p < size:
        k = p
        while k >= 1:
            layer = []
            for j in range(k % p, size - k, 2 * k):
                for i in range(min(k, size - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p) and i + j + k < n:
                        layer.append((i + j, i + j + k))
            if layer:
                layers.append(layer)
            k //= 2
        p *= 2
    return layers


def _knuth(h, x, y):
    """``p(z)``, ``p'(z)`` (re, im) of real descending ``h`` at ``z = x + iy`` by
    division by the real quadratic ``t^2 - 2x t + |z|^2`` (Knuth, TAOCP vol. 2,
    sec. 4.6.4): 4 multiply-adds per degree, half of complex Horner."""
    n = len(h) - 1
    if n == 1:
        return h[0] * x + h[1], h[0] * y, h[0] + 0 * x, 0 * x
    r, s = 2 * x, x * x + y * y
    a, b, q = h[0], h[1], [h[0]]
    for k in range(2, n + 1):
        a, b = b + r * a, h[k] - s * a
        q.append(a)
    q = q[: n - 1]  # quotient coefficients, p = (t^2 - r t + s) q + a t + b
    if len(q) == 1:
        qr, qi = q[0] + 0 * x, 0 * x
    else:
        c, d = q[0], q[1]
        for k in range(2, len(q)):
            c, d = d + r * c, q[k] - s * c
        qr, qi = c * x + d, c * y
    return a * x + b, a * y, a - 2 * y * qi, 2 * y * qr


def _abs_horner(h, x, y):
    """``sum |h_k| |z|^k`` (the rounding scale of ``p(z)``)."""
    az = _one_use(jnp.sqrt(x * x + y * y))
    e = jnp.abs(h[0])
    for k in range(1, len(h)):
        e = e * az + jnp.abs(h[k])
    return e


def _pair_sums(zr, zi):
    """``S_i = sum_{j != i} 1 / (z_i - z_j)`` (re, im), one reciprocal per pair."""
    n = len(zr)
    sr, si = [0.0] * n, [0.0] * n
    for i in range(n):
        for j in range(i + 1, n):
            dx, dy = zr[i] - zr[j], zi[i] - zi[j]
            inv = _one_use(1 / (dx * dx + dy * dy))
            tr, ti = dx * inv, dy * inv
            sr[i], si[i], sr[j], si[j] = sr[i] + tr, si[i] - ti, sr[j] - tr, si[j] + ti
    return sr, si


def _aberth(pr, pi, dr, di, sr, si):
    """Aberth correction ``w = p / (p' - p S)`` (re, im): one division."""
    gr = dr - (pr * sr - pi * si)
    gi = di - (pr * si + pi * sr)
    inv = _one_use(1 / (gr * gr + gi * gi))
    return (pr * gr + pi * gi) * inv, (pi * gr - pr * gi) * inv


def _slot(k, act, m, re, im):
    """Root slot ``k`` of the output: the iterate ``(re, im)`` for the ``act``
    active slots, then ``m`` exact zeros, then ``+inf`` (leading zeros)."""
    zero = jnp.zeros((), re.dtype)
    return jnp.where(k < act, re, jnp.where(k < act + m, zero, jnp.inf)), jnp.where(k < act, im, zero)


def _solve(c, iters, finish=True):
    """All roots of the polynomials ``c`` ((n+1, ...) descending, a batch in the
    trailing axes: every operation is elementwise over them): (re, im), each
    (n, ...), sorted. ``finish=False``: the iterates after the sweeps (steps
    1-4 of the module docstring, exact zeros and infinities included), not
    refined, paired or sorted (:func:`raw_roots`)."""
    n = c.shape[0] - 1
    dt = c.dtype
    itype, bias, _ = _layout(dt)
    eps = float(jnp.finfo(dt).eps)
    zero = jnp.zeros((), dt)
    # A. trailing zeros shifted out (m roots at 0); leading zeros (roots at infinity) counted
    d, m = [c[k] for k in range(n + 1)], jnp.zeros((), itype)
    for _ in range(n):
        t = d[n] == 0
        d = [jnp.where(t, d[k - 1] if k else zero, d[k]) for k in range(n + 1)]
        m = m + t.astype(itype)
    run, lz = jnp.ones((), bool), jnp.zeros((), itype)
    for k in range(n + 1):
        run = run & (c[k] == 0)
        lz = lz + run.astype(itype)
    act = jnp.maximum(n - m - lz, 0)  # roots to find: the slots k < act
    *d, m, act = _fused(d + [m, act])
    # B. Newton polygon of (k, log2|a_k|): slot k gets minus the slope of the upper
    # hull over [k, k+1], min over i <= k of max over j > k of the chord slopes
    a = [d[n - k] for k in range(n + 1)]  # ascending
    y = [_log2_rough(x) for x in a]
    hull = [[None] * n for _ in range(n)]
    for i in range(n):
        r = None
        for j in range(n, i, -1):
            v = (y[j] - y[i]) * (1.0 / (j - i))
            r = v if r is None else jnp.maximum(r, v)
            hull[i][j - 1] = r
    ell = []
    for k in range(n):
        s = hull[0][k]
        for i in range(1, k + 1):
            s = jnp.minimum(s, hull[i][k])
        ell.append(jnp.clip(jnp.round(-s), -4 * bias, 4 * bias))
    top, lead = ell[0], a[0]
    for k in range(1, n):
        top = jnp.where(k < act, ell[k], top)
    for k in range(1, n + 1):
        lead = jnp.where(k == act, a[k], lead)
    top = top.astype(itype)
    f = _expo(jnp.where(lead == 0, 1, lead)) + top * act
    *ell, top, f = _fused(ell + [top, f])
    # C. scaled coefficients (t = s / 2^top, leading coefficient in [1, 2)) and starting points
    hc = [_times_pow2(a[k], top * k - f) for k in range(n, -1, -1)]
    # slots with equal log-radius share a circle (consecutive: ell is nondecreasing);
    # pos = place on the circle, cnt = active slots on it
    start, end = [0] * n, [0] * n
    for k in range(n):
        start[k] = jnp.where(ell[k] == ell[k - 1], start[k - 1], k) if k else jnp.zeros((), itype)
    for k in range(n - 1, -1, -1):
        end[k] = (
            jnp.where((ell[k] == ell[k + 1]) & (k + 1 < act), end[k + 1], k) if k < n - 1 else jnp.full((), k, itype)
        )
    zr, zi, fr = [], [], []
    for k in range(n):
        pos = (k - start[k]).astype(dt)
        cnt = jnp.maximum(end[k] - start[k] + 1, 1).astype(dt)
        th = (2 * math.pi) * pos / cnt + (2 * math.pi / n) * start[k].astype(dt) + _SIGMA
        co, si = _cis(th - (2 * math.pi) * jnp.round(th * (1 / (2 * math.pi))))
        rad = _pow2(ell[k].astype(itype) - top, dt)
        zr.append(jnp.where(k < act, rad * co, float(2.0 ** (bias // 4)) * (k + 1)))
        zi.append(jnp.where(k < act, rad * si, zero))
        fr.append(~(k < act))
    out = _fused(hc + zr + zi + fr)
    hc, zr, zi, fr = out[: n + 1], out[n + 1 : 2 * n + 1], out[2 * n + 1 : 3 * n + 1], out[3 * n + 1 :]
    tol2, huge = (16 * eps) ** 2, float(2.0 ** (2 * bias // 3))

    def sweep(zr, zi, fr, hc=hc):
        sr, si = _pair_sums(zr, zi)
        if n >= _CUT_PAIRS:
            out = _fused(sr + si)
            sr, si = out[:n], out[n:]
        zr, zi, fr = list(zr), list(zi), list(fr)
        for k in range(n):
            wr, wi = _aberth(*_knuth(hc, zr[k], zi[k]), sr[k], si[k])
            w2 = wr * wr + wi * wi
            ok = ~fr[k] & (w2 < huge)  # NaN-safe: a NaN step compares false
            zr[k], zi[k] = jnp.where(ok, zr[k] - wr, zr[k]), jnp.where(ok, zi[k] - wi, zi[k])
            fr[k] = fr[k] | (ok & (w2 <= tol2 * (zr[k] * zr[k] + zi[k] * zi[k])))
        out = _fused(zr + zi + fr)
        return out[:n], out[n : 2 * n], out[2 * n :]

    def two_sweeps(z, hc):  # two per loop trip: the second writes the loop buffers in place
        return tuple(tuple(x) for x in sweep(*sweep(*z, hc=hc), hc=hc))

    def sweeps(count, z, hc=hc):
        z = lax.fori_loop(0, count // 2, lambda _, z: two_sweeps(z, hc), z)
        return tuple(tuple(x) for x in sweep(*z, hc=hc)) if count % 2 else z

    def late_points(z):  # points with a root not yet frozen
        return ~functools.reduce(jnp.logical_and, z[2])

    def more_sweeps(z, hc=hc):
        # stragglers (clusters of close roots converge linearly): two more sweeps
        # at a time while a root is not frozen, at most _EXTRA * n in all;
        # a batch where every root is frozen leaves at once, unchanged
        def unfrozen(state):
            i, z = state
            return (i < _EXTRA * n) & late_points(z).any()

        return lax.while_loop(unfrozen, lambda state: (state[0] + 2, two_sweeps(state[1], hc)), (0, z))[1]

    def on_gathered(late, size, run, z):
        # `run` on the first `size` points where `late` (padded with point 0)
        (idx,) = jnp.nonzero(late, size=size, fill_value=0)
        sub = run(jax.tree.map(lambda x: x[idx], z), hc=[h[idx] for h in hc])
        return jax.tree.map(lambda x, v: x.at[idx].set(v), z, sub)

    z = (tuple(zr), tuple(zi), tuple(fr))
    batch = c.shape[1:]
    first = iters - _LATE_SWEEPS
    if len(batch) == 1 and batch[0] >= _COMPACT_MIN and first > 0:
        # most points have every root frozen after `first` sweeps (frozen roots
        # never move again); the rest, when they are at most 1/_COMPACT of the
        # batch, are gathered and swept on their own (else the whole batch is)
        z = sweeps(first, z)
        late = late_points(z)
        few_max = batch[0] // _COMPACT
        few = functools.partial(on_gathered, late, few_max, functools.partial(sweeps, _LATE_SWEEPS))
        z = lax.cond(late.sum() <= few_max, few, functools.partial(sweeps, _LATE_SWEEPS), z)
        if finish:
            # the stragglers (at most 1/_COMPACT of the batch, the first ones
            # where there are more), gathered again for more_sweeps
            late = late_points(z)
            z = lax.cond(late.any(), functools.partial(on_gathered, late, few_max, more_sweeps), lambda z: z, z)
    else:
        z = sweeps(iters, z)
        z = more_sweeps(z) if finish else z
    zr, zi = list(z[0]), list(z[1])
    if not finish:
        rho = _pow2(top, dt)
        re, im = zip(*(_slot(k, act, m, zr[k] * rho, zi[k] * rho) for k in range(n)))
        out = _fused(list(re) + list(im))
        return jnp.stack(out[:n]), jnp.stack(out[n:])
    # C'. near-double roots: two iterates closing in on two roots much closer to each
    # other than to the rest converge only linearly. For an isolated close pair (the
    # pair's distance below 1e-3 of its mid-point's modulus and of the distance to
    # every other iterate), centred on the real axis, the roots of the Taylor model p(x) + p'(x) t + p''(x) t^2 / 2 at
    # its mid-point x replace the pair, when the cubic term is below 1e-3 of the
    # quadratic one there (then the pair's error is ~(gap / distance)^2 of the gap).
    new_r, new_i = [], []
    for k in range(n):
        d1st, d2nd, pr_, pi_ = jnp.full((), jnp.inf, dt), jnp.full((), jnp.inf, dt), zr[k], zi[k]
        for j in range(n):
            if j != k:
                dd = (zr[j] - zr[k]) ** 2 + (zi[j] - zi[k]) ** 2
                b = dd < d1st
                d2nd = jnp.where(b, d1st, jnp.minimum(d2nd, dd))
                d1st, pr_, pi_ = jnp.where(b, dd, d1st), jnp.where(b, zr[j], pr_), jnp.where(b, zi[j], pi_)
        x = 0.5 * (zr[k] + pr_)
        v, d1, d2, d3 = hc[0] + 0 * x, 0 * x, 0 * x, 0 * x
        for h in hc[1:]:
            d3, d2, d1, v = d3 * x + d2, d2 * x + d1, d1 * x + v, v * x + h
        disc = d1 * d1 - 4 * d2 * v
        sq = _one_use(jnp.sqrt(jnp.abs(disc)))
        qq = -0.5 * (d1 + jnp.where(d1 < 0, -sq, sq))
        t1, t2 = qq / d2, v / qq
        upper = (zr[k] > pr_) | ((zr[k] == pr_) & (zi[k] > pi_))
        tr = jnp.where(upper, jnp.maximum(t1, t2), jnp.minimum(t1, t2))
        tr = jnp.where(disc >= 0, tr, -d1 / (2 * d2))
        ti = jnp.where(disc >= 0, zero, jnp.where(zi[k] > pi_, sq, -sq) / jnp.abs(2 * d2))
        t = jnp.where(disc >= 0, jnp.maximum(jnp.abs(t1), jnp.abs(t2)), jnp.abs(tr) + jnp.abs(ti))
        near = (k < act) & (d1st <= 1e-6 * jnp.minimum(d2nd, x * x)) & (4 * (zi[k] + pi_) ** 2 <= d1st)
        near = near & (t * t <= 100 * d1st) & (jnp.abs(d3) * t <= 1e-3 * jnp.abs(d2))
        new_r.append(jnp.where(near, x + tr, zr[k]))
        new_i.append(jnp.where(near, ti, zi[k]))
    zr, zi = new_r, new_i
    if n in _CUT_NEAR_DOUBLE:
        out = _fused(zr + zi)
        zr, zi = out[:n], out[n:]
    # D. polish: one more Aberth step for every root; error bounds
    sr, si = _pair_sums(zr, zi)
    bnd2 = []
    for k in range(n):
        pr, pi, dr, di = _knuth(hc, zr[k], zi[k])
        e = _abs_horner(hc, zr[k], zi[k])
        wr, wi = _aberth(pr, pi, dr, di, sr[k], si[k])
        ok = (k < act) & (wr * wr + wi * wi < huge)
        zr[k], zi[k] = jnp.where(ok, zr[k] - wr, zr[k]), jnp.where(ok, zi[k] - wi, zi[k])
        bnd2.append((eps * eps) * e * e / (dr * dr + di * di))
    if 3 * n > _SINKS:  # zr, zi, bnd2: 3 n outputs
        out = _fused(zr + zi + bnd2)
        zr, zi, bnd2 = out[:n], out[n : 2 * n], out[2 * n :]
    # E. conjugate pairs: each root averaged with the conjugate of the root nearest
    # to its own conjugate (itself for a real root) when that is within its bound
    rho = _pow2(top, dt)
    re, im = [], []
    for k in range(n):
        best, pr_, pi_ = 4 * zi[k] * zi[k], zr[k], zi[k]
        for j in range(n):
            if j != k:
                dd = (zr[j] - zr[k]) ** 2 + (zi[j] + zi[k]) ** 2
                b = dd < best
                best, pr_, pi_ = jnp.where(b, dd, best), jnp.where(b, zr[j], pr_), jnp.where(b, zi[j], pi_)
        tau2 = 8192 * (bnd2[k] + (eps * eps) * (zr[k] * zr[k] + zi[k] * zi[k]))
        snap = best <= tau2
        xr = jnp.where(snap, 0.5 * (zr[k] + pr_), zr[k]) * rho
        xi = jnp.where(snap, 0.5 * (zi[k] - pi_), zi[k]) * rho
        xr, xi = _slot(k, act, m, xr, xi)
        re.append(xr)
        im.append(xi)
    # F. sort: descending real part, then descending imaginary part
    layers = _batcher_layers(n)
    for li, layer in enumerate(layers):
        if 2 * n > _SINKS and li % 2 == 0:
            out = _fused(re + im)
            re, im = out[:n], out[n:]
        for i, j in layer:
            sw = (re[i] < re[j]) | ((re[i] == re[j]) & (im[i] < im[j]))
            re[i], re[j] = jnp.where(sw, re[j], re[i]), jnp.where(sw, re[i], re[j])
            im[i], im[j] = jnp.where(sw, im[j], im[i]), jnp.where(sw, im[i], im[j])
    out = _fused(re + im)
    return jnp.stack(out[:n]), jnp.stack(out[n:])


def _as_float(c):
    c = jnp.asarray(c)
    return c if jnp.issubdtype(c.dtype, jnp.floating) else c.astype(jnp.result_type(float))


def _point(c, finish=True):
    n = c.shape[-1] - 1
    return _solve(c, ITERATIONS.get(n, 16), finish)


def _columns(c, finish=True):
    """The solver on a batch ``c`` ((N, n+1)) written for it, not vmapped: the
    coefficients as (n+1, N) rows, so that :func:`_solve`'s elementwise code
    runs on (N,) vectors. Tracing it once costs what tracing one point does
    (seconds at high degree: thousands of jnp operations, each a Python-level
    dispatch); a ``vmap`` would trace one point and then batch every operation
    again, for each call site. Returns ``(re, im)``, each (N, n)."""
    n = c.shape[-1] - 1
    re, im = _solve(c.T, ITERATIONS.get(n, 16), finish)
    return re.T, im.T


def _blocked(x, block, finish=True):
    """:func:`_columns` over ``x`` ((N, n+1)) in ``block``-point pieces: a
    ``fori_loop`` whose last piece is shifted back to end at N (overlapping the
    one before; the overlap is computed twice, to the same values), so nothing
    is padded."""
    n, d = x.shape[0], x.shape[-1] - 1
    if n <= block:
        return _columns(x, finish)
    out = (jnp.zeros((n, d), x.dtype), jnp.zeros((n, d), x.dtype))

    def body(i, out):
        start = jnp.minimum(i * block, n - block)
        r = _columns(lax.dynamic_slice_in_dim(x, start, block), finish)
        return tuple(lax.dynamic_update_slice_in_dim(o, v, start, 0) for o, v in zip(out, r))

    return lax.fori_loop(0, -(-n // block), body, out)


def _solver(one, finish):
    """``one`` (the solver on one point's coefficients: (n+1,), or (m, n+1)
    rows) as a ``custom_vmap``: batched, every point's rows are solved as one
    batch by the blocked column solver."""
    cv = jax.custom_batching.custom_vmap(one)

    @cv.def_vmap
    def _vmap(axis_size, in_batched, c):
        if not in_batched[0]:
            return one(c), (False, False)
        re, im = _blocked(c.reshape((-1, c.shape[-1])), _BLOCK, finish)
        return (re.reshape(c.shape[:-1] + (-1,)), im.reshape(c.shape[:-1] + (-1,))), (True, True)

    return cv


_point_cv, _raw_cv = (_solver(functools.partial(_point, finish=f), f) for f in (True, False))


@jax.custom_jvp
def roots(c):
    """All ``n`` roots of ``c[0] s^n + ... + c[n]`` (``c``: (n+1,), real, descending;
    n = 1..12 tuned). Returns ``(re, im)``, two (n,) arrays sorted by descending
    real part, ties by descending imaginary part; real roots have ``im == 0``
    exactly, complex ones come in exact conjugate pairs, exact zero roots
    (trailing zero coefficients) are ``+0.0``, and each leading zero
    coefficient gives a root ``+inf`` (the zero polynomial gives meaningless
    values). Method, tolerances and measured accuracy: see the module
    docstring. Under ``vmap`` the batch runs in cache-sized blocks."""
    return _point_cv(_as_float(c))


@roots.defjvp
def _roots_jvp(primals, tangents):
    (c,), (dc,) = primals, tangents
    c = _as_float(c)
    dc = jnp.asarray(dc, c.dtype)
    re, im = roots(c)  # itself, not _point_cv: higher derivatives go through this rule again
    n = c.shape[-1] - 1
    # dz = -dp(z) / p'(z) (simple roots), evaluated at t = z / 2^e, 2^e ~ max |z| (a constant scale)
    fin = jnp.isfinite(re)
    az = lax.stop_gradient(jnp.where(fin, jnp.abs(re) + jnp.abs(im), 0))
    e = _expo(jnp.maximum(jnp.max(az), jnp.finfo(c.dtype).tiny))
    tr = jnp.where(fin, re * _pow2(-e, c.dtype), 0)
    ti = jnp.where(fin, im * _pow2(-e, c.dtype), 0)
    u = [_times_pow2(c[k], -e * k) for k in range(n + 1)]
    du = [_times_pow2(dc[k], -e * k) for k in range(n + 1)]
    qr, qi = du[0] + 0 * tr, 0 * tr
    gr, gi = n * u[0] + 0 * tr, 0 * tr
    for k in range(1, n + 1):
        qr, qi = qr * tr - qi * ti + du[k], qr * ti + qi * tr
        if k < n:
            gr, gi = gr * tr - gi * ti + (n - k) * u[k], gr * ti + gi * tr
    den = gr * gr + gi * gi
    ok = fin & (den > 0)
    inv = jnp.where(ok, 1 / jnp.where(ok, den, 1), 0) * _pow2(e, c.dtype)
    dre = -(qr * gr + qi * gi) * inv
    dim = -(qi * gr - qr * gi) * inv
    return (re, im), (dre, jnp.where(im == 0, 0, dim))


_rows_cv, _raw_rows_cv = (_solver(functools.partial(_blocked, block=_BLOCK, finish=f), f) for f in (True, False))


@jax.custom_jvp
def roots_of_rows(c):
    """:func:`roots` of each row of ``c`` ((m, n+1)): ``(re, im)``, each (m, n).
    The same values as ``vmap(roots)(c)``, for a caller that is itself
    vmapped over points: the points' rows are then solved as one batch by
    code written for it (:func:`_columns`), with no batching pass over a
    per-row trace of the solver (seconds of tracing saved per call site)."""
    return _rows_cv(_as_float(c))


@roots_of_rows.defjvp
def _roots_of_rows_jvp(primals, tangents):
    return jax.jvp(jax.vmap(roots), primals, tangents)


def raw_roots(c):
    """The Aberth iterates of :func:`roots` after its sweeps, ``(re, im)``, two
    (n,) arrays in no particular order: exact zeros are ``+0.0`` and each
    leading zero coefficient gives ``+inf`` as there, but there is no polish
    step, no near-double-root step, no snapping of conjugate pairs (a real
    root keeps an imaginary part of the order of its rounding) and no sort.
    For callers that refine each candidate on their own condition and need
    no order (:func:`jw_crossings`, the stationary points of
    :mod:`rtobjax.numerics.frequency`). Not differentiated (the coefficients
    pass through ``stop_gradient``)."""
    return _raw_cv(lax.stop_gradient(_as_float(c)))


def raw_roots_of_rows(c):
    """:func:`raw_roots` of each row of ``c`` ((m, n+1)), batched as
    :func:`roots_of_rows`: ``(re, im)``, each (m, n)."""
    return _raw_rows_cv(lax.stop_gradient(_as_float(c)))


def spectral_abscissa(c):
    """Largest real part of the roots of ``c`` ((n+1,) descending): a scalar,
    < 0 iff ``c`` is Hurwitz (up to the roots' error bounds)."""
    return roots(c)[0][0]


def damping_and_frequency(c):
    """``(zeta, omega)`` for ``c`` ((n+1,) descending), two scalars: ``zeta`` the
    smallest damping ratio ``-re/|s|`` over the roots (``-sign(re)`` for a real
    root, 0 for a root at 0, -1 for a root at +inf), ``omega`` the natural
    frequency ``|s|`` of the root with the largest real part (of the pair
    member with ``im >= 0`` on ties)."""
    re, im = roots(c)
    mag = jnp.sqrt(re * re + im * im)
    zeta = jnp.where(mag > 0, -re / jnp.where(mag > 0, mag, 1), 0)
    zeta = jnp.where(jnp.isinf(re), -jnp.sign(re), zeta)
    return jnp.min(zeta), mag[0]


class GainLimits(NamedTuple):
    """Result of :func:`max_stable_gain` (scalars; ``inf`` and 0 as documented there)."""

    sup_stable: jax.Array
    first_unstable: jax.Array


def _div(a, b):
    """``a / b``, 0 where ``b == 0`` (gradient-safe)."""
    ok = b != 0
    return jnp.where(ok, a / jnp.where(ok, b, 1), 0)


def jw_crossing_poly(p, q):
    """``R(x) = O_p E_q - E_p O_q`` of :func:`jw_crossings` as an ascending
    list of n - 1 + 1 coefficients (``p``, ``q``: (n+1,) descending, n >= 2)."""
    (pe, po), (qe, qo) = even_odd(p), even_odd(q)
    return _crossing_poly(pe, po, qe, qo, p.dtype)


def _crossing_poly(pe, po, qe, qo, dt):
    return _fused([jnp.asarray(a - b, dt) for a, b in zip(conv(po, qe), conv(pe, qo))])


def jw_crossings(p, q, r_roots=None):
    """Where ``c(K) = p + K q`` has a root on the positive imaginary axis
    (``p``, ``q``: (n+1,) real, descending, n >= 2, one dtype): three lists of
    n - 1 scalars ``(x, K, ok)``, ``c(j sqrt(x), K) = 0`` where ``ok``.

    With ``E``, ``O`` the even and odd parts in ``x = w^2``, ``E_p + K E_q = 0
    = O_p + K O_q``; eliminating ``K`` leaves ``R(x) = O_p E_q - E_p O_q``
    (:func:`jw_crossing_poly`, degree <= n - 1; ``w R(w^2) = Im(P conj Q)``),
    whose positive real roots (``|Im x| <= 0.25 Re x`` accepted, see
    :func:`max_stable_gain`) give ``K = -Re(P conj Q) / |Q|^2``, polished by
    two Newton steps on the two equations (a step longer than ``x/2`` is not
    taken). ``K`` may be of either sign; where ``ok`` is false ``x`` is 1 and
    ``K`` meaningless. ``r_roots``: ``(re, im)`` of ``R`` if the caller has
    solved it (with other polynomials, in one batch), at least n - 1 of them
    (extra roots must be non-finite). For a loop ``L = K q / p`` these are its
    phase crossings: ``L(jw) = -K / K_i`` is real there (a phase crossover at
    -180 deg where ``K_i > 0``)."""
    (pe, po), (qe, qo) = even_odd(p), even_odd(q)
    if r_roots is None:
        r = [lax.stop_gradient(x) for x in _crossing_poly(pe, po, qe, qo, p.dtype)]
        # a cubic R (quartic c: rigid) in closed form, far cheaper than the
        # Aberth iteration (BENCHMARKS.md); a root lost to a degree drop is inf
        r_roots = (
            tuple(jnp.stack(v) for v in cubic_roots(r[3], r[2], r[1], r[0]))
            if len(r) == 4
            else raw_roots(jnp.stack(r[::-1]))
        )
    xr, xi = r_roots
    xs, ks, oks = [], [], []
    for k in range(xr.shape[-1]):
        x = xr[k]
        ok = (x > 0) & (jnp.abs(xi[k]) <= _REAL_TOL * x) & jnp.isfinite(x)
        x = jnp.where(ok, x, 1)
        vpe, vqe, vpo, vqo = (polyval_d(cs, x)[0] for cs in (pe, qe, po, qo))
        kk = -_div(vpe * vqe + x * vpo * vqo, vqe * vqe + x * vqo * vqo)
        for _ in range(2):  # Newton on (x, K); a step longer than x/2 is not taken
            (vpe, dpe), (vqe, dqe), (vpo, dpo), (vqo, dqo) = (polyval_d(cs, x) for cs in (pe, qe, po, qo))
            g1, g2, j11, j21 = vpe + kk * vqe, vpo + kk * vqo, dpe + kk * dqe, dpo + kk * dqo
            det = j11 * vqo - vqe * j21
            dx, dk = _div(g1 * vqo - g2 * vqe, det), _div(j11 * g2 - j21 * g1, det)
            take = (jnp.abs(dx) <= 0.5 * x) & jnp.isfinite(dk)
            x, kk = jnp.where(take, x - dx, x), jnp.where(take, kk - dk, kk)
        xs.append(x)
        ks.append(kk)
        oks.append(ok)
    return xs, ks, oks


def max_stable_gain(p, q) -> GainLimits:
    """Gain limits of ``c(K) = p + K q`` (``p``, ``q``: (n+1,) real, descending,
    n >= 1; ``c(K)`` taken as of degree n: a ``K`` with ``p[0] + K q[0] = 0``
    counts as not Hurwitz). Returns :class:`GainLimits`:

    - ``sup_stable``: the supremum of the ``K > 0`` with ``c(K)`` Hurwitz
      (``inf`` when all large ``K`` are, 0 when no ``K > 0`` is);
    - ``first_unstable``: the right end of the stable interval that starts at
      ``0+`` (0 if ``c(0+)`` is not Hurwitz, ``inf`` if every ``K > 0`` is).

    Exact up to root finding (method in the module docstring): the candidate
    breakpoints (leading or constant coefficient zero; ``c(jw, K) = 0`` from
    the positive roots of ``R``, with ``|Im x| <= 0.25 Re x`` accepted as
    real: generous on purpose, a spurious candidate only splits an interval
    while a missed one would give a wrong answer) are sorted, and each
    interval is tested at its midpoint (the unbounded one at ``2 b + 1``) by
    ``routh_stable`` on ``c(K)`` times an exact power of two ~1/max(1, K)
    (and -1 where its leading coefficient is negative). Adjacent stable
    intervals are merged, so an isolated ``K`` at which ``c(K)`` touches the
    imaginary axis without a change of verdict (non-generic) is not reported.
    Differentiable in ``p``, ``q`` at generic points (through the last Newton
    step, which carries the implicit-function derivative)."""
    p, q = _as_float(p), _as_float(q)
    dt = jnp.result_type(p, q)
    p, q = p.astype(dt), q.astype(dt)
    n = p.shape[-1] - 1
    inf = jnp.asarray(jnp.inf, dt)
    cand = []
    # (a), (b): leading / constant coefficient through zero
    for k in (0, n):
        kk = _div(-p[k], q[k])
        cand.append(jnp.where((q[k] != 0) & (kk > 0) & jnp.isfinite(kk), kk, inf))
    # (c): c(jw, K) = 0, w > 0
    if n >= 2:
        for _x, kk, ok in zip(*jw_crossings(p, q)):
            cand.append(jnp.where(ok & (kk > 0) & jnp.isfinite(kk), kk, inf))
    # sort the breakpoints (ascending), then one Routh test per interval
    m = len(cand)
    cand = _fused(cand)
    for layer in _batcher_layers(m):
        for i, j in layer:
            cand[i], cand[j] = jnp.minimum(cand[i], cand[j]), jnp.maximum(cand[i], cand[j])
    cand = _fused(cand)
    left, right = [jnp.zeros((), dt)] + cand, cand + [inf]
    stable = []
    for a, b in zip(left, right):
        t = jnp.where(jnp.isfinite(b), 0.5 * (a + b), 2 * a + 1)
        t = jnp.where(jnp.isfinite(a), t, 1)
        c = p + t * q
        c = c * (jnp.sign(c[0]) * _pow2(-jnp.maximum(_expo(jnp.maximum(t, 1)), 0), dt))
        stable.append(jnp.isfinite(a) & routh_stable(c))
    stable = _fused(stable)
    sup, first, run = jnp.zeros((), dt), inf, jnp.ones((), bool)
    for a, b, st in zip(left, right, stable):
        unstable = jnp.isfinite(a) & ~st
        sup = jnp.where(st, b, sup)
        first = jnp.where(run & unstable, a, first)
        run = run & ~unstable
    return GainLimits(*_fused([sup, first]))
