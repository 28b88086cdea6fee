"""Accelerator benchmark: ``analyze`` and the sweep kernel on JAX's default
backend (a GPU where one is present) against numpy on the host CPU, in one
run, and the float32-vs-float64 verdict disagreement. Runs on a CPU as well
(then it reports the CPU backend); the issue's target is >= 1e9 atlas points
in <= 30 s on one H100-class GPU.
"""

from __future__ import annotations

import time
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.loops.rigid.stability import analyze_point
from rtobjax.sweeping.engine import check_float32, layout_for, make_kernel
from rtobjax.sweeping.spec import parse_sweep

from . import best_of, random_points

#: the shipped 1e8-point sweep: package data ``rtobjax._sweeps`` (the repository's ``sweeps/``)
SWEEP = resources.files("rtobjax._sweeps") / "large_1e8.toml"


def _rate(f, arg, n, reps=3):
    return n / best_of(lambda: jax.block_until_ready(f(arg)), reps)


def run(quick: bool = False) -> str:
    dev = jax.devices()[0]
    n = 1 << (18 if quick else 22)
    rng = np.random.default_rng(0)
    rows = []
    for dt in (jnp.float64, jnp.float32):
        q = random_points(n, dtype=dt)
        rows.append(
            (f"analyze ({jnp.dtype(dt).name}) on {dev.platform}", _rate(jax.jit(jax.vmap(analyze_point)), q, n))
        )
    m = 1 << 16
    c = rng.uniform(1, 2, (m, 5))
    M = np.zeros((m, 4, 4))
    M[:, 0, :] = -c[:, 1:] / c[:, :1]
    M[:, 1, 0] = M[:, 2, 1] = M[:, 3, 2] = 1
    t = time.perf_counter()
    np.linalg.eigvals(M)
    rows.append(("numpy eigvals (companion, host CPU)", m / (time.perf_counter() - t)))
    spec = parse_sweep(SWEEP.read_text(), source=str(SWEEP))
    lay = layout_for(spec)
    k = make_kernel(spec, lay)
    jax.block_until_ready(k(0))
    nc = min(lay.n_chunks, 5 if quick else 40)
    t = time.perf_counter()
    for i in range(nc):
        {name: np.asarray(v) for name, v in k(i).items()}
    rate = nc * lay.kernel_size / (time.perf_counter() - t)
    rows.append((f"sweep kernel `{spec.groups[0]}` incl. transfer to host", rate))
    chk = check_float32(spec, n=1 << (14 if quick else 17))
    lines = [
        f"### Accelerator ({dev.device_kind}, {len(jax.devices())} device(s))",
        "",
        "command: `rtobjax bench gpu" + (" --quick" if quick else "") + "`",
        "",
        "| kernel | points/s |",
        "|---|---|",
    ]
    lines += [f"| {name} | {r / 1e6:.1f} M |" for name, r in rows]
    lines += [
        "",
        f"1e9 atlas points at the sweep-kernel rate: {1e9 / rate:.0f} s (target <= 30 s on one H100).",
        f"float32 vs float64 on {chk['points']} sampled points of `{SWEEP.name}`: verdicts differ at "
        f"{chk['disagree']} (worst fraction {chk['fraction']:.2e}).",
    ]
    return "\n".join(lines) + "\n"
