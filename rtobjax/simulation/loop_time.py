"""Time-domain simulation and the sampled-data loop of any :class:`~rtobjax.loops.Loop`.

Pure per-point jnp functions (scalar parameter fields; ``vmap`` them for a
batch, with ``loop``, ``cmd``, ``grid`` and ``method`` static). No
``jnp.linalg``: everything lowers to elementwise XLA ops, loops and
reductions (no LAPACK custom calls), so it runs on CPU and GPU alike.

Continuous loop
---------------
:func:`rtobjax.loops.closed_loop` gives ``x' = A x + b tau_cmd``, ``signals =
C x + d tau_cmd`` over :attr:`Loop.signals` (plant outputs, then controller
outputs). The command is held piecewise linear between the grid points
``t_k = k dt`` (first-order hold) and the loop is discretised exactly for
that input (:func:`rtobjax.simulation.simulate.discretize_foh`; Franklin,
Powell & Workman, *Digital Control of Dynamic Systems*, 3rd ed., sec. 6.3.2;
the recursion of ``scipy.signal.lsim``)::

    x_{k+1} = Ad x_k + g0 u_k + g1 u_{k+1},      x_0 = 0

:func:`simulate_point` keeps every signal; :func:`linear_metrics_point`
folds the samples of ``tau_ext_hat`` (``loop.outputs[0]``) and of the
actuator command ``i`` (``loop.controller_outputs[0]``) into the on-line step
metrics of :mod:`rtobjax.simulation.step_metrics` inside the scan, exactly as
:func:`rtobjax.simulation.simulate.linear_metrics_point` does for the rigid
loop (memory ``O(1)`` per point).

Sampled-data loop
-----------------
The controller samples the measurements ``y_k = C_m x_p(k T_s)`` and the
command ``tau_cmd_k``, and its actuator command ``u_k = w_k[0]`` is held over
``[k T_s, (k+1) T_s)`` (zero-order hold). With ``v_k = (y_k, tau_cmd_k)``:

- plant, exact ZOH equivalent (FPW sec. 4.3.3)::

      x_p[k+1] = Phi_p x_p[k] + Gamma_p u_k,
      [[Phi_p, Gamma_p], [0, 1]] = expm([[A_p, B_p], [0, 0]] T_s)

  (:func:`rtobjax.numerics.expm.expm_hold`);

- controller ``(A_c, B_c, C_c, D_c)``, discretised by ``method`` into the
  causal state form ``q_{k+1} = A_d q_k + B_d v_k``, ``w_k = C_d q_k + D_d v_k``
  (FPW ch. 6, discrete equivalents; exactly the forms of
  ``scipy.signal.cont2discrete`` named in brackets):

  - ``zoh`` (step invariant, hold equivalent, ``'zoh'``): ``A_d = e^{A_c T}``,
    ``B_d = int_0^T e^{A_c s} ds B_c``, ``C_d = C_c``, ``D_d = D_c``, from
    ``expm([[A_c, b_j], [0, 0]] T)`` for each input column ``b_j``;
  - ``tustin`` (bilinear, ``s = (2/T)(z - 1)/(z + 1)``; ``'bilinear'``, i.e.
    ``'gbt'`` with alpha = 1/2): ``M = (I - A_c T/2)^{-1}``, ``A_d = M (I +
    A_c T/2)``, ``B_d = T M B_c``, ``C_d = C_c M``, ``D_d = D_c + (T/2) C_c M
    B_c``;
  - ``backward_euler`` (``s = (1 - z^{-1})/T``; ``'backward_diff'``, i.e.
    ``'gbt'`` with alpha = 1): ``M = (I - A_c T)^{-1}``, ``A_d = M``, ``B_d =
    T M B_c``, ``C_d = C_c M``, ``D_d = D_c + T C_c M B_c``.

  Backward Euler integrates ``x_{k+1} = M (x_k + T B_c v_{k+1})``,
  ``w_k = C_c x_k + D_c v_k``; that state depends on the current input, so
  the causal state is ``q_k = x_{k-1}``: then ``q_{k+1} = x_k = M q_k + T M
  B_c v_k`` and ``w_k = C_c M q_k + (D_c + T C_c M B_c) v_k``. Tustin
  (trapezoidal rule) likewise uses ``q_k = (I - A_c T/2) x_k - (T/2) B_c
  v_k``. Both have the direct feedthrough ``D_d``: ``u_k`` depends on the
  sample ``y_k`` taken at the same instant. That is no algebraic loop: the
  plant is strictly proper, so ``y_k`` depends only on ``x_p[k]``, which was
  sampled before ``u_k`` is applied (the standard sampled-data loop,
  computation time neglected).

Closed loop over ``z_k = (x_p[k], q_k)`` (``n_p + n_c`` states), with
``D_d = [D_y, D_r]`` split into its measurement and command columns::

    Phi   = [[Phi_p + Gamma_p D_y[0] C_m,  Gamma_p C_d[0]],
             [B_d[:, :m] C_m,              A_d           ]]
    Gamma = [Gamma_p D_r[0];  B_d[:, m]]

The rigid loop's own sampled model (:mod:`rtobjax.simulation.digital`)
feeds its observers the previous sample's current instead, a different
(7-state) sampled-data loop; the two are not expected to agree.

Spectral radius. ``rho = max |eig(Phi)|`` from the characteristic
polynomial (:func:`rtobjax.numerics.polynomial.charpoly`) and its roots
(:func:`rtobjax.numerics.polyroots.roots`), both pure jnp. The polynomial is
that of the shifted and scaled matrix ``S = (Phi - I) / T_s`` (eigenvalues
``mu = (lambda - 1) / T_s``, which tend to the continuous poles as ``T_s ->
0``), not of ``Phi`` itself: the eigenvalues of ``Phi`` cluster around 1 for
small ``T_s`` and the roots of a polynomial with clustered roots are
ill-conditioned (the error grows like ``eps / prod of the distances``),
while the ``mu`` keep the continuous poles' spread. Then ``|lambda|^2 = 1 +
2 T_s Re mu + T_s^2 |mu|^2`` and ``digital_abscissa = log(rho) / T_s =
log1p(2 T_s Re mu + T_s^2 |mu|^2) / (2 T_s)`` [1/s] (``log1p`` keeps its
digits when ``rho`` is close to 1); it tends to the continuous spectral
abscissa as ``T_s -> 0``. The two small inverses (``M`` above) are
Gauss-Jordan elimination with partial pivoting, unrolled for the static size
(:func:`inverse`).

Derivatives. Everything is differentiable with ``jax.grad`` and
``jax.jacfwd`` with respect to the loop's fields (and ``T_s``): the step
metrics as documented in :mod:`rtobjax.simulation.step_metrics` (sample
times are piecewise constant, derivative 0), the spectral radius and the
digital abscissa through :func:`~rtobjax.numerics.polyroots.roots`, whose
custom JVP is the implicit derivative of a simple root, ``dmu = -dc(mu) /
c'(mu)`` (``dc``: the polynomial of the tangent coefficients). Where the
largest ``|lambda|`` belongs to two eigenvalues that are not a conjugate
pair, the maximum has a kink and the derivative is that of one of them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rtobjax.loops.base import Loop, closed_loop
from rtobjax.numerics.expm import expm_hold
from rtobjax.numerics.polynomial import charpoly
from rtobjax.numerics.polyroots import roots
from rtobjax.simulation import step_metrics as sm
from rtobjax.simulation.simulate import Command, Grid, command_signal, discretize_foh, metric_options

__all__ = [
    "METHODS",
    "MARGINAL_RTOL",
    "linear_coefficients",
    "linear_metrics_point",
    "simulate_point",
    "inverse",
    "plant_zoh",
    "discretize_controller",
    "transition_matrix",
    "digital_details",
    "DIGITAL_OUTPUTS",
    "digital_point",
]

#: controller discretisations of :func:`discretize_controller`
METHODS = ("backward_euler", "tustin", "zoh")

#: ``digital_marginal`` when ``|spectral_radius - 1| < MARGINAL_RTOL``
MARGINAL_RTOL = 1e-9


def _safe_point(loop: Loop, p):
    """``(valid, q)``: the validity of ``p`` (:meth:`Loop.valid`) and ``p``
    with every field replaced by the loop's default point where it is
    invalid, so that invalid points compute finite garbage that is masked
    afterwards."""
    valid = loop.valid(p)
    d = loop.params()
    q = type(p)(*(jnp.where(valid, jnp.asarray(v, jnp.result_type(float)), dv) for v, dv in zip(p, d)))
    return valid, q


# --------------------------------------------------------------------------- continuous loop


def linear_coefficients(loop: Loop, p, grid: Grid):
    """Per-point constants of the exact FOH recursion: ``(ClosedLoop, Ad (n,
    n), g0 (n,), g1 (n,))`` (:func:`rtobjax.loops.closed_loop`,
    :func:`~rtobjax.simulation.simulate.discretize_foh` over ``grid.dt``).
    Split from the scans (as :func:`rtobjax.simulation.simulate.linear_coefficients`)
    so that a caller can compute the ``expm`` once and run several scans.
    The scans mask their outputs by :meth:`Loop.valid` of their own ``p``;
    when they compute the constants themselves, an invalid point's are those
    of the loop's default point (finite, then masked)."""
    cl = closed_loop(loop, p)
    Ad, g0, g1 = discretize_foh(cl.A, cl.b, grid.dt)
    return cl, Ad, g0, g1


