"""``rtobjax bench kernels``: where the generic degree-n path spends its time.

1. Each stage of the generic report (:func:`rtobjax.analysis.generic.analyze_point`)
   on its own, vmapped over the same points: the state matrix, its
   characteristic polynomial (balancing + Householder + La Budde), Routh,
   Aberth roots, the gain polynomials ``P, Q`` (two more determinants), the
   gain limits (roots of ``R(x)`` + one Routh test per interval), and the whole
   report; for ``rigid`` (4 states) and the 8-state example loop.
2. :func:`rtobjax.numerics.polyroots.roots` alone by degree 2..12 on random
   normal coefficients (its cost is not monotonic in the degree: see
   BENCHMARKS.md).
"""

from __future__ import annotations

import numpy as np

from rtobjax.bench import best_of, machine

SIZES = {False: 20_000, True: 2_000}


def _rate(fn, args, n, reps):
    import jax

    f = jax.jit(fn)
    return n / best_of(lambda: jax.block_until_ready(f(*args)), reps)


def run(quick: bool = False) -> str:
    import jax

    from rtobjax.analysis import generic as g
    from rtobjax.bench.loops import filtered_points, rigid_points
    from rtobjax.loops import RIGID, state_space
    from rtobjax.loops.examples import FILTERED8
    from rtobjax.numerics.polynomial import charpoly, routh
    from rtobjax.numerics.polyroots import max_stable_gain, roots

    n = SIZES[quick]
    reps = 2 if quick else 3
    v = jax.vmap
    out = [
        "## kernels: the generic path stage by stage" + (" (--quick: not representative)" if quick else ""),
        "",
        f"command: `rtobjax bench kernels{' --quick' if quick else ''}`  ",
        f"machine: {machine()}  ",
        f"N = {n:,} points per call, best of {reps} after warm-up; k points/s",
        "",
        "| stage | rigid (4 states) | filtered8 (8 states) |",
        "|---|---:|---:|",
    ]
    cols = {}
    for name, loop, pts in (("rigid", RIGID, rigid_points(n)), ("filtered8", FILTERED8, filtered_points(n))):
        A = jax.jit(v(lambda q, loop=loop: state_space(loop, q)[0]))(pts)
        c = jax.jit(v(charpoly))(A)
        P, Q = jax.jit(v(lambda q, loop=loop: g.gain_polys(loop, q, False)))(pts)
        cols[name] = [
            _rate(v(lambda q, loop=loop: state_space(loop, q)), (pts,), n, reps),
            _rate(v(charpoly), (A,), n, reps),
            _rate(v(routh), (c,), n, reps),
            _rate(v(roots), (c,), n, reps),
            _rate(v(lambda q, loop=loop: g.gain_polys(loop, q, False)), (pts,), n, reps),
            _rate(v(max_stable_gain), (P, Q), n, reps),
            _rate(v(lambda q, loop=loop: g.analyze_point(q, loop, False)), (pts,), n, reps),
        ]
    stages = [
        "state matrix",
        "charpoly (balance + Householder + La Budde)",
        "Routh-Hurwitz with marginal band",
        "Aberth roots of c",
        "gain polynomials P, Q (two determinants)",
        "gain limits (roots of R + Routh per interval)",
        "whole generic report (`analyze_point`)",
    ]
    for i, s in enumerate(stages):
        out.append(f"| {s} | {cols['rigid'][i] / 1e3:,.0f} | {cols['filtered8'][i] / 1e3:,.0f} |")
    out += ["", "| degree | `roots` k points/s |", "|---:|---:|"]
    rng = np.random.default_rng(0)
    for deg in range(2, 13):
        c = jax.numpy.asarray(rng.standard_normal((n, deg + 1)))
        out.append(f"| {deg} | {_rate(v(roots), (c,), n, reps) / 1e3:,.0f} |")
    return "\n".join(out) + "\n"
