"""The sampled-data (digital) RTOB/DOB force controller.

A real controller samples ``theta, omega`` every ``T_s`` [s], runs the two
observers and the force law in discrete time and holds the current reference
over the period (zero-order hold; the current loop is ideal, ``i(t) = i_k`` on
``[k T_s, (k+1) T_s)``). Between samples the plant ``J theta'' = K_t i -
B omega - K_env theta`` is integrated exactly (matrix exponential of its
ZOH-augmented matrix; Franklin, Powell & Workman, *Digital Control of Dynamic
Systems*, 3rd ed., sec. 4.3.3).

Observers. Both are the notes' pseudo-derivative form ``LPF(K_tn i + c omega)
- J_n g omega`` with ``c = J_n g_d`` (DOB) or ``J_n g_r - B_n`` (RTOB). The
low-pass ``g / (s + g)`` is discretised by ``method`` (``u``: its input,
``y``: its output, ``h = g T_s``; Franklin-Powell-Workman sec. 6.2):

==================  ============================================  =========
``backward_euler``  ``y_k = (y_{k-1} + h u_k) / (1 + h)``          s = (1 - z^-1)/T_s
``tustin``          ``y_k = ((2 - h) y_{k-1} + h (u_k + u_{k-1})) / (2 + h)``  bilinear
``zoh``             ``y_k = e^-h y_{k-1} + (1 - e^-h) u_{k-1}``      step-invariant
==================  ============================================  =========

The observer input at sample ``k`` is ``u_k = K_tn i_{k-1} + c omega_k``: the
current that was *applied* over the last period (using ``i_k`` would be an
algebraic loop no real controller has). The force law is the continuous one,
``i_k = (J_n/K_tn) K_p (tau_cmd_k - tau_ext_hat_k) + tau_dis_hat_k / K_tn``,
optionally clipped to ``[-i_max, i_max]`` (the observers then see the clipped
current). As ``T_s -> 0`` the loop tends to the continuous one
(``tests/test_digital.py`` checks it).

Sampled state ``z_k = (theta_k, omega_k, y_d[k-1], y_r[k-1], u_d[k-1],
u_r[k-1], i_{k-1})`` (7 states), ``z_{k+1} = Phi z_k + Gamma tau_cmd_k``.
``Phi`` is obtained as the Jacobian of the very step function the simulator
runs, so the stability verdict and the simulation cannot disagree by
construction of two models. ``spectral_radius = max |eig(Phi)|``; the loop is
stable iff it is < 1. ``digital_abscissa = log(spectral_radius) / T_s`` [1/s]
is comparable with the continuous ``spectral_abscissa`` (they agree as
``T_s -> 0``).

Derivatives. :func:`digital_point` is differentiable with ``jax.grad`` and
``jax.jacfwd`` with respect to every field (and ``T_s``): ``Phi`` is a
smooth function of them (the plant's ``expm``, the filter coefficients) and
the eigenvalue of largest modulus, from ``jnp.linalg.eigvals`` (LAPACK
``geev``, CPU), has JAX's derivative of a simple eigenvalue, ``dlambda =
u^H dPhi v / u^H v`` (left and right eigenvectors ``u``, ``v``). A
defective (repeated, non-diagonalisable) eigenvalue has no such derivative.
The step metrics' derivatives are those documented in
:mod:`rtobjax.simulation.step_metrics`.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.errors import InputError
from rtobjax.loops.rigid import RIGID
from rtobjax.loops.rigid.params import Params
from rtobjax.numerics.expm import expm_hold
from rtobjax.simulation import step_metrics as sm
from rtobjax.simulation.base import MIN_SAMPLES, Command, Grid, broadcast_params, command_signal, metric_options

__all__ = [
    "METHODS",
    "MARGINAL_RTOL",
    "check_T_s",
    "filter_coefficients",
    "plant_zoh",
    "digital_step",
    "transition_matrix",
    "digital_point",
    "analyze_digital",
    "simulate_digital_point",
    "simulate_digital_flat",
    "digital_metrics_point",
    "digital_metrics_swept",
]

METHODS = ("backward_euler", "tustin", "zoh")

#: ``digital_marginal`` when ``|spectral_radius - 1| < MARGINAL_RTOL``
MARGINAL_RTOL = 1e-9

N_STATES = 7


def check_method(method) -> str:
    if method not in METHODS:
        raise InputError(
            f"unknown observer discretisation {method!r} (expected one of {', '.join(METHODS)})", field="method"
        )
    return method


def check_T_s(T_s, t_end) -> Grid:
    """Validate a (concrete) sample period against the horizon -> the sample
    :class:`~rtobjax.simulate.Grid` (``n = floor(t_end / T_s)`` samples,
    horizon ``n T_s``). Raises :class:`InputError` naming ``T_s`` or ``t_end``."""
    if not isinstance(t_end, (int, float, np.floating, np.integer)) or not (math.isfinite(float(t_end)) and t_end > 0):
        raise InputError(f"must be a finite number > 0 [s], got {t_end!r}", field="t_end")
    if isinstance(T_s, bool) or not isinstance(T_s, (int, float, np.floating, np.integer)):
        raise InputError(f"must be a number [s], got {T_s!r}", field="T_s")
    T_s = float(T_s)
    if not math.isfinite(T_s) or T_s <= 0:
        raise InputError(f"must be a finite number > 0 [s], got {T_s:g}", field="T_s")
    n = int(math.floor(t_end / T_s * (1 + 1e-12)))
    if n < MIN_SAMPLES:
        raise InputError(
            f"{T_s:g} s is too large for the horizon t_end = {t_end:g} s "
            f"(needs at least {MIN_SAMPLES} samples, T_s <= {t_end / MIN_SAMPLES:g} s)",
            field="T_s",
        )
    return Grid(n * T_s, n)


def filter_coefficients(g, T_s, method: str):
    """``(a, b0, b1)`` of ``y_k = a y_{k-1} + b0 u_k + b1 u_{k-1}``, the
    discretised ``g/(s+g)`` (``g`` [rad/s], ``T_s`` [s])."""
    h = g * T_s
    if method == "backward_euler":
        return 1.0 / (1.0 + h), h / (1.0 + h), 0.0 * h
    if method == "tustin":
        return (2.0 - h) / (2.0 + h), h / (2.0 + h), h / (2.0 + h)
    if method == "zoh":
        a = jnp.exp(-h)
        return a, 0.0 * h, 1.0 - a
    raise InputError(
        f"unknown observer discretisation {method!r} (expected one of {', '.join(METHODS)})", field="method"
    )


def plant_zoh(p: Params, T_s):
    """Exact ZOH discretisation of the plant ``(theta, omega)`` driven by the
    current: ``(Ad (2, 2), bd (2,))`` (:func:`rtobjax.expm.expm_hold`)."""
    z = jnp.zeros_like(p.J)
    F = jnp.stack([jnp.stack([z, z + 1.0]), jnp.stack([-p.K_env / p.J, -p.B / p.J])])
    g = jnp.stack([z, p.K_t / p.J])
    Ad, W = expm_hold(F, g, T_s, q=1)
    return Ad, W[:, 0]


def _coefficients(p: Params, T_s, method: str):
    Ad, bd = plant_zoh(p, T_s)
    fd = filter_coefficients(p.g_d, T_s, method)
    fr = filter_coefficients(p.g_r, T_s, method)
    return Ad, bd, fd, fr


def digital_step(p: Params, coef, z, tau_cmd, i_max=None):
    """One sample of the loop: ``z_k`` (7 states, list) and ``tau_cmd_k`` ->
    ``(z_{k+1}, outputs at sample k)``. Linear in ``(z, tau_cmd)`` unless
    ``i_max`` is given."""
    Ad, bd, (ad, b0d, b1d), (ar, b0r, b1r) = coef
    th, w, yd, yr, udp, urp, ip = z
    ud = p.K_tn * ip + p.J_n * p.g_d * w
    ur = p.K_tn * ip + (p.J_n * p.g_r - p.B_n) * w
    yd = ad * yd + b0d * ud + b1d * udp
    yr = ar * yr + b0r * ur + b1r * urp
    tdh = yd - p.J_n * p.g_d * w
    teh = yr - p.J_n * p.g_r * w
    i = (p.J_n / p.K_tn) * p.K_p * (tau_cmd - teh) + tdh / p.K_tn
    if i_max is not None:
        i = jnp.clip(i, -i_max, i_max)
    th1 = Ad[0, 0] * th + Ad[0, 1] * w + bd[0] * i
    w1 = Ad[1, 0] * th + Ad[1, 1] * w + bd[1] * i
    out = {"tau_cmd": tau_cmd, "theta": th, "omega": w, "i": i, "tau_ext_hat": teh, "tau_env": p.K_env * th + p.B * w}
    return [th1, w1, yd, yr, ud, ur, i], out


def transition_matrix(p: Params, T_s, method: str = "tustin"):
    """``(Phi (7, 7), Gamma (7,))`` of the sampled loop at one point."""
    coef = _coefficients(p, T_s, method)

    def f(zv, u):
        z1, _ = digital_step(p, coef, list(zv), u)
        return jnp.stack(z1)

    z0 = jnp.zeros(N_STATES)
    Phi = jax.jacfwd(f, argnums=0)(z0, 0.0)
    Gam = jax.jacfwd(f, argnums=1)(z0, 0.0)
    return Phi, Gam


def digital_point(p: Params, T_s, method: str = "tustin") -> dict:
    """Sampled-data stability of one point (scalar fields, ``T_s`` [s]):
    ``spectral_radius``, ``digital_stable``, ``digital_abscissa`` [1/s],
    ``digital_marginal``. Invalid inputs (``T_s <= 0`` or non-finite, bad
    parameters) give NaN and ``False``."""
    valid = RIGID.valid(p) & jnp.isfinite(T_s) & (T_s > 0)
    Ts = jnp.where(valid, T_s, 1e-3)
    Phi, _ = transition_matrix(p, Ts, method)
    Phi = jnp.where(jnp.all(jnp.isfinite(Phi)), Phi, jnp.zeros_like(Phi))
    rho = jnp.max(jnp.abs(jnp.linalg.eigvals(Phi)))
    rho = jnp.where(valid, rho, jnp.nan)
    return {
        "spectral_radius": rho,
        "digital_stable": valid & (rho < 1.0),
        "digital_abscissa": jnp.log(rho) / Ts,
        "digital_marginal": valid & (jnp.abs(rho - 1.0) < MARGINAL_RTOL),
    }


@partial(jax.jit, static_argnames=("method",))
def _analyze_digital_flat(flat, T_s, method):
    return jax.vmap(lambda q, t: digital_point(q, t, method))(flat, T_s)


def analyze_digital(params: Params, T_s, method: str = "tustin") -> dict:
    """:func:`digital_point` over a batch: ``params`` fields and ``T_s`` broadcast
    together; every output has the broadcast shape."""
    check_method(method)
    T = np.asarray(T_s, float)
    if np.any(~np.isfinite(T)) or np.any(T <= 0):
        raise InputError(f"must be finite and > 0 [s], got {T[~(np.isfinite(T) & (T > 0))].ravel()[0]:g}", field="T_s")
    shape = np.broadcast_shapes(params.shape, T.shape)
    flat, _ = broadcast_params(Params(*(np.broadcast_to(np.asarray(v, float), shape) for v in params)))
    out = _analyze_digital_flat(flat, jnp.asarray(np.broadcast_to(T, shape).reshape(-1)), method)
    return {k: v.reshape(shape) for k, v in out.items()}


def _run(p, cmd, grid: Grid, method, i_max, step_out, acc0, coef=None):
    T_s = grid.dt
    coef = _coefficients(p, T_s, method) if coef is None else coef

    def body(carry, k):
        z, acc = carry
        u = command_signal(cmd, k * T_s)
        z1, out = digital_step(p, coef, z, u, i_max)
        return (z1, step_out(acc, k, k * T_s, out)), None

    z0 = [jnp.zeros(())] * N_STATES
    (_, acc), _ = jax.lax.scan(body, (z0, acc0), jnp.arange(grid.n_steps + 1))
    return acc


def simulate_digital_point(p: Params, cmd: Command, grid: Grid, method: str = "tustin", i_max=None) -> dict:
    """Trajectories of one point at the sample instants ``k T_s``,
    ``k = 0..grid.n_steps`` (``grid.dt = T_s``); ``i`` is the held current."""
    T_s = grid.dt
    coef = _coefficients(p, T_s, method)
    ks = jnp.arange(grid.n_steps + 1)

    def body(z, k):
        z1, out = digital_step(p, coef, z, command_signal(cmd, k * T_s), i_max)
        return z1, out

    _, outs = jax.lax.scan(body, [jnp.zeros(())] * N_STATES, ks)
    return outs


@partial(jax.jit, static_argnames=("cmd", "grid", "method", "i_max"))
def simulate_digital_flat(flat: Params, cmd: Command, grid: Grid, method: str = "tustin", i_max=None):
    check_method(method)
    return jax.vmap(lambda q: simulate_digital_point(q, cmd, grid, method, i_max))(flat)


def digital_coefficients(p: Params, grid: Grid, method: str = "tustin"):
    """Per-point constants of the sampled loop (plant ZOH by ``expm``, the two
    discretised filters), split from the scan as in
    :func:`rtobjax.simulate.linear_coefficients`."""
    return _coefficients(p, grid.dt, method)


def digital_metrics_point(p: Params, cmd: Command, grid: Grid, method="tustin", i_max=None, mopts=None, coef=None):
    """Step metrics of the digital loop at one point (samples ``k T_s``);
    ``coef``: :func:`digital_coefficients` if already computed."""
    o = mopts if mopts is not None else metric_options(cmd, grid.n_steps)

    def step_out(acc, k, t, out):
        return sm.update(acc, k, t, out["tau_ext_hat"], out["tau_cmd"], out["i"], o)

    acc = _run(p, cmd, grid, method, i_max, step_out, sm.init(), coef)
    return sm.finalize(acc, o, grid.dt)


def digital_metrics_swept(p: Params, cmd: Command, T_s, t_end: float, n_max: int, method="tustin", i_max=None, **kw):
    """Step metrics of the digital loop at one point whose ``T_s`` may be a
    traced (swept) value: the scan has the static length ``n_max + 1`` and
    samples after ``t_end`` are ignored. Points whose horizon does not fit
    (``T_s < t_end / n_max``, or fewer than ``MIN_SAMPLES`` samples, or
    ``T_s <= 0``) get NaN metrics and ``diverged = False``."""
    n = jnp.floor(t_end / T_s * (1 + 1e-12))
    ok = jnp.isfinite(T_s) & (T_s > 0) & (n >= MIN_SAMPLES) & (n <= n_max)
    Ts = jnp.where(ok, T_s, t_end / n_max)
    n = jnp.where(ok, n, n_max).astype(jnp.int32)
    o = metric_options(cmd, 0, **kw)._replace(n_steps=n)
    coef = _coefficients(p, Ts, method)

    def body(carry, k):
        z, acc = carry
        t = k * Ts
        z1, out = digital_step(p, coef, z, command_signal(cmd, t), i_max)
        new = sm.update(acc, k, t, out["tau_ext_hat"], out["tau_cmd"], out["i"], o)
        active = k <= n
        acc = jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), new, acc)
        return (z1, acc), None

    z0 = [jnp.zeros(())] * N_STATES
    (_, acc), _ = jax.lax.scan(body, (z0, sm.init()), jnp.arange(n_max + 1))
    res = sm.finalize(acc, o, Ts)
    res = {k: (v & ok if k == "diverged" else jnp.where(ok, v, jnp.nan)) for k, v in res.items()}
    return res
