"""``rtobjax bench frequency``: the ``frequency`` group (bandwidths, peaks,
margins, sensitivity peak) against python-control's ``stability_margins`` +
``bandwidth`` (both outputs) in a Python loop, on the same random points of
the paper's loop (hard environment; J, K_p, g_d, g_r log-uniform)."""

from __future__ import annotations

import time
import warnings

from rtobjax.bench import best_of, machine, random_points

SIZES = {False: (200_000, 200), True: (20_000, 20)}


def run(quick: bool = False) -> str:
    import jax

    from rtobjax.analysis import frequency
    from rtobjax.loops import RIGID
    from rtobjax.loops.rigid.params import Params

    try:
        import control
    except ImportError:
        control = None
    n, n_ctl = SIZES[quick]
    reps = 2 if quick else 3
    p = Params(*(jax.numpy.asarray(v) for v in random_points(n)))
    t0 = time.perf_counter()
    jax.block_until_ready(frequency(p))
    first = time.perf_counter() - t0
    t = best_of(lambda: jax.block_until_ready(frequency(p)), reps)
    rows = [("`rtobjax.frequency` (blocked, vmapped)", n, t)]
    if control is not None:
        from rtobjax.interop import to_control

        pts = random_points(n_ctl, seed=1)
        systems = [to_control(RIGID, RIGID.params_type(*(float(v[i]) for v in pts))) for i in range(n_ctl)]
        t1 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for T, L in systems:
                control.stability_margins(L)
                control.bandwidth(T["tau_env", "tau_cmd"])
                control.bandwidth(T["tau_ext_hat", "tau_cmd"])
        rows.append(("python-control `stability_margins` + 2 x `bandwidth`, a loop", n_ctl, time.perf_counter() - t1))
    out = [
        "## frequency: bandwidths, peaks and margins" + (" (--quick: not representative)" if quick else ""),
        "",
        f"command: `rtobjax bench frequency{' --quick' if quick else ''}`  ",
        f"machine: {machine()}  ",
        f"points: rigid, hard environment, log-uniform J, K_p, g_d, g_r; best of {reps} after a first call "
        f"of {first:.1f} s (compile included)",
        "",
        "| method | N | time [s] | points/s |",
        "|---|---:|---:|---:|",
    ]
    for name, k, s in rows:
        out.append(f"| {name} | {k:,} | {s:.4f} | {k / s:,.0f} |")
    if len(rows) == 2:
        out.append("")
        out.append(f"rtobjax / python-control: {(rows[0][1] / rows[0][2]) / (rows[1][1] / rows[1][2]):,.0f}x")
    out.append("")
    out.append("target (issue 14, 2-core CPU): the frequency group >= 1 M points/s for rigid.")
    return "\n".join(out) + "\n"
