"""The closed-form (rigid) path over wide parameter ranges, against 50-digit
references (issue 15, defects 1, 3 and 5).

Ranges (log-uniform, with mismatch): J 1e-6..1, J_n J*(0.5..2), K_tn
K_t*(0.8..1.25), B 1e-4..1, g_d and g_r 1..1e6, K_p 1e-3..1e5; K_env 0,
1e-9..1e-2 or 1e-2..1e6. On commit 29a624d the quartic solver lost the middle
roots of quartics whose roots span ~13 decades or include 0 (a large, two
middle and a tiny root): these tests failed there.

Pole accuracy is measured as the target states it: the error of each root
``r`` of rtobjax's float coefficients against its 50-digit value, relative to
``max(|r|, eps * cond(r) * |r|)`` with ``cond(r) = sum |a_k| |r|^k / |r p'(r)|``
the componentwise condition number (an ill-conditioned root is only
determined that well by float64 coefficients); tolerance 1e-9 (``RTOL_ROOT``).
"""

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from helpers import RTOL_ROOT, log_uniform

import rtobjax as r
from rtobjax.analysis import generic

EPS = np.finfo(float).eps


def _points(n, seed, k_env="wide"):
    rng = np.random.default_rng(seed)
    J = log_uniform(rng, 1e-6, 1.0, n)
    if k_env == "wide":
        K = np.where(rng.random(n) < 0.25, 0.0, log_uniform(rng, 1e-2, 1e6, n))
        K = np.where(rng.random(n) < 0.25, log_uniform(rng, 1e-9, 1e-2, n), K)
    elif k_env == "small":
        K = log_uniform(rng, 1e-9, 1e-2, n)
    else:
        K = np.zeros(n)
    vals = dict(
        J=J,
        J_n=J * log_uniform(rng, 0.5, 2.0, n),
        K_t=np.full(n, 0.135),
        K_tn=0.135 * log_uniform(rng, 0.8, 1.25, n),
        B=log_uniform(rng, 1e-4, 1.0, n),
        B_n=np.zeros(n),
        K_env=K,
        g_d=log_uniform(rng, 1.0, 1e6, n),
        g_r=log_uniform(rng, 1.0, 1e6, n),
        K_p=log_uniform(rng, 1e-3, 1e5, n),
    )
    return r.Params(**{k: jnp.asarray(v, jnp.float64) for k, v in vals.items()})


def _scaled_errors(coeffs, got):
    """Per root of ``coeffs`` (descending, float), the error of the nearest of
    ``got`` relative to ``max(|root|, eps cond |root|)`` (module docstring)."""
    a = [mpmath.mpf(float(x)) for x in coeffs]
    with mpmath.workdps(50):
        ref = mpmath.polyroots(a, maxsteps=400, extraprec=400)
        out = []
        got = list(np.asarray(got, complex))
        for z in sorted(ref, key=lambda z: -abs(z)):
            zc = complex(z)
            k = int(np.argmin([abs(g - zc) for g in got]))
            g = got.pop(k)
            dp = mpmath.polyval([a[i] * (len(a) - 1 - i) for i in range(len(a) - 1)], z)
            num = sum(abs(float(a[len(a) - 1 - k2])) * abs(zc) ** k2 for k2 in range(len(a)))
            den = abs(complex(z * dp))
            cond = num / den if den > 0 else np.inf
            scale = max(abs(zc), EPS * cond * abs(zc)) if np.isfinite(cond) else abs(zc)
            err = abs(g - zc)
            out.append(0.0 if err == 0 else err / scale if scale > 0 else np.inf)
    return out


@pytest.mark.parametrize("k_env", ["wide", "small", "zero"])
def test_poles_against_50_digits(k_env):
    p = _points(300, {"wide": 1, "small": 2, "zero": 3}[k_env], k_env)
    P = np.asarray(r.poles(p))
    C = np.stack([np.asarray(x) for x in r.char_poly(p)], 1)
    worst = max(max(_scaled_errors(C[i], P[i])) for i in range(len(C)))
    assert worst <= RTOL_ROOT, worst


def test_issue_example_point():
    # the issue's example: poles spanning 13 decades (stable; abscissa ~ -1e-6)
    p = r.RIGID.params(J=0.154, J_n=0.0753, K_env=7.3e-8, g_r=2.39e4, K_p=6.2e4, B=0.5, g_d=5.0)
    p = r.Params(*(jnp.float64(v) for v in p))
    a = r.analyze_point(p)
    A = np.asarray(r.closed_loop(r.RIGID, p).A)
    C = [float(x) for x in r.char_poly(p)]
    assert bool(a["stable"]) and not bool(a["marginal"])
    assert float(a["spectral_abscissa"]) < 0
    assert max(_scaled_errors(C, np.asarray(r.poles(p)))) <= RTOL_ROOT
    # and the verdict itself, independently
    assert np.linalg.eigvals(A).real.max() < 0


