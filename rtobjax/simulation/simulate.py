"""Time-domain simulation of the continuous linear loop, for a batch of points.

The loop is :func:`rtobjax.state_space` (states ``theta, omega,
tau_dis_hat, tau_ext_hat``, the well-conditioned realisation;
``../shared/notes/closed-loop-model.md``). The force command ``tau_cmd(t)`` is
one of :class:`Command`'s shapes (step, ramp, sine), sampled on a uniform grid
``t_k = k dt``, ``dt = t_end / n_steps``, ``k = 0..n_steps``.

Discretisation (exact): the command is taken as piecewise linear between grid
points (first-order hold) and the loop is discretised exactly for such an
input with the matrix exponential of the augmented matrix (Franklin, Powell &
Workman, *Digital Control of Dynamic Systems*, 3rd ed., sec. 6.3.2; the same
recursion as ``scipy.signal.lsim`` with its default ``interp=True``)::

    expm([[A dt, b dt, 0], [0, 0, 1], [0, 0, 0]]) = [[Ad, G0, G1], [0, 1, 1], [0, 0, 1]]
    x_{k+1} = Ad x_k + (G0 - G1) u_k + G1 u_{k+1}

This is exact for steps at grid points and for ramps whose corners are grid
points; a sine is interpolated linearly between grid points (error
O(dt^2 w^2)), which is what ``lsim`` does too.

Outputs (each of shape ``params.shape + (n_steps + 1,)``):

==============  =========================================================  =====
``t``           time (shape ``(n_steps + 1,)``)                            s
``tau_cmd``     force command                                              N m
``theta``       motor angle                                                rad
``omega``       motor speed                                                rad/s
``i``           current reference = motor current (ideal current loop)     A
``tau_ext_hat`` RTOB estimate (the controlled output)                      N m
``tau_env``     true load torque ``K_env theta + B omega`` (*)             N m
==============  =========================================================  =====

(*) ``tau_env`` is the torque the motor actually feels from the spring-damper
(``tau_dis`` of the notes, viscous friction included in ``B`` as in the
paper). It is what the RTOB estimates when ``B_n = 0``; with ``B_n > 0`` the
RTOB removes ``B_n omega`` from it, and in steady state (``omega = 0``) both
coincide. The nonlinear model (:mod:`rtobjax.nonlinear`) keeps this meaning.

Everything is a pure per-point function vmapped over flattened points and
``lax.scan``-ned over time; no Python loop over points or steps.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.errors import InputError
from rtobjax.loops.rigid.model import state_space
from rtobjax.loops.rigid.params import Params
from rtobjax.simulation import step_metrics as sm
from rtobjax.simulation.base import (
    SHAPES,
    Command,
    Grid,
    broadcast_params,
    check_grid,
    command_signal,
    discretize_foh,
    metric_options,
)
from rtobjax.simulation.digital import (
    check_method,
    check_T_s,
    digital_coefficients,
    digital_metrics_point,
    simulate_digital_flat,
)
from rtobjax.simulation.nonlinear import nonlinear_metrics_point, refined, simulate_nonlinear_flat, step_plan

__all__ = [
    "SHAPES",
    "Command",
    "Grid",
    "Trajectory",
    "OUTPUTS",
    "command_signal",
    "discretize_foh",
    "simulate",
    "simulate_linear_point",
    "check_grid",
    "broadcast_params",
    "linear_scan",
    "linear_metrics_point",
    "metric_options",
    "time_metrics",
]

#: names of the per-point trajectories returned by the simulators
OUTPUTS = ("tau_cmd", "theta", "omega", "i", "tau_ext_hat", "tau_env")


def check_model(t_end, n_steps, T_s=None, method: str = "tustin", nonlinear=None) -> Grid:
    """Validate the horizon and the model options of :func:`simulate` and
    :func:`time_metrics` (concrete values) -> the :class:`Grid`: the sample
    grid of ``T_s`` (digital loop, observer ``method``; only the nonlinear
    option ``i_max`` applies there) or ``t_end / n_steps``. Raises
    :class:`InputError` naming the option."""
    if T_s is None:
        return check_grid(t_end, n_steps)
    grid = check_T_s(T_s, t_end)
    check_method(method)
    if nonlinear is not None and not nonlinear.only_saturation:
        raise InputError("the digital controller supports only the nonlinear option i_max", field="T_s")
    return grid


DEFAULT_COMMAND = Command()
DEFAULT_GRID = Grid()


class Trajectory(NamedTuple):
    """Trajectories of a batch: ``t`` is ``(n,)``; the fields of
    :data:`OUTPUTS` are ``batch_shape + (n,)`` (see the module docstring).

    ``step_unstable`` (bool, ``batch_shape``): the nonlinear RK4 loop's step
    was outside RK4's stability region at that point, so its samples are
    not trusted (:mod:`rtobjax.simulation.nonlinear`); always False for the
    exact (linear, digital) models. ``rk4_substeps``: the RK4 steps per grid
    step the nonlinear loop ran (one count for the batch), ``None`` for the
    exact models."""

    t: jnp.ndarray
    tau_cmd: jnp.ndarray
    theta: jnp.ndarray
    omega: jnp.ndarray
    i: jnp.ndarray
    tau_ext_hat: jnp.ndarray
    tau_env: jnp.ndarray
    step_unstable: np.ndarray | None = None
    rk4_substeps: int | None = None


def current_gains(p: Params):
    """Current reference as a linear form of the estimates and the command:
    ``i = k_d tau_dis_hat + k_r tau_ext_hat + k_c tau_cmd`` [A] (the notes'
    ``i = (J_n/K_tn) K_p (tau_cmd - tau_ext_hat) + tau_dis_hat / K_tn``)."""
    k_c = p.J_n * p.K_p / p.K_tn
    return 1.0 / p.K_tn, -k_c, k_c


def _matvec(M, x):
    # explicit scalar sums (vmap turns each into one SIMD-friendly array op)
    n = len(x)
    return [sum(M[r, j] * x[j] for j in range(n)) for r in range(n)]


def linear_coefficients(p: Params, grid: Grid):
    """Per-point constants of the exact recursion: ``(Ad (4, 4), g0 (4,), g1
    (4,), (k_d, k_r, k_c))`` (:func:`discretize_foh`,
    :func:`current_gains`). Split from the scan so that :func:`time_metrics`
    computes them once per wave of blocks, outside the worker threads."""
    A, b, _, _ = state_space(p)
    Ad, g0, g1 = discretize_foh(A, b, grid.dt)
    return Ad, g0, g1, current_gains(p)


def linear_scan(p: Params, cmd: Command, grid: Grid, step_out, init_acc, coefs=None):
    """Run the exact recursion at one point, threading an accumulator.

    ``step_out(acc, k, t_k, u_k, x_k (list of 4), outputs dict) -> acc`` is
    called at every grid point ``k = 0..n_steps``. Returns the final ``acc``.
    ``coefs``: :func:`linear_coefficients` of ``p`` if already computed.
    """
    Ad, g0, g1, (k_d, k_r, k_c) = linear_coefficients(p, grid) if coefs is None else coefs
    dt = grid.dt

    def outputs(x, u):
        th, w, td, te = x
        return {
            "tau_cmd": u,
            "theta": th,
            "omega": w,
            "i": k_d * td + k_r * te + k_c * u,
            "tau_ext_hat": te,
            "tau_env": p.K_env * th + p.B * w,
        }

    def body(carry, k):
        x, acc = carry
        t = k * dt
        u = command_signal(cmd, t)
        acc = step_out(acc, k, t, x, outputs(x, u))
        u1 = command_signal(cmd, t + dt)
        Ax = _matvec(Ad, x)
        x = [Ax[r] + g0[r] * u + g1[r] * u1 for r in range(4)]
        return (x, acc), None

    x0 = [jnp.zeros((), Ad.dtype)] * 4
    (x, acc), _ = jax.lax.scan(body, (x0, init_acc), jnp.arange(grid.n_steps))
    t = grid.n_steps * dt
    return step_out(acc, jnp.asarray(grid.n_steps), t, x, outputs(x, command_signal(cmd, t)))


def simulate_linear_point(p: Params, cmd: Command = DEFAULT_COMMAND, grid: Grid = DEFAULT_GRID):
    """Trajectories of one point (scalar fields): dict of ``(n_steps + 1,)`` arrays."""
    A, b, _, _ = state_space(p)
    Ad, g0, g1 = discretize_foh(A, b, grid.dt)
    k_d, k_r, k_c = current_gains(p)
    t = jnp.arange(grid.n_steps + 1) * grid.dt
    u = command_signal(cmd, t)

    def body(x, uu):
        u0, u1 = uu
        Ax = _matvec(Ad, x)
        xn = [Ax[r] + g0[r] * u0 + g1[r] * u1 for r in range(4)]
        return xn, jnp.stack(xn)

    x0 = [jnp.zeros((), A.dtype)] * 4
    _, xs = jax.lax.scan(body, x0, (u[:-1], u[1:]))
    X = jnp.concatenate([jnp.zeros((1, 4), A.dtype), xs])
    th, w, td, te = X.T
    return {
        "tau_cmd": u,
        "theta": th,
        "omega": w,
        "i": k_d * td + k_r * te + k_c * u,
        "tau_ext_hat": te,
        "tau_env": p.K_env * th + p.B * w,
    }


@partial(jax.jit, static_argnames=("cmd", "grid"))
def _simulate_linear(flat: Params, cmd: Command, grid: Grid):
    return jax.vmap(lambda q: simulate_linear_point(q, cmd, grid))(flat)


def simulate(
    params: Params,
    command: Command | None = None,
    *,
    t_end: float = 1.0,
    n_steps: int = 2000,
    T_s=None,
    method: str = "tustin",
    nonlinear=None,
    decimate: int = 1,
) -> Trajectory:
    """Simulate every point of ``params`` (fields broadcast together).

    - ``command``: :class:`Command` (default: unit step at t = 0).
    - ``t_end`` [s], ``n_steps``: horizon and number of grid steps.
    - ``T_s`` [s]: if given, the sampled-data controller of
      :mod:`rtobjax.digital` with observer discretisation ``method``
      (``n_steps`` is then ignored: the grid is the sample grid).
    - ``nonlinear``: a :class:`rtobjax.nonlinear.Nonlinear` (current limit,
      unilateral contact, Coulomb friction; RK4 with substeps). The batch
      runs with the largest :func:`rtobjax.simulation.nonlinear.step_plan`
      count of its points (at least ``nonlinear.substeps``, at most
      ``nonlinear.cap``); points whose step is still outside RK4's stability
      region have ``step_unstable`` set.
    - ``decimate``: keep every ``decimate``-th sample.

    Returns a :class:`Trajectory`; fields ``params.shape + (n,)``,
    ``step_unstable`` ``params.shape``.
    """
    cmd = command if command is not None else Command()
    if not isinstance(cmd, Command):
        raise InputError(f"expected a Command, got {type(cmd).__name__}", field="command")
    if isinstance(decimate, bool) or not isinstance(decimate, (int, np.integer)) or decimate < 1:
        raise InputError(f"must be an integer >= 1, got {decimate!r}", field="decimate")
    grid = check_model(t_end, n_steps, T_s, method, nonlinear)
    flat, shape = broadcast_params(params)
    substeps = None
    if T_s is not None:
        i_max = None if nonlinear is None else nonlinear.i_max
        out = simulate_digital_flat(flat, cmd, grid, method, i_max)
    elif nonlinear is not None:
        substeps = nonlinear.substeps
        if nonlinear.cap > substeps and flat.J.shape[0]:
            substeps = int(step_plan(flat, grid, nonlinear)[0].max())
        out = simulate_nonlinear_flat(flat, cmd, grid, refined(nonlinear, substeps))
    else:
        out = _simulate_linear(flat, cmd, grid)
    t = jnp.asarray(grid.t)[::decimate]
    fields = {k: out[k][:, ::decimate].reshape(shape + (-1,)) for k in OUTPUTS}
    flag = np.asarray(out["step_unstable"]).reshape(shape) if "step_unstable" in out else np.zeros(shape, bool)
    return Trajectory(t=t, **fields, step_unstable=flag, rk4_substeps=substeps)


def linear_metrics_point(
    p: Params, cmd: Command = DEFAULT_COMMAND, grid: Grid = DEFAULT_GRID, mopts=None, coefs=None
) -> dict:
    """Step metrics (:mod:`rtobjax.step_metrics`) of one point of the
    continuous linear loop, accumulated inside the scan (no trajectory kept);
    ``coefs``: :func:`linear_coefficients` if already computed."""
    o = mopts if mopts is not None else metric_options(cmd, grid.n_steps)

    def step_out(acc, k, t, x, out):
        return sm.update(acc, k, t, out["tau_ext_hat"], out["tau_cmd"], out["i"], o)

    acc = linear_scan(p, cmd, grid, step_out, sm.init(), coefs)
    return sm.finalize(acc, o, grid.dt)


def _metrics_fns(cmd, grid, T_s, method, nl, mkw):
    """``(prepare, run)`` for one point of the chosen model (static settings):
    ``prepare(p)`` -> the per-point constants (the ``expm``-based
    discretisations), ``run(p, constants)`` -> the metrics dict. ``T_s``:
    ``None`` (continuous) or a concrete sample period."""
    mo = metric_options(cmd, grid.n_steps, **mkw)
    if T_s is not None:
        i_max = None if nl is None else nl.i_max
        return (
            lambda q: digital_coefficients(q, grid, method),
            lambda q, c: exact(digital_metrics_point(q, cmd, grid, method, i_max, mo, c)),
        )
    if nl is not None and nl.active:  # the per-point constant: step_unstable, from step_plan
        return (None, lambda q, c: nonlinear_metrics_point(q, cmd, grid, nl, mo, c))
    return (lambda q: linear_coefficients(q, grid), lambda q, c: exact(linear_metrics_point(q, cmd, grid, mo, c)))


def exact(metrics: dict) -> dict:
    """``metrics`` of an exact discretisation (no integrator step) with
    ``step_unstable = False`` added (:data:`rtobjax.simulation.step_metrics.METRICS`)."""
    if "step_unstable" in metrics:
        return metrics
    return dict(metrics, step_unstable=jnp.zeros_like(metrics["diverged"]))


_COMPILED: dict = {}


def default_workers() -> int:
    """Threads :func:`time_metrics` runs blocks on: the CPU cores this process
    may use (``os.sched_getaffinity``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def time_metrics(
    params: Params,
    command: Command | None = None,
    *,
    t_end: float = 1.0,
    n_steps: int = 2000,
    T_s=None,
    method: str = "tustin",
    nonlinear=None,
    block: int = 4096,
    workers: int | None = None,
    **metric_kw,
) -> dict:
    """Step metrics (:mod:`rtobjax.step_metrics`) of every point of ``params``
    without keeping trajectories: memory ``O(points)``.

    Points are processed in blocks of ``block`` (4096 keeps the scan's working
    set in cache: larger blocks measured slower). Each block is one XLA call
    of the vmapped scan; ``workers`` threads (default
    :func:`default_workers`) run blocks concurrently, because XLA runs a scan
    on one core. The per-point constants (:func:`rtobjax.expm.expm_hold`) of
    a wave of blocks are computed first, in the calling thread and with no
    scan in flight. ``expm_hold`` is elementwise, but ``jax.scipy.linalg.expm``
    (a batched dot in a while loop), run from two threads at once, deadlocked
    XLA's CPU runtime (jax 0.10.2), so only the scans, which were measured
    safe, run concurrently. ``T_s`` (concrete, scalar) selects the digital
    loop. With ``nonlinear``, :func:`rtobjax.simulation.nonlinear.step_plan`
    gives each point its RK4 steps per grid step (the points grouped by that
    count, one compiled kernel per count) and its ``step_unstable`` at that
    step: points still outside RK4's stability region at ``nonlinear.cap``
    (NaN float metrics, ``diverged`` False). Returns
    ``{metric: array of params.shape}``, the keys of
    :data:`rtobjax.simulation.step_metrics.METRICS` (``step_unstable`` False
    for the exact models).
    """
    cmd = command if command is not None else DEFAULT_COMMAND
    grid = check_model(t_end, n_steps, T_s, method, nonlinear)
    if workers is None:
        workers = default_workers()
    elif isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise InputError(f"must be an integer >= 1, got {workers!r}", field="workers")
    flat, shape = broadcast_params(params)
    n = flat.J.shape[0]
    if n == 0:
        return {k: np.zeros(shape, bool if kind == "bool" else np.float64) for k, kind in sm.METRICS.items()}
    mkw = tuple(sorted(metric_kw.items()))
    flat = Params(*(np.asarray(v) for v in flat))
    if T_s is None and nonlinear is not None and nonlinear.active:
        need, unstable = step_plan(flat, grid, nonlinear)
        parts = [(refined(nonlinear, int(s)), np.flatnonzero(need == s)) for s in np.unique(need)]
    else:
        parts, unstable = [(nonlinear, None)], None
    out: dict = {}
    for nl, idx in parts:
        sub = flat if idx is None else Params(*(v[idx] for v in flat))
        consts = None if unstable is None else unstable[idx]
        res = _blocks(sub, (cmd, grid, T_s, method, nl, mkw), block, workers, consts)
        for k, v in res.items():
            if k not in out:
                out[k] = np.empty(n, v.dtype)
            out[k][slice(None) if idx is None else idx] = v
    return {k: v.reshape(shape) for k, v in out.items()}


def _blocks(flat: Params, key, block: int, workers: int, consts=None) -> dict:
    """The metrics of the points ``flat`` (fields ``(n,)``, numpy) for the
    static settings ``key = (cmd, grid, T_s, method, nonlinear, metric
    items)``, in blocks and waves on ``workers`` threads (:func:`time_metrics`).
    ``consts``: the per-point constants ``(n,)`` where the model's ``prepare``
    is ``None`` (they were computed beforehand)."""
    n = flat.J.shape[0]
    # block: a power of two (>= 64) so that few distinct shapes get compiled
    blk = min(block, max(64, 1 << (n - 1).bit_length()))
    nb = -(-n // blk)
    idx = np.minimum(np.arange(nb * blk), n - 1)  # pad by repeating the last point
    arrs = Params(*(v[idx].reshape(nb, blk) for v in flat))
    if key not in _COMPILED:
        cmd, grid, T_s, method, nonlinear, mkw = key
        prep, run = _metrics_fns(cmd, grid, T_s, method, nonlinear, dict(mkw))
        _COMPILED[key] = (None if prep is None else jax.jit(jax.vmap(prep)), jax.jit(jax.vmap(run)))
    prep, run = _COMPILED[key]
    given = np.asarray(consts)[idx].reshape(nb, blk) if prep is None else None
    out: dict = {}

    def task(q, c):
        return {k: np.asarray(v) for k, v in run(q, c).items()}

    workers = min(workers, nb)
    wave = 4 * workers  # blocks per wave: bounds the constants held in memory
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for w0 in range(0, nb, wave):
            ids = range(w0, min(nb, w0 + wave))
            qs = [Params(*(a[j] for a in arrs)) for j in ids]
            if prep is None:
                cs = [given[j] for j in ids]
            else:
                cs = [jax.tree_util.tree_map(np.asarray, prep(q)) for q in qs]
            for j, res in zip(ids, pool.map(task, qs, cs), strict=True):
                for k, v in res.items():
                    if k not in out:
                        out[k] = np.empty((nb, blk), v.dtype)
                    out[k][j] = v
    return {k: v.reshape(-1)[:n] for k, v in out.items()}
