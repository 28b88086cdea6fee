"""Gradients through the stability report and the poles of every built-in
loop, against finite differences (issue 15, defect 6).

On commit 29a624d ``jax.grad`` of ``analyze_point`` raised a TypeError
(``ad_util.Zero`` inside ``fusion.fused``), and ``poles`` of a generic loop
could not be traced at all.

Reference: Richardson-extrapolated central differences ``(4 D(h/2) - D(h)) /
3`` with ``h = 1e-3 |x|`` (truncation error O(h^4) ~ 1e-12 relative).
Tolerance: ``|g - fd| <= 1e-5 |fd| + 1e-8 |f| / |x|``, the second term an
absolute floor on the derivative's natural scale ``f / x`` (a derivative 1e-8
of that scale is indistinguishable from 0 by differences). The generic path's
gain limits are Newton-refined to ~1e-10 relative, so their differences carry
~1e-10 |K| / h of noise: 1e-4 relative for those (``GAIN_RTOL``).
Points are random stable designs away from kinks (a metric that is a min or
max over poles is differentiable except where the extremal pole changes).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import log_uniform

import rtobjax as r

RTOL, FLOOR, GAIN_RTOL = 1e-5, 1e-8, 1e-4
GAINS = ("max_stable_K_p", "first_unstable_K_p")


def _random_point(loop, rng):
    """A random stable, non-marginal point of ``loop`` with every field > 0
    (so that finite differences stay inside the bounds)."""
    base = loop.params()
    while True:
        vals = {}
        for f in loop.fields:
            v = float(getattr(base, f.name))
            if v == 0:
                v = 1e-3 if f.name != "K_env" else 10.0
            vals[f.name] = v * float(log_uniform(rng, 0.7, 1.4, 1)[0])
        p = jax.tree.map(jnp.float64, loop.params(**vals))
        a = r.analyze_point(p, loop)
        if bool(a["stable"]) and not bool(a["marginal"]):
            return p


def _fd_all(loop, p, keys):
    """Richardson central differences of ``keys`` w.r.t. every field, all
    perturbed points in one batch: ``{key: {field: derivative}}``."""
    names = loop.field_names
    cols = {f: [] for f in names}
    hs = []
    for f in names:
        x = float(getattr(p, f))
        h = 1e-3 * abs(x)
        hs.append(h)
        for g in names:
            base = float(getattr(p, g))
            cols[g].extend([base + s * h for s in (1, -1, 0.5, -0.5)] if g == f else [base] * 4)
    pts = type(p)(*(jnp.asarray(cols[g]) for g in names))
    out = r.analyze(pts, loop)
    res = {}
    for key in keys:
        v = np.asarray(out[key]).reshape(len(names), 4)
        d1 = (v[:, 0] - v[:, 1]) / (2 * np.array(hs))
        d2 = (v[:, 2] - v[:, 3]) / np.array(hs)
        res[key] = dict(zip(names, (4 * d2 - d1) / 3, strict=True))
    return res


# the generic path's derivative graphs take minutes to compile per loop (2
# cores): the built-in loops other than rigid run with -m slow
@pytest.mark.heavy
@pytest.mark.parametrize(
    "loop_name", [n if n == "rigid" else pytest.param(n, marks=pytest.mark.slow) for n in sorted(r.LOOPS)]
)
def test_grad_of_every_float_metric(loop_name):
    loop = r.get_loop(loop_name)
    rng = np.random.default_rng(sorted(r.LOOPS).index(loop_name))
    report = jax.jit(lambda q: r.analyze_point(q, loop))
    jac = jax.jit(jax.jacrev(lambda q: {k: v for k, v in r.analyze_point(q, loop).items() if v.dtype != jnp.bool_}))
    checked = 0
    for _ in range(3):
        p = _random_point(loop, rng)
        a = report(p)
        keys = [k for k, v in a.items() if v.dtype != jnp.bool_ and np.isfinite(float(v))]
        grads = jac(p)
        fds = _fd_all(loop, p, keys)
        for key in keys:
            for f in loop.field_names:
                g = float(getattr(grads[key], f))
                fd = fds[key][f]
                x, val = float(getattr(p, f)), float(a[key])
                assert np.isfinite(g), (key, f)
                rtol = GAIN_RTOL if key in GAINS and loop is not r.RIGID else RTOL
                assert abs(g - fd) <= rtol * abs(fd) + FLOOR * abs(val) / abs(x), (key, f, g, fd)
                checked += 1
    assert checked > 0


@pytest.mark.parametrize(
    "loop_name", [n if n == "rigid" else pytest.param(n, marks=pytest.mark.slow) for n in sorted(r.LOOPS)]
)
@pytest.mark.slow  # ~40 s of compile; the gradient of every float metric is checked in the heavy tier (CI)
def test_jacfwd_of_poles(loop_name):
    loop = r.get_loop(loop_name)
    rng = np.random.default_rng(7)
    p = _random_point(loop, rng)

    def re(q):
        return jnp.sort(jnp.real(r.poles(q, loop)))

    jac = jax.jit(jax.jacfwd(re))(p)
    base = np.asarray(re(p))
    for f in loop.field_names:
        x = float(getattr(p, f))
        h = 1e-3 * abs(x)
        pts = p._replace(**{f: jnp.asarray([x + h, x - h, x + h / 2, x - h / 2])})
        v = np.sort(np.real(np.asarray(r.poles(pts, loop))), axis=-1)
        fd = (4 * (v[2] - v[3]) / h - (v[0] - v[1]) / (2 * h)) / 3
        got = np.asarray(getattr(jac, f))
        scale = np.abs(base) / abs(x)
        assert np.all(np.abs(got - fd) <= RTOL * np.abs(fd) + FLOOR * scale), (f, got, fd)
