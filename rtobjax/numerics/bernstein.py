"""Certified positivity of a polynomial over a box (Bernstein enclosure) and
the Hurwitz determinant that decides where a family of polynomials stays
Hurwitz.

A polynomial ``f`` of degree at most ``d`` in each of ``m`` variables, written
on the box ``[lo, hi]`` in the tensor Bernstein basis, has coefficients
``b_I`` whose minimum bounds ``f`` from below on the box (the basis is a
partition of unity of non-negative functions), with equality when the least
coefficient sits at a vertex (Garloff, "The Bernstein algorithm", Interval
Computations 2, 1993; Ray & Nataraj, Reliable Computing 15, 2011). On
sub-boxes of width ``h`` the enclosure's excess shrinks as ``O(h^2)``.

Here the coefficients come from the values of ``f`` on the grid of ``S d + 1``
equispaced points per axis (``S`` sub-boxes per axis): on each sub-box,
``b = M^-1 f`` along every axis, ``M[j, i] = C(d, i) t_j^i (1 - t_j)^(d-i)``
at ``t_j = j / d`` (the Bernstein-Vandermonde matrix, inverted once in numpy;
its condition number is 10 for d = 3 and 1.5e3 for d = 7, so the conversion
loses at most ~3 digits of the values' float64 precision). The result is
exact arithmetic's enclosure up to that rounding, which the callers cover
with a relative tolerance (:data:`CERT_RTOL`).
"""

from __future__ import annotations

import math
from functools import cache

import jax.numpy as jnp
import numpy as np

__all__ = [
    "bernstein_inverse",
    "bernstein_coefficients",
    "bernstein_min",
    "split",
    "hurwitz_det",
    "CERT_RTOL",
]

#: a value's error bound, as a fraction of its rounding scale
#: (:func:`hurwitz_det`'s ``scale``): ~4500 eps, which covers the
#: determinant's own rounding (a few eps of the scale) and coefficients that
#: cancelled by up to ~1000x before it. The callers map the nodes' bounds to
#: each Bernstein coefficient through ``|M^-1|``. Coarser tolerances, measured:
#: relative to the whole box's largest scale, the example sweep's certificate
#: fell up to 0.4 % short of its upper bound; relative to each sub-box's
#: largest scale, the two_inertia loop's (K_env, J_l, K_s +-30 %) stopped at
#: 3.21-3.22 of the 3.33 cap that brute force finds stable throughout.
CERT_RTOL = 1e-12


@cache
def bernstein_inverse(d: int) -> np.ndarray:
    """``(d+1, d+1)`` float64 inverse of the Bernstein-Vandermonde matrix at
    ``t_j = j / d``: equispaced values -> Bernstein coefficients on [0, 1]."""
    if d == 0:
        return np.ones((1, 1))
    t = np.arange(d + 1) / d
    i = np.arange(d + 1)
    M = np.array([[math.comb(d, k) for k in i]], dtype=float) * t[:, None] ** i * (1 - t[:, None]) ** (d - i)
    return np.linalg.inv(M)


def bernstein_coefficients(values, d: int, S: int, absolute: bool = False):
    """Tensor Bernstein coefficients of each of the ``S^m`` sub-boxes:
    ``(S^m,) + (d+1,) * m``, sub-boxes in C order of their grid position.

    ``values``: ``(S d + 1,) * m`` values of a polynomial of degree <= ``d``
    in each variable on a grid whose nodes are equispaced within each
    sub-box (sub-box ``s`` of an axis spans nodes ``s d .. s d + d``).
    ``absolute``: apply ``|M^-1|`` instead, which maps per-node error bounds
    to bounds on each coefficient's error."""
    m = values.ndim
    G = S * d + 1
    if values.shape != (G,) * m:
        raise ValueError(f"values must have shape {(G,) * m}, got {values.shape}")
    Minv = bernstein_inverse(d)
    Minv = jnp.asarray(np.abs(Minv) if absolute else Minv, values.dtype)
    idx = np.arange(S)[:, None] * d + np.arange(d + 1)[None, :]  # (S, d+1): sub-box s, node j
    V = values
    for ax in range(m):
        # axis ax of length G -> (S, d+1), then nodes -> Bernstein coefficients
        V = jnp.take(V, jnp.asarray(idx.reshape(-1)), axis=2 * ax)
        V = V.reshape(V.shape[: 2 * ax] + (S, d + 1) + V.shape[2 * ax + 1 :])
        V = jnp.moveaxis(jnp.tensordot(V, Minv, axes=([2 * ax + 1], [1])), -1, 2 * ax + 1)
    # (S, d+1, S, d+1, ...) -> (S, S, ..., d+1, d+1, ...)
    V = jnp.transpose(V, [2 * a for a in range(m)] + [2 * a + 1 for a in range(m)])
    return V.reshape((S**m,) + (d + 1,) * m)


def bernstein_min(values, d: int, S: int):
    """Least tensor Bernstein coefficient over the ``S^m`` sub-boxes of
    :func:`bernstein_coefficients`: a lower bound of the polynomial on the
    whole box."""
    return jnp.min(bernstein_coefficients(values, d, S))


