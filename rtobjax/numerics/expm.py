"""Matrix exponential of the augmented matrices behind exact discretisation.

Zero- and first-order-hold discretisation of ``x' = F x + g u`` need
``expm(M)`` of the block-triangular

    M = [[F h, g h, 0], [0, 0, 1], [0, 0, 0]]      (FOH, ``q = 2``)
    M = [[F h, g h], [0, 0]]                         (ZOH, ``q = 1``)

(Van Loan, "Computing integrals involving the matrix exponential", IEEE TAC
23 (1978); Franklin, Powell & Workman, *Digital Control*, 6.3). Every power
of ``M``, and so ``expm(M)``, keeps the form ``[[X, Y], [0, Z]]`` with ``X``
``n x n``, ``Y`` ``n x q`` and ``Z`` ``q x q`` upper triangular, so
:func:`expm_hold` multiplies only those blocks, written as explicit sums of
scalars: under ``vmap`` every entry is one array over the batch and the
whole computation is elementwise, vectorised code (no LAPACK call, no host
callback: it runs as is on a GPU). ``jax.scipy.linalg.expm`` instead runs
batched 6 x 6 dots and an LU solve inside a while loop: 10 us per point on 2
CPU cores, and two such calls in flight at once deadlocked XLA's CPU runtime
(jax 0.10.2).

Method, per point:

1. **Balancing** (Parlett & Reinsch, Numer. Math. 13 (1969); Osborne's
   iteration, as LAPACK ``gebal`` without permutations): a diagonal
   similarity ``D = diag(2^e_i)`` chosen so that the off-diagonal row and
   column 1-norms of ``D^-1 F h D`` are about equal, :data:`BALANCE_SWEEPS`
   sweeps over the states. States in units that differ by decades (rad and
   rad/s next to observer states of size ``g_r``) make ``||F h||_1`` many
   orders of magnitude larger than the rates of the system; scaling and
   squaring that matrix takes tens of unneeded squarings, and the rounding
   of ``1 + (small diagonal)`` in the scaled matrix then loses the slow
   modes and can even make stable modes grow. The input column is scaled by
   one more power of two ``sigma`` so that ``||sigma D^-1 g h||_1 < 1``
   (``expm`` is linear in it, see ``W`` below, so its size only matters for
   the choice of ``s``). All scalings are exact powers of two, so
   ``expm(M) = T expm(T^-1 M T) T^-1`` (``T = diag(D, sigma^-1 I)``) is
   undone without rounding.
2. **Scaling**: ``s = max(0, e)`` with ``||M_b||_1 = m 2^e``, ``m`` in
   [0.5, 1) (``frexp``) for the balanced ``M_b``, so that ``||M_b / 2^s||_1
   < 1``.
3. **Taylor polynomial** of degree :data:`TAYLOR_DEGREE` = 18 (Moler & Van
   Loan, "Nineteen dubious ways ...", SIAM Review 45 (2003), method 3):
   with ``||X||_1 < 1`` the truncation is below ``1/19! ~ 8e-18`` relative,
   under float64's rounding. Evaluated by Paterson & Stockmeyer (SIAM J.
   Comput. 2 (1973)) with ``X^2, X^3, X^4``: 7 block products instead of
   Horner's 17.
4. **Squaring** ``s`` times: ``[[X, Y], [0, Z]]^2 = [[X^2, X Y + Y Z], [0,
   Z^2]]`` is exactly Van Loan's doubling of the hold integrals
   (``int_0^{2t} = int_0^t + e^{F t} int_0^t``), applied to the blocks only,
   so the integrals never mix with a scale other than their own. Every
   point gets its own ``s`` (under ``vmap`` the loop runs to the batch's
   largest ``s`` with the finished points held). Reverse mode cannot
   differentiate a loop of data-dependent length, so :func:`expm_hold` has
   a custom JVP: undifferentiated it runs that loop (the fast path of the
   sweeps); differentiated, the same steps as a ``scan`` of fixed length
   :data:`MAX_SQUARINGS` in which step ``i`` keeps the old value where ``i
   >= s``, which ``jax.grad`` and ``jax.jacfwd`` both go through. The
   scalings are piecewise constant in the data and enter through
   ``stop_gradient``; the derivative is that of the exact ``expm``, whatever
   ``D`` and ``s``.

Accuracy, against mpmath (``tests/test_expm.py``), with ``kappa`` the
relative condition number of ``expm`` at the balanced matrix and ``u`` the
unit roundoff: ~1e-14 relative for badly scaled but well-conditioned
matrices (``||F h||_1`` from 1e-3 to beyond 1e11), and within a few ``kappa
u`` for stiff ones whose balanced matrix is near normal (``kappa`` then
grows like its norm), as ``scipy.linalg.expm`` on well-scaled input; no
float64 method does better than ``kappa u``. A realisation whose large
entries cancel (balanced ``||F h||`` orders of magnitude above the
eigenvalues; e.g. the rigid loop in the observers' filter states ``(theta,
omega, x_d, x_r)`` at large ``g_r``, where ``x_r ~ J_n g_r omega``) has
``kappa`` of 1e10..1e16: rounding the entries of ``F`` alone moves its
``expm`` by ~1e-6, and scaling and squaring (here or in scipy) is off by
1e-3 up to O(1). Such a loop needs better-conditioned state coordinates
before discretisation, as :func:`rtobjax.state_space` (the estimates as
states, formed symbolically; ``kappa`` 2.6e4 instead of 5.1e16 at issue
15's stiff point).

Range: points with a balanced ``||M||_1 >= 2^MAX_SQUARINGS`` (~1.8e19) or
non-finite input give NaN. In float32 the scalings are limited to
``2^(+-60)`` so that their ratios stay within float32's range.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.numerics.bits import pow2 as _pow2

__all__ = ["expm_hold", "TAYLOR_DEGREE", "MAX_SQUARINGS", "BALANCE_SWEEPS"]

#: Taylor degree; with ||X||_1 < 1 the remainder is <= 1/19! (see module docstring)
TAYLOR_DEGREE = 18

#: fixed length of the masked squaring loop: balanced ||M||_1 < 2^64 ~ 1.8e19 is supported
MAX_SQUARINGS = 64

#: Osborne sweeps of the balancing: on 3000 rigid-loop matrices and 500 random
#: badly scaled 4 x 4 ones, 3 sweeps came within a factor 1.5 of LAPACK
#: gebal's balanced norm (at most one more squaring)
BALANCE_SWEEPS = 4

#: 1 / k!, k = 0..TAYLOR_DEGREE, as Python floats (rounded once, from exact integers)
_INV_FACT = [1.0 / float(np.prod(np.arange(1, k + 1, dtype=object))) if k else 1.0 for k in range(TAYLOR_DEGREE + 1)]


def _exponent(x):
    """``e`` with ``x = m 2^e``, ``m`` in [0.5, 1) (int32; 0 for ``x = 0``)."""
    return jnp.frexp(x)[1]


def _balance(a, bound):
    """Osborne/Parlett-Reinsch exponents ``e`` (``(n,)`` int32) for the
    magnitudes ``a = |X|`` (``(n, n)``): after ``D = diag(2^e)``, row ``i``
    and column ``i`` of ``D^-1 X D`` (diagonal excluded) have about equal
    1-norms. Each step takes the power of two nearest to ``sqrt(r / c)`` and
    keeps it only if it lowers ``c + r`` by 5 % (LAPACK ``gebal``'s test);
    ``|e_i| <= bound``. A ``scan`` over the ``BALANCE_SWEEPS * n`` steps: the
    same steps unrolled made one elementwise fusion whose compile time grew
    with every sweep."""
    n = a.shape[0]
    dtype = a.dtype
    idx = jnp.arange(n)
    a = a * (1.0 - jnp.eye(n, dtype=dtype))  # the diagonal takes no part

    def step(carry, i):
        a, e = carry
        on = idx == i
        c, r = jnp.sum(a[:, i]), jnp.sum(a[i, :])
        pos = (c > 0) & (r > 0)
        half_log = 0.5 * (jnp.log2(jnp.where(pos, r, 1.0)) - jnp.log2(jnp.where(pos, c, 1.0)))
        ei = e[i]
        k = jnp.clip(jnp.round(half_log).astype(jnp.int32), -bound - ei, bound - ei)
        f, fi = _pow2(k, dtype), _pow2(-k, dtype)
        k = jnp.where(pos & (c * f + r * fi < 0.95 * (c + r)), k, 0)
        f, fi = _pow2(k, dtype), _pow2(-k, dtype)
        # column i times f, row i over f (the diagonal entry, zero here, excepted)
        a = a * jnp.where(on[None, :], f, jnp.where(on[:, None], fi, 1.0))
        return (a, e + jnp.where(on, k, 0)), None

    steps = jnp.tile(idx, BALANCE_SWEEPS)
    (_, e), _ = jax.lax.scan(step, (a, jnp.zeros((n,), jnp.int32)), steps)
    return e


def _mul(A, B):
    # (X, Y, Z) blocks of [[X1, Y1], [0, Z1]] @ [[X2, Y2], [0, Z2]]
    X1, Y1, Z1 = A
    X2, Y2, Z2 = B
    n, q = len(X1), len(Z1)
    X = [[sum(X1[i][k] * X2[k][j] for k in range(n)) for j in range(n)] for i in range(n)]
    Y = [
        [sum(X1[i][k] * Y2[k][j] for k in range(n)) + sum(Y1[i][k] * Z2[k][j] for k in range(j + 1)) for j in range(q)]
        for i in range(n)
    ]
    Z = [[sum(Z1[i][k] * Z2[k][j] for k in range(i, j + 1)) if j >= i else 0.0 for j in range(q)] for i in range(q)]
    return X, Y, Z


def _combine(c0, terms):
    """``c0 I + sum_k c_k T_k`` for ``terms = [(c_k, T_k)]`` (blocks)."""
    _, T0 = terms[0]
    n, q = len(T0[0]), len(T0[2])

    def entry(b, i, j):
        v = sum(c * T[b][i][j] for c, T in terms)
        return v + c0 if (b != 1 and i == j) else v

    X = [[entry(0, i, j) for j in range(n)] for i in range(n)]
    Y = [[entry(1, i, j) for j in range(q)] for i in range(n)]
    Z = [[entry(2, i, j) if j >= i else 0.0 for j in range(q)] for i in range(q)]
    return X, Y, Z


def _add(A, B):
    return jax.tree_util.tree_map(lambda a, b: a + b, A, B)


def _taylor(M):
    """Degree-18 Taylor polynomial of ``exp`` at the blocks ``M``
    (Paterson-Stockmeyer with ``M^2, M^3, M^4``: 7 block products)."""
    c = _INV_FACT
    P2 = _mul(M, M)
    P3 = _mul(P2, M)
    P4 = _mul(P2, P2)
    powers = (M, P2, P3)

    def chunk(j):
        # sum_{i < 4} c_{4j+i} M^i (degree <= 18)
        ks = [k for k in range(4 * j, 4 * j + 4) if k <= TAYLOR_DEGREE]
        return _combine(c[ks[0]], [(c[k], powers[k - 4 * j - 1]) for k in ks[1:]])

    R = chunk(4)
    for j in range(3, -1, -1):
        R = _add(chunk(j), _mul(P4, R))
    return R


def _as_arrays(T, dtype):
    # the scan carries arrays; Python 0.0 entries (structural zeros) too
    return jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype), T)


def expm_hold(F, g, h, q: int = 2):
    """Blocks of ``expm`` of the hold-augmented matrix (module docstring).

    ``F``: ``(n, n)`` [1/s], ``g``: ``(n,)``, ``h``: step [s] (scalar), ``q``:
    1 (ZOH) or 2 (FOH). Returns ``(E, W)``: ``E = expm(F h)`` ``(n, n)`` and
    ``W`` ``(n, q)``, the top-right block (ZOH: ``W[:, 0] = int_0^h e^{F t}
    dt g``; FOH: ``W[:, 0] - W[:, 1]`` and ``W[:, 1]`` are the input gains of
    ``u_k`` and ``u_{k+1}``). One point; ``vmap`` for a batch. The dtype is
    that of ``F`` and ``g`` (at least float32; ``h`` does not promote it).
    NaN for non-finite input or a balanced ``||M||_1 >= 2^MAX_SQUARINGS``.
    Differentiable with ``jax.grad`` and ``jax.jacfwd`` in ``F``, ``g`` and
    ``h`` (module docstring, step 4).
    """
    F = jnp.asarray(F)
    g = jnp.asarray(g)
    dtype = jnp.result_type(F.dtype, g.dtype, jnp.float32)
    return _expm_hold(F.astype(dtype), g.astype(dtype), jnp.asarray(h, dtype), q)


@partial(jax.custom_jvp, nondiff_argnums=(3,))
def _expm_hold(F, g, h, q):
    # undifferentiated: squarings up to the (batch's) largest s only
    return _hold(F, g, h, q, masked_scan=False)


@_expm_hold.defjvp
def _expm_hold_jvp(q, primals, tangents):
    # differentiated: the same arithmetic with the fixed-length masked scan,
    # which reverse mode can transpose (a while loop it cannot)
    return jax.jvp(lambda F, g, h: _hold(F, g, h, q, masked_scan=True), primals, tangents)


def _hold(F, g, h, q, masked_scan):
    """:func:`expm_hold` at one point; ``masked_scan`` selects the squaring
    loop: a ``scan`` of :data:`MAX_SQUARINGS` steps, step ``i`` kept where
    ``i < s``, or a ``fori_loop`` to ``s`` (under ``vmap`` a while loop to
    the batch's largest ``s``, the finished points held). Both do the same
    operations on every point; their values agree to rounding (XLA may fuse
    the two loops differently: 6e-19 relative measured)."""
    n = F.shape[0]
    dtype = F.dtype
    Fh = F * h
    gh = g * h
    finite = jnp.all(jnp.isfinite(Fh)) & jnp.all(jnp.isfinite(gh))
    # sanitised inputs, so that a non-finite point gives NaN values, not NaN gradients elsewhere
    Fh = jnp.where(finite, Fh, 0.0)
    gh = jnp.where(finite, gh, 0.0)
    bound = jnp.finfo(dtype).maxexp // 2 - 4  # |exponent| <= 60 (float32), 508 (float64)

    # 1. balancing: X_b = D^-1 F h D, y = sigma D^-1 g h (exact powers of two)
    e = _balance(jax.lax.stop_gradient(jnp.abs(Fh)), bound)
    e = [e[i] for i in range(n)]
    Xb = [[Fh[i, j] * _pow2(e[j] - e[i], dtype) for j in range(n)] for i in range(n)]
    y = [gh[i] * _pow2(-e[i], dtype) for i in range(n)]
    ny = jax.lax.stop_gradient(sum(jnp.abs(v) for v in y))
    ey = jnp.clip(jnp.where(ny > 0, _exponent(ny), 0), -bound, bound)
    y = [v * _pow2(-ey, dtype) for v in y]

    # 2. scaling: ||M_b / 2^s||_1 < 1 (the FOH column of N has norm 1)
    col = jax.lax.stop_gradient(jnp.max(jnp.stack([sum(jnp.abs(Xb[i][j]) for i in range(n)) for j in range(n)])))
    norm = jnp.maximum(jnp.maximum(col, sum(jnp.abs(v) for v in jax.lax.stop_gradient(y))), 1.0 if q > 1 else 0.0)
    s = jnp.maximum(_exponent(norm), 0)
    ok = finite & (s <= MAX_SQUARINGS)
    s = jnp.minimum(s, MAX_SQUARINGS)
    sc = _pow2(-s, dtype)
    X = [[v * sc for v in r] for r in Xb]
    Y = [[y[i] * sc if j == 0 else 0.0 for j in range(q)] for i in range(n)]
    Z = [[sc if j == i + 1 else 0.0 for j in range(q)] for i in range(q)]

    # 3. Taylor polynomial, 4. s squarings (Van Loan doubling of the blocks)
    T = _as_arrays(_taylor((X, Y, Z)), dtype)
    if masked_scan:

        def square(t, i):
            t2 = _as_arrays(_mul(t, t), dtype)
            return jax.tree_util.tree_map(lambda new, old: jnp.where(i < s, new, old), t2, t), None

        T, _ = jax.lax.scan(square, T, jnp.arange(MAX_SQUARINGS))
    else:
        T = jax.lax.fori_loop(0, s, lambda _, t: _as_arrays(_mul(t, t), dtype), T)

    # undo the similarity: E = D E_b D^-1, W = D W_b / sigma
    E = jnp.stack([jnp.stack([T[0][i][j] * _pow2(e[i] - e[j], dtype) for j in range(n)]) for i in range(n)])
    W = jnp.stack([jnp.stack([T[1][i][j] * _pow2(e[i] + ey, dtype) for j in range(q)]) for i in range(n)])
    nan = jnp.full((), jnp.nan, dtype)
    return jnp.where(ok, E, nan), jnp.where(ok, W, nan)
