"""``jax.grad`` of the time-domain metrics and of the sampled-data spectral
radius against central finite differences, with respect to every parameter
field of the loop.

Each case is a loop, a metric group, its options and a mode. One jitted
program returns, per point, the group's float metrics and their Jacobian:
reverse mode (``jax.vjp`` pulled back along each metric's unit cotangent:
row ``k`` is exactly ``jax.grad`` of metric ``k``) or forward mode (one
``jax.jvp`` per field: ``jax.jacfwd``). It runs at random stable points and
at their ``2 n`` neighbours ``x +- h_i e_i``, whose values give the central
differences, so each case compiles one program. Compiling dominates the
run time, so the cases split the two modes: reverse mode for the RK4 loop
(through the step metrics' scan) and for the rigid sampled-data loop
(through ``expm_hold``'s squaring loop and ``jnp.linalg.eigvals``),
forward mode for the exact linear loop and for the two-inertia loop (whose
degree-6 root solve makes the largest program).

Step and tolerance: ``h_i = 1e-6 |x_i|``. The truncation error of a central
difference is ``O(h^2)`` (~1e-12 relative), its rounding error is ``delta
|f| / h_i``, with ``delta`` the relative accuracy of the computed metric
(~1e-14 after a few hundred simulation steps or a root solve). So the test
asks ``|grad - fd| <= RTOL |fd| + FLOOR scale / |x_i|`` with ``RTOL = 1e-5``
and ``FLOOR = 1e-7`` (``delta = 1e-13``), ``scale`` the larger of ``|f|``
and the metric's natural size (the command for forces, 100 % for
overshoot, ``1 / T_s`` for the digital abscissa). Measured worst
``|grad - fd| / tolerance``: 0.07.

The metrics documented as piecewise constant (sample times,
:data:`rtobjax.simulation.step_metrics.PIECEWISE_CONSTANT`) are not
compared with differences: their gradient must be exactly 0. The test
asserts that documented set.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rtobjax as r
from rtobjax.metrics import GROUPS
from rtobjax.simulation.step_metrics import PIECEWISE_CONSTANT

RTOL, FLOOR, REL_STEP = 1e-5, 1e-7, 1e-6
T_END, N_STEPS, T_S = 0.05, 100, 1e-4
#: natural size of each metric (unit step command: 1 N m)
SCALE = {"overshoot": 100.0, "undershoot": 100.0, "iae": T_END, "digital_abscissa": 1.0 / T_S}

TIME = {"t_end": T_END, "n_steps": N_STEPS}
CASES = {
    "rigid-linear": ("rigid", "time", TIME, 6, "fwd"),
    # RK4 loop: smooth Coulomb friction and a current limit the larger steps reach
    "rigid-nonlinear": ("rigid", "time", dict(TIME, tau_c=0.01, omega_s=1.0, i_max=20.0), 6, "rev"),
    "rigid-digital": ("rigid", "digital", {"T_s": T_S, "method": "tustin"}, 6, "rev"),
    "two_inertia-digital": ("two_inertia", "digital", {"T_s": T_S, "method": "tustin"}, 4, "fwd"),
}


@pytest.fixture(autouse=True, scope="module")
def _quick_compile():
    # XLA's optimisation passes take most of the compile time of these large
    # differentiated programs and change only rounding: off for this module
    old = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    yield
    jax.config.update("jax_disable_most_optimizations", old)


def test_documented_piecewise_constant_set():
    assert set(PIECEWISE_CONSTANT) == {"rise_time", "settling_time", "peak_time"}
    floats = {m.name for m in GROUPS["time"].metrics if m.kind == "float"}
    assert set(PIECEWISE_CONSTANT) <= floats


def _points(loop, n, seed):
    """``n`` random stable points (numpy's eigenvalues of the closed loop),
    every field within a factor e^0.5 of its default (zero defaults made
    positive), ``K_p`` in [200, 1000] and ``K_env`` in [10, 1000]:
    ``(n, fields)``."""
    rng = np.random.default_rng(seed)
    d = np.array([float(x) or 1e-3 for x in loop.params()])
    x = d * np.exp(rng.uniform(-0.5, 0.5, (16 * n, d.size)))
    names = list(loop.field_names)
    x[:, names.index("K_p")] = np.exp(rng.uniform(np.log(200.0), np.log(1000.0), 16 * n))
    x[:, names.index("K_env")] = np.exp(rng.uniform(np.log(10.0), np.log(1000.0), 16 * n))
    P = type(loop.params())
    A = np.asarray(jax.jit(jax.vmap(lambda v: r.closed_loop(loop, P(*v)).A))(jnp.asarray(x)))
    stable = np.max(np.linalg.eigvals(A).real, axis=1) < -1.0
    assert np.count_nonzero(stable) >= n
    return x[stable][:n]


#: run with -m slow: the two-inertia case (~35 s of compile; its digital
#: loop shares the rigid digital case's code path) and the nonlinear one
#: (~23 s; the linear and digital cases differentiate the same scan)
SLOW_CASES = {"two_inertia-digital", "rigid-nonlinear"}


@pytest.mark.heavy
@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW_CASES else c for c in CASES])
def test_grad_matches_finite_differences(case):
    loop_name, group, opts, n_points, mode = CASES[case]
    loop, grp = r.LOOPS[loop_name], GROUPS[group]
    P = type(loop.params())
    names = sorted(m.name for m in grp.metrics if m.kind == "float")

    def metrics(x):
        out = grp.fn(loop, P(*x), opts)
        return jnp.stack([out[k] for k in names])

    def value_and_grads(x):
        if mode == "fwd":  # column i: jax.jvp along field i
            return jax.vmap(lambda t: jax.jvp(metrics, (x,), (t,)), out_axes=(None, 1))(jnp.eye(x.shape[0]))
        y, pull = jax.vjp(metrics, x)
        return y, jax.vmap(pull)(jnp.eye(len(names)))[0]  # row k: jax.grad of metric k

    x0 = _points(loop, n_points, seed=sum(map(ord, case)))
    n = x0.shape[1]
    h = REL_STEP * np.abs(x0)  # (points, fields)
    X = np.concatenate(
        [x0[:, None, :], x0[:, None, :] + h[:, :, None] * np.eye(n), x0[:, None, :] - h[:, :, None] * np.eye(n)], axis=1
    )
    y, G = jax.jit(jax.vmap(value_and_grads))(jnp.asarray(X.reshape(-1, n)))
    y = np.asarray(y).reshape(n_points, 2 * n + 1, -1)
    G = np.asarray(G).reshape(n_points, 2 * n + 1, len(names), n)[:, 0]  # (points, metrics, fields)
    f0 = y[:, 0]
    fd = np.transpose((y[:, 1 : n + 1] - y[:, n + 1 :]) / (2 * h[:, :, None]), (0, 2, 1))
    checked = 0
    for m, k in enumerate(names):
        if k in PIECEWISE_CONSTANT:
            assert np.all(G[:, m] == 0), k
            continue
        assert np.all(np.isfinite(f0[:, m])), (k, f0[:, m])
        scale = np.maximum(np.abs(f0[:, m]), SCALE.get(k, 1.0))[:, None]
        tol = RTOL * np.abs(fd[:, m]) + FLOOR * scale / np.abs(x0)
        err = np.abs(G[:, m] - fd[:, m])
        bad = np.argwhere(~(err <= tol))
        assert bad.size == 0, [
            (k, loop.field_names[j], f"grad {G[i, m, j]:.9g} fd {fd[i, m, j]:.9g}", f"point {i}") for i, j in bad
        ]
        checked += np.count_nonzero(G[:, m])
    assert checked > 0.5 * n * n_points  # most derivatives are non-zero: the test is not vacuous
