"""The ``robust`` group against independent references: Monte Carlo with
numpy eigenvalues of a hand-built closed-loop matrix, brute-force robust
margins (rays and pattern search over the box surface, numpy eigenvalues),
the Wilson interval of scipy, and the worst case on a dense grid.

Tolerances: the certified lower bound must lie below every brute-force
unstable member (exactly: it is a proof), and the brute-force margin below
the reported upper bound up to its own bisection resolution (2^-32 of the cap);
the gap tolerance is the group's ``gap`` option (1e-3 relative), met on
>= 99 % of the finite margins."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtobjax.analysis import robust as R
from rtobjax.sweeping.spec import parse_sweep

SWEEP = """
[sweep]
metrics = ["robust"]
[params]
K_env = 100
B = 0.01
J = 0.00072
K_p = 400
g_d = {{ geomspace = [10, 10000, 3] }}
g_r = {{ geomspace = [10, 10000, 3] }}
[uncertainty]
samples = {n}
seed = {seed}
K_env = {{ loguniform = [10, 1000] }}
B = {{ uniform = [0.005, 0.05] }}
J = {{ relative = 0.2 }}
"""

J_N = 0.00072


def _spec(n=2000, seed=0):
    return parse_sweep(SWEEP.format(n=n, seed=seed))


def rigid_A(J, B, K_env, K_p, g_d, g_r, J_n=J_N, K_t=0.135, K_tn=0.135, B_n=0.0):
    """Closed-loop matrix of the paper's loop (states theta, omega, x_d, x_r),
    written from its equations (rtobjax.loops.rigid docstring), numpy, batched."""
    J, B, K_env, K_p, g_d, g_r = np.broadcast_arrays(*(np.asarray(x, float) for x in (J, B, K_env, K_p, g_d, g_r)))
    a_w = (J_n**2 * K_p * g_r - J_n * g_d) / K_tn
    a_d = np.full_like(J, 1 / K_tn)
    a_r = -J_n * K_p / K_tn
    z = np.zeros_like(J)
    A = np.stack(
        [
            np.stack([z, 1 + z, z, z], -1),
            np.stack([-K_env / J, (K_t * a_w - B) / J, K_t * a_d / J, K_t * a_r / J], -1),
            np.stack([z, g_d * (K_tn * a_w + J_n * g_d), g_d * (K_tn * a_d - 1), g_d * K_tn * a_r], -1),
            np.stack([z, g_r * (K_tn * a_w + J_n * g_r - B_n), g_r * K_tn * a_d, g_r * (K_tn * a_r - 1)], -1),
        ],
        -2,
    )
    return A


def sa_np(q, K_p, g_d, g_r):
    """Spectral abscissa of members ``q`` (..., 3: K_env, B, J) at one design."""
    A = rigid_A(q[..., 2], q[..., 1], q[..., 0], K_p, g_d, g_r)
    return np.linalg.eigvals(A).real.max(axis=-1)


@pytest.fixture(scope="module")
def spec():
    return _spec()


def _designs(n, seed):
    rng = np.random.default_rng(seed)
    g_d = np.exp(rng.uniform(np.log(10), np.log(1e4), n))
    g_r = np.exp(rng.uniform(np.log(10), np.log(1e4), n))
    K_p = np.exp(rng.uniform(np.log(100), np.log(1000), n))
    return K_p, g_d, g_r


def _batch(spec, K_p, g_d, g_r, opts=None):
    loop, unc = spec.loop, spec.uncertainty
    P = loop.params(K_env=100.0, B=0.01, J=J_N, K_p=K_p, g_d=g_d, g_r=g_r)
    P = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, float), np.shape(g_d)), P)
    out = jax.jit(lambda P: R.robust_batch(P, loop, unc, opts or {}, mult=unc.mult))(P)
    return {k: np.asarray(v) for k, v in out.items()}


def test_hand_matrix_matches_the_loop(spec):
    """The test's own matrix has the loop's characteristic polynomial."""
    from rtobjax.analysis.generic import char_poly

    q = spec.uncertainty.samples[:5]
    for K_env, B, J in q:
        A = rigid_A(J, B, K_env, 400.0, 300.0, 50.0)
        c = np.asarray(char_poly(spec.loop, spec.loop.params(K_env=K_env, B=B, J=J, J_n=J_N, K_p=400.0, g_d=300.0,
                                                              g_r=50.0)))  # fmt: skip
        np.testing.assert_allclose(np.poly(A), c / c[0], rtol=1e-9)


def test_samples_follow_their_distributions(spec):
    unc = spec.uncertainty
    q = unc.samples
    assert q.shape == (2000, 3) and unc.fields == ("K_env", "B", "J")
    assert q[:, 0].min() >= 10 and q[:, 0].max() <= 1000
    assert abs(np.mean(np.log10(q[:, 0])) - 2.0) < 0.05  # log-uniform on 1..3 decades
    assert q[:, 1].min() >= 0.005 and q[:, 1].max() <= 0.05
    assert abs(q[:, 1].mean() - 0.0275) < 0.001
    assert np.all(np.abs(q[:, 2] / J_N - 1) <= 0.2)
    np.testing.assert_array_equal(q, _spec().uncertainty.samples)  # same seed, same draw
    assert not np.array_equal(q, _spec(seed=1).uncertainty.samples)
    # design values and box: K_env's box scales in ratios, B's linearly, capped at B >= 0
    assert unc.k_cap == pytest.approx(2.0)
    lo, hi = unc.box(0.5)
    np.testing.assert_allclose(lo, [100 / 10**0.5, 0.0075, J_N * 0.9])
    np.testing.assert_allclose(hi, [100 * 10**0.5, 0.03, J_N * 1.1])
    np.testing.assert_allclose(unc.norm(np.stack([lo, hi])), [0.5, 0.5])


def test_truncated_normal_stays_in_bound():
    s = SWEEP.format(n=4000, seed=3).replace("J = { relative = 0.2 }", "J = { normal = [0.00072, 0.0004] }")
    q = parse_sweep(s).uncertainty.samples[:, 2]
    assert q.min() > 0
    # the normal truncated to J > 0 (mean 1.8 sd above the bound): mean of the truncated law
    from scipy.stats import truncnorm

    ref = truncnorm(-0.00072 / 0.0004, np.inf, loc=0.00072, scale=0.0004)
    assert abs(q.mean() - ref.mean()) < 4 * ref.std() / np.sqrt(q.size)


def test_wilson_interval_matches_scipy():
    from scipy.stats import binomtest

    for x, n in [(0, 50), (3, 50), (25, 50), (50, 50), (9990, 10000), (1, 7)]:
        lo, hi = R.wilson(jnp.float64(x), n)
        ci = binomtest(x, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert float(lo) == pytest.approx(ci.low, abs=1e-12) and float(hi) == pytest.approx(ci.high, abs=1e-12)


def _sampler(rng, n):
    """Independent draws of the sweep's uncertainty (numpy, its own code)."""
    K_env = 10 ** rng.uniform(1, 3, n)
    B = rng.uniform(0.005, 0.05, n)
    J = J_N * rng.uniform(0.8, 1.2, n)
    return np.stack([K_env, B, J], -1)


