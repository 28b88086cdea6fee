"""Stability analysis against numpy eigenvalues, Routh and the paper."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import RTOL_ROOT, log_uniform, rel_root_error

from rtobjax import Params, analyze, analyze_point, char_poly, max_stable_K_p, poles, routh, routh_stable, state_space
from rtobjax.loops.rigid.model import CharPoly, char_poly_scaled, numerator

_ss = jax.jit(jax.vmap(lambda q: state_space(q)[0]))


def wide_points(n, seed):
    """Log-uniform over wide ranges, nominal/actual mismatch included."""
    rng = np.random.default_rng(seed)
    J = log_uniform(rng, 1e-5, 1e-1, n)
    K_t = log_uniform(rng, 1e-2, 10.0, n)
    return Params(
        J=J,
        J_n=J * log_uniform(rng, 0.1, 10.0, n),
        K_t=K_t,
        K_tn=K_t * log_uniform(rng, 0.3, 3.0, n),
        B=log_uniform(rng, 1e-4, 1.0, n),
        B_n=np.where(rng.random(n) < 0.5, 0.0, log_uniform(rng, 1e-4, 1.0, n)),
        K_env=log_uniform(rng, 1e-1, 1e5, n),
        g_d=log_uniform(rng, 1.0, 1e4, n),
        g_r=log_uniform(rng, 1.0, 1e4, n),
        K_p=log_uniform(rng, 1e-2, 1e4, n),
    )


def eig_state(p: Params) -> np.ndarray:
    """numpy (LAPACK) eigenvalues of the state matrices, shape (n, 4)."""
    return np.linalg.eigvals(np.asarray(_ss(p)))


def test_stable_agrees_with_numpy_eigenvalues_1e5():
    n = 100_000
    p = wide_points(n, seed=20)
    out = analyze(p)
    ev = eig_state(p)
    st_np = np.max(ev.real, axis=1) < 0
    st = np.asarray(out["stable"])
    marg = np.asarray(out["marginal"])
    assert np.all(np.asarray(out["valid"]))
    # both verdicts occur in quantity
    assert 0.05 < st.mean() < 0.95
    dis = (st != st_np) & ~marg
    assert dis.sum() == 0, np.flatnonzero(dis)[:10]
    assert marg.mean() < 1e-3
    # the division-free fast path (K_tn times the polynomial) agrees as well
    fast = np.asarray(jax.jit(routh_stable)(Params(*(jnp.asarray(v) for v in p))))
    assert ((fast != st_np) & ~marg).sum() == 0


def test_poles_match_numpy_eigenvalues():
    p = wide_points(20_000, seed=21)
    got = np.asarray(poles(p))
    ref = np.array([np.roots(c) for c in np.array(char_poly(p)).T])
    err = np.array([rel_root_error(g, f) for g, f in zip(got, ref, strict=True)])
    assert np.max(err) < RTOL_ROOT, (np.argmax(err), np.max(err))
    # the state matrix gives the same spectrum (state_space vs char_poly, via LAPACK)
    ev = eig_state(p)
    err2 = np.array([rel_root_error(g, f) for g, f in zip(got[:2000], ev[:2000], strict=True)])
    assert np.quantile(err2, 0.99) < 1e-6


def test_spectral_metrics_vs_numpy():
    p = wide_points(5000, seed=22)
    out = analyze(p)
    ev = np.array([np.roots(c) for c in np.array(char_poly(p)).T])
    k = np.argmax(ev.real, axis=1)
    sa = ev.real[np.arange(5000), k]
    scale = np.max(np.abs(ev), axis=1)
    assert np.max(np.abs(np.asarray(out["spectral_abscissa"]) - sa) / scale) < 1e-12
    wn = np.abs(ev[np.arange(5000), k])
    np.testing.assert_allclose(np.asarray(out["natural_frequency"]), wn, rtol=1e-8)
    zeta = np.min(-ev.real / np.abs(ev), axis=1)
    np.testing.assert_allclose(np.asarray(out["damping_ratio"]), zeta, rtol=0, atol=1e-9)


def _stable_routh(p: Params, K):
    return np.asarray(routh(char_poly(p._replace(K_p=K)))[2])


def _stable_eig(p: Params, K):
    return np.max(eig_state(p._replace(K_p=K)).real, axis=1) < 0


def test_max_stable_K_p_just_below_and_above():
    n = 4000
    p = wide_points(n, seed=23)
    m = np.asarray(max_stable_K_p(p))
    fin = np.isfinite(m) & (m > 0)
    assert fin.sum() > 200 and (m == np.inf).sum() > 200
    q = Params(*(np.broadcast_to(np.asarray(v, float), (n,))[fin] for v in p))
    mf = m[fin]
    for f, want in ((1 - 1e-6, True), (1 + 1e-6, False)):
        ok_r = _stable_routh(q, mf * f) == want
        ok_e = _stable_eig(q, mf * f) == want
        # a sign flip of the Hurwitz determinant that numpy must resolve within
        # a 1e-6 relative step of K_p: allow a handful of near-tangent points
        assert ok_r.mean() > 0.999 and ok_e.mean() > 0.995, (ok_r.mean(), ok_e.mean())


def _last_breakpoint(p: Params, k: int) -> float:
    """Largest positive real root of a3, a2, a1 and Delta3 as polynomials in
    K_p, formed with numpy's poly1d arithmetic from char_poly at K_p = 0, 1."""
    c0 = np.array(char_poly(p._replace(K_p=0.0 * p.K_p)))[:, k]
    c1 = np.array(char_poly(p._replace(K_p=1.0 + 0.0 * p.K_p)))[:, k]
    a4, a3, a2, a1, a0 = (np.poly1d([q - c, c]) for c, q in zip(c0, c1, strict=True))
    d3 = a1 * (a3 * a2 - a4 * a1) - a3 * a3 * a0
    r = np.concatenate([np.atleast_1d(x.roots) for x in (a3, a2, a1, d3) if x.order > 0])
    r = r[(np.abs(r.imag) <= 1e-9 * np.abs(r)) & (r.real > 0)].real
    return float(np.max(r, initial=1.0))


