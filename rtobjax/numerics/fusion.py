"""One XLA fusion for several outputs: :func:`fused`.

XLA's CPU backend has no multi-output loop fusion: when a jitted function
returns (or a ``lax.scan`` body carries) K arrays computed from shared
elementwise work, each output becomes its own fusion and the shared work is
recomputed K times (measured: the quartic factorisation compiles to 6741 HLO
ops with its 4 outputs against 1211 with 1, 2^20 points). A *variadic reduce*
is the one CPU fusion with several results: its operands are emitted in one
loop and share every producer. :func:`fused` routes a pytree of arrays through
such a reduce (``max``) over a new axis of length 2 whose two entries are
both the value itself: ``max(x, x) = x``, so the values come out unchanged
(bitwise; NaN, inf and -0.0 included) and are computed once.

Why both entries are ``x`` (measured, jax 0.10.2 CPU): the reduce is emitted
as a 2-trip inner loop inside the loop over points, and LLVM vectorises only
innermost loops. With a constant pad as the second entry each trip took a
branch, and the inner loop was unrolled away (leaving the point loop
vectorisable) only in kernels small enough for the unroller; the quartic
solver's kernel stayed scalar (2.8x slower). With the same value in both
entries the computation does not depend on the trip, LLVM hoists it out, and
every kernel of ``analyze`` vectorises (checked in the IR of an
``--xla_dump_to`` dump: ``<8 x double>`` throughout).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["fused"]


def _lowest(dtype):
    if dtype == jnp.bool_:
        return False
    if jnp.issubdtype(dtype, jnp.floating):
        return -jnp.inf
    return jnp.iinfo(dtype).min


def fused(tree):
    """The leaves of ``tree`` (arrays broadcastable to one shape; bool, int
    and float leaves may mix, but the float leaves must share one precision:
    XLA rejects a variadic reduce over float32 and float64 together),
    unchanged, computed in a single XLA fusion (see the module docstring).
    Identity on values; use it where several outputs share elementwise work.

    Differentiable: its JVP is the identity on the tangents (``lax.reduce``
    with a custom body has no JVP rule of its own), so ``jax.grad`` and
    ``jax.jacfwd`` pass through it; integer and bool leaves get no tangent."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    if len(leaves) < 2:
        return tree
    leaves = [jnp.asarray(x) for x in leaves]
    shape = jnp.broadcast_shapes(*(x.shape for x in leaves))
    out = _fused_leaves(tuple(jnp.broadcast_to(x, shape) for x in leaves))
    return jax.tree_util.tree_unflatten(treedef, list(out))


@jax.custom_jvp
def _fused_leaves(leaves):
    ops, inits = [], []
    for x in leaves:
        ops.append(jnp.concatenate([x[None], x[None]]))
        inits.append(jnp.asarray(_lowest(x.dtype), x.dtype))
    return tuple(lax.reduce(ops, inits, lambda a, b: tuple(lax.max(u, v) for u, v in zip(a, b, strict=True)), (0,)))


@_fused_leaves.defjvp
def _fused_jvp(primals, tangents):
    # custom_jvp instantiates zero tangents (float0 for int and bool leaves)
    (leaves,), (dots,) = primals, tangents
    return _fused_leaves(leaves), dots