def split(b, axis: int, t):
    """The Bernstein coefficients ``b`` (``(d+1,) * m``) of a box split along
    ``axis`` at the fraction ``t`` of its width: ``(left, right)`` by de
    Casteljau's algorithm (Farin, Curves and Surfaces for CAGD, sec. 4.1);
    numerically stable (convex combinations) for ``0 <= t <= 1``."""
    x = jnp.moveaxis(b, axis, 0)
    d = x.shape[0] - 1
    rows = [x[i] for i in range(d + 1)]
    left, right = [rows[0]], [rows[d]]
    for r in range(1, d + 1):
        rows = [(1 - t) * rows[i] + t * rows[i + 1] for i in range(d + 1 - r)]
        left.append(rows[0])
        right.append(rows[-1])
    right = right[::-1]
    return jnp.moveaxis(jnp.stack(left), 0, axis), jnp.moveaxis(jnp.stack(right), 0, axis)


def hurwitz_det(c):
    """``(Delta_{n-1}, scale)`` of ``c[0] s^n + ... + c[n]`` (``c``: (n+1,),
    n >= 2): the Hurwitz determinant of order n-1 (Gantmacher, The Theory of
    Matrices II, ch. XV; for the quartic ``a1 a2 a3 - a0 a3^2 - a4 a1^2``) and
    a bound on the magnitude its rounding is relative to (the product of the
    rows' 1-norms, Hadamard's bound; the elimination's error is a few ``n eps``
    of it).

    With ``c[0] > 0`` a polynomial is Hurwitz iff every Hurwitz determinant is
    > 0 (Hurwitz 1895), and along a continuous path from a Hurwitz
    polynomial the first loss of stability makes ``c[n]`` or ``Delta_{n-1}``
    zero (Orlando's formula: ``Delta_{n-1}`` is ``c[0]^{n-1}`` times the
    product of the sums of all pairs of roots). ``Delta_{n-1}`` is a
    polynomial of degree n-1 in the coefficients: a family whose
    coefficients are affine in each parameter has a ``Delta_{n-1}`` of degree
    <= n-1 in each, which :func:`bernstein_min` bounds.

    Closed form for n <= 4. Above, the product of the Routh array's first
    column ``r_1 ... r_{n-1}`` (``r_k = Delta_k / Delta_{k-1}``, so the
    product telescopes to ``Delta_{n-1}``) where its pivots ``r_1 .. r_{n-2}``
    are > 0, with the scale ``|Delta| (n + sum_k s_k / |r_k|)`` from the
    array's propagated rounding scales ``s_k``
    (:func:`rtobjax.numerics.polynomial.routh`): near the stability
    boundary, where only ``Delta_{n-1}`` vanishes, that is the determinant's
    own error level, where Hadamard's bound can lie far above ``|Delta|``
    (measured on the two_inertia loop, n = 6, K_env, J_l, K_s +-30 %: with
    Hadamard's bound the certificate stopped at 2.30-2.88 of the 3.33 cap that
    brute force finds stable throughout). Elsewhere, Gaussian elimination with
    partial pivoting (unrolled, pure jnp) and Hadamard's bound."""
    c = jnp.asarray(c)
    n = c.shape[0] - 1
    if n < 2:
        raise ValueError("hurwitz_det needs degree >= 2")
    if n == 2:
        return c[1], jnp.abs(c[1])
    if n == 3:
        t1, t2 = c[1] * c[2], c[0] * c[3]
        return t1 - t2, jnp.abs(t1) + jnp.abs(t2)
    if n == 4:
        a4, a3, a2, a1, a0 = c
        t1, t2, t3 = a1 * a2 * a3, a0 * a3 * a3, a4 * a1 * a1
        return t1 - t2 - t3, jnp.abs(t1) + jnp.abs(t2) + jnp.abs(t3)
    from rtobjax.numerics.polynomial import _routh_core

    det_lu, scale_lu = _hurwitz_lu(c)
    # normalised first column R_k = g_k r_k (g_k exact powers of two) and the
    # rounding scales S_k of R_k
    R, S, g = _routh_core(c, jnp.abs(c))
    R, S, g = jnp.stack(R[1:n]), jnp.stack(S[1:n]), jnp.stack(g[1:n])
    ok = jnp.all(R[:-1] > 0) & jnp.all(jnp.isfinite(R)) & (R[-1] != 0)
    Rs = jnp.where(ok, R, 1.0)
    prod = jnp.prod(Rs) / jnp.prod(g)
    scale_r = jnp.abs(prod) * (n + jnp.sum(S / jnp.abs(Rs)))
    return jnp.where(ok, prod, det_lu), jnp.where(ok, scale_r, scale_lu)


def _hurwitz_lu(c):
    n = c.shape[0] - 1
    k = n - 1
    # H[i, j] = c[2 (j + 1) - i - 1] (a_{n-1}, a_{n-3}, ... in row 0), 0 outside
    rows = []
    for i in range(k):
        row = []
        for j in range(k):
            q = 2 * (j + 1) - i - 1
            row.append(c[q] if 0 <= q <= n else jnp.zeros((), c.dtype))
        rows.append(row)
    H = jnp.stack([jnp.stack(r) for r in rows])
    scale = jnp.prod(jnp.sum(jnp.abs(H), axis=1))
    det = jnp.ones((), c.dtype)
    for j in range(k):
        col = jnp.abs(H[j:, j])
        piv = j + jnp.argmax(col)
        rj, rp = H[j], H[piv]
        H = H.at[piv].set(rj).at[j].set(rp)
        det = det * jnp.where(piv != j, -1.0, 1.0) * H[j, j]
        pv = H[j, j]
        safe = jnp.where(pv != 0, pv, 1.0)
        f = jnp.where(jnp.arange(k) > j, H[:, j] / safe, 0.0)
        H = H - f[:, None] * H[j][None, :]
    return det, scale
