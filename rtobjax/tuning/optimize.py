"""Multi-start design optimisation: every start at once, by a projected
quasi-Newton interior-point method on the merit of :mod:`rtobjax.tuning.problem`.

Per iteration, for all ``N`` starts in one batch:

1. the merit and its gradient (``jax.value_and_grad``, vmapped);
2. a BFGS direction (inverse-Hessian update, skipped where the curvature
   ``s^T y`` is not positive; Nocedal & Wright, sec. 6.1) on the free
   coordinates: a coordinate at a bound of the unit box whose gradient
   points out of the box is held (projected Newton, Bertsekas 1982);
3. a backtracking line search over :data:`STEPS` evaluated in one batch
   (``N * len(STEPS)`` exact evaluations), taking the longest step that
   raises the merit; the trial points are clipped to the box.

The barrier weight ``mu`` falls through :data:`MUS`; the inverse Hessian is
reset at each level. Starts that are infeasible minimise the violation
instead and switch to the barrier the first time a trial point is feasible
(exact metrics). The loop over iterations is Python calling two jitted
batched functions (like an optax training loop): the batch never leaves the
compiled code, and the driver stops as soon as every start has converged.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.tuning.problem import Problem

__all__ = ["optimize", "MUS", "STEPS"]

#: barrier weights, one level each
MUS = tuple(10.0**-k for k in range(1, 8))
#: line-search step factors along the quasi-Newton direction
STEPS = (1.0, 0.5, 0.2, 0.05, 0.01, 1e-3, 1e-4, 1e-5)
#: the first direction of a level (no curvature yet) moves at most this far in the unit box
FIRST_STEP = 0.05
#: two converged starts are the same optimum when their designs differ by less (unit box, inf-norm)
SAME_OPTIMUM = 1e-3


@functools.cache
def _compiled(problem: Problem, forward: bool = True):
    """The two compiled batch functions: merit and gradient (forward mode:
    the d design inputs), and merit with the exact metrics (trial points)."""

    def merit(z, mu, barrier, log_obj, scale):
        return problem.merit(z, mu, barrier, log_obj, scale)

    def merit_metrics(z, mu, barrier, log_obj, scale):
        m = problem.point_cases(z)  # traced once for both (the frequency report traces for seconds)
        val, aux = problem.merit_of(m, mu, barrier, log_obj, scale)
        return val, aux, m

    if forward:

        def value_and_grad(z, *args):
            def f(zz):
                val, aux = merit(zz, *args)
                return val, (val, aux)

            g, (val, aux) = jax.jacfwd(f, has_aux=True)(z)
            return (val, aux), g

    else:
        value_and_grad = jax.value_and_grad(merit, has_aux=True)
    axes = (0, None, 0, None, None)
    return jax.jit(jax.vmap(value_and_grad, in_axes=axes)), jax.jit(jax.vmap(merit_metrics, in_axes=axes))


def batch_size(starts: int) -> int:
    """Rows per call of the exact evaluation of a run with ``starts`` starts
    (a line search tries every step of :data:`STEPS` at once)."""
    return starts * len(STEPS)


def _evaluate(ev, B, Z, mu, barrier, log_obj, scale):
    """``ev`` over any number of rows of ``Z``, in batches of ``B`` (the last padded)."""
    outs = []
    for i in range(0, len(Z), B):
        z, b = Z[i : i + B], barrier[i : i + B]
        pad = B - len(z)
        if pad:
            z = np.concatenate([z, np.repeat(z[-1:], pad, 0)])
            b = np.concatenate([b, np.repeat(b[-1:], pad, 0)])
        r = jax.tree.map(np.asarray, ev(jnp.asarray(z), mu, jnp.asarray(b), log_obj, scale))
        outs.append(jax.tree.map(lambda x, n=B - pad: x[:n], r))
    return jax.tree.map(lambda *xs: np.concatenate(xs), *outs)


def exact_metrics(problem: Problem, U: np.ndarray, starts: int) -> dict:
    """``{metric: (N, C)}`` at the designs ``U`` ((N, d) unit coordinates),
    by the exact evaluation of a run with ``starts`` starts: the kernel that
    run compiled (same problem, same batch size), not a second one."""
    _, ev = _compiled(problem)
    U = np.asarray(U, dtype=float)
    return _evaluate(ev, batch_size(starts), U, MUS[0], np.zeros(len(U), bool), True, 1.0)[2]


def optimize(problem: Problem, U0: np.ndarray, iterations: int, tolerance: float, progress=None) -> dict:
    """Optimise every start ``U0`` (N, d) (unit coordinates). Returns a dict of
    numpy arrays: ``U`` (N, d) final designs, ``metrics`` ``{name: (N, C)}``
    exact at ``U``, ``feasible`` (N,), ``violation`` (N,), ``worst`` (N,)
    worst-case signed objective, ``converged`` (N,), ``iterations`` (int),
    ``log_obj`` and ``scale`` (the objective's transform), ``seconds``."""
    t0 = time.perf_counter()
    N, d = U0.shape
    S = len(STEPS)
    vg, ev = _compiled(problem)
    B = batch_size(N)  # one batch size for every exact evaluation: one compilation

    def evaluate(Z, mu, barrier, log_obj, scale):
        return _evaluate(ev, B, Z, mu, barrier, log_obj, scale)

    Z = np.array(U0, dtype=float)
    barrier = np.zeros(N, bool)
    _, _, m0 = evaluate(Z, MUS[0], barrier, True, 1.0)
    # the objective's transform: log where it is positive wherever it is finite
    obj = m0[problem.spec.objective]
    fin = obj[np.isfinite(obj)]
    log_obj = bool(fin.size == 0 or np.all(fin > 0))
    scale = float(np.median(np.abs(fin))) if fin.size and np.median(np.abs(fin)) > 0 else 1.0
    _, (v0, f0, w0, _t), _ = evaluate(Z, MUS[0], barrier, log_obj, scale)
    barrier = f0 & np.isfinite(w0)
    steps = np.asarray(STEPS)
    n_iter = 0
    per_level = max(1, iterations // len(MUS))
    converged = np.zeros(N, bool)
    for level, mu in enumerate(MUS):
        H = np.broadcast_to(np.eye(d), (N, d, d)).copy()
        fresh = np.ones(N, bool)
        prev_g = prev_z = None
        done = np.zeros(N, bool)
        for _ in range(per_level):
            if n_iter >= iterations:
                break
            n_iter += 1
            (M, aux), G = vg(jnp.asarray(Z), mu, jnp.asarray(barrier), log_obj, scale)
            M, G = np.asarray(M), np.nan_to_num(np.asarray(G), nan=0.0, posinf=0.0, neginf=0.0)
            if prev_g is not None:  # BFGS on f = -merit: s = dz, y = -(G - G_prev)
                s = Z - prev_z
                y = -(G - prev_g)
                sy = np.einsum("ni,ni->n", s, y)
                upd = (sy > 1e-12 * np.linalg.norm(s, axis=1) * np.linalg.norm(y, axis=1)) & (sy > 0)
                if upd.any():
                    Hs, ss, ys, syu = H[upd], s[upd], y[upd], sy[upd]
                    # Shanno's scaling of the first update
                    sc = np.where(fresh[upd], syu / np.maximum(np.einsum("ni,ni->n", ys, ys), 1e-300), 1.0)
                    Hs = Hs * sc[:, None, None]
                    rho = 1.0 / syu
                    eye = np.eye(d)[None]
                    V = eye - rho[:, None, None] * np.einsum("ni,nj->nij", ss, ys)
                    Hs = np.einsum("nij,njk,nlk->nil", V, Hs, V) + rho[:, None, None] * np.einsum("ni,nj->nij", ss, ss)
                    H[upd] = Hs
                    fresh[upd] = False
            # projected direction: hold coordinates at a bound pushed outwards
            held = ((Z <= 0.0) & (G < 0)) | ((Z >= 1.0) & (G > 0))
            free = ~held
            Hf = H * free[:, :, None] * free[:, None, :] + np.eye(d)[None] * held[:, :, None]
            P = np.einsum("nij,nj->ni", Hf, G * free)
            ascent = np.einsum("ni,ni->n", P, G)
            bad = ~(ascent > 0) | ~np.all(np.isfinite(P), axis=1)
            P[bad] = (G * free)[bad]  # not an ascent direction: steepest ascent
            big = np.max(np.abs(P), axis=1, initial=0.0)
            first = fresh | bad
            lim = np.where(first, FIRST_STEP, 1.0)  # never more than the box in one step
            factor = np.where(big > lim, lim / np.where(big > 0, big, 1.0), 1.0)
            P = P * factor[:, None]
            trial = Z[:, None, :] + steps[None, :, None] * P[:, None, :]
            trial = np.clip(trial, 0.0, 1.0)
            Mt, (Vt, Ft, Wt, _Tt), _m = evaluate(trial.reshape(B, d), mu, np.repeat(barrier, S), log_obj, scale)
            Mt, Vt, Ft, Wt = (np.asarray(a).reshape(N, S) for a in (Mt, Vt, Ft, Wt))
            # restoration: a feasible trial ends it (the longest such step)
            enter = ~barrier[:, None] & Ft & np.isfinite(Wt)
            better = np.where(barrier[:, None], Mt > M[:, None], Vt < -M[:, None]) | enter
            better &= ~done[:, None]
            pick = np.where(enter.any(1), np.argmax(enter, 1), np.argmax(better, 1))
            take = better.any(1)
            rows = np.nonzero(take)[0]
            new = Z.copy()
            new[rows] = trial[rows, pick[rows]]
            switch = take & enter[np.arange(N), pick]
            moved = np.max(np.abs(new - Z), axis=1)
            prev_g, prev_z = G, Z
            Z = new
            barrier = barrier | switch
            fresh |= switch
            H[switch] = np.eye(d)
            # a failed line search along a quasi-Newton direction retries steepest
            # ascent; converged at this level: that fails too, or the step is below the tolerance
            retry = ~take & ~first & ~done
            fresh |= retry
            H[retry] = np.eye(d)
            done |= (~take & ~retry) | (take & ~switch & (moved < tolerance))
            if progress is not None:
                progress(level, n_iter, Z, barrier, done)
            if done.all():
                break
        converged = done
    U = Z
    _, (V, F, W, T), m = evaluate(Z, MUS[-1], barrier, log_obj, scale)
    return {
        "U": U,
        "metrics": m,
        "feasible": np.asarray(F),
        "violation": np.asarray(V),
        "worst": np.asarray(W),
        "tightest": np.asarray(T),
        "converged": converged & np.asarray(F),
        "iterations": n_iter,
        "log_obj": log_obj,
        "scale": scale,
        "seconds": time.perf_counter() - t0,
        "initial_feasible": int(f0.sum()),
        "metrics0": m0,
    }
