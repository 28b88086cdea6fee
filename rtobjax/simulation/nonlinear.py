"""The continuous loop with nonlinear effects, integrated by fixed-step RK4.

Effects (each off by default; with all off the model is exactly
:func:`rtobjax.state_space`'s loop):

- **current saturation** ``i_max`` [A]: ``i = clip(i_ref, -i_max, i_max)``;
  the observers see the applied (clipped) current, as with a measured current.
- **unilateral contact** at ``theta_c`` [rad]: the environment only pushes;
  ``tau_contact = max(0, K_env (theta - theta_c) + B_env omega)`` while
  ``theta > theta_c`` and 0 otherwise (a Kelvin-Voigt contact that cannot
  pull). ``B_env`` [N m s/rad] is the part of ``B`` that belongs to the
  environment (default 0: all of ``B`` is motor viscous friction, Table I's
  ``B_m = B``), the rest ``(B - B_env) omega`` always acts. Without
  ``theta_c`` the spring is bilateral and anchored at 0:
  ``K_env theta + B omega``.
- **Coulomb friction** ``tau_c`` [N m]: ``tau_c tanh(omega / omega_s)``, a
  smooth sign with width ``omega_s`` [rad/s] (default 0.01); a true sign
  function would make a fixed-step integrator chatter and lose its order.

``tau_env`` (output) is the total load torque ``tau_dis`` (contact + viscous +
Coulomb), the meaning it has in :mod:`rtobjax.simulate`; ``tau_contact`` is
not output separately (it is ``tau_env - (B - B_env) omega - Coulomb``).

Integrator: classic RK4 (Hairer, Norsett & Wanner, *Solving ODEs I*, II.1)
with ``substeps`` steps of ``h = dt / substeps`` per output sample; the
command is evaluated at the RK4 stage times. Default ``substeps = 4``: with
the default grid (``dt = 0.5 ms``) ``h = 125 us``. Smooth cases converge at
4th order as ``h`` halves, the non-smooth ones (clip, contact opening) at
>= 1st order; ``tests/test_nonlinear.py`` checks both, and
:func:`convergence_error` estimates the error of a run by comparing it with
a run at ``h / 2``.

Step size against the loop's fastest mode. RK4 applied to ``x' = lambda x``
multiplies ``x`` by ``R(h lambda)`` per step, ``R(z) = 1 + z + z^2/2 + z^3/6
+ z^4/24``; a decaying mode is integrated stably iff ``|R(h lambda)| <= 1``
(on the real axis ``h |lambda| <= 2.785``, on the imaginary axis ``<=
2 sqrt 2``; the region contains the left half-disc of radius 2.61). Outside
it the integrated response grows without bound although the loop is stable, so a
blow-up would be misread as physical divergence. The model switches among a
few linear regimes (current clipped or not, contact open or closed, Coulomb
slope ``tau_c / omega_s`` at ``omega = 0`` or 0); :func:`regime_eigenvalues`
gives the eigenvalues of each regime's linearisation (exact quartics:
:func:`rtobjax.char_poly` of the loop with the regime's stiffness and
damping, or ``(s + g_d)(s + g_r)(J s^2 + B s + K)`` with the current held at
its limit), and

- :func:`step_unstable` is true when some eigenvalue with ``Re lambda < 0``
  has ``|R(h lambda)| > 1``: the step is outside RK4's stability region and
  the result is not trusted. The metrics (:func:`nonlinear_metrics_point`)
  then report ``step_unstable = True``, every float metric NaN and
  ``diverged = False``: a numerical failure is not a physical divergence.
  (Modes with ``Re lambda >= 0`` are physically growing or marginal; they
  are not a step-size failure.) The regimes' eigenvalues are the standard
  linearised stiffness test; between the extreme Coulomb slopes the
  eigenvalues move continuously and are not checked separately.
- :func:`step_plan` gives, per point, the step count per grid step that
  keeps ``h max |lambda| <= STEP_TARGET`` (= 1: there ``R`` matches
  ``e^z`` to 2 % and the fastest mode decays as it should, not just
  stably), the smallest ``substeps * 2^k``, capped at ``max(substeps,
  max_substeps)`` (default 64), and the flag at that step.
  :func:`rtobjax.time_metrics` and :func:`rtobjax.simulate` (concrete
  parameters) run each point with that count, so a stiff but stable loop
  (e.g. observer cut-offs of 3e4 rad/s on the default grid) gets a correct
  answer at a bounded cost; only points that need more than the cap are
  flagged. The per-point functions below (traced parameters, as in a
  sweep) run the static ``nl.substeps`` and only flag: a static count keeps
  ``jax.grad`` through the scan possible, and a per-point loop count would
  run every point of a vmapped batch at the batch's largest count anyway.
  ``max_substeps = substeps`` fixes the step everywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.errors import InputError
from rtobjax.loops.rigid.model import char_poly
from rtobjax.loops.rigid.params import Params
from rtobjax.numerics.polyroots import roots
from rtobjax.numerics.roots import quadratic_roots
from rtobjax.simulation import step_metrics as sm
from rtobjax.simulation.base import Command, Grid, broadcast_params, command_signal, metric_options

__all__ = [
    "Nonlinear",
    "STEP_TARGET",
    "derivative",
    "rk4_step",
    "regime_eigenvalues",
    "step_unstable",
    "step_plan",
    "substeps_needed",
    "refined",
    "simulate_nonlinear_point",
    "simulate_nonlinear_flat",
    "nonlinear_metrics_point",
    "convergence_error",
]

#: ``h max |lambda|`` that :func:`step_plan` keeps (module docstring)
STEP_TARGET = 1.0

#: substeps unrolled per trip of the inner loop when ``substeps`` is large
_UNROLL = 4


def _num(v):
    return isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)


def _count(v):
    return not isinstance(v, bool) and isinstance(v, (int, np.integer)) and v >= 1


@dataclass(frozen=True)
class Nonlinear:
    """Nonlinear options (hashable, static). ``None`` / 0 means off.

    ``i_max`` [A] > 0, ``theta_c`` [rad] (any finite), ``B_env`` [N m s/rad]
    in ``[0, B]``, ``tau_c`` [N m] >= 0, ``omega_s`` [rad/s] > 0,
    ``substeps`` >= 1 (RK4 steps per grid step), ``max_substeps`` >= 1: the
    most that :func:`step_plan` may raise them to (taken as at least
    ``substeps``; equal to it: a fixed step). See the module docstring.
    """

    i_max: float | None = None
    theta_c: float | None = None
    B_env: float = 0.0
    tau_c: float = 0.0
    omega_s: float = 0.01
    substeps: int = 4
    max_substeps: int = 64

    def __post_init__(self):
        if self.i_max is not None:
            if not _num(self.i_max) or not math.isfinite(self.i_max) or self.i_max <= 0:
                raise InputError(f"must be a finite number > 0 [A], got {self.i_max!r}", field="i_max")
            object.__setattr__(self, "i_max", float(self.i_max))
        if self.theta_c is not None:
            if not _num(self.theta_c) or not math.isfinite(self.theta_c):
                raise InputError(f"must be a finite number [rad], got {self.theta_c!r}", field="theta_c")
            object.__setattr__(self, "theta_c", float(self.theta_c))
        for name, lo in (("B_env", 0.0), ("tau_c", 0.0)):
            v = getattr(self, name)
            if not _num(v) or not math.isfinite(v) or v < lo:
                raise InputError(f"must be a finite number >= 0, got {v!r}", field=name)
            object.__setattr__(self, name, float(v))
        if not _num(self.omega_s) or not math.isfinite(self.omega_s) or self.omega_s <= 0:
            raise InputError(f"must be a finite number > 0 [rad/s], got {self.omega_s!r}", field="omega_s")
        object.__setattr__(self, "omega_s", float(self.omega_s))
        for name in ("substeps", "max_substeps"):
            v = getattr(self, name)
            if not _count(v):
                raise InputError(f"must be an integer >= 1, got {v!r}", field=name)
            object.__setattr__(self, name, int(v))

    @property
    def active(self) -> bool:
        """True if any effect is on."""
        return self.i_max is not None or self.theta_c is not None or self.tau_c > 0

    @property
    def only_saturation(self) -> bool:
        return self.theta_c is None and self.tau_c == 0

    @property
    def cap(self) -> int:
        """The most RK4 steps per grid step :func:`step_plan` gives."""
        return max(self.substeps, self.max_substeps)


def _load(p: Params, nl: Nonlinear, th, w):
    B_env = nl.B_env
    if nl.theta_c is None:
        tau = p.K_env * th + p.B * w
    else:
        pen = th - nl.theta_c
        contact = jnp.where(pen > 0, jnp.maximum(p.K_env * pen + B_env * w, 0.0), 0.0)
        tau = contact + (p.B - B_env) * w
    if nl.tau_c > 0:
        tau = tau + nl.tau_c * jnp.tanh(w / nl.omega_s)
    return tau


def _current(p: Params, nl: Nonlinear, x, u):
    th, w, xd, xr = x
    tdh = xd - p.J_n * p.g_d * w
    teh = xr - p.J_n * p.g_r * w
    i = (p.J_n / p.K_tn) * p.K_p * (u - teh) + tdh / p.K_tn
    if nl.i_max is not None:
        i = jnp.clip(i, -nl.i_max, nl.i_max)
    return i, teh


def derivative(p: Params, nl: Nonlinear, x, u):
    """``x'`` (list of 4) at state ``x`` (list of 4) and command ``u`` [N m]."""
    th, w, xd, xr = x
    i, _ = _current(p, nl, x, u)
    Ki = p.K_tn * i
    dw = (p.K_t * i - _load(p, nl, th, w)) / p.J
    dxd = p.g_d * (Ki + p.J_n * p.g_d * w - xd)
    dxr = p.g_r * (Ki + (p.J_n * p.g_r - p.B_n) * w - xr)
    return [w, dw, dxd, dxr]


