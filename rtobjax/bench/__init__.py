"""Benchmarks behind ``rtobjax bench`` (never run by the test-suite).

Each section is a module of this package with a ``run(quick: bool) -> str``
function that measures and returns a Markdown report (tables with the
machine, the command and the numbers). Sections are imported lazily so that
one section's optional dependency (scipy, python-control) is needed only when
it runs.
"""

from __future__ import annotations

import importlib
import os
import platform

#: section name -> module (relative to this package)
SECTIONS: dict[str, str] = {
    "core": ".core",
    "sweep": ".sweep",
    "gpu": ".gpu",
    "sim": ".sim",
    "loops": ".loops",
    "kernels": ".kernels",
    "frequency": ".frequency",
    "tune": ".tune",
    "robust": ".robust",
    "sizes": ".sizes",
}


def machine() -> str:
    """One line describing the host and the JAX backend."""
    import jax

    devs = jax.devices()
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, "
        f"jax {jax.__version__} on {devs[0].platform} x{len(devs)}"
    )


def best_of(fn, repeats: int = 3) -> float:
    """Seconds of the fastest of ``repeats`` calls of ``fn`` after one warm-up
    call (compilation excluded). ``fn`` must block until its result is ready."""
    import time

    fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def random_points(n: int, dtype="float64", seed: int = 0):
    """``n`` hard-environment points, J, K_p, g_d, g_r log-uniform over the
    paper's sweep ranges, every field a flat ``(n,)`` array of ``dtype``."""
    import jax.numpy as jnp
    import numpy as np

    from rtobjax.loops.rigid.params import Params

    rng = np.random.default_rng(seed)
    p = Params.preset(
        "hard",
        J=10 ** rng.uniform(-4, -2, n),
        K_p=10 ** rng.uniform(-1, 4, n),
        g_d=10 ** rng.uniform(1, 4, n),
        g_r=10 ** rng.uniform(1, 4, n),
    )
    return Params(*(jnp.broadcast_to(jnp.asarray(v, dtype=dtype), (n,)) for v in p))


def run(section: str, quick: bool = False) -> str:
    mod = importlib.import_module(SECTIONS[section], __name__)
    return mod.run(quick=quick)
