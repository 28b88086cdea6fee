"""Frequency-response measures of rational transfer functions, exact up to
root finding: bandwidth, peak gain, gain/phase/delay margins and the
sensitivity peak, for ONE point (vmap for a batch). Pure jnp.

Every quantity is a condition on the imaginary axis, and with ``x = w^2``
(:mod:`rtobjax.numerics.xpoly`) each is a real polynomial equation in ``x``
solved by the Aberth root finder (:func:`rtobjax.numerics.polyroots.roots`;
for the stationary points its raw iterates,
:func:`~rtobjax.numerics.polyroots.raw_roots`, see :func:`_solve_all`), never
a frequency grid that could step over a narrow peak:

- ``|T|`` crosses a level ``h``: ``|N|^2 - h^2 |D|^2 = 0`` (degree n);
- ``|T|`` is stationary (its peak): ``A' B - A B' = 0`` with ``A = |N|^2``,
  ``B = |D|^2`` (degree 2n - 1);
- ``L = K Q / P`` has phase -180 deg: the roots of ``R`` of
  :func:`~rtobjax.numerics.polyroots.jw_crossings` (degree n - 1);
- ``|L| = 1``: ``K^2 |Q|^2 - |P|^2 = 0`` (degree n).

Maxima also take one candidate from a coarse log grid of ``w`` (see
``GRID``): it only adds a point of the axis, so it can raise a maximum the
stationary points missed (a flat one, whose condition's coefficients
cancel), never replace them.

Level crossings take the roots with ``|Im x| <= REAL_TOL Re x``, polish each
by two Newton steps and keep it only when the condition's residual is
within ``RESIDUAL_RTOL`` of its rounding scale (a near-real complex pair, a
near-tangency of ``|T|`` to the level, is then not a crossing). Maxima
evaluate the function at the real part of EVERY root with ``Re x > 0`` and
at ``x = 0`` and ``x -> inf``: a value at a spurious point is still a value of
the function on the axis, never above its maximum, so no tolerance decides
a maximum. Values on the axis are formed from the even and odd parts
(``|c(jw)|^2 = E^2 + x O^2``), not from the expanded squares.

The conditions of a point are solved in two batched root-finder calls,
crossings and stationary points, each padded with leading zeros (exact
roots at infinity) to its group's degree: two compiled solvers, not seven.

Scaling: ``s = sigma t`` with ``sigma`` the power of two nearest the
geometric-mean pole modulus ``|D_n / D_0|^(1/n)`` (exact), so the squared
polynomials of loops whose coefficients span 20 decades stay far from
overflow; frequencies are scaled back by ``sigma``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import lax

from .bits import pow2
from .fusion import fused
from .polyroots import jw_crossing_poly, jw_crossings, raw_roots_of_rows, roots_of_rows
from .xpoly import conv, deriv, even_odd, mag2, mag2_at, mag2_at2, polyval_d, sub, trim

__all__ = ["Response", "Margins", "REAL_TOL", "RESIDUAL_RTOL", "scale_of", "rescale", "response", "margins", "measures"]

#: the bandwidth's level, squared: |T| falls 3 dB below |T(0)| (10^(-3/20), as
#: python-control's ``bandwidth``; half power, 1/sqrt(2), is -3.0103 dB)
DROP2 = 10.0 ** (-3.0 / 10.0)
#: |Im x| / Re x up to which a root of a crossing condition is a candidate
REAL_TOL = 1e-4
#: leading coefficients of a condition below this share of its largest one
#: (after the scaling below) are rounding of exact zeros: set to 0
TRIM_RTOL = 1e-12
#: relative half-width of the bracket around a stationary point, and the
#: false-position steps that refine a maximum inside it (see _max_ratio)
BRACKET = 1e-2
ILLINOIS_STEPS = 12
#: the bracket widens by doubling up to BRACKET 2^(EXPAND - 1) (32 %) until f'
#: changes sign (see _max_ratio)
EXPAND = 6
#: geometric bisections before the false-position steps: across a bracket
#: that holds a resonance, f' is far from linear and false position alone
#: stalls (Ms 1.7e-5 low at one point of the bench's set with 12 steps)
BISECT_STEPS = 4
#: stationary points refined by false position: the largest after the Newton
#: steps. A maximum whose value Newton left low (a sharp resonance) can rank
#: below another of nearly equal height: with 1 candidate, 1 point in 200,000
#: of `rtobjax bench frequency`'s set lost 6.4e-6 of its sensitivity peak that
#: way; with 2, the values equal refining all of them (BENCHMARKS.md)
REFINE = 2
#: a polished crossing is kept when |g(x)| <= RESIDUAL_RTOL * sum |g_i| x^i
RESIDUAL_RTOL = 1e-8
#: Newton steps on every stationary point before the false-position refinement.
#: Measured on the 200,000 points of `rtobjax bench frequency` against the
#: previous rule (2 steps with the slope of the expanded polynomial): Ms
#: came out higher at 7,472 of the 149,695 stable points (by more than
#: 1e-12, up to 4.2 %), never lower by more than 6.4e-12. Against a dense
#: numpy sweep refined by bounded optimisation, on 20 of those points: within
#: 6e-11 at 18, 8e-4 and 3.5e-5 low at 2 (the old rule: up to 4.1 % low;
#: BENCHMARKS.md, tests/test_frequency.py::FLAT_MS)
NEWTON_STEPS = 5
#: one more candidate for every maximum: the largest of f on GRID points of
#: ``w / sigma`` log-spaced over ``10^-GRID_DECADES .. 10^GRID_DECADES``,
#: refined like the stationary points with its two grid neighbours as the
#: false-position bracket. It catches a flat maximum (Ms 1.0036 at g_d = 10)
#: near which the stationary polynomial, whose coefficients cancel there, has
#: no root; a narrow peak the grid steps over is still a stationary point
GRID = 49
GRID_DECADES = 4.0


class Response(NamedTuple):
    """Of ``T = N / D``: ``bandwidth`` [rad/s] the least ``w > 0`` with
    ``|T(jw)| = 10^(-3/20) |T(0)|`` (inf if ``|T|`` never falls that low, NaN
    if ``T(0)`` is 0 or infinite); ``peak`` ``max_w |T(jw)|`` (a ratio) and
    ``peak_frequency`` [rad/s] where it is reached (0: at DC, inf: as w -> inf)."""

    bandwidth: jnp.ndarray
    peak: jnp.ndarray
    peak_frequency: jnp.ndarray


class Margins(NamedTuple):
    """Of the loop ``L = K Q / P`` (closed loop ``P + K Q``):

    - ``gain_margin``: the least factor ``k > 1`` for which ``P + k K Q`` has
      a root on the imaginary axis, ``1 / |L(jw)|`` at a phase crossover
      (``L(jw) < 0``; w = 0 and w = inf included); inf if none;
      ``phase_crossover_frequency`` [rad/s] (NaN if none);
    - ``phase_margin`` [deg]: ``(arg L(jw) mod 360) - 180`` at the gain
      crossover (``|L(jw)| = 1``) where it is smallest in magnitude (inf if
      none); ``gain_crossover_frequency`` [rad/s] (NaN if none);
    - ``delay_margin`` [s]: the least delay ``tau`` with ``L(jw) e^{-jw tau}
      = -1`` at some gain crossover, ``min_i ((PM_i mod 360) pi/180) / w_i``;
    - ``sensitivity_peak``: ``max_w |1 / (1 + L(jw))| = max |P / (P + K Q)|``,
      ``sensitivity_peak_frequency`` [rad/s]."""

    gain_margin: jnp.ndarray
    phase_crossover_frequency: jnp.ndarray
    phase_margin: jnp.ndarray
    gain_crossover_frequency: jnp.ndarray
    delay_margin: jnp.ndarray
    sensitivity_peak: jnp.ndarray
    sensitivity_peak_frequency: jnp.ndarray


def scale_of(d):
    """The exponent ``e`` of ``sigma = 2^e``, the power of two nearest
    ``|d_n / d_0|^(1/n)`` (``d`` (n+1,) descending); 0 where that is not
    finite and positive (a root at 0, a degree drop)."""
    n = d.shape[-1] - 1
    ratio = jnp.abs(d[n] / jnp.where(d[0] != 0, d[0], 1.0))
    ok = jnp.isfinite(ratio) & (ratio > 0) & (d[0] != 0)
    e = jnp.round(jnp.log2(jnp.where(ok, ratio, 1.0)) / n)
    return jnp.where(ok, e, 0.0).astype(jnp.int32)


def rescale(c, e):
    """Coefficients of ``c(2^e t)`` in ``t`` (``c`` descending): exact."""
    n = c.shape[-1] - 1
    return jnp.stack([c[k] * pow2((n - k) * e, c.dtype) for k in range(n + 1)])


def _stationary(num, den):
    """``A' B - A B'`` (ascending) for ``A = |num|^2``, ``B = |den|^2``; its top
    term ``(deg A - deg B) a_top b_top x^(2n-1)`` is exactly 0 (equal lengths)."""
    a, b = mag2(num), mag2(den)
    return trim(sub(conv(deriv(a), b), conv(a, deriv(b)))[:-1], TRIM_RTOL)


def _max_ratio(num, den, lim, found):
    """``(max f, argmax x)`` of ``f(x) = |num(jw)|^2 / |den(jw)|^2`` over
    ``x = w^2 >= 0``, with ``lim`` the value as ``x -> inf``: f at ``x = 0``,
    at the stationary points ``found`` (``(x, ok)``, (m,) arrays, roots of
    ``A' B - A B'``) and ``lim``. Each stationary point is first polished by
    ``NEWTON_STEPS`` Newton steps on ``g = A' B - A B'`` with ``g' = A'' B -
    A B''``, both formed from the even and odd parts (not from the expanded
    polynomial, whose coefficients cancel near a sharp resonance or a flat
    peak), a step kept only where it raises ``f``; the largest of ``f`` on
    the ``GRID`` points is one more candidate. All candidates are handled as
    one (m,) array (one program for all of them, not m unrolled copies: the
    compile time); the ``REFINE`` largest are then refined inside a bracket
    where ``f'`` changes sign (widened by doubling, ``EXPAND``) by
    ``BISECT_STEPS`` geometric bisections and ``ILLINOIS_STEPS`` steps of
    false position (below)."""
    x, ok = found

    def f_at(x):
        a, da = mag2_at(num, x)
        b, db = mag2_at(den, x)
        return a / b, da * b - a * db

    def fg_at(x):
        a, da, d2a = mag2_at2(num, x)
        b, db, d2b = mag2_at2(den, x)
        return a / b, da * b - a * db, d2a * b - a * d2b

    f0 = f_at(0.0 * num[0])[0]
    f0 = jnp.where(jnp.isfinite(f0), f0, -jnp.inf)
    xg = np.logspace(-2 * GRID_DECADES, 2 * GRID_DECADES, GRID)
    fg = f_at(jnp.asarray(xg, num.dtype))[0]
    fg = jnp.where(jnp.isfinite(fg), fg, -jnp.inf)
    # the first largest grid value, by selects (a gather is slow under vmap)
    best_g, x_g = fg[0], jnp.full_like(fg[0], xg[0])
    for i in range(1, GRID):
        up = fg[i] > best_g
        best_g, x_g = jnp.where(up, fg[i], best_g), jnp.where(up, xg[i], x_g)
    best_g, x_g = fused((best_g, x_g))  # computed once (see below)
    step_g = float(xg[1] / xg[0])
    grid_lo, grid_hi = x_g / step_g, x_g * step_g
    x, ok = jnp.append(x, x_g), jnp.append(ok, best_g > -jnp.inf)
    f, g, dg = fg_at(x)
    for _ in range(NEWTON_STEPS):
        x1 = x - g / jnp.where(dg != 0, dg, 1.0)
        f1, g1, dg1 = fg_at(x1)
        take = (dg != 0) & (x1 > 0) & jnp.isfinite(f1) & (f1 >= f)
        x, f, g, dg = (jnp.where(take, u, v) for u, v in ((x1, x), (f1, f), (g1, g), (dg1, dg)))
    # the REFINE largest candidates after the Newton steps (in their order),
    # refined where f' changes sign from + to - across their bracket (below)
    # by bisection and Illinois false position on the accurately formed f'
    # (each value kept only where f rises)
    fc = jnp.where(ok & jnp.isfinite(f), f, -jnp.inf)
    # each value below feeds several fusions; XLA's CPU backend gives each
    # output of shared elementwise work its own fusion that recomputes it
    # (rtobjax.numerics.fusion): without these fused() the Newton steps ran
    # once per consumer, and the loop's body once per carried value
    # (measured in BENCHMARKS.md, "Shared work formed once")
    x, fc, g = fused((x, fc, g))
    is_grid = jnp.arange(fc.shape[0]) == fc.shape[0] - 1
    if fc.shape[0] > REFINE:
        pick, rest = [], fc
        for _ in range(REFINE):
            j = jnp.argmax(rest)
            pick.append(j)
            rest = jnp.where(jnp.arange(fc.shape[0]) == j, -jnp.inf, rest)
        idx = jnp.sort(jnp.stack(pick))
        x, fc, g, is_grid = x[idx], fc[idx], g[idx], is_grid[idx]
    # the bracket of a stationary point: where f rises at x (g > 0), from the
    # last of x (1 + BRACKET 2^k), k = 0, 1, ..., with g > 0 to the first with
    # g < 0 (x (1 - BRACKET) where that is k = 0, the symmetric bracket);
    # where it falls, the same to the left. A root of the stationary
    # polynomial can lie a resonance's half-width from the maximum (a
    # closed-loop pole of damping 0.013 near a zero of |S|'s numerator: the
    # polynomial's coefficients cancel there), out of Newton's reach. The
    # grid candidate's bracket is its two grid neighbours
    rising = g > 0
    side = jnp.where(rising, 1.0, -1.0)
    xs = [x * (1 + side * (BRACKET * 2.0**k)) for k in range(EXPAND)]
    before = [x * (1 - side * BRACKET)] + xs[:-1]  # each one's inner end
    gs = f_at(jnp.stack(xs))[1]
    far, near = xs[0], before[0]  # no sign change: the symmetric bracket
    for k in range(EXPAND - 1, -1, -1):
        cross = jnp.where(rising, gs[k] < 0, gs[k] > 0)
        far, near = jnp.where(cross, xs[k], far), jnp.where(cross, before[k], near)
    lo = jnp.where(is_grid, grid_lo, jnp.where(rising, near, far))
    hi = jnp.where(is_grid, grid_hi, jnp.where(rising, far, near))
    glo, ghi = f_at(lo)[1], f_at(hi)[1]
    use = (fc > -jnp.inf) & (glo > 0) & (ghi < 0)  # a candidate, and f' changes sign across its bracket

    def step(i, c):
        lo, hi, glo, ghi, x, f = c
        xm = (lo * ghi - hi * glo) / jnp.where(ghi != glo, ghi - glo, 1.0)
        xm = jnp.clip(xm, jnp.minimum(lo, hi), jnp.maximum(lo, hi))
        xm = jnp.where(i < BISECT_STEPS, jnp.sqrt(lo * hi), xm)
        fm, gm = f_at(xm)
        right = gm < 0  # the maximum lies left of xm
        hi, ghi, glo = jnp.where(right, xm, hi), jnp.where(right, gm, ghi), jnp.where(right, 0.5 * glo, glo)
        lo, glo, ghi = jnp.where(right, lo, xm), jnp.where(right, glo, gm), jnp.where(right, ghi, 0.5 * ghi)
        take = use & jnp.isfinite(fm) & (fm > f)
        return fused((lo, hi, glo, ghi, jnp.where(take, xm, x), jnp.where(take, fm, f)))

    lo, hi, glo, ghi, x, f, use = fused((lo, hi, glo, ghi, x, fc, use))
    x, f = lax.fori_loop(0, BISECT_STEPS + ILLINOIS_STEPS, step, (lo, hi, glo, ghi, x, f))[4:]
    # the first largest refined candidate, taken where it beats f(0) (ties keep 0)
    i = jnp.argmax(f)
    best = jnp.where(f[i] > f0, f[i], f0)
    arg = jnp.where(f[i] > f0, x[i], jnp.zeros_like(f0))
    better = jnp.isfinite(lim) & (lim > best)
    return jnp.where(better, lim, best), jnp.where(better, jnp.inf, arg)


def _crossings(terms, found):
    """Polish candidate roots ``found`` (``(x, ok)``, (m,) arrays) of ``g(x) =
    sum_i t_i |c_i(jw)|^2`` (``terms``: ``(t_i, c_i)``) by two Newton steps and
    keep those whose residual is below ``RESIDUAL_RTOL`` of ``sum |t_i| |c_i|^2``."""

    def g(x):
        v = dv = scale = 0.0
        for t, c in terms:
            m, dm = mag2_at(c, x)
            v, dv, scale = v + t * m, dv + t * dm, scale + jnp.abs(t) * m
        return v, dv, scale

    x, ok = found
    for _ in range(2):
        v, dv, _s = g(x)
        dx = v / jnp.where(dv != 0, dv, 1.0)
        take = (dv != 0) & jnp.isfinite(dx) & (jnp.abs(dx) <= 0.5 * x)
        x = jnp.where(take, x - dx, x)
    v, _d, scale = g(x)
    return fused((x, ok & (jnp.abs(v) <= RESIDUAL_RTOL * scale)))  # the polish once for both


def _solve_all(polys):
    """Roots ``(re, im)`` of every ascending list in ``polys``: the short ones
    (degree up to the shortest's + 1: the crossings, degree n - 1 and n) and
    the long ones (the stationary points, degree 2n - 2) each padded with
    leading zeros to their group's largest degree and solved in one batched
    call (two solver instances: one would compile faster but run the
    crossings at twice their degree). The crossings take the finished roots
    (:func:`~rtobjax.numerics.polyroots.roots_of_rows`: two crossings close
    together are a near-double real root, which the solver's last stages
    put on the axis, and the real-root test ``REAL_TOL`` needs that); the
    stationary points, where every real part is a candidate, the raw
    iterates (:func:`~rtobjax.numerics.polyroots.raw_roots_of_rows`)."""
    cut = min(len(a) for a in polys) + 1
    out = [None] * len(polys)
    short = [i for i, a in enumerate(polys) if len(a) <= cut]
    long = [i for i, a in enumerate(polys) if len(a) > cut]
    for group, solve in ((short, roots_of_rows), (long, raw_roots_of_rows)):
        if not group:
            continue
        m = max(len(polys[i]) for i in group)
        rows = [
            jnp.stack([jnp.asarray(v) for v in ([0.0 * polys[i][0]] * (m - len(polys[i])) + list(polys[i]))][::-1])
            for i in group
        ]
        re, im = solve(lax.stop_gradient(jnp.stack(rows)))
        for j, i in enumerate(group):
            out[i] = (re[j], im[j])
    return out


def _real_positive(r, real_tol=None):
    """``(x, ok)``, (m,) arrays, from roots ``r = (re, im)``: ``Re x > 0`` and
    finite, and ``|Im x| <= real_tol Re x`` unless ``real_tol`` is None
    (maxima, where every real part is a point of the axis; see the module
    docstring); ``x`` is 1 where not ``ok``."""
    re, im = r
    ok = (re > 0) & jnp.isfinite(re)
    if real_tol is not None:
        ok = ok & (jnp.abs(im) <= real_tol * re)
    return jnp.where(ok, re, 1.0), ok


class _Resp(NamedTuple):
    N: jnp.ndarray
    D: jnp.ndarray
    t0: jnp.ndarray
    h2: jnp.ndarray


def _response_polys(num, den, e):
    N, D = rescale(num, e), rescale(den, e)
    n = den.shape[-1] - 1
    t0 = N[n] / D[n]
    h2 = DROP2 * t0 * t0
    level = trim(sub(mag2(N), mag2(D), h2), TRIM_RTOL)
    stat = _stationary(N, D)
    return _Resp(N, D, t0, h2), [level, stat]


def _response_finish(r: _Resp, sigma, level_roots, stat_roots) -> Response:
    x, ok = _crossings([(1.0, r.N), (-r.h2, r.D)], _real_positive(level_roots, REAL_TOL))
    xb = jnp.min(jnp.where(ok, x, jnp.inf))
    defined = jnp.isfinite(r.t0) & (r.t0 != 0)
    bw = jnp.where(defined, jnp.sqrt(xb) * sigma, jnp.nan)
    peak2, xp = _max_ratio(r.N, r.D, (r.N[0] / r.D[0]) ** 2, _real_positive(stat_roots))
    return Response(bw, jnp.sqrt(peak2), jnp.sqrt(xp) * sigma)


def _margin_polys(p, q, k, e):
    P, Q = rescale(p, e), rescale(q, e)
    gain = trim(sub(mag2(Q), mag2(P), 1.0 / (k * k)), TRIM_RTOL)
    return (P, Q), [jw_crossing_poly(P, Q), gain, _stationary(P, P + k * Q)]


def _margin_finish(P, Q, k, sigma, r_roots, gain_roots, stat_roots) -> Margins:
    n = P.shape[-1] - 1
    dt = P.dtype
    inf = jnp.asarray(jnp.inf, dt)
    # phase crossovers: K_i > 0 at which P + K_i Q has a root j w_i; factor K_i / k.
    # Candidates: w = 0 and w = inf (the constant or the leading coefficient
    # through zero), then the positive real roots of R
    (pe, po), (qe, qo) = even_odd(P), even_odd(Q)
    xs, ks, oks = (jnp.stack(v) for v in jw_crossings(P, Q, r_roots))
    # jw_crossings admits near-real roots generously (right for the gain
    # limit's intervals, wrong here): keep a crossing only where
    # P(jw) + K_i Q(jw) = 0 holds to RESIDUAL_RTOL
    vpe, vpo, vqe, vqo = (polyval_d(cs, xs)[0] for cs in (pe, po, qe, qo))
    res = jnp.abs(vpe + ks * vqe) + jnp.abs(vpo + ks * vqo)
    scale = jnp.abs(vpe) + jnp.abs(ks * vqe) + jnp.abs(vpo) + jnp.abs(ks * vqo)
    oks = oks & (res <= RESIDUAL_RTOL * scale)
    ends_k = jnp.stack([-P[i] / jnp.where(Q[i] != 0, Q[i], 1.0) for i in (n, 0)])
    ends_ok = jnp.stack([Q[n] != 0, Q[0] != 0])
    f = jnp.concatenate([ends_k, ks]) / k
    ok = jnp.concatenate([ends_ok, oks]) & jnp.isfinite(f) & (f > 1)
    x = jnp.concatenate([jnp.asarray([0.0, jnp.inf], dt), xs])
    fc = jnp.where(ok, f, inf)
    i = jnp.argmin(fc)  # the least factor; ties: the first candidate
    gm, xpc = fc[i], jnp.where(ok[i], x[i], jnp.nan)
    # gain crossovers |k Q| = |P|
    x, ok = _crossings([(k * k, Q), (-1.0, P)], _real_positive(gain_roots, REAL_TOL))
    w = jnp.sqrt(x)
    vpe, vpo, vqe, vqo = (polyval_d(cs, x)[0] for cs in (pe, po, qe, qo))
    # arg L = arg(Q conj P), Q(jw) = qe + j w qo
    re = vqe * vpe + x * vqo * vpo
    im = w * (vqo * vpe - vqe * vpo)
    pm_i = jnp.remainder(jnp.degrees(jnp.arctan2(im, re)), 360.0) - 180.0
    dm_i = jnp.radians(jnp.remainder(pm_i, 360.0)) / (w * sigma)
    a = jnp.where(ok & (jnp.abs(pm_i) < inf), jnp.abs(pm_i), inf)
    i = jnp.argmin(a)  # the smallest |PM|; ties: the first crossover
    pm = jnp.where(a[i] < inf, pm_i[i], inf)
    xgc = jnp.where(a[i] < inf, x[i], jnp.nan)
    dm = jnp.min(jnp.where(ok & (dm_i < inf), dm_i, inf))
    c = P + k * Q
    ms2, xms = _max_ratio(P, c, (P[0] / c[0]) ** 2, _real_positive(stat_roots))
    return Margins(gm, jnp.sqrt(xpc) * sigma, pm, jnp.sqrt(xgc) * sigma, dm, jnp.sqrt(ms2), jnp.sqrt(xms) * sigma)


def response(num, den) -> Response:
    """:class:`Response` of ``T = num / den`` (``num``, ``den``: (n+1,)
    descending, same length, ``den[0] != 0``). Method: module docstring."""
    e = scale_of(den)
    r, polys = _response_polys(num, den, e)
    return _response_finish(r, pow2(e, den.dtype), *_solve_all(polys))


def margins(p, q, k) -> Margins:
    """:class:`Margins` of ``L = k q / p`` (``p``, ``q``: (n+1,) descending,
    n >= 2, ``p[0] != 0``; ``k > 0`` scalar). Method: module docstring; the
    phase crossovers are :func:`~rtobjax.numerics.polyroots.jw_crossings` of
    ``(p, q)``, so ``k * gain_margin`` is a breakpoint of
    :func:`~rtobjax.numerics.polyroots.max_stable_gain`."""
    e = scale_of(p + k * q)
    (P, Q), polys = _margin_polys(p, q, k, e)
    return _margin_finish(P, Q, k, pow2(e, p.dtype), *_solve_all(polys))


def measures(nums, den, p, q, k) -> tuple[tuple[Response, ...], Margins]:
    """:func:`response` of ``num / den`` for each of ``nums`` and
    :func:`margins` of ``(p, q, k)`` with one batched root solve (``den`` a
    positive multiple of ``p + k q``)."""
    e = scale_of(den)
    sigma = pow2(e, den.dtype)
    resp, polys = [], []
    for num in nums:
        r, ps = _response_polys(num, den, e)
        resp.append(r)
        polys += ps
    (P, Q), ps = _margin_polys(p, q, k, e)
    sol = _solve_all(polys + ps)
    out = tuple(_response_finish(r, sigma, *sol[2 * i : 2 * i + 2]) for i, r in enumerate(resp))
    return out, _margin_finish(P, Q, k, sigma, *sol[2 * len(resp) :])
