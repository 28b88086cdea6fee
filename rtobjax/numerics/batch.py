"""Evaluating a per-point function over a batch of parameters (any
NamedTuple of fields): flattening, ``vmap`` with shared scalars, and
cache-sized blocks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["BLOCK", "CPU_OPTIONS", "flat_params", "is_traced", "vmap_points", "blocked", "one_block", "host_blocks"]

#: XLA options of jitted batch kernels on CPU: 512-bit vectors where the CPU
#: has them (LLVM ignores the preference elsewhere); XLA's default is 256.
CPU_OPTIONS = {"xla_cpu_prefer_vector_width": 512}


def is_traced(params) -> bool:
    """Whether any leaf of ``params`` is a JAX tracer (inside a caller's
    ``jit``, ``grad`` or ``vmap``): the batch entry points then skip
    host-side validation and blocking and trace straight through."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(params))


def flat_params(params):
    """Fields as float64 arrays: those of one element as 0-d scalars (the
    kernels broadcast them, so a grid's constant fields are never written out
    to N-point arrays), the others broadcast and flattened to ``(N,)``; at
    least one field is ``(N,)`` (``J`` where all are scalars). Returns the fields and the broadcast shape."""
    shape = np.broadcast_shapes(*(np.shape(v) for v in params))
    leaves = [jnp.asarray(v, dtype=float) for v in params]
    some_array = any(x.size != 1 for x in leaves)
    leaves = [
        x.reshape(()) if x.size == 1 and (k or some_array) else jnp.broadcast_to(x, shape).reshape(-1)
        for k, x in enumerate(leaves)
    ]
    return type(params)(*leaves), shape


def vmap_points(point_fn, p):
    """``vmap(point_fn)`` over the ``(N,)`` fields of ``p``, its 0-d fields shared."""
    # (in_axes as a plain tuple: Params() would read None as "use the default")
    axes = tuple(0 if x.ndim else None for x in p)
    return jax.vmap(lambda *xs: point_fn(type(p)(*xs)), in_axes=axes)(*p)


#: Points per block (see :func:`blocked`).
BLOCK = 16384


def blocked(block_fn, p, block: int = BLOCK):
    """``block_fn`` (a function of the fields of ``block`` points, 0-d fields
    shared, returning ``(block,)`` arrays, e.g. ``lambda q: vmap_points(point_fn,
    q)``) over flat ``(N,)`` fields, ``block`` points at a time.

    The kernels of the report pass intermediates to each other through
    memory; over all N points at once those arrays leave the caches
    (1e6 points: 340 ns per point on one core against 210 in 16384-point
    blocks). A ``lax.scan`` runs the blocks (XLA still splits each kernel
    over the cores); the last one is shifted back to end at N, so it overlaps
    the one before instead of being padded (the overlapped points are
    computed twice, to the same values), and no input is copied.
    """
    n = next(x.shape[0] for x in p if x.ndim)
    if n <= block:
        return block_fn(p)
    n_blocks = -(-n // block)

    def part(x, start):
        return jax.lax.dynamic_slice_in_dim(x, start, block) if x.ndim else x

    def body(_, start):
        return None, block_fn(jax.tree.map(lambda x: part(x, start), p))

    # lax.scan traces block_fn once (a fori_loop writing into buffers needs
    # their shapes first: a second trace, ~0.35 s of a stability sweep's
    # start-up). The stacked blocks are joined after, the last one's overlap
    # dropped: one copy of the outputs (the 1e7-point stability sweep's
    # steady state was not slower for it, BENCHMARKS.md).
    starts = jnp.minimum(jnp.arange(n_blocks) * block, n - block)
    _, stacked = jax.lax.scan(body, None, starts)
    tail = n - (n_blocks - 1) * block

    def join(s):
        head = s[:-1].reshape((-1,) + s.shape[2:])
        return jnp.concatenate([head, s[-1, block - tail :]])

    return jax.tree.map(join, stacked)


def one_block(kernel, p, block: int = BLOCK):
    """``kernel`` (jitted, over flat fields) at the ``(N,)`` and 0-d fields of
    ``p``, a call of at most ``block`` points padded to exactly ``block``
    (the last point repeated, 0-d fields broadcast) and cut back to N.

    Every call of up to ``block`` points then runs the one compiled program,
    whatever N and whichever fields vary: a kernel compiled per input shape
    costs seconds per new shape (2-3 s for the rigid report, tens for a
    frequency report) against ~1.6 ms to compute a whole block. Larger calls
    go to ``kernel`` as they are (one program per N; the padding and the
    broadcast 0-d fields would cost memory traffic there). The padded points
    are computed and dropped; every point's value is the kernel's, wherever
    it sits in the block (elementwise code)."""
    n = next(x.shape[0] for x in p if x.ndim)
    if n > block:
        return kernel(p)
    # padded and cut on the host: jnp's concatenate and slices would each be
    # compiled once per N, which is what this function avoids
    fields = []
    for x in p:
        x = np.asarray(x)
        if not x.ndim:
            x = np.full((block,), x)
        elif n < block:
            x = np.concatenate([x, np.full((block - n,), x[-1])])
        fields.append(x)
    out = kernel(type(p)(*fields))
    return jax.tree.map(lambda v: jnp.asarray(np.asarray(v)[:n]), out)


def host_blocks(kernel, p, block: int = BLOCK):
    """``kernel`` (jitted, over flat fields of exactly ``block`` points) over
    the ``(N,)`` and 0-d fields of ``p``, any N: one compiled program for
    every N, as :func:`one_block`, without its per-call host round trips.

    The fields are read into host arrays once and sliced as views; 0-d
    fields are broadcast once; every block is dispatched before any result
    is read, so the Python loop overlaps the compute; the last block is
    shifted back to end at N (as in :func:`blocked`: overlapped points are
    computed twice, to the same values) instead of padded; the outputs are
    joined once on the host. Calls of at most ``block`` points go to
    :func:`one_block`. (Slicing device arrays and reading each block's
    outputs back before the next was dispatched cost as much as the
    kernel itself for the generic report, BENCHMARKS.md.)"""
    n = next(x.shape[0] for x in p if x.ndim)
    if n <= block:
        return one_block(kernel, p, block)
    host = [np.asarray(x) if x.ndim else np.full((block,), np.asarray(x)) for x in p]
    starts = list(range(0, n - block, block)) + [n - block]
    outs = [kernel(type(p)(*(x[s : s + block] if x.shape[0] == n else x for x in host))) for s in starts]
    keep = n - (len(starts) - 1) * block  # the last block's points past the one before

    def join(*vs):
        parts = [np.asarray(v) for v in vs]
        # device_put, not jnp.asarray: the latter is a jitted copy, ~4x slower
        return jax.device_put(np.concatenate(parts[:-1] + [parts[-1][block - keep :]]))

    return jax.tree.map(join, *outs)