def test_max_stable_K_p_inf_and_zero():
    n = 4000
    p = wide_points(n, seed=24)
    # K_env = 0: a0 = 0 for every K_p, never stable (a pole at s = 0); elsewhere
    # every small K_p is stable (Delta3(0) = K_env g_r H2(0) > 0), so 0 needs it
    p = p._replace(K_env=np.where(np.arange(n) % 4 == 0, 0.0, p.K_env))
    m = np.asarray(max_stable_K_p(p))
    assert (m == 0).sum() >= n // 4
    bcast = lambda v: np.broadcast_to(np.asarray(v, float), (n,))  # noqa: E731
    inf = m == np.inf
    q = Params(*(bcast(v)[inf] for v in p))
    # inf = the supremum: stable for every K_p beyond the last breakpoint. The
    # stable set can be disconnected (stable, unstable, stable again as K_p
    # grows), so check far beyond all breakpoints, not at a moderate K_p
    Kb = np.array([10.0 * _last_breakpoint(q, k) for k in range(inf.sum())])
    assert np.all(_stable_routh(q, Kb))
    assert np.mean(_stable_eig(q, Kb)) > 0.99
    zero = m == 0
    q = Params(*(bcast(v)[zero] for v in p))
    for K in np.geomspace(1e-6, 1e9, 31):
        assert not np.any(_stable_routh(q, np.full(zero.sum(), K)))


def test_max_stable_K_p_scan_agrees():
    # independent of the breakpoints: the last stable K_p on a dense log grid
    n = 500
    p = wide_points(n, seed=25)
    m = np.asarray(max_stable_K_p(p))
    K = np.geomspace(1e-4, 1e10, 4000)
    st = np.stack([_stable_routh(p, np.full(n, k)) for k in K])
    last = np.where(st.any(0), K[::-1][np.argmax(st[::-1], 0)], 0.0)
    last = np.where(st[-1], np.inf, last)
    fin = np.isfinite(m) & (m > 1e-4) & (m < 1e10)
    # grid resolution: consecutive points differ by 0.83 %
    np.testing.assert_allclose(last[fin], m[fin], rtol=1e-2)
    # stable at the grid's end: the supremum lies beyond it
    assert np.all(m[st[-1]] >= 1e10)