def _coefficients(loop: Loop, p, grid: Grid, coefs):
    valid, q = _safe_point(loop, p)
    return valid, (linear_coefficients(loop, q, grid) if coefs is None else coefs)


def _matvec(M, x):
    # explicit scalar sums: under vmap each is one elementwise array op
    n = len(x)
    return [sum(M[r, j] * x[j] for j in range(n)) for r in range(M.shape[0])]


def linear_metrics_point(loop: Loop, p, cmd: Command, grid: Grid, mopts=None, coefs=None) -> dict:
    """Step metrics (:mod:`rtobjax.simulation.step_metrics`) of one point of
    ``loop``'s continuous linear loop, accumulated inside the scan.

    ``p``: the loop's parameters (scalar fields), ``cmd``: the force command,
    ``grid``: the time grid (``n_steps + 1`` samples ``k dt``), ``mopts``: a
    :class:`~rtobjax.simulation.step_metrics.MetricOptions` (default
    :func:`~rtobjax.simulation.simulate.metric_options` of ``cmd`` and
    ``grid``). The regulated output is ``loop.outputs[0]`` [N m], the current
    ``loop.controller_outputs[0]`` [A]. Returns ``{metric: scalar}`` (the
    keys of :data:`~rtobjax.simulation.step_metrics.METRICS`); an invalid
    point (:meth:`Loop.valid` false) has every float metric NaN and
    ``diverged`` False. ``coefs``: :func:`linear_coefficients` of ``p`` if
    already computed."""
    o = mopts if mopts is not None else metric_options(cmd, grid.n_steps)
    valid, (cl, Ad, g0, g1) = _coefficients(loop, p, grid, coefs)
    n = Ad.shape[0]
    ky, ki = loop.signals.index(loop.outputs[0]), loop.signals.index(loop.controller_outputs[0])
    cy, dy = cl.C[ky], cl.d[ky]
    ci, di = cl.C[ki], cl.d[ki]
    dt = grid.dt

    def step_out(acc, k, t, x, u):
        y = sum(cy[j] * x[j] for j in range(n)) + dy * u
        i = sum(ci[j] * x[j] for j in range(n)) + di * u
        return sm.update(acc, k, t, y, u, i, o)

    def body(carry, k):
        x, acc = carry
        t = k * dt
        u = command_signal(cmd, t)
        acc = step_out(acc, k, t, x, u)
        u1 = command_signal(cmd, t + dt)
        Ax = _matvec(Ad, x)
        x = [Ax[r] + g0[r] * u + g1[r] * u1 for r in range(n)]
        return (x, acc), None

    x0 = [jnp.zeros((), Ad.dtype)] * n
    (x, acc), _ = jax.lax.scan(body, (x0, sm.init()), jnp.arange(grid.n_steps))
    t = grid.n_steps * dt
    acc = step_out(acc, jnp.asarray(grid.n_steps), t, x, command_signal(cmd, t))
    res = sm.finalize(acc, o, dt)
    return {k: (v & valid if k == "diverged" else jnp.where(valid, v, jnp.nan)) for k, v in res.items()}


