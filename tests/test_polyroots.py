"""rtobjax.numerics.polyroots: polynomial roots against mpmath and numpy, exact
zeros and symmetry, jit/vmap/grad behaviour, and gain limits against a
brute-force scan of the gain.

Tolerances: a root must lie within ``max(1e-9 |r|, 100 b(r))`` of the
reference root ``r``, with ``b(r) = eps sum|c_k||r|^(n-k) / |p'(r)|`` its
first-order bound for one-ulp coefficient perturbations (the attainable
accuracy; well-separated roots have ``b ~ eps |r|``). Gain limits: relative
1e-9 against a bisection of numpy's verdicts.
"""

import functools

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from helpers import rel_root_error
from scipy.optimize import linear_sum_assignment

from rtobjax.numerics import polyroots as pr

EPS = np.finfo(float).eps
PAD = 1024  # every batch is padded to this many rows: one compilation per degree
FAST_DEGREES = (2, 3, 4, 8)
ALL_DEGREES = tuple(range(2, 13))


@functools.cache
def _solver(n):
    return jax.jit(jax.vmap(pr.roots))


def solve(cs):
    """Roots (complex, (N, n)) of the rows of ``cs`` (one degree)."""
    cs = np.asarray(cs, float)
    out = []
    for i in range(0, len(cs), PAD):
        part = cs[i : i + PAD]
        pad = np.tile(part[:1], (PAD - len(part), 1))
        re, im = _solver(cs.shape[1] - 1)(jnp.asarray(np.concatenate([part, pad])))
        out.append((np.asarray(re) + 1j * np.asarray(im))[: len(part)])
    return np.concatenate(out)


def random_poly(rng, n, max_span=13.0, zeros=None):
    """Coefficients of a random real polynomial of degree ``n`` with a random
    leading coefficient, from roots: real ones and conjugate pairs whose
    moduli are log-uniform over a random span of up to ``max_span`` decades,
    and (with probability 0.2, or ``zeros``) up to 2 exact zero roots."""
    nz = int(rng.integers(1, 3)) if zeros is None and rng.random() < 0.2 else (zeros or 0)
    nz = min(nz, n - 1)
    span = rng.uniform(0, max_span)
    lo = rng.uniform(-7, 7 - span)
    r = []
    while len(r) < n - nz:
        mag = 10 ** rng.uniform(lo, lo + span)
        if len(r) <= n - nz - 2 and rng.random() < 0.5:
            z = mag * np.exp(1j * rng.uniform(0.02, np.pi - 0.02))
            r += [z, np.conj(z)]
        else:
            r.append(mag * (1 if rng.random() < 0.3 else -1))
    c = np.real(np.poly(np.array(r, complex))) * 10 ** rng.uniform(-4, 4)
    return np.concatenate([c, np.zeros(nz)])


def mp_roots(c):
    """Roots of ``c`` (float coefficients taken as exact) to ~50 digits."""
    with mpmath.workdps(50):
        cc = [mpmath.mpf(float(x)) for x in c]
        nz = 0
        while cc[-1] == 0:
            cc.pop()
            nz += 1
        r = mpmath.polyroots(cc, maxsteps=200, extraprec=300) if len(cc) > 1 else []
        return np.array([complex(x) for x in r] + [0j] * nz), [
            bool(mpmath.im(x) == 0 or abs(mpmath.im(x)) < mpmath.mpf(10) ** -40 * abs(x)) for x in r
        ] + [True] * nz