@pytest.mark.parametrize("k_env", ["wide", "small"])
def test_abscissa_sign_never_contradicts_verdict(k_env):
    # 2e5 points here; the slow test below runs 1e6 per range
    p = _points(200_000, {"wide": 11, "small": 12}[k_env], k_env)
    a = r.analyze(p)
    st, mg = np.asarray(a["stable"], bool), np.asarray(a["marginal"], bool)
    sa = np.asarray(a["spectral_abscissa"])
    bad = ~mg & (st != (sa < 0))
    assert int(bad.sum()) == 0


@pytest.mark.slow
@pytest.mark.parametrize("k_env", ["wide", "small", "zero"])
def test_abscissa_sign_1e6(k_env):
    p = _points(1_000_000, {"wide": 21, "small": 22, "zero": 23}[k_env], k_env)
    a = r.analyze(p)
    st, mg = np.asarray(a["stable"], bool), np.asarray(a["marginal"], bool)
    sa = np.asarray(a["spectral_abscissa"])
    assert int((~mg & (st != (sa < 0))).sum()) == 0


def _one(**kw):
    return r.Params(*(jnp.float64(v) for v in r.RIGID.params(**kw)))


@pytest.mark.parametrize("kw", [{"K_env": 0.0}, {"K_p": 0.0}])
def test_marginal_flags_a_pole_at_zero(kw):
    # K_env = 0 or K_p = 0 puts a pole exactly at s = 0 (a0 = K_p q0 = 0):
    # marginal, and not stable. 29a624d's test skipped a0 and said False.
    p = _one(**kw)
    assert float(r.char_poly(p).a0) == 0.0
    a = r.analyze_point(p)
    assert bool(a["marginal"]) and not bool(a["stable"])
    if "K_p" in kw:
        # the generic path forms a0 = det(-A) from the state matrix: with K_p =
        # 0 it is exactly 0 too; with K_env = 0 it is rounding noise (~1e-16)
        # against a scale of its own size, and not flagged (noted in issue 15)
        g = generic.analyze_point(p, r.RIGID, closed_form=False)
        assert bool(g["marginal"])
    # numpy agrees that a pole sits at 0
    eig = np.linalg.eigvals(np.asarray(r.closed_loop(r.RIGID, p).A))
    assert np.min(np.abs(eig)) < 1e-9 * np.max(np.abs(eig))


def _brute_first_unstable(p, k_max=1e6, n=4000):
    """Least K_p on a log grid (1e-3..k_max) whose numpy eigenvalues have a
    positive real part, bisected to 1e-9 relative."""
    ks = np.logspace(-3, np.log10(k_max), n)

    def unstable(k):
        A = np.asarray(r.closed_loop(r.RIGID, p._replace(K_p=jnp.float64(k))).A)
        return np.linalg.eigvals(A).real.max() > 0

    bad = [unstable(k) for k in ks]
    if bad[0]:
        return 0.0
    if not any(bad):
        return np.inf
    i = int(np.argmax(bad))
    lo, hi = ks[i - 1], ks[i]
    while hi - lo > 1e-10 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
    return 0.5 * (lo + hi)


def test_first_unstable_K_p_when_the_stable_set_has_a_gap():
    # J_n = J (1 - 1e-12): stable up to K_p ~ 2118, then unstable for a
    # long band; far beyond it the tiny mismatch makes large K_p stable again,
    # so the supremum (max_stable_K_p) is inf while a user raising K_p from 0
    # loses stability at 2118 (first_unstable_K_p)
    J = 0.00072
    p = _one(J_n=J * (1 - 1e-12))
    a = r.analyze_point(p)
    assert float(a["max_stable_K_p"]) == np.inf
    ref = _brute_first_unstable(p, k_max=1e5, n=400)
    assert np.isclose(float(a["first_unstable_K_p"]), ref, rtol=1e-8)
    g = generic.analyze_point(p, r.RIGID, closed_form=False)
    assert np.isclose(float(g["first_unstable_K_p"]), ref, rtol=1e-8)


@pytest.mark.slow  # ~35 s; the gap case below runs by default
def test_first_unstable_K_p_random_points():
    rng = np.random.default_rng(5)
    n = 12
    J = log_uniform(rng, 1e-4, 1e-2, n)
    pts = r.Params(
        J=J,
        J_n=J * log_uniform(rng, 0.6, 1.6, n),
        K_t=np.full(n, 0.135),
        K_tn=np.full(n, 0.135),
        B=log_uniform(rng, 1e-3, 0.1, n),
        B_n=np.zeros(n),
        K_env=log_uniform(rng, 1.0, 1e3, n),
        g_d=log_uniform(rng, 30, 3e3, n),
        g_r=log_uniform(rng, 30, 3e3, n),
        K_p=np.ones(n),
    )
    pts = r.Params(*(jnp.asarray(v, jnp.float64) for v in pts))
    got = np.asarray(r.analyze(pts)["first_unstable_K_p"])
    for i in range(n):
        p = jax.tree.map(lambda v, i=i: v[i], pts)
        ref = _brute_first_unstable(p, k_max=1e6, n=300)
        if np.isfinite(ref):
            assert np.isclose(got[i], ref, rtol=1e-7), (i, got[i], ref)
        else:
            assert got[i] > 1e6
