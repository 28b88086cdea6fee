"""Stability analysis against numpy eigenvalues, Routh and the paper."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import RTOL_ROOT, log_uniform, rel_root_error

from rtobjax import Params, analyze, analyze_point, char_poly, max_stable_K_p, poles, routh, state_space
from rtobjax.model import CharPoly, numerator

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

    from rtobjax.stability import _sort6

    for bits in itertools.product([0.0, 1.0], repeat=6):
        out = [float(x) for x in _sort6([jnp.asarray(b) for b in bits])]
        assert out == sorted(bits)