@pytest.mark.heavy
def test_stable_probability_against_independent_monte_carlo(spec):
    """On 24 design points near the stability boundary, an independent Monte
    Carlo of 40,000 numpy eigenvalue draws lies inside rtobjax's 95 % Wilson
    interval (2,000 samples) at the interval's rate: at least 20 of 24 (the
    chance of fewer at a true 95 % coverage, counting the reference's own
    noise, is below 1 %)."""
    g_d = np.geomspace(200, 3000, 24)
    g_r = np.full(24, 40.0)
    K_p = np.full(24, 400.0)
    out = _batch(spec, K_p, g_d, g_r, {"margin": False})
    rng = np.random.default_rng(12345)
    inside = 0
    probs = []
    for i in range(24):
        q = _sampler(rng, 40000)
        p_ref = float(np.mean(sa_np(q, K_p[i], g_d[i], g_r[i]) < 0))
        probs.append(p_ref)
        inside += out["stable_probability_lower"][i] <= p_ref <= out["stable_probability_upper"][i]
    probs = np.array(probs)
    assert np.sum((probs > 0.02) & (probs < 0.98)) >= 6  # the points do test fractional probabilities
    assert inside >= 20, (inside, probs, out["stable_probability"])
    # the group's own samples counted with numpy eigenvalues: the same count (away from the boundary)
    q = spec.uncertainty.samples
    for i in (3, 12, 20):
        sa = sa_np(q, K_p[i], g_d[i], g_r[i])
        clear = np.abs(sa) > 1e-6 * np.abs(
            np.linalg.eigvals(rigid_A(q[:, 2], q[:, 1], q[:, 0], K_p[i], g_d[i], g_r[i]))
        ).max(-1)
        frac = np.mean(sa < 0)
        assert out["stable_probability"][i] == pytest.approx(frac, abs=np.mean(~clear) + 1e-12)


def test_worst_case_against_samples_and_a_dense_grid(spec):
    K_p, g_d, g_r = _designs(12, 7)
    out = _batch(spec, K_p, g_d, g_r, {"margin": False})
    unc = spec.uncertainty
    lo, hi = unc.box(1.0)
    u = np.linspace(0, 1, 15)
    G = np.stack(np.meshgrid(*[lo[j] * (hi[j] / lo[j]) ** u if unc.log[j] else lo[j] + u * (hi[j] - lo[j])
                               for j in range(3)], indexing="ij"), -1).reshape(-1, 3)  # fmt: skip
    for i in range(12):
        w = out["worst_spectral_abscissa"][i]
        q = np.array([out["worst_K_env"][i], out["worst_B"][i], out["worst_J"][i]])
        assert np.all(q >= lo * (1 - 1e-12)) and np.all(q <= hi * (1 + 1e-12))
        # the reported member reaches the reported value (numpy eigenvalues)
        assert sa_np(q, K_p[i], g_d[i], g_r[i]) == pytest.approx(w, rel=1e-7, abs=1e-9)
        # at least the worst sample, and the dense grid's worst to 1e-3 of the poles' scale
        assert w >= sa_np(unc.samples, K_p[i], g_d[i], g_r[i]).max() - 1e-9 * abs(w)
        gmax = sa_np(G, K_p[i], g_d[i], g_r[i]).max()
        assert w >= gmax - 1e-3 * max(abs(gmax), 1.0), (i, w, gmax)