def simulate_point(loop: Loop, p, cmd: Command, grid: Grid, coefs=None) -> dict:
    """Trajectories of one point of ``loop``'s continuous linear loop.

    Returns ``{"t": (n_steps + 1,) [s], "tau_cmd": (n_steps + 1,) [N m],
    signal: (n_steps + 1,) for every signal of loop.signals}`` (the units of
    the loop's signals: rad, rad/s, N m, A for the built-in loops), sampled at
    ``t_k = k grid.dt``, zero initial state. An invalid point has NaN
    signals (``t`` and ``tau_cmd`` are kept). ``coefs``:
    :func:`linear_coefficients` of ``p`` if already computed."""
    clash = {"t", "tau_cmd"} & set(loop.signals)
    if clash:
        raise ValueError(f"loop {loop.name}: signal name {sorted(clash)[0]!r} is reserved")
    valid, (cl, Ad, g0, g1) = _coefficients(loop, p, grid, coefs)
    n = Ad.shape[0]
    t = jnp.arange(grid.n_steps + 1) * grid.dt
    u = command_signal(cmd, t)

    def body(x, uu):
        u0, u1 = uu
        Ax = _matvec(Ad, x)
        xn = [Ax[r] + g0[r] * u0 + g1[r] * u1 for r in range(n)]
        return xn, jnp.stack(xn)

    x0 = [jnp.zeros((), Ad.dtype)] * n
    _, xs = jax.lax.scan(body, x0, (u[:-1], u[1:]))
    X = jnp.concatenate([jnp.zeros((1, n), Ad.dtype), xs])  # (n_steps + 1, n)
    Y = (X[:, None, :] * cl.C[None, :, :]).sum(-1) + u[:, None] * cl.d[None, :]
    Y = jnp.where(valid, Y, jnp.nan)
    out = {"t": t, "tau_cmd": u}
    out.update({s: Y[:, j] for j, s in enumerate(loop.signals)})
    return out