def rk4_step(p: Params, nl: Nonlinear, cmd: Command, x, t, h):
    """One classic RK4 step of size ``h`` [s] from time ``t``."""

    def axpy(a, y):
        return [xi + a * yi for xi, yi in zip(x, y)]

    u0 = command_signal(cmd, t)
    um = command_signal(cmd, t + 0.5 * h)
    u1 = command_signal(cmd, t + h)
    k1 = derivative(p, nl, x, u0)
    k2 = derivative(p, nl, axpy(0.5 * h, k1), um)
    k3 = derivative(p, nl, axpy(0.5 * h, k2), um)
    k4 = derivative(p, nl, axpy(h, k3), u1)
    return [xi + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]


def _advance(p: Params, nl: Nonlinear, cmd: Command, x, t, h):
    """``nl.substeps`` RK4 steps of ``h`` from ``t``: unrolled (up to
    ``2 _UNROLL`` steps), else a loop of static length over unrolled blocks
    of ``_UNROLL`` (bounded program size; static, so reverse-differentiable)."""
    n = nl.substeps
    if n <= 2 * _UNROLL or n % _UNROLL:
        for s in range(n):
            x = rk4_step(p, nl, cmd, x, t + s * h, h)
        return x

    def block(j, x):
        t0 = t + (j * _UNROLL) * h
        for s in range(_UNROLL):
            x = rk4_step(p, nl, cmd, x, t0 + s * h, h)
        return x

    return jax.lax.fori_loop(0, n // _UNROLL, block, x)


# --------------------------------------------------------------------------- step size


def _regimes(p: Params, nl: Nonlinear):
    """``(K, B)`` (stiffness, damping of the load's linearisation) of every
    load regime: the contact closed or open, the Coulomb slope at its
    largest (``omega = 0``) or 0 (module docstring)."""
    zero = 0.0 * p.K_env
    loads = [(p.K_env, p.B)] if nl.theta_c is None else [(p.K_env, p.B), (zero, p.B - nl.B_env)]
    slopes = [0.0] if nl.tau_c == 0 else [0.0, nl.tau_c / nl.omega_s]
    return [(K, B + c) for K, B in loads for c in slopes]


def regime_eigenvalues(p: Params, nl: Nonlinear):
    """Eigenvalues [rad/s] of every linear regime of the model at one point
    (module docstring): ``(re, im)``, two ``(4 r,)`` arrays for ``r``
    regimes (1 to 8, static). With the current free, the roots of the
    regime's quartic (:func:`rtobjax.char_poly` with its ``K_env``, ``B``;
    :func:`~rtobjax.numerics.polyroots.roots`); held at its limit, ``-g_d``,
    ``-g_r`` and the plant's two roots (closed form). Not differentiated:
    the step size is a discrete choice."""
    p = jax.tree_util.tree_map(lambda v: jax.lax.stop_gradient(jnp.asarray(v, jnp.result_type(float))), p)
    loads = _regimes(p, nl)
    polys = []
    for K, B in loads:
        cp = char_poly(p._replace(K_env=K, B=B))
        polys.append(jnp.stack([cp.a4, cp.a3, cp.a2, cp.a1, cp.a0]))
    re, im = jax.vmap(roots)(jnp.stack(polys))  # one solver program for all regimes
    re, im = [re.reshape(-1)], [im.reshape(-1)]
    if nl.i_max is not None:  # the current held at its limit: (s + g_d)(s + g_r)(J s^2 + B s + K)
        for K, B in loads:
            r1, i1, r2, i2 = quadratic_roots(B / p.J, K / p.J)
            re.append(jnp.stack([-p.g_d, -p.g_r, r1, r2]))
            im.append(jnp.stack([0.0 * p.g_d, 0.0 * p.g_r, i1, i2]))
    return jnp.concatenate(re), jnp.concatenate(im)


def _rk4_gain2(x, y):
    """``|R(z)|^2`` of RK4's stability function at ``z = x + i y`` (Horner)."""
    ar, ai = 1.0 + x / 4, y / 4
    ar, ai = 1.0 + (x * ar - y * ai) / 3, (x * ai + y * ar) / 3
    ar, ai = 1.0 + (x * ar - y * ai) / 2, (x * ai + y * ar) / 2
    ar, ai = 1.0 + (x * ar - y * ai), x * ai + y * ar
    return ar * ar + ai * ai


def step_unstable(p: Params, nl: Nonlinear, h, eig=None):
    """True when the RK4 step ``h`` [s] is outside RK4's stability region for
    some decaying mode of some regime (``Re lambda < 0`` and ``|R(h
    lambda)| > 1``; module docstring). ``eig``: :func:`regime_eigenvalues`
    if already computed. One point; a bool scalar."""
    re, im = regime_eigenvalues(p, nl) if eig is None else eig
    bad = (re < 0) & (_rk4_gain2(h * re, h * im) > 1.0)
    return jnp.any(bad & jnp.isfinite(re))


def _plan(p: Params, nl: Nonlinear, dt: float):
    """``(substeps, unstable)`` of one point (:func:`step_plan`)."""
    re, im = regime_eigenvalues(p, nl)
    mag = jnp.where(jnp.isfinite(re) & jnp.isfinite(im), jnp.sqrt(re * re + im * im), 0.0)
    need = dt * jnp.max(mag) / STEP_TARGET
    k = jnp.ceil(jnp.log2(jnp.maximum(need / nl.substeps, 1.0)))
    steps = jnp.minimum(nl.substeps * 2.0 ** jnp.minimum(k, 30.0), nl.cap)
    return steps.astype(jnp.int32), step_unstable(p, nl, dt / steps, (re, im))


@partial(jax.jit, static_argnames=("nl", "dt"))
def _plan_flat(flat: Params, nl: Nonlinear, dt: float):
    return jax.vmap(lambda q: _plan(q, nl, dt))(flat)


def step_plan(params: Params, grid: Grid, nl: Nonlinear) -> tuple[np.ndarray, np.ndarray]:
    """``(substeps, unstable)`` for each point of ``params`` (concrete values;
    int and bool arrays of ``params.shape``), from one evaluation of
    :func:`regime_eigenvalues`: ``substeps`` the smallest ``nl.substeps *
    2^k`` with ``(grid.dt / substeps) max |lambda| <= STEP_TARGET``, capped
    at ``nl.cap`` (``nl.substeps`` where ``nl.cap == nl.substeps``), and
    ``unstable`` :func:`step_unstable` at that step (module docstring).
    Powers of two keep the number of distinct compiled kernels small."""
    flat, shape = broadcast_params(params)
    if flat.J.shape[0] == 0:
        return np.zeros(shape, np.int64), np.zeros(shape, bool)
    steps, bad = _plan_flat(flat, nl, grid.dt)
    return np.asarray(steps, np.int64).reshape(shape), np.asarray(bad).reshape(shape)


def substeps_needed(params: Params, grid: Grid, nl: Nonlinear) -> np.ndarray:
    """The ``substeps`` of :func:`step_plan`: RK4 steps per grid step for
    each point (int array of ``params.shape``)."""
    return step_plan(params, grid, nl)[0]


def refined(nl: Nonlinear, substeps: int) -> Nonlinear:
    """``nl`` with ``substeps`` RK4 steps per grid step (a static setting)."""
    return nl if substeps == nl.substeps else replace(nl, substeps=int(substeps))


# --------------------------------------------------------------------------- simulation


def _outputs(p, nl, x, u):
    th, w, _, _ = x
    i, teh = _current(p, nl, x, u)
    return {"tau_cmd": u, "theta": th, "omega": w, "i": i, "tau_ext_hat": teh, "tau_env": _load(p, nl, th, w)}


def _scan(p, nl: Nonlinear, cmd, grid: Grid, step_out, acc0):
    dt = grid.dt
    h = dt / nl.substeps

    def body(carry, k):
        x, acc = carry
        t = k * dt
        acc = step_out(acc, k, t, _outputs(p, nl, x, command_signal(cmd, t)))
        x = _advance(p, nl, cmd, x, t, h)
        return (x, acc), None

    x0 = [jnp.zeros(())] * 4
    (x, acc), _ = jax.lax.scan(body, (x0, acc0), jnp.arange(grid.n_steps))
    t = grid.n_steps * dt
    return step_out(acc, jnp.asarray(grid.n_steps), t, _outputs(p, nl, x, command_signal(cmd, t)))


def simulate_nonlinear_point(p: Params, cmd: Command, grid: Grid, nl: Nonlinear) -> dict:
    """Trajectories of one point: dict of ``(n_steps + 1,)`` arrays (the
    outputs of :data:`rtobjax.simulation.simulate.OUTPUTS`), run with the
    static ``nl.substeps``, and the scalar ``step_unstable``
    (:func:`step_unstable` at that step)."""
    dt = grid.dt
    h = dt / nl.substeps

    def body(x, k):
        t = k * dt
        out = _outputs(p, nl, x, command_signal(cmd, t))
        return _advance(p, nl, cmd, x, t, h), out

    x, outs = jax.lax.scan(body, [jnp.zeros(())] * 4, jnp.arange(grid.n_steps))
    t = grid.n_steps * dt
    last = _outputs(p, nl, x, command_signal(cmd, t))
    res = {k: jnp.concatenate([outs[k], jnp.reshape(last[k], (1,))]) for k in outs}
    res["step_unstable"] = step_unstable(p, nl, h)
    return res


@partial(jax.jit, static_argnames=("cmd", "grid", "nl"))
def simulate_nonlinear_flat(flat: Params, cmd: Command, grid: Grid, nl: Nonlinear):
    return jax.vmap(lambda q: simulate_nonlinear_point(q, cmd, grid, nl))(flat)


def nonlinear_metrics_point(p: Params, cmd: Command, grid: Grid, nl: Nonlinear, mopts=None, unstable=None) -> dict:
    """Step metrics of one point of the nonlinear loop (no trajectory kept),
    run with the static ``nl.substeps``: the keys of
    :data:`rtobjax.simulation.step_metrics.METRICS`, ``step_unstable``
    included (where it is true every float metric is NaN and ``diverged``
    False; module docstring). ``unstable``: :func:`step_unstable` at that
    step if already known (:func:`step_plan`), else computed here."""
    o = mopts if mopts is not None else metric_options(cmd, grid.n_steps)

    def step_out(acc, k, t, out):
        return sm.update(acc, k, t, out["tau_ext_hat"], out["tau_cmd"], out["i"], o)

    acc = _scan(p, nl, cmd, grid, step_out, sm.init())
    if unstable is None:
        unstable = step_unstable(p, nl, grid.dt / nl.substeps)
    return sm.finalize(acc, o, grid.dt, unstable)


def convergence_error(params: Params, cmd: Command, grid: Grid, nl: Nonlinear):
    """Estimated integration error of ``tau_ext_hat`` per point: the largest
    difference [N m] between the run with ``nl.substeps`` and one with twice
    as many (Richardson-style; for a 4th-order method the error of the coarse
    run is ~16/15 of this). Both runs use those fixed counts (no
    :func:`step_plan`). Shape: ``params.shape``."""
    flat, shape = broadcast_params(params)
    a = simulate_nonlinear_flat(flat, cmd, grid, nl)["tau_ext_hat"]
    b = simulate_nonlinear_flat(flat, cmd, grid, replace(nl, substeps=2 * nl.substeps))["tau_ext_hat"]
    return jnp.max(jnp.abs(a - b), axis=-1).reshape(shape)