def test_minimum_phase_vs_numpy_numerator_roots():
    p = wide_points(5000, seed=26)
    out = np.asarray(analyze(p)["minimum_phase"])
    num = np.array(numerator(p)).T
    ref = np.array([np.all(np.roots(np.trim_zeros(c, "f")).real < 0) for c in num])
    assert np.all(out == ref)
    # nominal = actual: the numerator is (s + g_d)(B s + K_env) K_p J g_r: minimum phase
    q = Params.preset("soft", K_p=400.0, g_d=np.geomspace(1, 1e4, 20))
    assert np.all(np.asarray(analyze(q)["minimum_phase"]))


def test_paper_criterion_insufficient_on_paper_parameters():
    # the paper's Fig. 4(e): soft environment, J = 0.0072, K_p = 400, g_d x g_r plane
    g = np.geomspace(10, 3000, 60)
    gd, gr = np.meshgrid(g, g)
    p = Params.preset("soft", J=0.0072, K_p=400.0, g_d=gd, g_r=gr)
    out = analyze(p)
    ev = eig_state(Params(*(np.broadcast_to(np.asarray(v, float), gd.shape).ravel() for v in p)))
    rhp = np.max(ev.real, axis=1).reshape(gd.shape) > 0
    f1pos = np.asarray(out["f1"]) > 0
    both = f1pos & rhp
    assert both.sum() > 0.3 * both.size  # most of the plane, as the note says
    np.testing.assert_array_equal(np.asarray(out["stable_paper"]), f1pos)
    assert not np.any(np.asarray(out["stable"])[both])
    # there, the missing condition is c1 < 0
    assert np.all(np.asarray(out["routh_c1"])[both] < 0)


def test_routh_matches_hurwitz_definition():
    c = CharPoly(*(jnp.asarray(x) for x in (1.0, 10.0, 35.0, 50.0, 24.0)))  # roots -1..-4
    f1, c1, st, paper, _ = routh(c)
    assert float(f1) == pytest.approx((10 * 35 - 50) / 10)
    assert float(c1) == pytest.approx((30 * 50 - 10 * 24) / 30)
    assert bool(st) and bool(paper)


def test_char_poly_scaled_is_K_tn_times_char_poly():
    p = wide_points(20_000, seed=31)
    a = char_poly(p)
    b = char_poly_scaled(p)
    K_tn = np.asarray(p.K_tn)
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        x, y = np.asarray(x) * K_tn, np.asarray(y)
        # the mismatch ratios here are 0.1..10, so J - kappa J_n does not cancel
        # to a few digits and the two roundings agree to ~1e-15 relative
        assert np.all(np.abs(x - y) <= 1e-12 * np.maximum(np.abs(x), np.abs(y)) + 1e-300), k
    # nominal = actual: the mismatch terms vanish exactly in both forms
    q = Params.preset("hard", K_p=np.geomspace(1.0, 1e3, 5))
    for x, y in zip(char_poly(q), char_poly_scaled(q), strict=True):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x) * q.K_tn, rtol=1e-14)


# ---- bad input ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "field,value",
    [
        ("J", 0.0),
        ("J", -1e-3),
        ("J_n", 0.0),
        ("K_t", -0.1),
        ("K_tn", 0.0),
        ("g_d", 0.0),
        ("g_r", -5.0),
        ("K_env", np.nan),
        ("K_p", np.nan),
        ("B", -0.01),
    ],
)
def test_bad_input_raises_naming_field(field, value):
    with pytest.raises(ValueError, match=field):
        analyze(Params(**{field: value}))
    with pytest.raises(ValueError, match=field):
        poles(Params(**{field: np.array([1.0, value])}))


def test_bad_value_inside_an_array_field_names_it():
    # analyze checks values through the kernel's own `valid` flag, then names
    # the field; one bad entry among many good ones must still raise
    k = np.full(40000, 400.0)
    k[31234] = -1.0
    with pytest.raises(ValueError, match="K_p"):
        analyze(Params.preset("hard", K_p=k))
    with pytest.raises(ValueError, match="not a number"):
        analyze(Params.preset("hard", K_p="x"))


