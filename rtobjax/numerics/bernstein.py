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
    "box_max",
    "split",
    "hurwitz_det",
    "CERT_RTOL",
]

#: a Bernstein minimum counts as positive only above this fraction of the
#: rounding scale of the values it came from (the largest scale among its
#: sub-box's nodes, :func:`hurwitz_det`'s ``scale``): ~4500 eps, which covers
#: the determinant's own rounding (a few eps of the scale) and coefficients
#: that cancelled by up to ~1000x before it; the conversion's error (the
#: inverse's norm to the power m, times eps) is added by the callers. A
#: tolerance relative to the whole box's largest scale instead cost the
#: example sweep's certificate up to 0.4 % of its margin (measured).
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


def bernstein_coefficients(values, d: int, S: int):
    """Tensor Bernstein coefficients of each of the ``S^m`` sub-boxes:
    ``(S^m,) + (d+1,) * m``, sub-boxes in C order of their grid position.

    ``values``: ``(S d + 1,) * m`` values of a polynomial of degree <= ``d``
    in each variable on a grid whose nodes are equispaced within each
    sub-box (sub-box ``s`` of an axis spans nodes ``s d .. s d + d``)."""
    m = values.ndim
    G = S * d + 1
    if values.shape != (G,) * m:
        raise ValueError(f"values must have shape {(G,) * m}, got {values.shape}")
    Minv = jnp.asarray(bernstein_inverse(d), values.dtype)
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


def box_max(values, d: int, S: int):
    """``(S^m,)``: the largest of ``values`` (grid of :func:`bernstein_coefficients`)
    over the nodes of each sub-box, in the same order (for rounding scales)."""
    m = values.ndim
    idx = np.arange(S)[:, None] * d + np.arange(d + 1)[None, :]
    V = values
    for ax in range(m):
        V = jnp.take(V, jnp.asarray(idx.reshape(-1)), axis=2 * ax)
        V = V.reshape(V.shape[: 2 * ax] + (S, d + 1) + V.shape[2 * ax + 1 :])
    V = jnp.transpose(V, [2 * a for a in range(m)] + [2 * a + 1 for a in range(m)])
    return jnp.max(V.reshape(S**m, -1), axis=1)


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

    Closed form for n <= 4; Gaussian elimination with partial pivoting
    (unrolled, pure jnp) above."""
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
