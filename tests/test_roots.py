"""The jnp quartic solver against numpy (LAPACK) and against known roots."""

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from helpers import RTOL_ROOT, log_uniform, match_roots, rel_root_error

from rtobjax import Params, char_poly, poles
from rtobjax.numerics.roots import cubic_max_real_root, cubic_real_roots, cubic_roots, quadratic_roots, quartic_roots

_qr = jax.jit(jax.vmap(quartic_roots))


def _roots_from(r):
    """Real quartic coefficients (a4..a0) with the given roots (n, 4), via numpy."""
    return np.real(np.array([np.poly(x) for x in r])).T


def _random_root_sets(rng, n):
    # conjugate pairs and real roots with moduli spanning 1e-3..1e6, both signs
    out = []
    for _ in range(n):
        kind = rng.integers(3)
        m = log_uniform(rng, 1e-3, 1e6, 4) * rng.choice([-1.0, 1.0], 4)
        if kind == 0:
            out.append(m)
        elif kind == 1:
            ang = rng.uniform(0, np.pi)
            out.append([m[0] * np.exp(1j * ang), m[0] * np.exp(-1j * ang), m[2], m[3]])
        else:
            a1, a2 = rng.uniform(0, np.pi, 2)
            out.append(
                [
                    m[0] * np.exp(1j * a1),
                    m[0] * np.exp(-1j * a1),
                    m[2] * np.exp(1j * a2),
                    m[2] * np.exp(-1j * a2),
                ]
            )
    return np.array(out, complex)


def test_quartic_known_roots_wide_span():
    rng = np.random.default_rng(10)
    r = _random_root_sets(rng, 3000)
    c = _roots_from(r)
    got = np.asarray(_qr(*(jnp.asarray(x) for x in c)))
    ref = np.array([np.roots(ck) for ck in c.T])
    # compare with numpy's roots of the same (rounded) coefficients: both see the
    # same perturbed polynomial, so this isolates the solver's own error
    err = np.array([rel_root_error(g, f) for g, f in zip(got, ref, strict=True)])
    assert np.quantile(err, 0.999) < RTOL_ROOT
    # and every root is accurate relative to the largest root (norm-wise bound)
    scale = np.max(np.abs(ref), axis=1)
    err_abs = np.array([match_roots(g, f, s) for g, f, s in zip(got, ref, scale, strict=True)])
    assert np.max(err_abs) < 1e-12


def test_quartic_paper_coefficients_vs_numpy():
    # the paper's sweeps: Table I/II, K_p and cut-offs over decades, both inertias
    rng = np.random.default_rng(11)
    n = 20000
    env = rng.integers(4, size=n)
    K_env = np.array([10.0, 100.0, 1000.0, 1000.0])[env]
    B = np.array([0.01, 0.01, 0.01, 0.1])[env]
    p = Params(
        J=rng.choice([0.00072, 0.0072], n),
        B=B,
        K_env=K_env,
        g_d=log_uniform(rng, 1.0, 1e4, n),
        g_r=log_uniform(rng, 1.0, 1e4, n),
        K_p=log_uniform(rng, 1e-2, 1e4, n),
    )
    got = np.asarray(poles(p))
    c = np.array(char_poly(p)).T
    ref = np.array([np.roots(ck) for ck in c])
    err = np.array([rel_root_error(g, f) for g, f in zip(got, ref, strict=True)])
    assert np.max(err) < RTOL_ROOT, np.argmax(err)


def test_poles_sorted_and_conjugate():
    p = Params.preset("hard", K_p=400.0, g_d=np.geomspace(10, 1e4, 64), g_r=300.0)
    z = np.asarray(poles(p))
    assert z.shape == (64, 4)
    assert np.all(np.diff(z.real, axis=1) <= 0)
    # the set is closed under conjugation
    for row in z:
        assert match_roots(np.conj(row), row) < 1e-12


def test_double_and_zero_roots():
    # exact double roots: any solver gets ~sqrt(eps); the step must not blow up
    c = _roots_from(np.array([[-1.0, -1.0, -2.0, -3.0], [-5.0, -5.0, -5.0, -5.0], [0.0, -1.0, -2.0, -4.0]]))
    got = np.asarray(_qr(*(jnp.asarray(x) for x in c)))
    ref = [[-1, -1, -2, -3], [-5, -5, -5, -5], [0, -1, -2, -4]]
    for g, f in zip(got, ref, strict=True):
        assert match_roots(g, np.array(f, complex), 5.0) < 1e-3
        assert np.all(np.isfinite(g))