def _first_crossing(designs, D, cap, steps=24, bisect=32):
    """Per design (K_p, g_d, g_r), each (N,), and direction ``D`` ((n, 3), or
    (N, n, 3) per design) on the unit-box surface: the least t in (0, cap]
    where the member t D is unstable (numpy eigenvalues), located by a march
    of ``steps`` points and bisection; inf if the march finds none."""
    unc = _spec(10).uncertainty
    K_p, g_d, g_r = (x[:, None] for x in designs)
    D = np.broadcast_to(D, (len(K_p),) + np.shape(D)[-2:])

    def unstable(t):  # t: (N, n)
        q = np.asarray(unc.to_q(jnp.asarray(t[..., None] * D)))
        return sa_np(q, K_p, g_d, g_r) >= 0

    ts = np.linspace(0, cap, steps + 1)[1:]
    un = np.stack([unstable(np.full(D.shape[:2], t)) for t in ts])  # (steps, N, n)
    has = un.any(0)
    first = np.argmax(un, 0)
    a = np.where(first > 0, ts[np.maximum(first - 1, 0)], 0.0)
    b = ts[first]
    for _ in range(bisect):
        mid = 0.5 * (a + b)
        u = unstable(mid)
        a, b = np.where(u, a, mid), np.where(u, mid, b)
    return np.where(has, b, np.inf)


@pytest.mark.slow  # ~45 s
def test_robust_margin_against_brute_force(spec):
    """>= 200 random designs with a finite margin: the brute-force margin
    (rays through every vertex, edge and face centre of the box and 150
    random surface directions, then a pattern search over the surface) is
    >= the certified lower bound every time and <= the upper bound (to its
    bisection resolution); the gap is <= 1e-3 on >= 99 % of them."""
    K_p, g_d, g_r = _designs(900, 11)
    out = _batch(spec, K_p, g_d, g_r)
    lo, up = out["robust_margin"], out["robust_margin_upper"]
    nominal = sa_np(np.array([100.0, 0.01, J_N]), K_p, g_d, g_r) < 0
    np.testing.assert_array_equal(nominal, out["stable"].astype(bool))
    assert np.all(lo[~nominal] == 0) and np.all(up[~nominal] == 0)
    sel = np.flatnonzero(nominal & np.isfinite(up))
    assert sel.size >= 200, sel.size
    sel = sel[:240]
    cap = min(R.DEFAULT_OPTIONS["max_margin"], spec.uncertainty.k_cap)
    rng = np.random.default_rng(5)
    S = np.array(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij")).reshape(3, -1).T
    S = S[np.abs(S).max(1) > 0].astype(float)
    Rn = rng.uniform(-1, 1, (150, 3))
    Rn[np.arange(150), rng.integers(0, 3, 150)] = rng.choice([-1.0, 1.0], 150)
    D = np.concatenate([S, Rn])
    des = (K_p[sel], g_d[sel], g_r[sel])
    T = _first_crossing(des, D, cap)
    best = T.min(1)
    d = D[T.argmin(1)]  # (N, 3): pattern search on the surface from the best ray
    for step in [0.2, 0.1, 0.05, 0.02, 0.01, 0.005, 0.002, 0.001, 5e-4, 2e-4]:
        for j in range(3):
            for sgn in (-1, 1):
                cand = d.copy()
                cand[:, j] += sgn * step
                cand = cand / np.abs(cand).max(1, keepdims=True)
                t = _first_crossing(des, cand[:, None, :], cap)[:, 0]
                better = t < best
                best = np.where(better, t, best)
                d = np.where(better[:, None], cand, d)
    lo_s, up_s = lo[sel], up[sel]
    assert np.all(lo_s <= best * (1 + 1e-12)), np.flatnonzero(lo_s > best)
    res = cap * 2.0**-30
    assert np.all(best <= up_s + res), [(lo_s[i], up_s[i], best[i]) for i in np.flatnonzero(best > up_s + res)]
    gap = (up_s - lo_s) / up_s
    assert np.mean(gap <= R.DEFAULT_OPTIONS["gap"]) >= 0.99, np.sort(gap)[-5:]
    # designs certified over the whole searched box: brute force finds no unstable member there
    whole = np.flatnonzero(nominal & np.isinf(up))[:40]
    assert whole.size >= 20
    assert np.all(lo[whole] == pytest.approx(cap))
    assert np.all(np.isinf(_first_crossing((K_p[whole], g_d[whole], g_r[whole]), D, cap)))