def test_analyze_blocks_and_caller_jit_agree_with_the_point_kernel():
    # analyze runs in BLOCK-point blocks (the last one overlapping), with
    # scalar fields left 0-d, and plain when called inside a caller's jit;
    # each must equal vmap(analyze_point) on fully broadcast arrays. Not bit
    # for bit: the kernels compile differently (fusion, vector width, FMA
    # contraction), ~1 ulp per operation; the verdicts must agree off the
    # marginal band, the values to RTOL_ROOT (damping ratios near 0 absolute)
    from rtobjax.loops.rigid.stability import BLOCK

    rng = np.random.default_rng(11)
    n = 2 * BLOCK + 123
    p = Params.preset("hard", J=10 ** rng.uniform(-4, -2, n), K_p=10 ** rng.uniform(-1, 4, n), g_d=300.0)
    full = Params(*(jnp.broadcast_to(jnp.asarray(v, float), (n,)) for v in p))
    want = jax.jit(jax.vmap(analyze_point))(full)
    got = analyze(p)
    traced = jax.jit(lambda q: analyze(q))(full)
    firm = ~np.asarray(want["marginal"])
    assert firm.sum() > n // 2
    # the blocked path against an independent reference too: numpy's
    # eigenvalues of the companion matrices (what np.roots computes), with
    # test_spectral_metrics_vs_numpy's tolerance, and of the state matrices
    c = np.array(char_poly(full)).T
    comp = np.zeros((n, 4, 4))
    comp[:, 0, :] = -c[:, 1:] / c[:, :1]
    comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
    ev = np.linalg.eigvals(comp)
    sa = ev.real.max(axis=1)
    assert np.max(np.abs(np.asarray(got["spectral_abscissa"]) - sa) / np.abs(ev).max(axis=1)) < 1e-12
    np.testing.assert_array_equal(np.asarray(got["stable"])[firm], _eig_stable_at(full, full.K_p)[firm])
    for out in (got, traced):
        for k, w in want.items():
            g, w = np.asarray(out[k]), np.asarray(w)
            if w.dtype == bool:
                np.testing.assert_array_equal(g[firm], w[firm], err_msg=k)
            else:
                np.testing.assert_allclose(g, w, rtol=RTOL_ROOT, atol=1e-12 if k == "damping_ratio" else 0, err_msg=k)


def test_calls_up_to_a_block_share_one_compiled_kernel():
    # every call of at most BLOCK points is padded to one block, whichever
    # fields vary: one compiled program (a new batch size used to cost a
    # 2-5 s compile); the values are those of a large call (the unpadded
    # path) at the same points, and the poles numpy's eigenvalues
    from rtobjax.loops.rigid.stability import BLOCK, _analyze_jit, _poles_flat

    rng = np.random.default_rng(5)
    n = BLOCK + 77
    big = Params.preset("soft", J=10 ** rng.uniform(-4, -2, n), g_d=10 ** rng.uniform(1, 4, n), g_r=300.0)
    ref = analyze(big)
    kernel = _analyze_jit(jax.default_backend())
    analyze(Params.preset("soft", J=0.0072)), poles(Params.preset("soft", J=0.0072))
    before = kernel._cache_size(), _poles_flat._cache_size()
    for m in (1, 3, 250, BLOCK):
        sub = Params(*(v[:m] if np.ndim(v) else v for v in big))
        got = analyze(sub)
        for k, w in ref.items():
            g, w = np.asarray(got[k]), np.asarray(w)[:m]
            assert g.shape == (m,), k
            if w.dtype == bool:  # (off the marginal band: the programs may round differently)
                firm = ~np.asarray(ref["marginal"])[:m]
                np.testing.assert_array_equal(g[firm], w[firm], err_msg=k)
            else:
                np.testing.assert_allclose(g, w, rtol=RTOL_ROOT, atol=1e-12 if k == "damping_ratio" else 0, err_msg=k)
        pol = np.asarray(poles(sub))
        full = Params(*(jnp.broadcast_to(jnp.asarray(v, float), (m,)) for v in sub))
        A = np.asarray(jax.vmap(lambda q: state_space(q)[0])(full))
        for i in np.unique(np.linspace(0, m - 1, 20).astype(int)):
            assert rel_root_error(pol[i], np.linalg.eigvals(A[i])) < RTOL_ROOT, (m, i)
        # a field that varies in one call and is fixed in the next
        analyze(Params.preset("hard", K_p=np.linspace(1, 400, m)))
    assert (kernel._cache_size(), _poles_flat._cache_size()) == before


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset"):
        Params.preset("squishy")


