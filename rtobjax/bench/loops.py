"""``rtobjax bench loops``: the generic degree-n path of any loop.

1. ``rtobjax.analyze(p, RIGID, generic_path=True)`` (state space ->
   characteristic polynomial -> Routh, Aberth roots, gain limits, zeros) on
   the paper's loop against numpy's batched ``eigvals`` of the same points'
   4x4 closed-loop state matrices (one call), and the closed-form path.
2. ``two_inertia`` (closed-form 6th-order polynomial) against ``eigvals``
   of its 6x6 state matrices.
3. The 8-state example loop (:data:`rtobjax.loops.examples.FILTERED8`)
   through the generic path against ``eigvals`` of its 8x8 state matrices.
4. The verdict-only degree-8 Routh-Hurwitz kernel
   (:func:`rtobjax.numerics.polynomial.routh_stable`) on (N, 9) coefficients.
"""

from __future__ import annotations

import numpy as np

from rtobjax.bench import best_of, machine

SIZES = {False: (400_000, 100_000, 100_000, 20_000, 10_000_000), True: (20_000, 5_000, 5_000, 2_000, 200_000)}


def rigid_points(n, seed=0):
    from rtobjax.bench import random_points

    return random_points(n, seed=seed)


def filtered_points(n, seed=0):
    import jax.numpy as jnp

    from rtobjax.loops.examples import FILTERED8

    rng = np.random.default_rng(seed)
    p = FILTERED8.params(
        preset="hard",
        J=10 ** rng.uniform(-4, -2, n),
        K_p=10 ** rng.uniform(-1, 4, n),
        g_d=10 ** rng.uniform(1, 4, n),
        g_r=10 ** rng.uniform(1, 4, n),
        w_i=10 ** rng.uniform(3, 4.5, n),
        w_v=10 ** rng.uniform(2.5, 4, n),
    )
    return type(p)(*(jnp.broadcast_to(jnp.asarray(v, float), (n,)) for v in p))


def two_inertia_points(n, seed=0):
    import jax.numpy as jnp

    from rtobjax.loops import TWO_INERTIA

    rng = np.random.default_rng(seed)
    p = TWO_INERTIA.params(
        preset="hard",
        J_m=10 ** rng.uniform(-4, -2, n),
        J_l=10 ** rng.uniform(-4, -2, n),
        K_s=10 ** rng.uniform(0, 4, n),
        K_p=10 ** rng.uniform(-1, 4, n),
        g_d=10 ** rng.uniform(1, 4, n),
        g_r=10 ** rng.uniform(1, 4, n),
    )
    return type(p)(*(jnp.broadcast_to(jnp.asarray(v, float), (n,)) for v in p))


def run(quick: bool = False) -> str:
    import jax

    from rtobjax.analysis import analyze
    from rtobjax.loops import RIGID, closed_loop
    from rtobjax.loops.examples import FILTERED8
    from rtobjax.numerics.polynomial import routh_stable

    n_g, n_np4, n_8, n_np8, n_rh = SIZES[quick]
    reps = 2 if quick else 5
    rows = []

    p = rigid_points(n_g)
    t = best_of(lambda: jax.block_until_ready(analyze(p, RIGID, generic_path=True)), reps)
    rows.append(("rigid", "generic path, `analyze(p, RIGID, generic_path=True)`", n_g, t))
    t = best_of(lambda: jax.block_until_ready(analyze(p)), reps)
    rows.append(("rigid", "closed-form path, `analyze(p)`", n_g, t))
    A4 = np.asarray(jax.jit(jax.vmap(lambda q: closed_loop(RIGID, q).A))(rigid_points(n_np4, seed=1)))
    t = best_of(lambda: np.linalg.eigvals(A4), reps)
    rows.append(("rigid", "numpy `eigvals`, batched (N,4,4) state matrices", n_np4, t))

    p8 = filtered_points(n_8, seed=2)
    t = best_of(lambda: jax.block_until_ready(analyze(p8, FILTERED8)), reps)
    rows.append(("filtered8", "generic path, `analyze(p, FILTERED8)`", n_8, t))
    A8 = np.asarray(jax.jit(jax.vmap(lambda q: closed_loop(FILTERED8, q).A))(filtered_points(n_np8, seed=3)))
    t = best_of(lambda: np.linalg.eigvals(A8), reps)
    rows.append(("filtered8", "numpy `eigvals`, batched (N,8,8) state matrices", n_np8, t))

    from rtobjax.loops import TWO_INERTIA

    p6 = two_inertia_points(n_8, seed=5)
    t = best_of(lambda: jax.block_until_ready(analyze(p6, TWO_INERTIA)), reps)
    rows.append(("two_inertia", "`analyze(p, TWO_INERTIA)` (closed-form polynomial, generic roots)", n_8, t))
    A6 = np.asarray(jax.jit(jax.vmap(lambda q: closed_loop(TWO_INERTIA, q).A))(two_inertia_points(n_np8, seed=6)))
    t = best_of(lambda: np.linalg.eigvals(A6), reps)
    rows.append(("two_inertia", "numpy `eigvals`, batched (N,6,6) state matrices", n_np8, t))

    rng = np.random.default_rng(4)
    c = jax.numpy.asarray(10 ** rng.uniform(-3, 3, (n_rh, 9)))
    f = jax.jit(jax.vmap(routh_stable))
    t = best_of(lambda: f(c).block_until_ready(), reps)
    rows.append(("degree 8", "`routh_stable` verdict only, (N, 9) coefficients", n_rh, t))

    ref = {loop: n / t for loop, name, n, t in rows if name.startswith("numpy")}
    out = [
        "## loops: the generic degree-n path" + (" (--quick: not representative)" if quick else ""),
        "",
        f"command: `rtobjax bench loops{' --quick' if quick else ''}`  ",
        f"machine: {machine()}  ",
        f"points: log-uniform J, K_p, g_d, g_r (and w_i, w_v), hard environment; best of {reps} after warm-up",
        "",
        "| loop | method | N | time [s] | points/s | vs numpy eigvals |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for loop, name, n, t in rows:
        rate = n / t
        vs = f"{rate / ref[loop]:.1f}x" if loop in ref else ""
        out.append(f"| {loop} | {name} | {n:,} | {t:.4f} | {rate:,.0f} | {vs} |")
    out.append("")
    out.append(
        "targets (2-core CPU): issue 12: generic rigid >= 10x numpy eigvals (4x4); filtered8 >= 10x numpy "
        "eigvals (8x8); degree-8 Routh >= 100 M points/s; issue 13: two_inertia >= 10x numpy eigvals (6x6)."
    )
    return "\n".join(out) + "\n"
