"""Blocked batch evaluation (rtobjax.numerics.batch): every point's value is
the kernel's, whatever N, and 0-d fields are shared."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtobjax.numerics.batch import host_blocks, one_block


class _P(NamedTuple):
    x: jnp.ndarray
    y: jnp.ndarray


@pytest.mark.parametrize("n", [1, 7, 8, 9, 16, 17, 30])
def test_host_blocks_any_n(n):
    block = 8
    calls = []

    def f(q):
        calls.append(q.x.shape)  # traced once per compiled shape
        return {"s": q.x * 3.0 + q.y, "b": q.x > q.y}

    kernel = jax.jit(f)
    x = np.arange(n, dtype=float) - 3.5
    got = host_blocks(kernel, _P(jnp.asarray(x), jnp.asarray(0.25)), block)
    np.testing.assert_array_equal(np.asarray(got["s"]), x * 3.0 + 0.25)
    np.testing.assert_array_equal(np.asarray(got["b"]), x > 0.25)
    assert got["s"].shape == (n,) and calls == [(block,)]  # one program for every N
    if n <= block:
        ref = one_block(kernel, _P(jnp.asarray(x), jnp.asarray(0.25)), block)
        np.testing.assert_array_equal(np.asarray(ref["s"]), np.asarray(got["s"]))
