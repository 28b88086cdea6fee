"""Polynomials of state-space models and their Routh-Hurwitz test, in pure jnp.

Convention: coefficients in descending order, ``c[0]`` the leading
coefficient, ``c[n]`` the constant term (numpy's ``np.poly``/``np.roots``).
Every function is written for one point (a coefficient vector ``(n+1,)``,
a matrix ``(n, n)``) with Python loops over the static degree, unrolled at
trace time; batch with :func:`jax.vmap`. No ``jnp.linalg``, callbacks or
custom calls (tested on the lowered HLO): everything lowers to elementwise
XLA ops and small reductions, and is jit-, vmap- and grad-friendly.
Dtype-generic (float64 with ``jax_enable_x64``; float32 works, without a
useful ``marginal`` band).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .bits import exponent as _exponent
from .bits import pow2 as _pow2
from .fusion import fused
from .minors import det_poly, expansion_cost

__all__ = ["MARGINAL_RTOL", "Routh", "charpoly", "polyval_jw", "routh", "routh_stable", "ss_numerator"]

MARGINAL_RTOL = 1e-9


def _float(x):
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.result_type(float))


class Routh(NamedTuple):
    """Result of :func:`routh`: ``stable`` (bool), ``marginal`` (bool),
    ``first_column`` ((n+1,), the Routh array's first column)."""

    stable: jax.Array
    marginal: jax.Array
    first_column: jax.Array


def _inv_pow2(x):
    """``2^-floor(log2 |x|)`` for normal ``x`` (float32/float64), exact, from
    the exponent bits (``|x| * _inv_pow2(x)`` is in [1, 2)); clipped for 0,
    subnormals, inf and NaN (callers only use it where those no longer
    matter). Locally constant, so its gradient is stopped."""
    x = jax.lax.stop_gradient(x)
    fi = jnp.finfo(x.dtype)
    itype = jnp.int64 if fi.bits == 64 else jnp.int32
    bias, mant = fi.maxexp - 1, fi.nmant
    e = (jax.lax.bitcast_convert_type(x, itype) >> mant) & (2 * bias + 1)
    return jax.lax.bitcast_convert_type(jnp.maximum(2 * bias - e, 1) << mant, x.dtype)


def _routh_core(c, s):
    """Normalised Routh first column ``R``, its scales ``S`` (if ``s`` is not
    None) and frame factors ``g`` (``R_i = g_i r_{i,0}``); see :func:`routh`.
    Without ``s``, in float64, the two coefficient rows are left unscaled
    (scaling by powers of two does not change the signs, and products of
    coefficients <= 1e150 cannot overflow)."""
    n = c.shape[-1] - 1
    first = s is not None or c.dtype != jnp.float64
    k0, k1 = (_inv_pow2(c[0]), _inv_pow2(c[1])) if first else (1, 1)
    P, C = [c[k] * k0 for k in range(0, n + 1, 2)], [c[k] * k1 for k in range(1, n + 1, 2)]
    if s is not None:
        SP, SC = [s[k] * k0 for k in range(0, n + 1, 2)], [s[k] * k1 for k in range(1, n + 1, 2)]
    R, S, g = [P[0], C[0]], [], [k0, k1]
    if s is not None:
        S = [SP[0], SC[0]]
    for _ in range(1, n):
        p0, c0 = P[0], C[0]
        new = [c0 * P[j + 1] - (p0 * C[j + 1] if j + 1 < len(C) else 0) for j in range(len(P) - 1)]
        k = _inv_pow2(new[0])
        if s is not None:
            a0, b0 = jnp.abs(p0), jnp.abs(c0)
            dp = SP[0] + a0 * SC[0]  # |C_{j+1}| dp / |c0| bounds the pivot-error term; |c0| >= 1
            Snew = [
                (b0 * SP[j + 1] + (a0 * SC[j + 1] + jnp.abs(C[j + 1]) * dp if j + 1 < len(C) else 0)) * k
                for j in range(len(P) - 1)
            ]
            SP, SC = SC, Snew
            S.append(Snew[0])
        g.append(g[-2] * c0 * k)
        P, C = C, [x * k for x in new]
        R.append(C[0])
    return R, S, g


def routh(c, scale=None) -> Routh:
    """Routh-Hurwitz test of ``c[0] s^n + ... + c[n]`` (``c``: (n+1,), real,
    n >= 1, ``c[0] > 0`` assumed: a polynomial with ``c[0] <= 0`` is reported
    not stable; multiply by -1 first if that is meant).

    The Routh array (Routh 1877; Ogata, Modern Control Engineering, 5th ed.,
    sec. 5.6) has rows ``r_0 = (c0, c2, ...)``, ``r_1 = (c1, c3, ...)`` and

        r_{i+1,j} = r_{i-1,j+1} - q_i r_{i,j+1},   q_i = r_{i-1,0} / r_{i,0};

    all roots lie in the open left half-plane iff every first-column entry
    ``r_{i,0}`` (i = 0..n; ``r_{n,0} = c[n]``) is > 0. ``stable`` is that
    verdict in floating point, bit for bit that of :func:`routh_stable` (same
    arithmetic); False on a zero pivot and on NaN.

    ``marginal``: the entry that decides the verdict (the first one that is
    not clearly > 0) is within ``MARGINAL_RTOL`` of zero relative to its
    rounding scale ``s``, propagated alongside the array from the coefficient
    scales ``scale`` ((n+1,), >= |c|, default ``|c|``; pass e.g. the sums of
    the absolute values of the terms each coefficient was formed from, so
    that a coefficient that cancelled to ~0 is flagged):

        s_{i+1,j} = s_{i-1,j+1} + |q_i| s_{i,j+1}
                    + |r_{i,j+1}| (s_{i-1,0} + |q_i| s_{i,0}) / |r_{i,0}|,

    a first-order bound on the propagated error (the last term is that of
    ``q_i`` itself; in the normalised rows below it is over-estimated by at
    most 2x). With ``marginal`` False the verdict is, to first order, that of
    every polynomial whose coefficients lie within ~1e-9 of their scales
    (measured: 0 disagreements with exact roots outside the flag on 1e5
    random polynomials, tests/test_polynomial.py); ``MARGINAL_RTOL`` =
    1e-9 (~4.5e6 eps) sits far above float64 rounding and far below physical
    margins. A zero pivot (e.g. a root at 0 or a pair on the imaginary axis)
    is marginal and not stable; a pair on the axis whose coefficients were
    rounded gives a tiny entry of either sign: marginal, with either
    verdict. In float32 the band is below the rounding level and flags
    nothing useful. Differentiable in ``first_column``.

    Computed division-free as in :func:`routh_stable` (rows known up to
    positive factors, normalised by powers of two) and one division per entry
    at the end for ``first_column``; entries past a zero pivot, where the
    array is undefined, come out inf or NaN.
    """
    c = _float(c)
    s = jnp.abs(c) if scale is None else jnp.asarray(scale, c.dtype)
    R, S, g = _routh_core(c, s)
    decided = jnp.zeros((), bool)
    marginal = jnp.zeros((), bool)
    for r, sr in zip(R, S):
        band = MARGINAL_RTOL * sr
        clear_pos = r > band
        uncertain = ~clear_pos & ~(r < -band)  # NaN included
        marginal = marginal | (~decided & uncertain)
        decided = decided | ~clear_pos
    stable = functools.reduce(jnp.logical_and, [r > 0 for r in R])
    col = [r / gi for r, gi in zip(R[2:], g[2:])]
    stable, marginal, *col = fused([stable.astype(c.dtype), marginal.astype(c.dtype), *col])
    return Routh(stable > 0, marginal > 0, jnp.stack([c[0], c[1], *col]))


def routh_stable(c):
    """The Routh-Hurwitz verdict of :func:`routh` alone (bool; ``c``: (n+1,),
    float32 or float64, ``c[0] > 0`` assumed), the cheap path.

    Division-free, sign-preserving form: with rows known only up to positive
    factors, ``r'_{i+1,j} = r_{i,0} r_{i-1,j+1} - r_{i-1,0} r_{i,j+1}`` is
    ``r_{i,0}`` (> 0 while the verdict is still open) times the true entry,
    and each row is multiplied by the exact power of two that brings its
    first entry into [1, 2): the entries stay ratios of true Routh entries
    (no overflow for coefficients spanning 1e-12..1e40) and only their signs
    are used. XLA counts divisions as expensive and will not duplicate them
    into several consumers, which splits the divided recurrence into ~40
    kernels passing intermediates through memory; this form compiles to one
    vectorised loop (measured 8x faster; degree 8, float64, 2 cores: 120-170
    M points/s, 80-95 % of a kernel that only reads the (N, 9) input, i.e.
    memory-bound). Once an entry is <= 0 (zero pivot
    included) the verdict is False whatever follows (inf/NaN only arise
    after that). Away from the marginal band of :func:`routh` it is the
    verdict of the exact coefficients.
    """
    R, _, _ = _routh_core(_float(c), None)
    return functools.reduce(jnp.logical_and, [r > 0 for r in R])


def _entries(A):
    """``A`` (n, n) as a list of rows of scalars. The reductions below work on
    these: under ``vmap`` each entry is an (N,) vector of the batch, so every
    operation is elementwise over the points (SIMD across them), where
    whole-matrix operations on (N, n, n) would reduce over axes of 4-9
    elements (BENCHMARKS.md, the generic path's polynomials)."""
    n = A.shape[-1]
    return [[A[i, j] for j in range(n)] for i in range(n)]


#: largest matrix reduced in scalar form (:func:`_entries`); larger ones go
#: through whole-matrix operations, which compile 2-4x faster there and run
#: 1.2-2.3x slower (BENCHMARKS.md, the generic path's polynomials)
SCALAR_MAX = 5


def _reduced(A, sweeps):
    """Balanced upper Hessenberg form of ``A`` (n, n) as entries
    (:func:`_entries`): the scalar form up to ``SCALAR_MAX``, the
    whole-matrix one above (the same algorithm; sums may round in another
    order)."""
    if A.shape[-1] <= SCALAR_MAX:
        return _hessenberg(_balance(_entries(A), sweeps))
    return _entries(_hessenberg_matrix(_balance_matrix(A, sweeps)))


def _balance(a, sweeps):
    """``D^-1 A D`` with ``D`` diagonal, entries powers of two (so exact, and
    the spectrum and characteristic polynomial are unchanged): the balancing
    of Parlett & Reinsch (1969), "Balancing a matrix for calculation of
    eigenvalues and eigenvectors", Numer. Math. 13 (Golub & Van Loan, Matrix
    Computations, 4th ed., sec. 7.5.7), in a simultaneous form: each sweep
    takes the off-diagonal 1-norms ``c_i`` of every column and ``r_i`` of
    every row and scales index i by ``2^round(log2(r_i / c_i) / 4)`` (half of
    the step that would equalise them, as all indices move at once; a full
    step swaps the two entries of a 2 x 2), where that reduces
    ``c_i + r_i`` by 5 % (LAPACK ``gebal``'s test). A fixed number of sweeps
    (measured on D A D^-1, D in 1e-6..1e6, n = 2..8, error relative to the
    sum of |terms|: 1 sweep 2e-9, 2 3e-14, 4 (default) 2e-15, 6 8e-16). One
    sweep is O(n^2) scalar operations, cheaper under ``vmap`` than the
    classical one index at a time.
    The exponents are found without gradient; A's gradient flows through the
    final scaling."""
    n = len(a)
    if n < 2:  # no off-diagonal entries: nothing to balance
        return a
    X = [[jax.lax.stop_gradient(x) for x in row] for row in a]
    d = [jnp.ones_like(X[0][0])] * n
    for _ in range(sweeps):
        ab = [[jnp.abs(x) for x in row] for row in X]
        c = [functools.reduce(jnp.add, [ab[i][j] for i in range(n) if i != j]) for j in range(n)]
        r = [functools.reduce(jnp.add, [ab[i][j] for j in range(n) if j != i]) for i in range(n)]
        f, finv = [], []
        for i in range(n):
            ok = (c[i] > 0) & (r[i] > 0)
            ci, ri = jnp.where(ok, c[i], 1), jnp.where(ok, r[i], 1)
            e = (_exponent(ri) - _exponent(ci) + 2) >> 2
            fi, gi = _pow2(e, ci.dtype), _pow2(-e, ci.dtype)
            ok = ok & (ci * fi + ri * gi < 0.95 * (ci + ri))
            f.append(jnp.where(ok, fi, 1))
            finv.append(jnp.where(ok, gi, 1))
        X = [[X[i][j] * f[j] * finv[i] for j in range(n)] for i in range(n)]
        d = [d[i] * f[i] for i in range(n)]
        # one materialised stage per sweep (and per Householder step below):
        # XLA's CPU fusion would recompute each entry once per consumer, and
        # every entry of a step feeds every entry of the next
        X, d = fused((X, d))
    d = [jax.lax.stop_gradient(x) for x in d]
    dinv = [1 / x for x in d]
    return [[a[i][j] * d[j] * dinv[i] for j in range(n)] for i in range(n)]


def _hessenberg(a):
    """Upper Hessenberg ``Q^T A Q`` by Householder reflections ``P_k``
    (acting on rows/columns k+1..n-1, zeroing column k below the
    subdiagonal), Golub & Van Loan, sec. 7.4.3; backward stable. Entries
    below the subdiagonal are set to exact zeros. ``P_0`` maps column 0
    below the diagonal onto ``e_1`` (used by :func:`ss_numerator`)."""
    n = len(a)
    a = [list(row) for row in a]
    zero = jnp.zeros_like(a[0][0])
    for k in range(n - 2):
        rows = range(k + 1, n)
        ss = functools.reduce(jnp.add, [a[i][k] * a[i][k] for i in rows])
        nrm = jnp.where(ss > 0, jnp.sqrt(jnp.where(ss > 0, ss, 1)), 0)
        x1 = a[k + 1][k]
        v = {i: a[i][k] for i in rows}
        v[k + 1] = x1 + jnp.where(x1 >= 0, nrm, -nrm)
        vv = functools.reduce(jnp.add, [v[i] * v[i] for i in rows])
        beta = jnp.where(vv > 0, 2 / jnp.where(vv > 0, vv, 1), 0)
        bv = {i: beta * v[i] for i in rows}
        # from the left, on columns k.. (those before k are zero below the
        # subdiagonal: set so at the end, and read by nothing)
        for j in range(k, n):
            sj = functools.reduce(jnp.add, [v[i] * a[i][j] for i in rows])
            for i in rows:
                a[i][j] = a[i][j] - bv[i] * sj
        # from the right, on every row
        for i in range(n):
            ti = functools.reduce(jnp.add, [a[i][j] * v[j] for j in rows])
            for j in rows:
                a[i][j] = a[i][j] - ti * bv[j]
        a = fused(a)
    return [[zero if i > j + 1 else a[i][j] for j in range(n)] for i in range(n)]


def _balance_matrix(A, sweeps):
    """:func:`_balance` on the (n, n) array ``A`` in whole-matrix operations
    (the same algorithm, for matrices above ``SCALAR_MAX``)."""
    n = A.shape[-1]
    off = ~jnp.eye(n, dtype=bool)
    X, d = jax.lax.stop_gradient(A), jnp.ones(n, A.dtype)
    for _ in range(sweeps):
        a = jnp.where(off, jnp.abs(X), 0)
        c, r = a.sum(0), a.sum(1)
        ok = (c > 0) & (r > 0)
        c, r = jnp.where(ok, c, 1), jnp.where(ok, r, 1)
        e = (_exponent(r) - _exponent(c) + 2) >> 2
        f, finv = _pow2(e, A.dtype), _pow2(-e, A.dtype)
        ok = ok & (c * f + r * finv < 0.95 * (c + r))
        f, finv = jnp.where(ok, f, 1), jnp.where(ok, finv, 1)
        X = X * f[None, :] * finv[:, None]
        d = d * f
    d = jax.lax.stop_gradient(d)
    return A * d[None, :] * (1 / d)[:, None]


def _hessenberg_matrix(A):
    """:func:`_hessenberg` on the (n, n) array ``A`` in whole-matrix
    operations (for matrices above ``SCALAR_MAX``)."""
    n = A.shape[-1]
    idx = jnp.arange(n)
    for k in range(n - 2):
        x = jnp.where(idx > k, A[:, k], 0)
        ss = (x * x).sum()
        nrm = jnp.where(ss > 0, jnp.sqrt(jnp.where(ss > 0, ss, 1)), 0)
        x1 = A[k + 1, k]
        v = x + jnp.where(idx == k + 1, jnp.where(x1 >= 0, nrm, -nrm), 0)
        vv = (v * v).sum()
        beta = jnp.where(vv > 0, 2 / jnp.where(vv > 0, vv, 1), 0)
        A = A - (beta * v)[:, None] * (v[:, None] * A).sum(0)[None, :]
        A = A - (A * v[None, :]).sum(1)[:, None] * (beta * v)[None, :]
    return jnp.where(idx[:, None] > idx[None, :] + 1, 0, A)


def _hessenberg_det(h, lead):
    """Coefficients (descending, (n+1,)) of ``det(diag(lead) s - H)`` for upper
    Hessenberg ``H`` (n, n), given as its entries ``h`` (:func:`_entries`), and
    static 0/1 ``lead``: the La Budde / Hyman
    recurrence on the leading principal minors (Rehman & Ipsen, "La Budde's
    method for computing characteristic polynomials", 2011; Wilkinson, The
    Algebraic Eigenvalue Problem, sec. 7.11),

        p_{i+1} = (l_i s - h_ii) p_i - sum_{j<i} h_ji (h_{j+1,j} ... h_{i,i-1}) p_j,

    ``p_0 = 1`` (0-based; ``p_i`` is the determinant of the leading i x i
    block, held as i+1 scalars). O(n^3) multiply-adds, no division; written
    on scalars, so that under ``vmap`` every operation is elementwise over
    the batch (4x faster than on coefficient vectors)."""
    n = len(h)
    zero = jnp.zeros_like(h[0][0])
    p = [[zero + 1]]
    for i in range(n):
        q = p[i]
        t = [(q[k] if lead[i] and k <= i else zero) - (h[i][i] * q[k - 1] if k > 0 else zero) for k in range(i + 2)]
        prod = None
        for j in range(i - 1, -1, -1):
            prod = h[j + 1][j] if prod is None else prod * h[j + 1][j]
            w = h[j][i] * prod
            for k in range(j + 1):  # p_j (degree j) sits in the last j+1 slots
                t[i + 1 - j + k] = t[i + 1 - j + k] - w * p[j][k]
        p.append(t)
    return jnp.stack(p[n])


#: a sparse determinant of an (m, m) pencil is expanded
#: (:mod:`rtobjax.numerics.minors`) when the expansion costs at most
#: ``EXPAND_CUBE * m^3`` multiply-adds (balancing and the Householder
#: reduction cost ~4 m^3 flops, square roots and divisions among them;
#: measured in BENCHMARKS.md, the generic path's sparse determinants)
EXPAND_CUBE = 1.0


def _expand(pattern, lead) -> bool:
    """Whether to expand the determinant with this static pattern (None: no)."""
    if pattern is None:
        return False
    m = len(lead)
    return expansion_cost(np.asarray(pattern, bool), lead) <= EXPAND_CUBE * m**3


def charpoly(A, sweeps: int = 4, pattern=None):
    """Coefficients ``(n+1,)`` (descending, ``c[0] = 1``) of ``det(sI - A)``
    for real ``A`` (n, n), n >= 1: :func:`_balance` (``sweeps`` sweeps),
    Householder reduction to upper Hessenberg form, then the La Budde / Hyman
    recurrence (:func:`_hessenberg_det`). Balancing is exact and the
    Householder similarity backward stable, so the error is that of a small
    normwise perturbation of the *balanced* matrix: diagonal similarities
    ``D A D^-1`` with D spanning decades cost no accuracy.

    Measured against exact rational charpolys (tests/test_polynomial.py),
    error relative to the sum of the absolute values of each coefficient's
    terms (the coefficients of ``per(sI + |A|)``): random, integer and
    rational matrices <= 1e-15; ``D A D^-1``, D in 1e-6..1e6, ~1e-15 (tests
    assert 1e-12); a 4-state force loop with entries 1e-2..1e9, 5e-14. Not
    componentwise in general: a matrix whose entries span decades in a way
    no diagonal similarity removes (entries scaled independently by
    10^U(-6, 6)) loses up to ~3e-6 of that scale (``np.poly``, via LAPACK
    eigenvalues, ~1e-7).

    Speed: up to ``SCALAR_MAX`` the reduction runs on scalars (elementwise
    over a vmapped batch), above it in whole-matrix operations; for large
    batches call it in cache-sized blocks (e.g.
    ``jax.lax.map(charpoly, A, batch_size=4096)``).

    ``pattern``: optional static (n, n) 0/1 array of ``A``'s structurally
    non-zero entries (:func:`rtobjax.loops.base.structure`). Where its
    Laplace expansion is cheap (:data:`EXPAND_CUBE`) the determinant is
    expanded instead (:func:`rtobjax.numerics.minors.det_poly`: no balancing
    needed, error within a few ulps of the sum of each coefficient's terms);
    entries outside the pattern are never read."""
    A = _float(A)
    n = A.shape[-1]
    if _expand(pattern, (1,) * n):
        return det_poly(_entries(A), (1,) * n, pattern)
    return _hessenberg_det(_reduced(A, sweeps), (1,) * n)


def ss_numerator(A, b, c, d=0.0, sweeps: int = 4, pattern=None):
    """Numerator ``N`` ((n+1,), descending, degree <= n, so ``N[0] = d``) of
    ``c (sI - A)^-1 b + d = N(s) / charpoly(A)(s)`` for ``A`` (n, n),
    ``b`` (n,), ``c`` (n,), scalar ``d``: ``N = d det(sI - A) + c adj(sI - A) b``.

    Computed as one determinant, ``N(s) = det([[d, -c], [b, sI - A]])``
    (Schur complement; exact), i.e. ``det(sE - K)`` with ``E = diag(0, I)``
    and ``K = [[-d, c], [-b, A]]`` (n+1, n+1). Diagonal and block-diagonal
    ``diag(1, Q)`` similarities leave ``E`` unchanged, so ``K`` is balanced
    and reduced to Hessenberg form like :func:`charpoly` (its first
    reflector maps ``b`` onto ``e_1``: the controller-Hessenberg form of
    Varga / Misra & Patel) and the recurrence runs with ``l = (0, 1, ..., 1)``.
    No difference of two characteristic polynomials is formed (unlike the
    rank-one identity ``det(sI - A + t b c) - det(sI - A)``, or scipy's
    ``ss2tf``, its t = 1 case), so there is no cancellation to tune.
    Measured on the force loop of :func:`charpoly`: every coefficient within
    4e-11 of the exact one relative to itself (``ss2tf``: 1e-7).

    ``pattern``: optional static 0/1 patterns ``(A, b, c, d)`` of the
    structurally non-zero entries; the bordered determinant is then expanded
    where that is cheap, as in :func:`charpoly`."""
    A = _float(A)
    dt = A.dtype
    b, c, d = jnp.asarray(b, dt), jnp.asarray(c, dt), jnp.asarray(d, dt)
    n = A.shape[-1]
    K = jnp.concatenate([jnp.concatenate([-d[None], c])[None, :], jnp.concatenate([-b[:, None], A], axis=1)])
    lead = (0,) + (1,) * n
    if pattern is not None:
        pA, pb, pc, pd = (np.asarray(x, bool) for x in pattern)
        pK = np.block([[np.reshape(pd, (1, 1)), pc[None, :]], [pb[:, None], pA]])
        if _expand(pK, lead):
            return det_poly(_entries(K), lead, pK)[1:]
    return _hessenberg_det(_reduced(K, sweeps), lead)[1:]


def polyval_jw(c, w):
    """``(Re p(jw), Im p(jw))`` of ``p = c[0] s^n + ... + c[n]`` (``c``: (n+1,))
    at real ``w`` (any shape), without complex numbers: with ``u = -w^2``,
    ``p(jw) = E(u) + j w O(u)``, E and O the even and odd parts, each by
    Horner's rule."""
    c = _float(c)
    w = jnp.asarray(w, c.dtype)
    n = c.shape[-1] - 1
    u = -w * w
    even, odd = jnp.zeros_like(w), jnp.zeros_like(w)
    for k in range(n + 1):
        if (n - k) % 2 == 0:
            even = even * u + c[k]
        else:
            odd = odd * u + c[k]
    return even, w * odd