# --------------------------------------------------------------------------- sampled-data loop


def inverse(M):
    """Inverse of a small square matrix ``M`` (n, n) by Gauss-Jordan
    elimination with partial pivoting (row interchanges as in Golub & Van
    Loan, *Matrix Computations*, 4th ed., sec. 3.4), unrolled over the static
    ``n``: pure jnp (selects and elementwise ops, no LAPACK). A zero pivot
    (singular ``M``) gives inf/NaN entries."""
    M = jnp.asarray(M)
    n = M.shape[0]
    W = jnp.concatenate([M, jnp.eye(n, dtype=M.dtype)], axis=1)
    rows = jnp.arange(n)
    for k in range(n):
        col = jnp.where(rows >= k, jnp.abs(W[:, k]), -1.0)
        piv = jnp.argmax(col)
        # swap rows k and piv
        rk, rp = W[k], W[piv]
        W = jnp.where((rows == k)[:, None], rp[None, :], jnp.where((rows == piv)[:, None], rk[None, :], W))
        pr = W[k] / W[k, k]
        W = W - W[:, k][:, None] * pr[None, :]
        W = jnp.where((rows == k)[:, None], pr[None, :], W)
    return W[:, n:]


def _mm(A, B):
    """``A @ B`` for small matrices (``A`` (r, k) or (k,), ``B`` (k, c)) as a
    broadcast multiply and sum: elementwise ops and a reduction, so that under
    ``vmap`` it stays one vectorised op per entry (no batched tiny GEMM)."""
    A = jnp.asarray(A)
    if A.ndim == 1:
        return (A[:, None] * B).sum(0)
    return (A[:, :, None] * B[None, :, :]).sum(1)