def test_quadratic_roots_cancellation_free():
    al = np.array([1e8, -3.0, 2.0, 0.0])
    be = np.array([1.0, 2.0, 5.0, 4.0])
    re1, im1, re2, im2 = (np.asarray(x) for x in quadratic_roots(jnp.asarray(al), jnp.asarray(be)))
    for k in range(4):
        got = np.array([re1[k] + 1j * im1[k], re2[k] + 1j * im2[k]])
        ref = np.roots([1.0, al[k], be[k]])
        assert rel_root_error(got, ref) < 1e-14


def test_cubics_vs_numpy():
    rng = np.random.default_rng(12)
    r = log_uniform(rng, 1e-3, 1e3, (3000, 3)) * rng.choice([-1.0, 1.0], (3000, 3))
    # a third have one real and a complex pair
    cplx = rng.random(3000) < 0.33
    c = np.array([np.real(np.poly(x)) for x in r])
    r2 = np.array([[x[0], x[1] + 1j * x[2], x[1] - 1j * x[2]] for x in r])
    c[cplx] = np.real(np.array([np.poly(x) for x in r2[cplx]]))
    a, b, d = c[:, 1], c[:, 2], c[:, 3]
    zmax = np.asarray(jax.vmap(cubic_max_real_root)(a, b, d))
    roots3 = np.stack([np.asarray(x) for x in jax.vmap(cubic_real_roots)(np.ones(3000), a, b, d)], 1)
    for k in range(3000):
        ref = np.roots(c[k])
        real = np.sort(ref[np.abs(ref.imag) <= 1e-9 * np.abs(ref)].real)
        scale = np.max(np.abs(ref))
        assert abs(zmax[k] - real[-1]) <= 1e-10 * scale, k
        got = np.sort(roots3[k][np.isfinite(roots3[k])])
        assert got.shape == real.shape, k
        np.testing.assert_allclose(got, real, rtol=0, atol=1e-10 * scale)


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e6])
def test_quartic_scale_invariant(scale):
    c = np.array([1.0, 10.0, 35.0, 50.0, 24.0]) * scale  # roots -1, -2, -3, -4
    got = np.asarray(quartic_roots(*(jnp.asarray(x) for x in c)))
    np.testing.assert_allclose(np.sort(got.real), [-4, -3, -2, -1], rtol=1e-14)


def test_cubic_real_roots_wide_span_vs_numpy():
    # one root up to 1e20 times the others (a tiny leading coefficient, as for
    # Delta3(K_p) with a tiny inertia mismatch): the closed form alone lost the
    # moderate roots there (max_stable_K_p regression)
    rng = np.random.default_rng(13)
    n = 3000
    small = log_uniform(rng, 1e-3, 1e4, (n, 2)) * rng.choice([-1.0, 1.0], (n, 2))
    big = log_uniform(rng, 1e5, 1e23, n) * rng.choice([-1.0, 1.0], n)
    cplx = rng.random(n) < 0.33
    r = np.column_stack([big, small]).astype(complex)
    r[cplx, 1], r[cplx, 2] = small[cplx, 0] + 1j * small[cplx, 1], small[cplx, 0] - 1j * small[cplx, 1]
    lead = log_uniform(rng, 1e-20, 1e2, n)
    c = lead[:, None] * np.real(np.array([np.poly(x) for x in r]))
    got = np.stack([np.asarray(x) for x in jax.vmap(cubic_real_roots)(*c.T)], 1)
    for k in range(n):
        want = np.sort(r[k][np.abs(r[k].imag) == 0].real)
        g = np.sort(got[k][np.isfinite(got[k])])
        assert g.shape == want.shape, k
        np.testing.assert_allclose(g, want, rtol=1e-9)