def test_traced_bad_points_are_invalid_nan():
    p = Params(J=jnp.array([0.00072, -1.0, 0.0, jnp.nan]), K_p=400.0)
    p = Params(*(jnp.broadcast_to(jnp.asarray(v, float), (4,)) for v in p))
    out = jax.jit(jax.vmap(analyze_point))(p)
    assert np.asarray(out["valid"]).tolist() == [True, False, False, False]
    for k, v in out.items():
        v = np.asarray(v)
        if v.dtype == bool:
            assert not np.any(v[1:]) or k == "valid"
        else:
            assert np.all(np.isnan(v[1:])), k
            assert np.isfinite(v[0]) or k == "max_stable_K_p", k


def test_sort_network_zero_one_principle():
    import itertools

    from rtobjax.loops.rigid.stability import _sort3

    for bits in itertools.product([0.0, 1.0], repeat=3):
        out = [float(x) for x in _sort3([jnp.asarray(b) for b in bits])]
        assert out == sorted(bits)


# ---- max_stable_K_p with a tiny nominal/actual mismatch (regression) ----------------
#
# A relative mismatch of 1e-16..1e-3 in J_n, K_tn or B_n makes dJ = J - kappa J_n
# (or dB) tiny but nonzero: the leading coefficients of a3(K_p) and Delta3(K_p)
# become tiny, with breakpoints at K_p ~ 1e13..1e23 far from the others. The
# closed-form cubic lost the moderate roots of Delta3 there and max_stable_K_p
# returned 0 at points stable up to K_p ~ 3300.

_MISMATCH = (1e-16, 2.2e-16, 1e-14, 1e-12, 1e-9, 1e-6, 1e-3)


def tiny_mismatch_points():
    rows = []
    for preset in ("soft", "medium", "hard", "hardest"):
        base = Params.preset(preset)
        for J in (0.00072, 0.0072):
            for g in ((10.0, 10.0), (300.0, 30.0), (1000.0, 3000.0)):
                for rel in _MISMATCH:
                    for sign in (1.0, -1.0):
                        d = 1.0 + sign * rel
                        for field in ("J_n", "K_tn", "B_n"):
                            kw = dict(J=J, J_n=J, K_tn=float(base.K_t), B_n=0.0, g_d=g[0], g_r=g[1], K_p=400.0)
                            kw[field] = {"J_n": J, "K_tn": float(base.K_t), "B_n": float(base.B)}[field] * d
                            rows.append(Params.preset(preset, **kw))
    return Params(*(np.array([float(getattr(r, f)) for r in rows]) for f in Params._fields))


def _eig_stable_at(p: Params, K):
    return np.max(eig_state(p._replace(K_p=np.asarray(K, float))).real, axis=1) < 0


def _exact_stable(p: Params, K: float) -> bool:
    """Routh-Hurwitz in exact rational arithmetic (the float inputs are exact
    rationals) on J det(sI - A) = D0(s) + N(s) of rtobjax.loops.rigid.model's docstring,
    written out here independently of char_poly_kp."""
    from fractions import Fraction as F

    J, J_n, K_t, K_tn, B, B_n, K_env, g_d, g_r = (F(float(getattr(p, f))) for f in Params._fields[:9])
    K = F(float(K))
    kap = K_t / K_tn
    dJ, dB = J - kap * J_n, B - kap * B_n
    w = K * J_n * g_r
    a4 = J
    a3 = B + J * g_r + kap * J_n * g_d + w * dJ
    a2 = B * g_r + kap * J_n * g_d * g_r + K_env + w * (dB + g_d * dJ)
    a1 = K_env * g_r + w * (g_d * dB + K_env)
    a0 = w * g_d * K_env
    H2 = a3 * a2 - a4 * a1
    D3 = a1 * H2 - a3 * a3 * a0
    return min(a3, a2, a1, a0, H2, D3) > 0


