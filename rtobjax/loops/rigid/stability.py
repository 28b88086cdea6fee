"""Stability of the closed loop: the paper's criterion, full Routh-Hurwitz,
poles, margins.

For the quartic ``a4 s^4 + a3 s^3 + a2 s^2 + a1 s + a0`` (``a4 = J > 0``) the
Routh array's first column is ``a4, a3, f1, c1, a0`` with

    f1 = (a3 a2 - a4 a1) / a3          (the paper's eq. (3))
    c1 = (f1 a1 - a3 a0) / f1 = Delta3 / H2

where ``H2 = a3 a2 - a4 a1`` and ``Delta3 = a1 H2 - a3^2 a0`` are the Hurwitz
determinants. The loop is stable iff every coefficient is > 0, ``f1 > 0`` and
``c1 > 0`` (Routh 1877; e.g. Ogata, Modern Control Engineering, 5.6). The paper
states only ``f1 > 0``.

Numerical tolerance (``MARGINAL_RTOL``): each Hurwitz quantity is a sum of
products of the parameters; its rounding error is bounded by a small multiple
of eps times the sum of the absolute values of its terms. A point is flagged
``marginal`` when some quantity that decides its verdict is within
``MARGINAL_RTOL`` (1e-9, i.e. ~4.5e6 eps, far above the rounding bound and
far below any physically meaningful margin) of zero relative to that sum:
there, the verdict may flip under rounding of the *inputs* and should not be
trusted.

Speed (:func:`analyze`): the report is evaluated in ``BLOCK``-point blocks
(its kernels pass intermediates through memory, which stays in cache), with
fields of one element kept as scalars, compiled on CPU with 512-bit vectors
preferred, and the input values are checked by the kernel's own ``valid``
flag (:func:`rtobjax.loops.rigid.params.validate` then runs only to name a bad field).
``rtobjax bench core`` measures it against numpy's batched eigenvalues.

Precision: :func:`analyze` and :func:`poles` compute in float64 only (inputs
are cast to float64; importing rtobjax enables ``jax_enable_x64``); there is
no dtype argument. :func:`analyze_point` is dtype-generic, and the sweep
engine's ``compute_dtype = "float32"`` mode calls it with float32 fields and
validates the result against float64 on a sample. In float32 the Routh
quantities keep their verdicts on wide random points, but the pole-derived
keys (``spectral_abscissa``, ``damping_ratio``, ``natural_frequency``,
``max_stable_K_p``) do not on a few per cent of them: the quartic solver's
Newton polish cannot recover float32's lost digits when the roots span
decades, and far breakpoints exceed float32's range (BENCHMARKS.md has the
measured fractions). In float32, ``marginal`` (1e-9 relative) is below the
arithmetic's resolution and does not flag points whose verdict float32
rounding decides.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

import jax
import jax.numpy as jnp

from rtobjax.loops.rigid.model import CharPoly, char_poly, char_poly_kp, char_poly_scaled, mismatch
from rtobjax.loops.rigid.params import FIELDS, NONNEGATIVE_FIELDS, POSITIVE_FIELDS, Params, validate
from rtobjax.numerics.batch import BLOCK, CPU_OPTIONS, blocked, flat_params, is_traced, one_block, vmap_points
from rtobjax.numerics.fusion import fused
from rtobjax.numerics.roots import (
    cubic_real_roots,
    pow2_below_inverse,
    quartic_dominant,
    quartic_roots,
)

__all__ = [
    "MARGINAL_RTOL",
    "METRICS",
    "analyze",
    "analyze_point",
    "poles",
    "routh",
    "routh_stable",
    "routh_point",
    "max_stable_K_p",
    "first_unstable_K_p",
    "gain_limits",
    "minimum_phase",
]

MARGINAL_RTOL = 1e-9

#: Keys of :func:`analyze`, in order (their units and long names are in
#: :data:`rtobjax.metrics.METRICS`).
METRICS: tuple[str, ...] = (
    "f1",
    "stable_paper",
    "routh_c1",
    "stable",
    "spectral_abscissa",
    "damping_ratio",
    "natural_frequency",
    "marginal",
    "max_stable_K_p",
    "first_unstable_K_p",
    "minimum_phase",
    "valid",
)


def _valid(p: Params):
    ok = jnp.array(True)
    for name in FIELDS:
        v = getattr(p, name)
        ok = ok & jnp.isfinite(v)
        if name in POSITIVE_FIELDS:
            ok = ok & (v > 0)
        elif name in NONNEGATIVE_FIELDS:
            ok = ok & (v >= 0)
    return ok


def _hurwitz(c: CharPoly):
    """The Hurwitz determinants ``H2``, ``Delta3`` and the sums of the absolute
    values of their terms (+1e-300), the scale of their rounding error."""
    a4, a3, a2, a1, a0 = c
    H2 = a3 * a2 - a4 * a1
    D3 = a1 * H2 - a3 * a3 * a0
    sH2 = jnp.abs(a3 * a2) + jnp.abs(a4 * a1) + 1e-300
    sD3 = jnp.abs(a1 * a3 * a2) + jnp.abs(a1 * a4 * a1) + jnp.abs(a3 * a3 * a0) + 1e-300
    return H2, D3, sH2, sD3


def routh(c: CharPoly):
    """Routh-Hurwitz quantities of one quartic: ``(f1, c1, stable, paper, margin)``
    where ``margin`` is the smallest relative size (see module docstring) of the
    quantities that decide the verdict."""
    a4, a3, a2, a1, a0 = c
    H2, D3, sH2, sD3 = _hurwitz(c)
    f1 = H2 / a3
    c1 = D3 / H2
    coef_pos = (a3 > 0) & (a2 > 0) & (a1 > 0) & (a0 > 0)
    stable = coef_pos & (H2 > 0) & (D3 > 0)
    paper = f1 > 0
    return f1, c1, stable, paper, jnp.minimum(jnp.abs(H2) / sH2, jnp.abs(D3) / sD3)


def routh_stable(p: Params):
    """The full Routh-Hurwitz verdict alone (bool, parameters' shape); the fast
    path: on :func:`rtobjax.model.char_poly_scaled` (division-free, ``K_tn``
    times the polynomial), so away from the marginal band it equals
    ``analyze(p)["stable"]``; no validation (needs ``K_tn > 0``)."""
    return routh(char_poly_scaled(p))[2]


def routh_point(p: Params) -> dict[str, jnp.ndarray]:
    """The ``routh`` group at one point: :func:`routh`'s verdicts, ``marginal``
    and ``valid``, no roots."""
    valid = _valid(p)
    c = char_poly(p)
    f1, c1, stable, paper, _ = routh(c)
    P, Q = char_poly_kp(p)
    return {
        "f1": jnp.where(valid, f1, jnp.nan),
        "stable_paper": paper & valid,
        "routh_c1": jnp.where(valid, c1, jnp.nan),
        "stable": stable & valid,
        "marginal": _marginal(c, P, Q, p.K_p) & valid,
        "valid": valid,
    }


def _marginal(c: CharPoly, P: CharPoly, Q: CharPoly, K_p):
    """``marginal``: some quantity that decides the verdict (``H2``, ``Delta3``,
    a coefficient ``a_k = p_k + K_p q_k``, k < 4, ``a_0`` included: a pole at
    s = 0, from K_env = 0 or K_p = 0, is marginal) is within ``MARGINAL_RTOL``
    of zero relative to the sum of the absolute values of its terms (the
    module docstring). Written as ``|x| < RTOL * sum`` rather than as the
    ratio ``routh`` returns: the same test without 6 divisions per point."""
    H2, D3, sH2, sD3 = _hurwitz(c)
    t = MARGINAL_RTOL
    m = (jnp.abs(H2) < t * sH2) | (jnp.abs(D3) < t * sD3)
    # CharPoly is (a4, a3, a2, a1, a0); a4 = J does not depend on K_p
    for pk, qk in zip(P[1:], Q[1:], strict=True):
        # <=, not < with a tiny floor: an exactly zero coefficient (K_env = 0
        # or K_p = 0 makes a0 = 0) is marginal, and a 1e-300 floor times RTOL
        # is subnormal, flushed to zero on XLA CPU
        m = m | (jnp.abs(pk + K_p * qk) <= t * (jnp.abs(pk) + jnp.abs(K_p * qk)))
    return m


# 3-comparator sorting network; elementwise min/max vectorise, unlike XLA's
# per-row sort. tests/test_stability.py checks it on all 2^3 zero-one inputs
# (the 0-1 principle).
SORT3 = ((0, 1), (1, 2), (0, 1))


def _sort3(x):
    x = list(x)
    for i, j in SORT3:
        x[i], x[j] = jnp.minimum(x[i], x[j]), jnp.maximum(x[i], x[j])
    return x


def max_stable_K_p(p: Params):
    """Supremum of the K_p > 0 that make the loop stable, the other parameters
    fixed: ``inf`` where every large K_p is stable, 0 where no K_p > 0 is.
    Elementwise: any broadcast shape, under ``vmap`` or not; [1/(kg m^2)].
    The first of :func:`gain_limits`; see there for the method."""
    return gain_limits(p)[0]


def first_unstable_K_p(p: Params):
    """The least K_p > 0 at which the loop is unstable, the other parameters
    fixed: the gain at which a user raising K_p from 0 loses stability (0
    where it is unstable for every small K_p > 0, ``inf`` where every K_p > 0
    is stable); [1/(kg m^2)]. Equals :func:`max_stable_K_p` where the stable
    set is one interval; below it where the set has gaps (a tiny mismatch,
    e.g. ``J_n = J (1 - 1e-15)``, can make it unstable from K_p ~ 13 to 1e20
    and stable again beyond 1e22: the supremum is then ``inf``, this is 13).
    The second of :func:`gain_limits`."""
    return gain_limits(p)[1]


def gain_limits(p: Params):
    """``(max_stable_K_p, first_unstable_K_p)`` of each point (see those).

    Exact up to root-finding. The coefficients are affine in K_p, ``a_k = p_k
    + K_p q_k`` (:func:`rtobjax.model.char_poly_kp`), so ``Delta3 = a1 H2 - a3^2
    a0`` is a cubic in K_p. With ``a4 = J > 0``, the loop is stable iff
    ``a3, a2, a1, a0 > 0`` and ``Delta3 > 0`` (these imply ``H2 > 0``: ``a1 H2
    = Delta3 + a3^2 a0 > 0``), and ``a0 = K_p q0`` has the sign of ``q0`` for
    every K_p > 0. The affine conditions ``a3, a2, a1 > 0`` hold on one
    interval ``(L, U)`` (from the roots ``-p_k/q_k``), and inside it the
    verdict can change only at the roots of ``Delta3``; these split ``(L, U)``
    into at most 4 intervals, on each of which the full Routh verdict is
    evaluated once, at the midpoint. The answer is the right end of the last
    stable interval.

    A tiny nominal/actual mismatch (``dJ = J - kappa J_n`` or ``dB`` ~ eps
    relative) makes the leading coefficients of ``a3(K_p)`` and ``Delta3(K_p)``
    tiny: breakpoints then lie at K_p ~ 1/dJ (1e13..1e23), decades from the
    others. :func:`rtobjax.roots.cubic_real_roots` deflates the dominant root so
    the moderate ones keep full accuracy, and each interval's verdict is
    evaluated on the polynomial scaled by a power of two ~ ``1/max(1, K_p)``
    (exact; no overflow far out). The far breakpoints themselves inherit dJ's rounding (relative error
    ~ eps/|relative mismatch|), inherent to forming dJ in floating point.

    The stable set in K_p need not be an interval: on wide random draws with
    mismatch, ~7 % of the points with ``inf`` are stable for small K_p,
    unstable in a middle band and stable again beyond it. ``inf`` then still
    means "every K_p above some value is stable", not "every K_p is stable".
    """
    P, Q = char_poly_kp(p)
    a4 = P.a4
    # H2(k) = (p3 + k q3)(p2 + k q2) - a4 (p1 + k q1) = h2 k^2 + h1 k + h0
    h2 = Q.a3 * Q.a2
    h1 = P.a3 * Q.a2 + Q.a3 * P.a2 - a4 * Q.a1
    h0 = P.a3 * P.a2 - a4 * P.a1
    # Delta3(k) = (p1 + k q1) H2(k) - (p3 + k q3)^2 k q0   (p0 = 0). Its
    # leading coefficient q1 h2 - q3^2 q0 factors (sympy) as
    # w^3 dJ dB (g_d (dB + g_d dJ) + K_env), w = J_n g_r: written so, it is
    # exactly 0 when dJ or dB is, where the expanded difference rounds (or,
    # fused differently under jit, does not) to ~1e-33 and makes a spurious
    # breakpoint near 1e35 whose far side rounding then decides
    _, dJ, dB = mismatch(p)
    w = p.J_n * p.g_r
    d3 = w * w * w * dJ * dB * (p.g_d * (dB + p.g_d * dJ) + p.K_env)
    d2 = Q.a1 * h1 + P.a1 * h2 - 2.0 * P.a3 * Q.a3 * Q.a0
    d1 = Q.a1 * h0 + P.a1 * h1 - P.a3 * P.a3 * Q.a0
    d0 = P.a1 * h0
    # one kernel for the shared coefficients (rtobjax.fusion), not one each
    P, Q, (d3, d2, d1, d0) = fused((P, Q, (d3, d2, d1, d0)))
    # the affine conditions a3, a2, a1 > 0 hold exactly on an interval (L, U)
    # of K_p: a stable K_p lies in it, and inside it the verdict can change
    # only at the roots of Delta3 (at most 3), so at most 4 sub-intervals
    inf = jnp.inf
    lo_all, hi_all = jnp.zeros_like(d0), jnp.full_like(d0, inf)
    for k in (1, 2, 3):
        r = _safe_neg_ratio(P[k], Q[k])
        lo_all = jnp.where(Q[k] > 0, jnp.maximum(lo_all, r), lo_all)
        hi_all = jnp.where(Q[k] < 0, jnp.minimum(hi_all, r), hi_all)
    b = _sort3([jnp.where((r > lo_all) & (r < hi_all), r, hi_all) for r in cubic_real_roots(d3, d2, d1, d0)])
    lo = [lo_all] + b
    hi = b + [hi_all]
    last = jnp.full_like(d0, -1.0)
    # first unstable: 0 when the affine conditions fail on (0, L); else the
    # left end of the first non-empty interval that is unstable, or U if none
    first = jnp.where(lo_all > 0, 0.0, hi_all)
    run = lo_all <= 0
    for lo_k, hi_k in zip(lo, hi, strict=True):
        # the verdicts are piecewise constant: no derivative through them (and
        # the power-of-two scaling below has none)
        lo_s, hi_s = jax.lax.stop_gradient(lo_k), jax.lax.stop_gradient(hi_k)
        mid = jnp.where(jnp.isfinite(hi_s), 0.5 * (lo_s + hi_s), 2.0 * lo_s + 1.0)
        # the verdict is invariant under positive scaling of the polynomial:
        # scale by 2^-e ~ 1/max(1, mid) so that Delta3 (cubic in K_p) cannot
        # overflow at a representative far out (breakpoints near -p_k/q_k with
        # tiny q_k); a power of two makes the scaling exact and division-free
        inv = jnp.where(mid > 1.0, pow2_below_inverse(mid), 1.0)  # mid * inv in [1, 2)
        t = mid * inv
        st = routh(CharPoly(*(pk * inv + t * qk for pk, qk in zip(P, Q, strict=True))))[2]
        nonempty = hi_s > lo_s
        st = st & jnp.isfinite(mid) & nonempty
        # intervals come in increasing order: a later stable one overrides
        last = jnp.where(st, hi_k, last)
        bad = ~st & nonempty
        first = jnp.where(run & bad, lo_k, first)
        run = run & ~bad
    return jnp.where(last < 0, 0.0, last), first


def _safe_neg_ratio(pk, qk):
    ok = qk != 0
    return jnp.where(ok, -pk / jnp.where(ok, qk, 1.0), jnp.inf)


def minimum_phase(p: Params):
    """Whether all zeros of ``tau_ext_hat / tau_cmd`` are in the open left half
    plane. The numerator factors as ``K_p J_n g_r (s + g_d)(dJ s^2 + dB s + K_env)``
    (see :mod:`rtobjax.model`), so this is a sign test, exact in floating point
    when nominal equals actual (``dJ = dB = 0`` exactly)."""
    kappa = p.K_t / p.K_tn
    dJ = p.J - kappa * p.J_n
    dB = p.B - kappa * p.B_n
    K = p.K_env
    quad = jnp.where(
        dJ != 0,
        ((dJ > 0) & (dB > 0) & (K > 0)) | ((dJ < 0) & (dB < 0) & (K < 0)),
        jnp.where(dB != 0, (K / jnp.where(dB != 0, dB, 1.0)) > 0, K != 0),
    )
    return quad & (p.K_p > 0)


def analyze_point(p: Params) -> dict[str, jnp.ndarray]:
    """:func:`analyze` for one point (scalar fields); vmap this."""
    valid = _valid(p)
    c = char_poly(p)
    f1, c1, stable, paper, _ = routh(c)
    P, Q = char_poly_kp(p)
    gains = gain_limits(p)
    best_re, zeta, wn = quartic_dominant(*c, iters=3)
    nan = jnp.nan
    out = {
        "f1": f1,
        "stable_paper": paper,
        "routh_c1": c1,
        "stable": stable,
        "spectral_abscissa": best_re,
        "damping_ratio": zeta,
        "natural_frequency": wn,
        "marginal": _marginal(c, P, Q, p.K_p),
        "max_stable_K_p": gains[0],
        "first_unstable_K_p": gains[1],
        "minimum_phase": minimum_phase(p),
    }
    out = {k: (v & valid) if v.dtype == jnp.bool_ else jnp.where(valid, v, nan) for k, v in out.items()}
    out["valid"] = valid
    # one XLA fusion for all keys (rtobjax.fusion); a tuple keeps the key order
    return dict(zip(out, fused(tuple(out.values())), strict=True))


@functools.cache
def _analyze_fn(backend: str):
    """The report over flat fields, for one backend: blocks for the CPU's
    caches (a GPU takes all points in one launch)."""
    block = BLOCK if backend == "cpu" else 2**62
    return lambda q: blocked(lambda b: vmap_points(analyze_point, b), q, block)


@functools.cache
def _analyze_jit(backend: str):
    return jax.jit(_analyze_fn(backend), compiler_options=CPU_OPTIONS if backend == "cpu" else None)


def _analyze_flat(p: Params):
    # inside a caller's jit, compiler_options are not allowed (nor needed)
    backend = jax.default_backend()
    return _analyze_fn(backend)(p) if is_traced(p) else one_block(_analyze_jit(backend), p)


@jax.jit
def _poles_flat(p: Params):
    return vmap_points(lambda q: quartic_roots(*char_poly(q), iters=3), p)


def analyze(params: Params) -> Mapping[str, jnp.ndarray]:
    """Stability report of the loop at every point of ``params``.

    Returns a dict of arrays of the parameters' broadcast shape:
    ``f1`` (paper eq. 3), ``stable_paper`` (f1 > 0), ``routh_c1`` (s^1 Routh
    element), ``stable`` (full Routh-Hurwitz), ``spectral_abscissa`` [1/s],
    ``damping_ratio`` (min over poles, -Re/|s|), ``natural_frequency`` [rad/s]
    (|s| of the pole with the largest real part), ``marginal`` (verdict within
    ``MARGINAL_RTOL`` of flipping), ``max_stable_K_p``, ``minimum_phase``,
    ``valid``.

    Concrete bad input raises ``ValueError`` naming the field; inside ``jit`` or
    ``vmap`` (traced values) bad points get ``valid = False``, NaN floats and
    False booleans instead.

    Calls of up to :data:`~rtobjax.numerics.batch.BLOCK` points run one
    compiled program, padded to a block (:func:`~rtobjax.numerics.batch.one_block`),
    so a new batch size does not compile again.
    """
    # the values are checked by the kernel itself (``valid``), not by a
    # separate pass over the inputs (4 ns per point, 5 % of the report);
    # validate() runs only to name the bad field
    try:
        flat, shape = flat_params(params)
    except (TypeError, ValueError):
        validate(params)
        raise
    out = _analyze_flat(flat)
    ok = out["valid"]
    if not isinstance(ok, jax.core.Tracer) and not bool(jnp.all(ok)):
        validate(params)
    return {k: v.reshape(shape) for k, v in out.items()}


def poles(params: Params) -> jnp.ndarray:
    """Closed-loop poles, shape ``params.shape + (4,)`` complex, sorted by
    descending real part. Computed in jnp (no LAPACK), so it runs on a GPU."""
    validate(params)
    flat, shape = flat_params(params)
    return one_block(_poles_flat, flat).reshape(shape + (4,))
