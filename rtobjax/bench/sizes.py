"""``rtobjax bench sizes``: what a new batch size costs a library call.

A fresh Python process (JAX's persistent compilation cache off) calls
``rtobjax.analyze`` + ``rtobjax.poles`` of the rigid loop, then
``rtobjax.frequency``, at batch sizes 1, 10, 100, 1000, 5000, 16384 and 3,
in that order, and reports the seconds of each call, compilation included.
Calls of up to one block (16,384 points) share one compiled program
(:func:`rtobjax.numerics.batch.one_block`), so only the first call of each
function compiles; a kernel compiled per input shape would pay its compile
at every new size.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

#: batch sizes, in the order they are called
SIZES = (1, 10, 100, 1000, 5000, 16384, 3)

_CHILD = r"""
import json, sys, time
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
import rtobjax as r
rng = np.random.default_rng(0)
rows = []
for n in json.loads(sys.argv[1]):
    p = r.Params.preset("soft", g_d=rng.uniform(10, 1e4, n), g_r=rng.uniform(10, 1e4, n))
    t = time.perf_counter()
    jax.block_until_ready(r.analyze(p))
    jax.block_until_ready(r.poles(p))
    a = time.perf_counter()
    jax.block_until_ready(r.frequency(p))
    rows.append((n, a - t, time.perf_counter() - a))
print(json.dumps(rows))
"""


def _child(sizes) -> list:
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps(list(sizes))], check=True, capture_output=True, text=True, env=env
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(quick: bool = False) -> str:
    rows = _child(SIZES[:3] if quick else SIZES)
    lines = [
        "### A new batch size (rigid loop, a fresh process, no compile cache)",
        "",
        "command: `rtobjax bench sizes" + (" --quick" if quick else "") + "`",
        "",
        "| points | `analyze` + `poles` [s] | `frequency` [s] |",
        "|---:|---:|---:|",
    ]
    lines += [f"| {n} | {a:.2f} | {f:.2f} |" for n, a, f in rows]
    lines += [
        f"| all | {sum(r[1] for r in rows):.2f} | {sum(r[2] for r in rows):.2f} |",
        "",
        "The first call of each function compiles; later sizes reuse its program.",
    ]
    return "\n".join(lines) + "\n"
