"""Stability analysis of any loop: the per-point report and its batched,
blocked evaluation (:func:`analyze`), poles, the ``routh`` verdicts, and the
frequency-domain report (:func:`frequency`).

Each function takes a :class:`~rtobjax.loops.Loop` (default: the paper's
``rigid`` loop). A loop's own fast paths (``rigid``'s closed-form quartic)
are used where it has them; every other loop goes through the generic
degree-n numerics of :mod:`rtobjax.analysis.generic`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

import jax
import jax.numpy as jnp

from rtobjax.analysis import generic
from rtobjax.loops import RIGID, Loop, get_loop
from rtobjax.numerics.batch import BLOCK, CPU_OPTIONS, flat_params, host_blocks, is_traced, vmap_points

__all__ = ["analyze", "analyze_point", "frequency", "routh_point", "poles", "zeros"]


def analyze_point(p, loop: Loop = RIGID) -> dict[str, jnp.ndarray]:
    """The stability report of one point (scalar fields) of ``loop``; vmap this."""
    fast = loop.fast_path("analyze_point")
    return fast(p) if fast is not None else generic.analyze_point(p, loop)


def routh_point(p, loop: Loop = RIGID) -> dict[str, jnp.ndarray]:
    """The ``routh`` group (verdicts only, no roots) of one point of ``loop``."""
    fast = loop.fast_path("routh_point")
    return fast(p) if fast is not None else generic.routh_point(p, loop)


#: points per compiled block of the generic path: on a CPU the block's
#: intermediates stay in cache; on a GPU one launch takes a large block
GPU_BLOCK = 1 << 20


@functools.cache
def _block_kernel(point, backend: str):
    """``point`` vmapped and jitted for one fixed block size: every batch size
    reuses the one compilation (the generic kernels take tens of seconds to
    compile, so a compilation per batch shape would dominate small calls)."""
    return jax.jit(lambda q: vmap_points(point, q), compiler_options=CPU_OPTIONS if backend == "cpu" else None)


def _by_blocks(point, flat):
    """``vmap(point)`` over the (N,) fields of ``flat`` in blocks of a fixed
    size (:func:`~rtobjax.numerics.batch.host_blocks`): one compiled kernel
    per loop and function, whichever fields vary and whatever N (the generic
    kernels take tens of seconds to compile; JAX's persistent cache then
    serves it to every later call and process)."""
    backend = jax.default_backend()
    block = BLOCK if backend == "cpu" else GPU_BLOCK
    return host_blocks(_block_kernel(point, backend), flat, block)


def _evaluate(point, loop: Loop, params):
    """``point`` over every point of ``params`` -> (outputs over flat points,
    the broadcast shape). Concrete input is validated and run in compiled
    blocks; traced input (inside ``jit``, ``grad``, ``vmap``) is vmapped
    directly, without validation: invalid points give NaN there.
    (:func:`~rtobjax.numerics.batch.flat_params` leaves at least one field
    ``(N,)``, so ``vmap`` always has an axis.)"""
    traced = is_traced(params)
    if not traced:
        loop.validate(params)
    flat, shape = flat_params(params)
    return (vmap_points(point, flat) if traced else _by_blocks(point, flat)), shape


def analyze(params, loop: Loop | str = RIGID, *, generic_path: bool = False) -> Mapping[str, jnp.ndarray]:
    """Stability report of ``loop`` at every point of ``params`` (its
    parameter NamedTuple, fields broadcast together): a dict of arrays of the
    broadcast shape (keys: :data:`rtobjax.metrics.METRICS` of the
    ``stability`` group that apply to the loop). ``generic_path=True``
    bypasses the loop's fast paths and closed-form polynomial (the state-space
    path throughout, to compare both). Concrete bad input
    raises :class:`~rtobjax.errors.InputError` naming the field."""
    loop = get_loop(loop)
    if loop is RIGID and not generic_path:
        from rtobjax.loops.rigid.stability import analyze as rigid_analyze

        return rigid_analyze(params)
    # generic_path: the state-space path throughout, no fast path, no closed form
    point = _generic_point(loop) if generic_path else _point(loop)
    out, shape = _evaluate(point, loop, params)
    return {k: v.reshape(shape) for k, v in out.items()}


@functools.cache
def _point(loop: Loop):
    return functools.partial(analyze_point, loop=loop)


@functools.cache
def _generic_point(loop: Loop):
    return functools.partial(generic.analyze_point, loop=loop, closed_form=False)


@functools.cache
def _poles_point(loop: Loop):
    return functools.partial(generic.poles_point, loop=loop)


def poles(params, loop: Loop | str = RIGID) -> jnp.ndarray:
    """Closed-loop poles, shape ``params.shape + (n,)`` complex, by descending
    real part; pure jnp (no LAPACK)."""
    loop = get_loop(loop)
    if loop is RIGID:
        from rtobjax.loops.rigid.stability import poles as rigid_poles

        return rigid_poles(params)
    out, shape = _evaluate(_poles_point(loop), loop, params)
    return out.reshape(shape + (loop.n_states,))


@functools.cache
def _zeros_point(loop: Loop, output: str):
    return functools.partial(generic.zeros_point, loop=loop, output=output)


def zeros(params, loop: Loop | str = RIGID, output: str | None = None) -> jnp.ndarray:
    """Zeros of ``output / tau_cmd`` (default: the loop's first output,
    ``tau_ext_hat``), shape ``params.shape + (n,)`` complex, by descending real
    part; ``inf`` pads a numerator of lower degree. Pure jnp."""
    from rtobjax.errors import InputError

    loop = get_loop(loop)
    output = loop.outputs[0] if output is None else output
    if output not in loop.signals:
        raise InputError(
            f"loop {loop.name} has no signal {output!r} (signals: {', '.join(loop.signals)})", field="output"
        )
    out, shape = _evaluate(_zeros_point(loop, output), loop, params)
    return out.reshape(shape + (loop.n_states,))


@functools.cache
def _frequency_point(loop: Loop):
    from rtobjax.analysis.frequency_report import frequency_point

    return functools.partial(frequency_point, loop=loop)


def frequency(params, loop: Loop | str = RIGID) -> Mapping[str, jnp.ndarray]:
    """Frequency-domain report of ``loop`` at every point of ``params``
    (fields broadcast together): force bandwidth, peaks, gain/phase/delay
    margins and sensitivity peak (the ``frequency`` metric group; definitions,
    units and methods in :mod:`rtobjax.analysis.frequency_report`), a dict of arrays
    of the broadcast shape. NaN at unstable points (``stable`` False)."""
    loop = get_loop(loop)
    out, shape = _evaluate(_frequency_point(loop), loop, params)
    return {k: v.reshape(shape) for k, v in out.items()}