def plant_zoh(A_p, B_p, T_s):
    """Exact ZOH discretisation of the plant over ``T_s`` [s]: ``(Phi_p (n_p,
    n_p), Gamma_p (n_p,))`` from ``expm([[A_p, B_p], [0, 0]] T_s)``
    (:func:`rtobjax.numerics.expm.expm_hold`)."""
    E, W = expm_hold(A_p, B_p, T_s, q=1)
    return E, W[:, 0]


def discretize_controller(A_c, B_c, C_c, D_c, T_s, method: str = "tustin"):
    """Discretise the controller ``(A_c (n_c, n_c), B_c (n_c, m+1), C_c (r,
    n_c), D_c (r, m+1))`` over ``T_s`` [s] -> ``(A_d, B_d, C_d, D_d)`` of the
    same shapes, in the causal forms of the module docstring (``method`` in
    :data:`METHODS`; those of ``scipy.signal.cont2discrete`` with ``'zoh'``,
    ``'bilinear'``, ``'backward_diff'``)."""
    A_c, B_c, C_c, D_c = (jnp.asarray(x) for x in (A_c, B_c, C_c, D_c))
    n_c, n_in = B_c.shape
    if method == "zoh":
        # expm([[A_c, b_j], [0, 0]] T_s) per input column b_j: (m + 1) exponentials of
        # size n_c + 1 compile to far fewer ops than one of size n_c + m + 1
        cols = [expm_hold(A_c, B_c[:, j], T_s, q=1) for j in range(n_in)]
        return cols[0][0], jnp.stack([W[:, 0] for _, W in cols], axis=1), C_c, D_c
    if method == "tustin":
        alpha = 0.5
    elif method == "backward_euler":
        alpha = 1.0
    else:
        raise ValueError(f"unknown controller discretisation {method!r} (expected one of {', '.join(METHODS)})")
    eye = jnp.eye(n_c, dtype=A_c.dtype)
    Mi = inverse(eye - (alpha * T_s) * A_c)
    A_d = _mm(Mi, eye + ((1.0 - alpha) * T_s) * A_c) if alpha < 1.0 else Mi
    B_d = T_s * _mm(Mi, B_c)
    C_d = _mm(C_c, Mi)
    D_d = D_c + alpha * _mm(C_c, B_d)
    return A_d, B_d, C_d, D_d


def transition_matrix(loop: Loop, p, T_s, method: str = "tustin"):
    """``(Phi (n, n), Gamma (n,))`` of the sampled-data loop at one point,
    ``z_{k+1} = Phi z_k + Gamma tau_cmd_k`` over ``z = (x_p, q)`` (``n =
    n_p + n_c``; module docstring). ``T_s`` [s]."""
    A_p, B_p, C_p = (jnp.asarray(x) for x in loop.plant(p))
    A_c, B_c, C_c, D_c = (jnp.asarray(x) for x in loop.controller(p))
    Cm = C_p[jnp.asarray([loop.plant_outputs.index(s) for s in loop.measurements])]
    m = Cm.shape[0]
    Pp, Gp = plant_zoh(A_p, B_p, T_s)
    Ad, Bd, Cd, Dd = discretize_controller(A_c, B_c, C_c, D_c, T_s, method)
    Phi = jnp.block([[Pp + jnp.outer(Gp, _mm(Dd[0, :m], Cm)), jnp.outer(Gp, Cd[0])], [_mm(Bd[:, :m], Cm), Ad]])
    Gamma = jnp.concatenate([Gp * Dd[0, m], Bd[:, m]])
    return Phi, Gamma


