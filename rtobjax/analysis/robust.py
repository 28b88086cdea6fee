"""Robustness of one design point under uncertain parameters (any loop).

``p`` is the design point (the nominal model); the uncertain fields of
:class:`~rtobjax.sweeping.uncertainty.Uncertainty` are replaced by samples or
by members of a box around their design values, everything else (followers
such as ``J_n`` included) stays at the design point.

- ``stable_probability``: the fraction of the ``n`` samples whose
  characteristic polynomial passes Routh-Hurwitz (the division-free
  :func:`~rtobjax.numerics.polynomial.routh_stable`), with the Wilson score
  interval at 95 % (Wilson, JASA 22, 1927; Agresti & Coull, Am. Stat. 52,
  1998): centre ``(x + z^2/2) / (n + z^2)``, half-width ``z sqrt(x (n - x) / n
  + z^2 / 4) / (n + z^2)``, ``z = 1.959964``.
- ``worst_spectral_abscissa``: the largest real part of the poles over the
  samples, then refined by projected gradient ascent (``jax.grad`` through
  the roots, steps along the gradient's sign pattern scaled by its largest
  entry, shrinking geometrically) from the ``worst_starts`` worst samples and
  the box's 2^m vertices (m <= 6),
  inside the box at factor 1 (the ranges); the parameter values that reach
  it are returned too.
- ``robust_margin``: the largest ``k`` such that every member of the box
  scaled by ``k`` is stable, as a certified interval ``[robust_margin,
  robust_margin_upper]``.

  *Lower bound (certificate).* The loop's characteristic polynomial,
  multiplied by a product of uncertain fields chosen when the sweep is parsed
  (:func:`affine_multipliers`: ``J`` for a loop whose ``det(sI - A)`` is
  affine in ``1/J``), has coefficients affine in each uncertain field.
  Starting from a Hurwitz design point, a member of the (connected) box can
  only be unstable if the leading coefficient, ``c[n]`` or the Hurwitz
  determinant ``Delta_{n-1}`` vanishes somewhere in the box
  (:func:`~rtobjax.numerics.bernstein.hurwitz_det`). Each is a polynomial of
  degree <= n-1 in each field, so its tensor Bernstein coefficients over
  ``subdivisions^m`` sub-boxes bound it from below
  (:func:`~rtobjax.numerics.bernstein.bernstein_min`); the box is
  *certified* when all three bounds exceed their rounding tolerance.
  What is certified: every member of the box (a continuum, not samples) has
  all poles in the open left half plane, for the computed coefficients, up
  to the tolerance :data:`~rtobjax.numerics.bernstein.CERT_RTOL` times the
  rounding scale plus the conversion's error bound.

  *Upper bound.* The least box factor of a member found unstable: a grid
  node of a box with ``Delta_{n-1}`` or ``c[n]`` below minus its tolerance,
  an unstable Monte Carlo sample, or the first unstable point of a ray
  search (bisection on the Routh-Hurwitz verdict) from the design point
  through the grid node where ``Delta_{n-1}`` is least.

  ``k`` is bisected geometrically on ``[k_cap 1e-6, k_cap]`` (``k_cap``: the
  ``max_margin`` option, or less where a linear range end would leave its
  field's bound); a box certified at ``k_cap`` gives ``[k_cap, inf]``, an
  unstable design point ``[0, 0]``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.analysis.generic import char_poly
from rtobjax.errors import InputError
from rtobjax.numerics.bernstein import (
    CERT_RTOL,
    bernstein_coefficients,
    bernstein_inverse,
    bernstein_min,
    hurwitz_det,
    split,
)
from rtobjax.numerics.polynomial import routh_stable
from rtobjax.numerics.polyroots import spectral_abscissa
from rtobjax.numerics.roots import quadratic_roots, quartic_factors

__all__ = ["robust_point", "robust_batch", "affine_multipliers", "wilson", "Z95", "DEFAULT_OPTIONS"]

#: the standard normal quantile of 0.975
Z95 = 1.959963984540054

DEFAULT_OPTIONS = {
    "margin": True,  # compute robust_margin (the certificate)
    "max_margin": 4.0,  # k_cap: the largest box factor searched
    "subdivisions": 2,  # sub-boxes per uncertain field in the certificate
    "margin_iterations": 40,  # most bisection steps on log k
    "refinements": 1024,  # most branch-and-bound splits of the certificate per box
    "gap": 1e-3,  # the bisection stops at upper / lower - 1 <= gap
    "worst_starts": 4,  # gradient-ascent starts (the worst samples)
    "ascent_steps": 20,
}


def _abscissa(c):
    """Spectral abscissa of ``c`` ((n+1,)): for a quartic the closed-form
    factorisation into two quadratics (:func:`~rtobjax.numerics.roots.quartic_factors`,
    5x faster than Aberth's iteration, measured on the example sweep: 7.8 vs
    1.6 M polynomials/s), else :func:`~rtobjax.numerics.polyroots.spectral_abscissa`.
    Both differentiable."""
    if c.shape[0] != 5:
        return spectral_abscissa(c)
    f = quartic_factors(*c, iters=3)
    re1, _, re2, _ = quadratic_roots(f.al1, f.be1)
    re3, _, re4, _ = quadratic_roots(f.al2, f.be2)
    return jnp.maximum(jnp.maximum(re1, re2), jnp.maximum(re3, re4))


def _top(x, K: int):
    """The ``K`` largest entries of ``x`` and their indices, by ``K`` argmax
    passes (``lax.top_k`` sorts on a CPU: 2x the cost of the whole sample
    pass for K = 4 of 10,000)."""
    vals, idxs = [], []
    for _ in range(K):
        i = jnp.argmax(x)
        vals.append(x[i])
        idxs.append(i)
        x = x.at[i].set(-jnp.inf)
    return jnp.stack(vals), jnp.stack(idxs)


def wilson(x, n, z=Z95):
    """Wilson score interval ``(lower, upper)`` of ``x`` successes in ``n`` trials."""
    n = jnp.asarray(n, jnp.result_type(float))
    den = n + z * z
    centre = (x + z * z / 2) / den
    half = z * jnp.sqrt(jnp.maximum(x * (n - x) / n, 0) + z * z / 4) / den
    # exact ends at x = 0 and x = n (the formula's are, up to rounding)
    lo = jnp.where(x <= 0, 0.0, jnp.clip(centre - half, 0, 1))
    hi = jnp.where(x >= n, 1.0, jnp.clip(centre + half, 0, 1))
    return lo, hi


def _member(p, fields, q):
    return p._replace(**{f: q[j] for j, f in enumerate(fields)})


def _scaled_poly(loop, p, fields, mult, q):
    c = char_poly(loop, _member(p, fields, q))
    w = jnp.ones((), c.dtype)
    for j, e in enumerate(mult):
        if e:
            w = w * q[j]
    return c * w


def affine_multipliers(loop, unc, designs, rtol: float = 1e-7) -> tuple[int, ...]:
    """Per uncertain field, 0 or 1: the power of the field that makes the
    characteristic polynomial affine in it (0: affine as it is; 1: affine in
    its inverse, as ``det(sI - A)`` in an inertia). Checked numerically at the
    design points ``designs`` (loop parameter tuples) with the other fields at
    random members of the box: the coefficients along 4 values of the field
    must fit a line to ``rtol`` of their magnitude. :class:`InputError`
    (field ``uncertainty.<name>``) when neither power does."""
    rng = np.random.default_rng(1)
    m = len(unc.fields)
    k = min(1.0, unc.k_cap)
    lo, hi = (np.asarray(x) for x in unc.box(k))
    out = []
    for j, name in enumerate(unc.fields):
        found = None
        for e in (0, 1):
            ok = True
            for p in designs:
                base = lo + rng.uniform(0.1, 0.9, m) * (hi - lo)
                ts = np.linspace(lo[j] + 0.1 * (hi[j] - lo[j]), hi[j], 4)
                rows = []
                for t in ts:
                    q = base.copy()
                    q[j] = t
                    c = np.asarray(char_poly(loop, _member(p, unc.fields, jnp.asarray(q))), dtype=float)
                    rows.append(c * (t if e else 1.0))
                Cm = np.array(rows)
                V = np.stack([np.ones(4), ts], axis=1)
                coef, *_ = np.linalg.lstsq(V, Cm, rcond=None)
                res = np.abs(V @ coef - Cm).max(axis=0)
                if np.any(res > rtol * (np.abs(Cm).max(axis=0) + 1e-300)):
                    ok = False
                    break
            if ok:
                found = e
                break
        if found is None:
            raise InputError(
                f"the characteristic polynomial of loop {loop.name} is affine neither in {name} nor in 1/{name}, "
                "so robust_margin cannot be certified; set options.robust.margin = false",
                field=f"uncertainty.{name}",
            )
        out.append(found)
    return tuple(out)


def _margin(loop, p, unc, mult, opts, c_nom, up_mc):
    """``(lower, upper)`` of the robust margin at design point ``p`` (see the
    module docstring). Written for one point: its loops stop early (a box
    certified, an unstable member found, the bracket closed), which only
    saves time outside ``vmap`` (:func:`robust_batch` maps it point by point)."""
    m = len(unc.fields)
    n = c_nom.shape[0] - 1
    d, S = n - 1, int(opts["subdivisions"])
    G = S * d + 1
    dt = c_nom.dtype
    # node j of sub-box s at e_s + (j / d) (e_{s+1} - e_s); the sub-box edges e
    # split the box evenly in the field's scale (ratios for log-uniform fields)
    e = np.arange(S + 1) / S
    frac = np.concatenate([e[:-1, None] + np.arange(d)[None, :] / d * (e[1:] - e[:-1])[:, None], [[1.0]]], axis=None)
    s_idx = np.minimum((np.arange(G) // d), S - 1)
    lg = jnp.asarray(unc.log)
    cap = float(min(opts["max_margin"], unc.k_cap))
    amp = float(np.abs(bernstein_inverse(d)).sum(axis=1).max()) ** m
    eps = float(jnp.finfo(dt).eps)
    # rounding tolerances relative to the values' scales: per node for Delta
    # (mapped to each Bernstein coefficient through |M^-1|, and split with it),
    # through the conversion's norm for the multi-affine lead and c[n]
    rel_node = CERT_RTOL + 64 * eps
    rel = CERT_RTOL + 64 * eps * amp
    # s -> alpha s with alpha a power of two near the nominal roots' geometric
    # mean modulus |c_n / c_0|^(1/n): the same exact scaling at every member,
    # so Delta stays a polynomial of the members, but its Hurwitz matrix is
    # balanced and Hadamard's bound (hurwitz_det's scale) is near |Delta|
    ratio = jnp.abs(c_nom[-1] / jnp.where(c_nom[0] != 0, c_nom[0], 1.0))
    e_alpha = jnp.round(jnp.log2(jnp.where(ratio > 0, ratio, 1.0)) / n)
    powers = jnp.exp2(e_alpha * jnp.arange(n, -1, -1, dtype=dt))
    poly = jax.vmap(lambda q: _scaled_poly(loop, p, unc.fields, mult, q) * powers)
    R = int(opts["refinements"])
    nb = S**m + R
    corners = np.array(np.meshgrid(*[[0, 1]] * m, indexing="ij")).reshape(m, -1).T  # (2^m, m)
    cidx = tuple(corners[:, a] * d for a in range(m))
    sub = np.array(np.meshgrid(*[np.arange(S)] * m, indexing="ij")).reshape(m, -1).T  # (S^m, m)
    branches = [lambda b, t, a=a: split(b, a, t) for a in range(m)]
    tol_gap = float(opts["gap"])

    def corner_up(b, tb, lo_b, hi_b):
        """Least box factor of a corner of box ``b`` where Delta is below minus
        its error bound ``tb`` (inf if none): a corner coefficient is the
        value there."""
        val, tol = b[cidx], tb[cidx]
        q = jnp.where(jnp.asarray(corners) == 1, hi_b[None, :], lo_b[None, :])
        return jnp.min(jnp.where(jnp.isfinite(val) & (val < -tol), unc.norm(q), jnp.inf))

    def at(k):
        """(certified, least unstable factor found, the worst box's centre) at ``k``."""
        lo_k, hi_k = unc.box(k)
        # sub-box edges (m, S+1), even in each field's scale
        r = jnp.where(lg, hi_k / lo_k, 1.0)[:, None]
        ev = jnp.asarray(e)
        E = jnp.where(lg[:, None], lo_k[:, None] * r**ev, lo_k[:, None] + ev * (hi_k - lo_k)[:, None])
        edge0, edge1 = E[:, s_idx], E[:, s_idx + 1]
        w = (frac - e[s_idx]) / (e[s_idx + 1] - e[s_idx])  # position within the sub-box, 0..1
        axes = edge0 + w * (edge1 - edge0)
        Q = jnp.stack(jnp.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, m)
        C = poly(Q)
        D, sc = jax.vmap(hurwitz_det)(C)
        lead, a0 = C[:, 0], C[:, -1]
        tol_l = rel * jnp.max(jnp.abs(lead))
        tol_0 = rel * jnp.max(jnp.abs(a0))
        grid = (G,) * m
        # lead and c[n] are multi-affine: their least Bernstein coefficient is
        # a vertex value, exact; Delta's bound is refined below
        cert_la = (bernstein_min(lead.reshape(grid), d, S) > tol_l) & (bernstein_min(a0.reshape(grid), d, S) > tol_0)
        bad = (lead < -tol_l) | (a0 < -tol_0) | (D < -rel_node * sc) | ~jnp.isfinite(D)
        up = jnp.min(jnp.where(bad, unc.norm(Q), jnp.inf))

        # branch and bound on Delta: split the box with the least bound (at the
        # midpoint of its widest side, in the field's scale) until every bound
        # is positive, an unstable corner turns up, or R splits are spent
        rows = np.arange(m)[None, :]
        blo = jnp.concatenate([E[rows, sub], jnp.ones((R, m), dt)])
        bhi = jnp.concatenate([E[rows, sub + 1], jnp.ones((R, m), dt)])
        coef = bernstein_coefficients(D.reshape(grid), d, S)
        coef = jnp.concatenate([coef, jnp.full((R,) + coef.shape[1:], jnp.inf, dt)])
        # each Bernstein coefficient carries its own error bound T (|M^-1|
        # applied to the nodes' bounds; a split maps both by de Casteljau,
        # whose convex combinations keep T a bound)
        T = bernstein_coefficients(rel_node * sc.reshape(grid), d, S, absolute=True)
        T = jnp.concatenate([T, jnp.zeros((R,) + T.shape[1:], dt)])
        bounds = jnp.min((coef - T).reshape(nb, -1), axis=1)
        span = jnp.where(lg, jnp.log(hi_k / lo_k), hi_k - lo_k)
        span = jnp.where(span > 0, span, 1.0)

        def more(state):
            i, _, _, _, bounds, upb, _ = state
            return (i < R) & (jnp.min(bounds) <= 0) & ~jnp.isfinite(upb) & cert_la & ~jnp.isfinite(up)

        def refine(state):
            i, coef, blo, bhi, bounds, upb, T = state
            j = jnp.argmin(bounds)
            lo_j, hi_j = blo[j], bhi[j]
            a = jnp.argmax(jnp.where(lg, jnp.log(hi_j / lo_j), hi_j - lo_j) / span)
            la, ha = lo_j[a], hi_j[a]
            mid = jnp.where(lg[a], jnp.sqrt(la * ha), 0.5 * (la + ha))
            t = jnp.clip((mid - la) / jnp.where(ha > la, ha - la, 1.0), 0.0, 1.0)
            left, right = jax.lax.switch(a, branches, coef[j], t)
            tl, tr = jax.lax.switch(a, branches, T[j], t)
            slot = S**m + i
            hl, lr = hi_j.at[a].set(mid), lo_j.at[a].set(mid)
            coef = coef.at[j].set(left).at[slot].set(right)
            blo, bhi = blo.at[slot].set(lr), bhi.at[j].set(hl).at[slot].set(hi_j)
            T = T.at[j].set(tl).at[slot].set(tr)
            bounds = bounds.at[j].set(jnp.min(left - tl)).at[slot].set(jnp.min(right - tr))
            upb = jnp.minimum(corner_up(left, tl, lo_j, hl), corner_up(right, tr, lr, hi_j))
            return i + 1, coef, blo, bhi, bounds, upb, T

        init = (jnp.int32(0), coef, blo, bhi, bounds, jnp.asarray(jnp.inf, dt), T)
        _, coef, blo, bhi, bounds, upb, _ = jax.lax.while_loop(more, refine, init)
        cert = cert_la & (jnp.min(bounds) > 0) & ~jnp.isfinite(up)
        jw = jnp.argmin(bounds)
        cand = jnp.where(lg, jnp.sqrt(blo[jw] * bhi[jw]), 0.5 * (blo[jw] + bhi[jw]))
        return cert, jnp.minimum(up, upb), cand

    capv = jnp.asarray(cap, dt)
    kmin = cap * 1e-6

    # geometric bisection on k in [lo, hi]; the bracket's top drops to the
    # least unstable member found; stops when hi / lo - 1 <= gap / 2. While
    # nothing is certified the trial k is hi / 4 (margins are rarely far below
    # the least unstable member known), down to kmin; then the geometric mean
    def open_(carry):
        i, lo, hi, up, _ = carry
        return (i == 0) | ((i < int(opts["margin_iterations"])) & (lo < capv) & (hi > lo * (1 + 0.5 * tol_gap)))

    def step(carry):
        i, lo, hi, up, cand = carry
        # the first trial is the cap itself (the one place at() is traced)
        k = jnp.where(i == 0, capv, jnp.where(lo > 0, jnp.sqrt(lo * hi), jnp.maximum(0.25 * hi, kmin)))
        cert, up_k, cand_k = at(k)
        up = jnp.minimum(up, up_k)
        hi = jnp.minimum(jnp.where(cert, hi, k), up)
        return i + 1, jnp.where(cert, k, lo), hi, up, jnp.where(cert, cand, cand_k)

    zero = jnp.zeros((), dt)
    init = (jnp.int32(0), zero, capv, up_mc, jnp.asarray(unc.nominal, dt))
    _, lo, _, up, cand = jax.lax.while_loop(open_, step, init)
    cert_cap = lo >= capv

    # the ray from the design point through the centre of the worst box
    u_c = unc.coords(cand)
    t0 = jnp.max(jnp.abs(u_c))
    dirn = jnp.where(t0 > 0, u_c / jnp.where(t0 > 0, t0, 1), 0)

    def unstable(s):
        q = unc.to_q(s * dirn)
        return ~routh_stable(char_poly(loop, _member(p, unc.fields, q)))

    def ray(_, carry):
        a, b = carry
        mid = 0.5 * (a + b)
        u = unstable(mid)
        return jnp.where(u, a, mid), jnp.where(u, mid, b)

    s_top = jnp.minimum(capv, up)
    has = (t0 > 0) & ~cert_cap & (up > lo * (1 + tol_gap)) & unstable(s_top)
    _, s_hi = jax.lax.fori_loop(0, 30, ray, (lo, s_top))
    up = jnp.minimum(up, jnp.where(has, s_hi, jnp.inf))
    lower = jnp.where(cert_cap, capv, lo)
    upper = jnp.where(cert_cap, jnp.inf, jnp.maximum(up, lower))
    return lower, upper


def _sample_metrics(p, loop, unc, opts):
    """Everything but the margin at one design point: ``(metrics, up_mc)``,
    ``up_mc`` the least box factor of an unstable sample."""
    valid = loop.valid(p)
    samples = jnp.asarray(unc.samples)
    n = samples.shape[0]
    C = jax.vmap(lambda q: char_poly(loop, _member(p, unc.fields, q)))(samples)
    stable_s = jax.vmap(routh_stable)(C)
    x = jnp.sum(stable_s.astype(C.dtype))
    lo_ci, hi_ci = wilson(x, n)
    nan = jnp.asarray(jnp.nan, C.dtype)
    stable = routh_stable(char_poly(loop, p)) & valid

    # worst case: the samples, then gradient ascent from the worst of them
    sa = jax.vmap(_abscissa)(C)
    sa = jnp.where(jnp.isnan(sa), jnp.inf, sa)
    K = min(int(opts["worst_starts"]), n)
    top, idx = _top(sa, K)
    u_s = jnp.clip(jax.vmap(lambda q: unc.coords(q))(samples[idx]), -1, 1)
    # and the box's vertices, where a monotone dependence puts the worst case
    m = len(unc.fields)
    verts = np.array(np.meshgrid(*[[-1.0, 1.0]] * m, indexing="ij")).reshape(m, -1).T if m <= 6 else np.zeros((0, m))
    u_s = jnp.concatenate([u_s, jnp.asarray(verts, u_s.dtype)])

    def f(u):
        return _abscissa(char_poly(loop, _member(p, unc.fields, unc.to_q(u))))

    g = jax.vmap(jax.value_and_grad(f))

    def ascend(i, carry):
        u, best_v, best_u = carry
        v, gr = g(u)
        better = v > best_v
        best_v = jnp.where(better, v, best_v)
        best_u = jnp.where(better[:, None], u, best_u)
        gr = jnp.where(jnp.isfinite(gr), gr, 0)
        scale = jnp.max(jnp.abs(gr), axis=1, keepdims=True)
        eta = 0.25 * 0.72**i
        u = jnp.clip(u + eta * gr / jnp.where(scale > 0, scale, 1), -1, 1)
        return u, best_v, best_u

    v0 = jnp.full((u_s.shape[0],), -jnp.inf, C.dtype)
    u_end, bv, bu = jax.lax.fori_loop(0, int(opts["ascent_steps"]), ascend, (u_s, v0, u_s))
    v_end = jax.vmap(f)(u_end)  # the loop scores each point before its step: score the last one too
    better = v_end > bv
    bv, bu = jnp.where(better, v_end, bv), jnp.where(better[:, None], u_end, bu)
    j = jnp.argmax(bv)
    refined, q_ref = bv[j], unc.to_q(bu[j])
    use_ref = refined > top[0]
    worst = jnp.where(use_ref, refined, top[0])
    q_worst = jnp.where(use_ref, q_ref, samples[idx[0]])

    out = {
        "stable_probability": jnp.where(valid, x / n, nan),
        "stable_probability_lower": jnp.where(valid, lo_ci, nan),
        "stable_probability_upper": jnp.where(valid, hi_ci, nan),
        "worst_spectral_abscissa": jnp.where(valid, worst, nan),
    }
    for jf, name in enumerate(unc.fields):
        out[f"worst_{name}"] = jnp.where(valid, q_worst[jf], nan)
    out["robust_margin"] = out["robust_margin_upper"] = nan
    out["stable"] = stable
    out["valid"] = valid
    norms = jnp.asarray(unc.norm(unc.samples))
    return out, jnp.min(jnp.where(stable_s, jnp.inf, norms))


def _with_margin(out, p, loop, unc, opts, mult, up_mc):
    ok, stable = out["valid"], out["stable"]
    c_nom = char_poly(loop, p)
    zero = jnp.zeros((), c_nom.dtype)
    # an unstable design point has margin 0: skip the search (a real branch
    # under lax.map; both sides run under vmap)
    lower, upper = jax.lax.cond(
        stable & ok,
        lambda: _margin(loop, p, unc, mult, opts, c_nom, up_mc),
        lambda: (zero, zero),
    )
    nan = jnp.asarray(jnp.nan, lower.dtype)
    out = dict(out)
    out["robust_margin"] = jnp.where(ok, lower, nan)
    out["robust_margin_upper"] = jnp.where(ok, upper, nan)
    return out


def robust_point(p, loop, unc, opts, mult=None) -> dict[str, jnp.ndarray]:
    """The ``robust`` group's metrics at one design point (scalars; see the
    module docstring). ``unc``: the sweep's
    :class:`~rtobjax.sweeping.uncertainty.Uncertainty`; ``opts``: the group
    options (:data:`DEFAULT_OPTIONS`); ``mult``: the powers of
    :func:`affine_multipliers` (needed when ``opts["margin"]``; NaN margins
    otherwise)."""
    opts = {**DEFAULT_OPTIONS, **opts}
    out, up_mc = _sample_metrics(p, loop, unc, opts)
    return _with_margin(out, p, loop, unc, opts, mult, up_mc) if opts["margin"] else out


def robust_batch(P, loop, unc, opts, mult=None) -> dict[str, jnp.ndarray]:
    """:func:`robust_point` over a batch of design points ``P`` (fields of
    shape (N,)): the samples vectorised over points (``vmap``), the margin
    point by point (``lax.map``), where its searches stop early (measured on
    64 points of the example sweep: 15x less time than under ``vmap``)."""
    opts = {**DEFAULT_OPTIONS, **opts}
    out, up_mc = jax.vmap(lambda p: _sample_metrics(p, loop, unc, opts))(P)
    if not opts["margin"]:
        return out
    return jax.lax.map(lambda a: _with_margin(a[0], a[1], loop, unc, opts, mult, a[2]), (out, P, up_mc))