def test_max_stable_K_p_tiny_mismatch_reported_cases():
    # the reported reproduction: 3318.69 at J_n == J and at 1.01 J, and (was 0)
    # the same to ~1e-6 at J_n = J (1 + 2e-16 .. 1e-6)
    want = float(analyze(Params.preset("hard", K_p=400.0, g_d=10.0, g_r=10.0))["max_stable_K_p"])
    assert want == pytest.approx(3318.694, rel=1e-6)
    for jn in (0.0007200000000000002, 0.00072 * (1 + 1e-9), 0.00072 * (1 + 1e-6)):
        r = analyze(Params.preset("hard", J=0.00072, J_n=jn, K_p=400.0, g_d=10.0, g_r=10.0))
        assert bool(r["stable"])
        assert float(r["max_stable_K_p"]) == pytest.approx(want, rel=1e-5), jn


def test_max_stable_K_p_tiny_mismatch_vs_numpy_eigenvalues():
    p = tiny_mismatch_points()
    n = p.J.shape[0]
    m = np.asarray(max_stable_K_p(p))
    st = np.asarray(analyze(p)["stable"])
    ev_st = _eig_stable_at(p, p.K_p)
    assert np.array_equal(st, ev_st)
    assert np.all(m[st] >= 400.0)
    # just below / above a finite answer, by numpy eigenvalues of the state matrix
    fin = np.isfinite(m) & (m > 0)
    assert fin.sum() > n // 2
    # (numpy's eigenvalues only where K_p is moderate: beyond ~1e10 the state
    # matrix's entries span ~30 decades and LAPACK's verdict is noise; there,
    # and everywhere, exact rational Routh-Hurwitz is the reference)
    mod = fin & (m < 1e8)
    assert mod.sum() > n // 4
    q = Params(*(v[mod] for v in p))
    assert np.all(_eig_stable_at(q, m[mod] * (1 - 1e-6)))
    assert np.all(~_eig_stable_at(q, m[mod] * (1 + 1e-6)))
    # A breakpoint from a tiny dJ = J - kappa J_n (or dB) sits at K_p ~ 1/dJ, and
    # dJ formed in float64 carries a relative error ~eps/rel: the exact check
    # applies where that is below the 1e-6 step (rel >= 1e-9) or K_p is moderate
    rel = np.maximum.reduce(
        [np.abs(p.J_n / p.J - 1), np.abs(p.K_tn / p.K_t - 1), np.where(p.B_n == 0, 0.0, np.abs(p.B_n / p.B - 1))]
    )
    chk = fin & ((rel >= 1e-9) | (m < 1e8))
    assert (chk & (m > 1e10)).sum() >= 1  # a far breakpoint is among them
    for i in np.flatnonzero(chk):
        pi = Params(*(float(v[i]) for v in p))
        assert _exact_stable(pi, m[i] * (1 - 1e-6)) and not _exact_stable(pi, m[i] * (1 + 1e-6)), i
    # unresolved mismatch (rel < 1e-9, answer > 1e8): still stable far beyond
    # every physical K_p, exactly as with nominal = actual
    for i in np.flatnonzero(fin & ~chk):
        assert m[i] > 1e8 and _exact_stable(Params(*(float(v[i]) for v in p)), 1e8), i
    # dense scan with numpy: the last stable K_p on a log grid
    K = np.geomspace(1e-2, 1e9, 600)  # 4.3 % steps
    reps = Params(*(np.repeat(v, K.size) for v in p))
    scan = _eig_stable_at(reps, np.tile(K, n)).reshape(n, K.size)
    last = np.where(scan.any(1), K[::-1][np.argmax(scan[:, ::-1], 1)], 0.0)
    inside = np.isfinite(m) & (m > 1e-2) & (m < 1e9) & ~scan[:, -1]
    np.testing.assert_allclose(last[inside], m[inside], rtol=5e-2)
    # stable at the grid's end: the supremum lies beyond it
    assert np.all(m[scan[:, -1]] >= 1e9)
    # nominal = actual: where the tiny-mismatch answer is moderate it is that of
    # J_n = J (the stable set beyond ~1/dJ may differ: J_n < J can be stable
    # again there, which makes the supremum inf)
    exact = np.asarray(max_stable_K_p(p._replace(J_n=p.J)))
    sel = (np.abs(p.J_n / p.J - 1) <= 1e-9) & (p.J_n != p.J) & (m < 1e8)
    assert sel.sum() > 50
    np.testing.assert_allclose(m[sel], exact[sel], rtol=1e-6)