def test_vectorisable_elementary_functions():
    # the libm-free replacements used by the solvers (rtobjax.numerics.roots)
    from rtobjax.numerics.roots import _cbrt, _cos_acos_third, pow2

    rng = np.random.default_rng(5)
    x = 10.0 ** rng.uniform(-300, 300, 20000) * rng.choice([-1.0, 1.0], 20000)
    x = np.concatenate([x, [0.0, np.inf, -np.inf, 1.0, -8.0, 27.0]])
    got = np.asarray(_cbrt(jnp.asarray(x)))
    # the reference: 40-digit mpmath, not np.cbrt (numpy 2.4's SIMD cbrt is
    # off by up to 4.8e-16 relative on an AMD EPYC; ours measured 1.4e-16)
    mpmath.mp.dps = 40
    fin = np.isfinite(x) & (x != 0)
    exact = [mpmath.cbrt(abs(mpmath.mpf(v))) * int(np.sign(v)) for v in x[fin]]
    err = [float(abs(mpmath.mpf(g) / r - 1)) for g, r in zip(got[fin], exact)]
    assert max(err) < 2.5e-16  # just above one ulp of the result (2.2e-16)
    assert got[-6] == 0.0 and got[-5] == np.inf and got[-4] == -np.inf
    c = np.concatenate(
        [np.linspace(-1, 1, 20001), -1 + np.geomspace(1e-16, 1e-2, 500), 1 - np.geomspace(1e-16, 1e-2, 500)]
    )
    err = np.abs(np.asarray(_cos_acos_third(jnp.asarray(c))) - np.cos(np.arccos(c) / 3.0))
    assert np.max(err) < 3e-15
    k = np.arange(-1022, 1024)
    assert np.array_equal(np.asarray(pow2(jnp.asarray(k))), 2.0 ** k.astype(float))
    k32 = np.arange(-126, 128)
    assert np.array_equal(
        np.asarray(pow2(jnp.asarray(k32), jnp.float32)), (2.0 ** k32.astype(float)).astype(np.float32)
    )


def test_quartic_roots_of_python_floats():
    z = np.asarray(quartic_roots(1.0, 10.0, 35.0, 50.0, 24.0))  # (s+1)(s+2)(s+3)(s+4)
    np.testing.assert_allclose(np.sort(z.real), [-4.0, -3.0, -2.0, -1.0], rtol=1e-14)
    assert np.all(z.imag == 0)


def test_cubic_roots_all_three_vs_construction():
    # cubic_roots (gain limits of quartic loops: the crossing polynomial R is a
    # cubic) returns every root, complex ones included, from the dominant real
    # root and the deflated quadratic; roots spanning up to 20 decades
    rng = np.random.default_rng(14)
    n = 3000
    small = log_uniform(rng, 1e-3, 1e4, (n, 2)) * rng.choice([-1.0, 1.0], (n, 2))
    big = log_uniform(rng, 1e-2, 1e18, n) * rng.choice([-1.0, 1.0], n)
    cplx = rng.random(n) < 0.5
    r = np.column_stack([big, small]).astype(complex)
    r[cplx, 1], r[cplx, 2] = small[cplx, 0] + 1j * small[cplx, 1], small[cplx, 0] - 1j * small[cplx, 1]
    c = log_uniform(rng, 1e-12, 1e2, n)[:, None] * np.real(np.array([np.poly(x) for x in r]))
    re, im = (np.stack([np.asarray(x) for x in v], 1) for v in jax.vmap(cubic_roots)(*c.T))
    for k in range(n):
        got = re[k] + 1j * im[k]
        assert np.all(np.isfinite(got)), k
        # the conjugate pair is not polished: a few ulps of the quadratic's
        # coefficients, relative to the root's modulus (1e-9 leaves 1e6 ulps)
        assert rel_root_error(got, r[k]) <= 1e-9, (k, got, r[k])
    # degree drops: a quadratic (conjugate pair), a linear cubic
    re, im = cubic_roots(*(jnp.asarray(x) for x in (0.0, 2.0, 2.0, 5.0)))
    got = np.asarray(re) + 1j * np.asarray(im)
    assert np.isinf(got[2]) and rel_root_error(got[:2], np.roots([2.0, 2.0, 5.0])) <= 1e-15
    re, im = cubic_roots(*(jnp.asarray(x) for x in (0.0, 0.0, 4.0, -2.0)))
    assert float(re[0]) == 0.5 and float(im[0]) == 0.0 and np.all(np.isinf(np.asarray(re[1:])))