def digital_details(loop: Loop, p, T_s, method: str = "tustin") -> dict:
    """Everything :func:`digital_point` computes at one point, as a dict:
    its four results (below) and ``Phi`` (n, n), ``Gamma`` (n,)
    (:func:`transition_matrix`), ``eig_re``, ``eig_im`` (n,), the
    eigenvalues of ``Phi``, ``lambda = 1 + T_s mu`` with ``mu`` the roots of
    ``charpoly((Phi - I) / T_s)`` (module docstring), in the order of
    :func:`~rtobjax.numerics.polyroots.roots`. An invalid point has NaN
    matrices and eigenvalues."""
    if method not in METHODS:
        raise ValueError(f"unknown controller discretisation {method!r} (expected one of {', '.join(METHODS)})")
    valid, q = _safe_point(loop, p)
    T_s = jnp.asarray(T_s, jnp.result_type(float))
    valid = valid & jnp.isfinite(T_s) & (T_s > 0)
    Ts = jnp.where(valid, T_s, 1e-3)
    Phi, Gamma = transition_matrix(loop, q, Ts, method)
    n = Phi.shape[0]
    S = (Phi - jnp.eye(n, dtype=Phi.dtype)) / Ts
    finite = jnp.all(jnp.isfinite(S))
    valid = valid & finite
    S = jnp.where(finite, S, jnp.zeros_like(S))
    mre, mim = roots(charpoly(S))
    # |lambda|^2 - 1 = 2 T Re mu + T^2 |mu|^2, for every eigenvalue
    g = Ts * (2.0 * mre + Ts * (mre * mre + mim * mim))
    gmax = jnp.max(g)
    nan = jnp.full((), jnp.nan, Phi.dtype)
    rho = jnp.where(valid, jnp.sqrt(1.0 + gmax), nan)
    return {
        "spectral_radius": rho,
        "digital_stable": valid & (rho < 1.0),
        "digital_abscissa": jnp.where(valid, 0.5 * jnp.log1p(gmax) / Ts, nan),
        "digital_marginal": valid & (jnp.abs(rho - 1.0) < MARGINAL_RTOL),
        "Phi": jnp.where(valid, Phi, nan),
        "Gamma": jnp.where(valid, Gamma, nan),
        "eig_re": jnp.where(valid, 1.0 + Ts * mre, nan),
        "eig_im": jnp.where(valid, Ts * mim, nan),
    }


#: the results of :func:`digital_point`
DIGITAL_OUTPUTS = ("spectral_radius", "digital_stable", "digital_abscissa", "digital_marginal")


def digital_point(loop: Loop, p, T_s, method: str = "tustin") -> dict:
    """Sampled-data stability of one point of ``loop`` (scalar fields,
    sample period ``T_s`` [s], controller discretisation ``method`` in
    :data:`METHODS`; module docstring):

    - ``spectral_radius``: ``max |eig(Phi)|`` (1)
    - ``digital_stable``: ``spectral_radius < 1`` (bool)
    - ``digital_abscissa``: ``log(spectral_radius) / T_s`` [1/s]
    - ``digital_marginal``: ``|spectral_radius - 1| < MARGINAL_RTOL`` (bool)

    An invalid point (:meth:`Loop.valid` false, ``T_s`` not finite or
    ``<= 0``) or a non-finite ``Phi`` gives NaN and False. Pure jnp, no
    custom calls; ``vmap`` it over points and ``T_s``."""
    d = digital_details(loop, p, T_s, method)
    return {k: d[k] for k in DIGITAL_OUTPUTS}