def bound(c, r):
    """First-order error bound ``b(r)`` of the roots ``r`` of ``c``."""
    n = len(c) - 1
    s = sum(abs(c[k]) * np.abs(r) ** (n - k) for k in range(n + 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(r == 0, 0.0, EPS * s / np.abs(np.polyval(np.polyder(c), r)))


def matched(got, ref):
    """``got`` reordered to match ``ref`` (optimal assignment)."""
    i, j = linear_sum_assignment(np.abs(got[:, None] - ref[None, :]))
    out = np.empty_like(got)
    out[j] = got[i]
    return out


def scaled_error(c, got, ref):
    """Largest ``|z - r| / max(1e-9 |r|, 100 b(r))`` over the roots (0 where exact)."""
    z = matched(got, ref)
    err = np.abs(z - ref)
    lim = np.maximum(1e-9 * np.abs(ref), 100 * bound(c, ref))
    return float(np.max(np.where(err == 0, 0.0, err / np.where(lim > 0, lim, np.inf))))


def check_structure(z):
    """Sorted, exact conjugate pairs, signed zeros never negative."""
    assert np.all(np.diff(z.real) <= 0)
    ties = np.diff(z.real) == 0
    assert np.all(np.diff(z.imag)[ties] <= 0)
    for w in z[z.imag != 0]:
        assert np.any(z == np.conj(w)), (w, z)
    assert not np.any(np.signbit(z.real[z.real == 0])) and not np.any(np.signbit(z.imag[z.imag == 0]))


def _mpmath_case_check(degrees, per_degree, seed):
    rng = np.random.default_rng(seed)
    worst = 0.0
    for n in degrees:
        cs = [random_poly(rng, n) for _ in range(per_degree)]
        got = solve(cs)
        for c, z in zip(cs, got):
            ref, is_real = mp_roots(c)
            worst = max(worst, scaled_error(c, z, ref))
            check_structure(z)
            zm = matched(z, ref)
            assert np.sum(z == 0) == np.sum(ref == 0) == n - np.nonzero(c)[0][-1]
            assert np.all(zm[ref == 0] == 0)
            # a real root well separated from the others (by more than 1e3 bounds) is real
            b = bound(c, ref)
            gap = np.min(np.abs(ref[:, None] - ref[None, :]) + np.diag(np.full(n, np.inf)), axis=1)
            sep = np.array(is_real) & (1e3 * b < gap)
            assert np.all(zm.imag[sep] == 0), (c, z, ref)
    assert worst <= 1.0, worst
    return worst


@pytest.mark.heavy
def test_roots_against_mpmath():
    _mpmath_case_check(FAST_DEGREES, 10, seed=1)


@pytest.mark.slow
def test_roots_against_mpmath_all_degrees():
    _mpmath_case_check(ALL_DEGREES, 40, seed=2)


def _numpy_check(degrees, total, seed):
    """Against np.roots, on polynomials whose roots span up to 6 decades: every
    root farther than 1e4 error bounds from the others agrees within the
    accuracy target plus 1e-11 relative (LAPACK's own error on such companion
    matrices); where they disagree (numpy loses digits on clusters of tiny
    roots at high degree), the mpmath roots decide."""
    rng = np.random.default_rng(seed)
    per = total // len(degrees)
    for n in degrees:
        cs = np.array([random_poly(rng, n, max_span=6.0, zeros=0) for _ in range(per)])
        got = solve(cs)
        for c, z in zip(cs, got):
            ref = np.roots(c)
            zm = matched(z, ref)
            b = bound(c, ref)
            lim = np.maximum(1e-9 * np.abs(ref), 100 * b) + 1e-11 * np.abs(ref)
            gap = np.min(np.abs(ref[:, None] - ref[None, :]) + np.diag(np.full(n, np.inf)), axis=1)
            if not np.all((np.abs(zm - ref) <= lim)[1e4 * b < gap]):
                assert scaled_error(c, z, mp_roots(c)[0]) <= 1.0, (c.tolist(), z, ref)


def test_roots_against_numpy():
    _numpy_check(FAST_DEGREES, 10_000, seed=3)


@pytest.mark.slow
def test_roots_against_numpy_all_degrees():
    _numpy_check(ALL_DEGREES, 40_000, seed=4)


def test_exact_zero_and_infinite_roots():
    z = solve([[2.0, 3.0, 1.0, 0.0, 0.0], [7.0, 0.0, 0.0, 0.0, 0.0]])  # s^2 (2 s^2 + 3 s + 1), 7 s^4
    np.testing.assert_array_equal(z[0], [0.0, 0.0, -0.5, -1.0])
    np.testing.assert_array_equal(z[1], 0.0)
    assert not np.any(np.signbit(z.real)) or np.all(z.real[np.signbit(z.real)] != 0)
    assert not np.any(np.signbit(z[:, :2].real)) and not np.any(np.signbit(z.imag))
    z = solve([[0.0, 1.0, 3.0, 2.0], np.poly([-1e-150, -2.0, -3.0])])
    assert z[0, 0] == np.inf  # degree drop: a root at infinity
    np.testing.assert_allclose(z[0, 1:].real, [-1.0, -2.0], rtol=1e-15)
    np.testing.assert_allclose(z[1, 0].real, -1e-150, rtol=1e-12)  # tiny, not zero


@pytest.mark.parametrize("rows", [False, True])
def test_raw_roots_against_mpmath(rows):
    """``raw_roots`` (no polish, pairing or sort) still meets the module's
    accuracy target against 50-digit roots, on random polynomials with exact
    zero roots and one degree drop per degree (a root +inf); ``raw_roots_of_rows``
    (a vmapped caller's rows, one batch) gives the same values."""
    rng = np.random.default_rng(11)
    for n in (3, 5, 6, 8):
        cs = np.array([random_poly(rng, n) for _ in range(12)] + [np.r_[0.0, random_poly(rng, n - 1)]])
        if rows:  # points of 2 rows each, as rtobjax.numerics.frequency calls it
            re, im = jax.jit(jax.vmap(pr.raw_roots_of_rows))(jnp.asarray(cs.reshape(-1, 1, n + 1).repeat(2, 1)))
            assert np.array_equal(re[:, 0], re[:, 1]) and np.array_equal(im[:, 0], im[:, 1])
            re, im = re[:, 0], im[:, 0]
        else:
            re, im = jax.jit(jax.vmap(pr.raw_roots))(jnp.asarray(cs))
        z = np.asarray(re) + 1j * np.asarray(im)
        for c, zz in zip(cs[:-1], z[:-1]):
            ref, _ = mp_roots(c)
            assert scaled_error(c, zz, ref) <= 1.0, (c.tolist(), zz, ref)
            assert np.sum(zz == 0) == n - np.nonzero(c)[0][-1]
        assert np.sum(z[-1] == np.inf) == 1
        fin = z[-1][np.isfinite(z[-1])]
        assert scaled_error(cs[-1][1:], fin, mp_roots(cs[-1][1:])[0]) <= 1.0


#: degree 8, four real roots within 1.6 % near -105 (plus two conjugate pairs):
#: the ITERATIONS[8] = 16 sweeps leave this cluster 116x outside the accuracy
#: target (a conjugate pair where two real roots are); 20 sweeps meet it
CLUSTER8 = [
    0.00048357137968815464,
    0.21479236223898865,
    30.141037535772792,
    296.4523597140584,
    -227372.94731836335,
    1480570.2477963613,
    3407540226.227851,
    271150973124.2576,
    6724574670201.266,
]


def test_tight_cluster_gets_more_sweeps():
    """A point still not converged after ITERATIONS[n] sweeps gets more, alone
    (one point), and among 1023 random polynomials (a batch of PAD rows: the
    gathered-stragglers path); the other points' roots are unchanged by it."""
    c = np.array(CLUSTER8)
    ref, _ = mp_roots(c)
    re, im = jax.jit(pr.roots)(jnp.asarray(c))
    assert scaled_error(c, np.asarray(re) + 1j * np.asarray(im), ref) <= 1.0
    rng = np.random.default_rng(12)
    others = np.array([random_poly(rng, 8) for _ in range(PAD - 1)])
    z = solve(np.vstack([others[:500], c, others[500:]]))
    assert scaled_error(c, z[500], ref) <= 1.0
    check_structure(z[500])
    np.testing.assert_array_equal(np.delete(z, 500, axis=0), solve(np.vstack([others, others[:1]]))[:-1])


def test_wide_span_quartic():
    r = np.array([-5.8e7, -2.37, -0.825, -1.1e-6])
    z = solve([np.poly(r) * 7.2e-4])[0]
    np.testing.assert_allclose(z.real, r[::-1], rtol=1e-13)
    np.testing.assert_array_equal(z.imag, 0.0)


def test_blocked_vmap_matches_plain():
    """The blocked vmap path (N > one block, last block overlapping) gives the
    values of the per-point solver."""
    rng = np.random.default_rng(5)
    cs = np.array([random_poly(rng, 4) for _ in range(2 * pr._BLOCK + 123)])
    re, im = jax.jit(jax.vmap(pr.roots))(jnp.asarray(cs))
    assert re.shape == (len(cs), 4)
    assert "custom_call" not in jax.jit(jax.vmap(pr.roots)).lower(jnp.asarray(cs)).as_text()
    sub = np.r_[0:50, pr._BLOCK - 5 : pr._BLOCK + 5, len(cs) - 200 : len(cs)]
    z = np.asarray(re)[sub] + 1j * np.asarray(im)[sub]
    z1 = solve(cs[sub])  # another compiled program: equal up to rounding
    for c, a, b in zip(cs[sub], z, z1):
        check_structure(a)
        assert np.all(np.abs(a - b) <= 100 * bound(c, b) + 1e-13 * np.abs(b))


def test_no_custom_calls():
    c = jnp.ones((3, 4))
    for f, args in [
        (jax.vmap(pr.roots), (c,)),
        (jax.vmap(pr.spectral_abscissa), (c,)),
        (jax.vmap(pr.damping_and_frequency), (c,)),
        (jax.vmap(jax.grad(pr.spectral_abscissa)), (c,)),
        (jax.vmap(pr.max_stable_gain), (c, c)),
    ]:
        assert "custom_call" not in jax.jit(f).lower(*args).as_text()


def test_abscissa_damping_frequency():
    f = jax.jit(jax.vmap(lambda c: (pr.spectral_abscissa(c), *pr.damping_and_frequency(c))))
    c = [
        np.polymul([1.0, 2.0], [1.0, 3.0, 25.0]),  # (s + 2)(s^2 + 2 zeta w s + w^2), zeta 0.3, w 5
        [1.0, 2.0, -3.0, 0.0],  # roots 1, 0, -3
        [0.0, 1.0, -1.0, 0.0],  # degree drop: roots inf, 1, 0
    ]
    a, zeta, w = map(np.asarray, f(jnp.asarray(c)))
    np.testing.assert_allclose([a[0], zeta[0], w[0]], [-1.5, 0.3, 5.0], rtol=1e-14)
    assert (a[1], zeta[1], w[1]) == (1.0, -1.0, 1.0)
    assert (a[2], zeta[2], w[2]) == (np.inf, -1.0, np.inf)


def test_gradients():
    c = np.polymul([1.0, 2.0], [1.0, 3.0, 25.0]) * 1.5
    zero_root = [1.0, 3.0, 2.0, 0.0]  # roots 0, -1, -2: tangent of 0 is -dc_3 / c_2
    gb = jax.jit(jax.vmap(jax.grad(pr.spectral_abscissa)))(jnp.asarray([c, 2 * c, zero_root]))
    np.testing.assert_allclose(gb[1], gb[0] / 2, rtol=1e-12)
    np.testing.assert_allclose(gb[2], [0.0, 0.0, 0.0, -0.5], atol=1e-15)
    jac_re, jac_im = jax.jit(jax.jacfwd(pr.roots))(jnp.asarray(c))
    h = 1e-6 * np.eye(4)
    fd = (solve(c + h) - solve(c - h)) / 2e-6  # central differences, (4 coefficients, 3 roots)
    np.testing.assert_allclose(jac_re, fd.real.T, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(jac_im, fd.imag.T, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(gb[0], fd.real[:, 0], rtol=1e-5, atol=1e-8)


def test_float32():
    c = np.poly([-1.0, -10.0, -100.0 + 30j, -100.0 - 30j]).real
    re, im = jax.jit(pr.roots)(jnp.asarray(c, jnp.float32))
    assert re.dtype == jnp.float32
    ref = np.roots(c)
    z = np.asarray(re) + 1j * np.asarray(im)
    assert np.max(np.abs(matched(z, ref) - ref) / np.abs(ref)) < 1e-4


# ---------------------------------------------------------------- gain limits


def _verdicts(p, q, ks):
    """Hurwitz verdicts of p + K q for the gains ``ks`` (numpy eigenvalues of
    the companion matrices; a vanishing leading coefficient is not stable)."""
    c = p[None, :] + ks[:, None] * q[None, :]
    ok = np.abs(c[:, 0]) > 1e-300
    n = len(p) - 1
    m = np.zeros((len(ks), n, n))
    m[:, 0, :] = -c[:, 1:] / np.where(ok[:, None], c[:, :1], 1.0)
    m[:, np.arange(1, n), np.arange(n - 1)] = 1.0
    return ok & np.all(np.linalg.eigvals(m).real < 0, axis=1)


def brute_limits(p, q, extra=(), lo=-6.0, hi=12.0, npts=3000):
    """(sup_stable, first_unstable, number of stable runs) from a log-spaced scan
    of K in [1e-6, 1e12] (widened to 100x beyond any finite ``extra``), each
    verdict change bisected to ~1e-14 with np.roots.
    ``extra``: gains added to the scan, on both sides (1 -+ 1e-7) of each, so
    that a stable window narrower than the grid step is seen where the solver
    under test reports one (the verdicts and edges still come from numpy)."""
    fin = [k for k in extra if 0 < k < np.inf]
    lo, hi = min([lo] + [np.log10(k) - 2 for k in fin]), max([hi] + [np.log10(k) + 2 for k in fin])
    extra = np.asarray(fin)
    ks = np.unique(np.concatenate([np.logspace(lo, hi, npts), extra * (1 - 1e-7), extra * (1 + 1e-7)]))
    st = _verdicts(p, q, ks)

    def stable(k):
        return bool(np.all(np.roots(p + k * q).real < 0)) and p[0] + k * q[0] != 0

    edges = []
    for i in np.nonzero(st[1:] != st[:-1])[0]:
        a, b = ks[i], ks[i + 1]
        sa = st[i]
        for _ in range(60):
            mid = np.sqrt(a * b)
            if stable(mid) == sa:
                a = mid
            else:
                b = mid
            if b - a <= 1e-14 * b:
                break
        edges.append(0.5 * (a + b))
    runs = int(st[0]) + int(np.sum(~st[:-1] & st[1:]))
    if not st.any():
        return 0.0, 0.0, 0
    sup = np.inf if st[-1] else edges[-1]
    first = 0.0 if not st[0] else (edges[0] if edges else np.inf)
    return sup, first, runs


def _agree(got, ref):
    if np.isinf(ref) or ref == 0:
        return got == ref
    return abs(got - ref) <= 1e-9 * ref


def random_family(rng, n):
    """Random p (Hurwitz with probability 0.8) and q (degree n, normal
    coefficients of random scales, some leading or constant ones zero)."""
    r = []
    while len(r) < n:
        mag = 10 ** rng.uniform(-1.5, 1.5)
        if len(r) <= n - 2 and rng.random() < 0.5:
            z = -mag * np.exp(1j * rng.uniform(-1.4, 1.4))
            r += [z, np.conj(z)]
        else:
            r.append(-mag)
    if rng.random() < 0.2:
        r = rng.normal(size=n)
    p = np.real(np.poly(np.array(r, complex)))
    q = rng.normal(size=n + 1) * 10 ** rng.uniform(-1, 1, n + 1)
    if rng.random() < 0.4:
        q[0] = 0.0
    if rng.random() < 0.2:
        q[-1] = 0.0
    return p * 10 ** rng.uniform(-2, 2), q * 10 ** rng.uniform(-3, 3)


GAIN_PAD = 64


@functools.cache
def _gain_solver(n):
    return jax.jit(jax.vmap(pr.max_stable_gain))


def gains(fams):
    """(sup_stable, first_unstable) arrays for a list of (p, q) of one degree."""
    out = []
    for i in range(0, len(fams), GAIN_PAD):
        part = fams[i : i + GAIN_PAD]
        part = part + [part[0]] * (GAIN_PAD - len(part))
        ps, qs = (jnp.asarray(np.array([f[j] for f in part])) for j in (0, 1))
        g = _gain_solver(ps.shape[1] - 1)(ps, qs)
        out.append(np.stack([np.asarray(g.sup_stable), np.asarray(g.first_unstable)], 1)[: len(fams) - i])
    return np.concatenate(out)


def check_gains(fams):
    """Each family against the brute-force scan; returns how many have a stable
    set made of two or more intervals."""
    multi = 0
    for (p, q), (g_sup, g_first) in zip(fams, gains(fams)):
        sup, first, runs = brute_limits(p, q, extra=[g_sup, g_first])
        multi += runs >= 2
        assert _agree(g_sup, sup) and _agree(g_first, first), (p, q, (g_sup, g_first), (sup, first))
    return multi


def _gain_check(degrees, per_degree, seed):
    rng = np.random.default_rng(seed)
    return sum(check_gains([random_family(rng, n) for _ in range(per_degree)]) for n in degrees)


def test_max_stable_gain_random():
    assert _gain_check((3, 5), 40, seed=6) >= 1  # some stable sets are not intervals


@pytest.mark.slow
def test_max_stable_gain_random_more():
    assert _gain_check(range(3, 9), 150, seed=7) >= 5


def rtob_family(J=7.2e-4, Kt=0.135, Ktn=0.135, B=0.01, Bn=0.0, Kenv=100.0, gd=300.0, gr=300.0, Jn=7.2e-4):
    """p, q of the RTOB force-control quartic (gain K_p; descending)."""
    kap = Kt / Ktn
    dJ, dB = J - kap * Jn, B - kap * Bn
    p = np.array([J, B + J * gr + kap * Jn * gd, B * gr + kap * Jn * gd * gr + Kenv, Kenv * gr, 0.0])
    q = Jn * gr * np.array([0.0, dJ, dB + gd * dJ, gd * dB + Kenv, gd * Kenv])
    return p, q


def test_max_stable_gain_rtob_quartic():
    fams = [
        rtob_family(Kenv=ke, gd=gd, gr=g_r, Jn=7.2e-4 * jn)
        for ke in (10.0, 1000.0)
        for gd in (10.0, 300.0, 3000.0)
        for g_r in (10.0, 3000.0)
        for jn in (0.5, 1.0, 2.0)
    ]
    assert check_gains(fams) >= 1  # e.g. J_n = J/2, K_env = 1000: stable, unstable, stable again


def test_max_stable_gain_gradient():
    """d first_unstable / d p against central differences (p[4] = 0 is left out:
    a negative constant term makes c(0+) unstable, a jump to 0)."""
    p, q = rtob_family(Kenv=1000.0, gd=300.0, gr=300.0, Jn=1.44e-3)
    g = jax.jit(jax.grad(lambda p: pr.max_stable_gain(p, jnp.asarray(q)).first_unstable))(jnp.asarray(p))
    h = np.diag(1e-7 * np.abs(p))[:4]
    fams = [(p + d, q) for d in h] + [(p - d, q) for d in h] + [(p, q)]
    first = gains(fams)[:, 1]
    assert np.isfinite(first[-1])
    fd = (first[:4] - first[4:8]) / (2e-7 * np.abs(p[:4]))
    np.testing.assert_allclose(g[:4], fd, rtol=1e-5)


def _pairs_poly(rng, n_pairs, spread):
    w = 10 ** rng.uniform(-spread, spread, n_pairs)
    zeta = rng.uniform(0.05, 1.0, n_pairs)
    p = -zeta * w + 1j * w * np.sqrt(1 - zeta**2)
    return np.real(np.poly(np.concatenate([p, p.conj()]))), np.concatenate([p, p.conj()])


@pytest.mark.heavy
@pytest.mark.parametrize("real", [False, True])
def test_late_sweeps_on_gathered_points(monkeypatch, real):
    # the last _LATE_SWEEPS sweeps run on the points not yet converged,
    # gathered, when they are at most 1/_COMPACT of the batch (conjugate pairs
    # over 6 decades: ~6 % of 2048 late), else on the whole batch (real roots
    # over 6 decades: ~24 % late); both must give every point's roots as the
    # solver without the gathering does, and as numpy
    rng = np.random.default_rng(31)
    n_pts = 2048
    cs, refs = [], []
    for _ in range(n_pts):
        if real:
            r = -(10 ** rng.uniform(-3, 3, 6))
            c = np.poly(r)
        else:
            c, r = _pairs_poly(rng, 3, 3)
        cs.append(c)
        refs.append(r)
    cs = jnp.asarray(np.array(cs))
    re, im = jax.jit(jax.vmap(pr.roots))(cs)
    monkeypatch.setattr(pr, "_COMPACT_MIN", 10**9)
    re0, im0 = jax.jit(jax.vmap(pr.roots))(cs)
    np.testing.assert_allclose(re, re0, rtol=1e-12, atol=0)
    np.testing.assert_allclose(im, im0, rtol=1e-12, atol=0)
    z = np.asarray(re) + 1j * np.asarray(im)
    for k in range(n_pts):
        # the module's accuracy target against 50-digit roots of the float
        # coefficients: max(1e-9 |r|, 100 b(r)), b the first-order error bound
        c = np.asarray(cs[k])
        if rel_root_error(z[k], refs[k]) > 1e-9:
            assert scaled_error(c, z[k], mp_roots(c)[0]) <= 1.0, k
