"""Exact powers of two from a float's exponent bits, for the exact scalings
of the solvers (balancing, root and exponential scaling).

``jnp.ldexp`` goes through ``2 ** e``, whose exactness depends on the
backend's ``pow``; these read and write the exponent field directly. Both
are piecewise constant in their input, so no derivative flows through them
(``stop_gradient``): a scaling by them is an exact constant factor.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["layout", "pow2", "exponent"]


def layout(dtype):
    """``(integer type of the same width, exponent bias, mantissa bits)`` of a
    float32 or float64 ``dtype``."""
    fi = jnp.finfo(dtype)
    return (jnp.int64 if fi.bits == 64 else jnp.int32), fi.maxexp - 1, fi.nmant


def pow2(k, dtype=jnp.float64):
    """``2.0**k`` in ``dtype`` (float32 or float64) for integer arrays ``k``,
    clipped to the normal range (float64: [-1022, 1023]): exact, and ~10x
    cheaper than ``jnp.ldexp`` (3.7 ns per point on 2 cores), which also
    handles subnormals."""
    itype, bias, mant = layout(dtype)
    k = jnp.clip(jax.lax.stop_gradient(jnp.asarray(k)).astype(itype), 1 - bias, bias)
    return jax.lax.bitcast_convert_type((k + bias) << mant, dtype)


def exponent(x):
    """``floor(log2 |x|)`` of a normal ``x`` as an integer (exponent bits)."""
    itype, bias, mant = layout(x.dtype)
    return ((jax.lax.bitcast_convert_type(jax.lax.stop_gradient(x), itype) >> mant) & (2 * bias + 1)) - bias
