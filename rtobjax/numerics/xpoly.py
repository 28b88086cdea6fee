"""Real polynomials in ``x = w^2`` for frequency-response conditions, as
Python lists of scalar coefficients in ascending order (``a[i]`` multiplies
``x^i``; the static degree is the list's length minus one, so loops over it
unroll at trace time).

A real polynomial ``c`` in ``s`` (descending array, numpy's order) on the
imaginary axis is ``c(jw) = E(x) + j w O(x)``: :func:`even_odd` gives ``E``
and ``O``. Magnitudes and phases on the axis are then real polynomial
conditions in ``x``, solved exactly (up to root finding) instead of on a
sampled frequency grid (:mod:`rtobjax.numerics.frequency`). Values at a point are
best formed from ``E(x)``, ``O(x)`` (:func:`mag2_at`), not from the expanded
square, whose coefficients can cancel.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["conv", "polyval_d", "polyval_d2", "even_odd", "mag2", "sub", "deriv", "mag2_at", "mag2_at2", "trim"]


def conv(a, b):
    """Product of two ascending (or two descending) coefficient lists."""
    out = [0.0] * (len(a) + len(b) - 1)
    for i, u in enumerate(a):
        for j, v in enumerate(b):
            out[i + j] = out[i + j] + u * v
    return out


def polyval_d(cs, x):
    """Value and derivative at real ``x`` of the ascending real polynomial ``cs``."""
    v, d = cs[-1] + 0 * x, 0 * x
    for c in cs[-2::-1]:
        d, v = d * x + v, v * x + c
    return v, d


def even_odd(c):
    """``(E, O)`` ascending in ``x = w^2`` with ``c(jw) = E(x) + j w O(x)``
    for ``c`` (n+1,) descending: ``E_i = (-1)^i c[n-2i]``, ``O_i = (-1)^i c[n-2i-1]``."""
    n = c.shape[-1] - 1
    e = [(-1) ** i * c[n - 2 * i] for i in range(n // 2 + 1)]
    o = [(-1) ** i * c[n - 2 * i - 1] for i in range((n + 1) // 2)]
    return e, o or [0.0 * c[0]]


def sub(a, b, t=1.0):
    """``a - t b`` (ascending lists, padded to the longer)."""
    m = max(len(a), len(b))
    a = list(a) + [0.0] * (m - len(a))
    b = list(b) + [0.0] * (m - len(b))
    return [u - t * v for u, v in zip(a, b)]


def deriv(a):
    """Derivative of an ascending list (a constant gives ``[0]``)."""
    return [i * a[i] for i in range(1, len(a))] or [0.0 * a[0]]


def mag2(c):
    """``|c(jw)|^2 = E^2 + x O^2`` as an ascending list in ``x`` (degree n)."""
    e, o = even_odd(c)
    return sub(conv(e, e), [0.0] + conv(o, o), -1.0)


def mag2_at(c, x):
    """``(|c(jw)|^2, d/dx |c(jw)|^2)`` at ``x = w^2`` from ``E(x)``, ``O(x)``."""
    e, o = even_odd(c)
    ve, de = polyval_d(e, x)
    vo, do = polyval_d(o, x)
    return ve * ve + x * vo * vo, 2 * ve * de + vo * vo + 2 * x * vo * do


def polyval_d2(cs, x):
    """Value, first and second derivative at real ``x`` of the ascending real polynomial ``cs``."""
    v, d, d2 = cs[-1] + 0 * x, 0 * x, 0 * x
    for c in cs[-2::-1]:
        d2, d, v = d2 * x + 2 * d, d * x + v, v * x + c
    return v, d, d2


def mag2_at2(c, x):
    """``|c(jw)|^2`` and its first two derivatives in ``x = w^2`` at ``x``, from
    ``E(x)``, ``O(x)`` (``(E^2 + x O^2)'' = 2 E'^2 + 2 E E'' + 4 O O' + 2 x (O'^2 + O O'')``)."""
    e, o = even_odd(c)
    ve, de, d2e = polyval_d2(e, x)
    vo, do, d2o = polyval_d2(o, x)
    return (
        ve * ve + x * vo * vo,
        2 * ve * de + vo * vo + 2 * x * vo * do,
        2 * (de * de + ve * d2e) + 4 * vo * do + 2 * x * (do * do + vo * d2o),
    )


def trim(a, rtol):
    """``a`` with its leading coefficients set to exactly 0 while they are
    at most ``rtol`` of the largest ``|a_i|``: a coefficient left by rounding
    where the exact one is 0 (a cancelled top term) would give a root near
    ``rtol^-1`` times the others' scale, outside what the root finder is
    tuned for, and the 0 gives an exact root at infinity instead."""
    big = a[0] * 0
    for v in a:
        big = jnp.maximum(big, jnp.abs(v))
    out, run = list(a), True
    for i in range(len(a) - 1, 0, -1):
        z = run & (jnp.abs(a[i]) <= rtol * big)
        out[i] = jnp.where(z, 0.0, a[i])
        run = z
    return out