def test_max_stable_K_p_dB_zero_exactly():
    # B_n = B and K_tn = K_t (dB = 0 exactly) with a tiny dJ: Delta3's leading
    # coefficient is exactly 0, so no spurious far breakpoint may appear, jitted
    # or not; every answer, inf included, against exact rational Routh-Hurwitz
    rng = np.random.default_rng(77)
    n = 400
    p = wide_points(n, seed=78)
    rel = log_uniform(rng, 1e-12, 1e-6, n) * rng.choice([-1.0, 1.0], n)
    p = p._replace(K_tn=p.K_t, B_n=p.B, J_n=p.J * (1 + rel))
    eager = np.asarray(max_stable_K_p(p))
    jitted = np.asarray(jax.jit(max_stable_K_p)(Params(*(jnp.asarray(v) for v in p))))
    np.testing.assert_array_equal(np.isinf(eager), np.isinf(jitted))
    for i in range(0, n, 5):
        pi = Params(*(float(v[i]) for v in p))
        m = float(jitted[i])
        if np.isinf(m):  # stable for every large K_p: check far out
            assert _exact_stable(pi, 1e30), i
        elif m > 0:
            assert _exact_stable(pi, m * (1 - 1e-6)) and not _exact_stable(pi, m * (1 + 1e-6)), i


def _tiny_mismatch_wide(n, seed):
    p = wide_points(n, seed)
    rng = np.random.default_rng(seed + 1000)
    rel = log_uniform(rng, 1e-16, 1e-3, n) * rng.choice([-1.0, 1.0], n)
    which = rng.integers(0, 3, n)
    return p._replace(
        J_n=np.where(which == 0, p.J * (1 + rel), p.J),
        K_tn=np.where(which == 1, p.K_t * (1 + rel), p.K_t),
        B_n=np.where(which == 2, p.B * (1 + rel), np.where(rng.random(n) < 0.5, 0.0, p.B)),
    )


def test_max_stable_K_p_random_tiny_mismatch_just_below_and_above():
    n = 4000
    p = _tiny_mismatch_wide(n, seed=30)
    m = np.asarray(max_stable_K_p(p))
    fin = np.isfinite(m) & (m > 0)
    assert fin.sum() > 500
    mod = fin & (m < 1e8)  # numpy's eigenvalues are reliable there
    q = Params(*(np.asarray(v)[mod] for v in p))
    ok_b = _eig_stable_at(q, m[mod] * (1 - 1e-6))
    ok_a = ~_eig_stable_at(q, m[mod] * (1 + 1e-6))
    # as in test_max_stable_K_p_just_below_and_above: a few near-tangent points
    assert ok_b.mean() > 0.995 and ok_a.mean() > 0.995, (ok_b.mean(), ok_a.mean())
    # exact rational Routh-Hurwitz wherever the mismatch is resolved in float64
    rel = np.maximum.reduce(
        [np.abs(p.J_n / p.J - 1), np.abs(p.K_tn / p.K_t - 1), np.abs(p.B_n / p.B - 1) * (p.B_n != 0)]
    )
    chk = fin & ((rel >= 1e-9) | (m < 1e8))
    ok = [
        _exact_stable(pi, m[i] * (1 - 1e-6)) and not _exact_stable(pi, m[i] * (1 + 1e-6))
        for i in np.flatnonzero(chk)
        for pi in [Params(*(float(np.broadcast_to(v, (n,))[i]) for v in p))]
    ]
    assert np.mean(ok) > 0.999, np.mean(ok)


def test_max_stable_K_p_at_least_K_p_where_stable_1e5():
    # invariant: stable at the point's own K_p implies max_stable_K_p >= K_p
    n = 100_000
    half = n // 2
    p1, p2 = wide_points(half, seed=31), _tiny_mismatch_wide(n - half, seed=32)
    p = Params(
        *(
            np.concatenate(
                [np.broadcast_to(np.asarray(a, float), (half,)), np.broadcast_to(np.asarray(b, float), (n - half,))]
            )
            for a, b in zip(p1, p2)
        )
    )
    out = analyze(p)
    st = np.asarray(out["stable"])
    m = np.asarray(out["max_stable_K_p"])
    assert st.mean() > 0.05
    bad = st & ~(m >= p.K_p)
    assert bad.sum() == 0, (np.flatnonzero(bad)[:10], m[bad][:5], p.K_p[bad][:5])
