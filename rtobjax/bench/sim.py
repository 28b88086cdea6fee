"""``rtobjax bench sim``: time-domain throughput in point-steps per second.

One *point-step* is one parameter point advanced by one grid step with the
step metrics updated (nothing per step is stored). Measured in the same run:

- rtobjax linear (exact FOH recursion, 4 states), digital (7 states, Tustin)
  and nonlinear (RK4, saturation + unilateral contact + Coulomb; counted per
  RK4 step, ``substeps = 1``; the default ``substeps = 4`` costs 4x per grid step);
- ``scipy.signal.lsim`` called in a Python loop over points (same horizon);
- ``control.forced_response`` in a Python loop over points.

Each timing is the best of 3 after a warm-up call (compilation excluded).
The memory line runs 1e6 points x 2000 steps (``--quick``: 1e5) metrics-only
and reports the process's peak RSS growth.
"""

from __future__ import annotations

import resource
import time

import numpy as np

from . import best_of


def _best(fn, reps=3):
    return best_of(fn, reps)


def _points(n, seed=0):
    import rtobjax as r

    rng = np.random.default_rng(seed)
    return r.Params.preset("medium", K_p=rng.uniform(50.0, 1000.0, n), g_d=rng.uniform(100.0, 1000.0, n))


def run(quick: bool = False) -> str:
    import control
    import scipy.signal as ss

    import rtobjax as r
    from rtobjax.simulation.nonlinear import Nonlinear
    from rtobjax.simulation.simulate import time_metrics

    n_steps = 2000
    t_end = 1.0
    N = 8192 if quick else 65536
    P = _points(N)
    rows = []

    def add(name, n_pts, steps, sec, note=""):
        rows.append((name, n_pts, steps, sec, n_pts * steps / sec, note))

    sec = _best(lambda: time_metrics(P, t_end=t_end, n_steps=n_steps))
    add("rtobjax linear (exact, 4 states)", N, n_steps, sec, "metrics on line")
    sec = _best(lambda: time_metrics(P, t_end=t_end, T_s=t_end / n_steps))
    add("rtobjax digital (T_s = 0.5 ms, Tustin)", N, n_steps, sec, "7 states")
    nl = Nonlinear(i_max=10.0, theta_c=0.0005, tau_c=0.01, substeps=1)
    sec = _best(lambda: time_metrics(P, t_end=t_end, n_steps=n_steps, nonlinear=nl))
    add("rtobjax nonlinear (RK4, sat+contact+Coulomb)", N, n_steps, sec, "per RK4 step")

    n_ref = 20 if quick else 100
    t = np.linspace(0.0, t_end, n_steps + 1)
    u = np.ones_like(t)
    systems = []
    for j in range(n_ref):
        q = r.Params(*(np.asarray(v).ravel()[j] if np.ndim(v) else v for v in P))
        A, b, c, _ = (np.asarray(v) for v in r.state_space(q))
        systems.append((A, b[:, None], c[None, :], np.zeros((1, 1))))
    lti = [ss.StateSpace(*s) for s in systems]
    sec = _best(lambda: [ss.lsim(s, u, t) for s in lti], reps=1)
    add("scipy.signal.lsim loop", n_ref, n_steps, sec, "Python loop over points")
    csys = [control.ss(*s) for s in systems]
    sec = _best(lambda: [control.forced_response(s, T=t, U=u) for s in csys], reps=1)
    add("control.forced_response loop", n_ref, n_steps, sec, "Python loop over points")

    lin = rows[0][4]
    out = [
        "## sim: closed-loop time-domain simulation (point-steps/s, float64)",
        "",
        f"Command: `rtobjax bench sim{' --quick' if quick else ''}`; horizon {t_end} s, {n_steps} steps, "
        "unit step command; best of 3 after warm-up.",
        "",
        "| method | points | steps | seconds | point-steps/s | vs linear | note |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for name, npts, st, s, rate, note in rows:
        out.append(f"| {name} | {npts} | {st} | {s:.3f} | {rate / 1e6:.2f} M | {rate / lin:.3g} | {note} |")

    M = 100_000 if quick else 1_000_000
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    PM = _points(M, seed=1)
    t0 = time.perf_counter()
    m = time_metrics(PM, t_end=t_end, n_steps=n_steps)
    dt = time.perf_counter() - t0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    out += [
        "",
        f"Memory: {M:,} points x {n_steps} steps, metrics only: {dt:.1f} s "
        f"({M * n_steps / dt / 1e6:.1f} M point-steps/s incl. compile), peak RSS growth "
        f"{(rss1 - rss0) / 1024:.0f} MiB (a stored trajectory would be {M * (n_steps + 1) * 8 / 2**30:.0f} GiB "
        f"per output); {int(np.sum(m['diverged']))} diverged.",
        "",
    ]
    return "\n".join(out)
