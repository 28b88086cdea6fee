"""Bernstein enclosures and Hurwitz determinants (rtobjax.numerics.bernstein)
against independent references: the explicit power-to-Bernstein formula,
dense evaluation, sympy determinants and Orlando's formula over numpy roots."""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtobjax.numerics.bernstein import bernstein_coefficients, bernstein_min, hurwitz_det, split


def _poly(a):
    """Evaluator of sum_I a[I] x^I on [0, 1]^m (a: (d+1,)*m power coefficients)."""

    def f(*x):
        out = 0.0
        for idx in itertools.product(*[range(s) for s in a.shape]):
            out = out + a[idx] * np.prod([xi**k for xi, k in zip(x, idx)], axis=0)
        return out

    return f


def _explicit(a):
    """Bernstein coefficients on [0, 1]^m: b_I = sum_{J <= I} prod_k C(i_k, j_k) / C(d_k, j_k) a_J
    (Garloff 1993, eq. 4)."""
    d = [s - 1 for s in a.shape]
    b = np.zeros_like(a)
    for ii in itertools.product(*[range(s) for s in a.shape]):
        for jj in itertools.product(*[range(i + 1) for i in ii]):
            w = np.prod([math.comb(i, j) / math.comb(dk, j) for i, j, dk in zip(ii, jj, d)])
            b[ii] += w * a[jj]
    return b


@pytest.mark.parametrize("m, d", [(1, 3), (2, 3), (3, 2), (2, 5)])
def test_coefficients_match_the_explicit_formula(m, d):
    rng = np.random.default_rng(m * 10 + d)
    a = rng.normal(size=(d + 1,) * m)
    g = np.linspace(0, 1, d + 1)
    vals = _poly(a)(*np.meshgrid(*[g] * m, indexing="ij"))
    (b,) = np.asarray(bernstein_coefficients(jnp.asarray(vals), d, 1))
    np.testing.assert_allclose(b, _explicit(a), atol=1e-11 * np.abs(a).sum())


def test_enclosure_and_its_quadratic_convergence():
    d = 3

    def f(x, y):  # degree 3 in each variable, minimum inside the square
        return (x - 0.37) ** 2 * (1 + y) + (y - 0.61) ** 2 + 0.1 * x**3 * y

    from scipy.optimize import minimize

    fine = np.linspace(0, 1, 401)
    x0 = np.unravel_index(np.argmin(f(*np.meshgrid(fine, fine, indexing="ij"))), (401, 401))
    res = minimize(lambda z: f(*z), fine[list(x0)], bounds=[(0, 1), (0, 1)], tol=1e-14)
    true_min = float(res.fun)
    excess = []
    for S in (1, 2, 4, 8, 16):
        g = np.linspace(0, 1, S * d + 1)
        lb = float(bernstein_min(jnp.asarray(f(*np.meshgrid(g, g, indexing="ij"))), d, S))
        assert lb <= true_min + 1e-12
        excess.append(true_min - lb)
    # O(h^2): the excess over 1..16 sub-boxes per axis falls with slope ~-2 in h (log-log fit;
    # single halvings fluctuate as the minimiser changes sub-box)
    slope = np.polyfit(np.log([1, 2, 4, 8, 16]), np.log(excess), 1)[0]
    assert -2.4 < slope < -1.7, (excess, slope)


def test_split_gives_the_halves_coefficients():
    rng = np.random.default_rng(4)
    d = 3
    a = rng.normal(size=(d + 1,) * 3)
    f = _poly(a)
    (b,) = bernstein_coefficients(jnp.asarray(f(*np.meshgrid(*[np.linspace(0, 1, d + 1)] * 3, indexing="ij"))), d, 1)
    t = 0.3
    left, right = split(b, 1, t)
    gl = [np.linspace(0, 1, d + 1), np.linspace(0, t, d + 1), np.linspace(0, 1, d + 1)]
    gr = [np.linspace(0, 1, d + 1), np.linspace(t, 1, d + 1), np.linspace(0, 1, d + 1)]
    (bl,) = bernstein_coefficients(jnp.asarray(f(*np.meshgrid(*gl, indexing="ij"))), d, 1)
    (br,) = bernstein_coefficients(jnp.asarray(f(*np.meshgrid(*gr, indexing="ij"))), d, 1)
    np.testing.assert_allclose(left, bl, atol=1e-12)
    np.testing.assert_allclose(right, br, atol=1e-12)


def _sym_hurwitz(c):
    import sympy as sp

    n = len(c) - 1
    k = n - 1
    H = sp.zeros(k, k)
    for i in range(k):
        for j in range(k):
            q = 2 * (j + 1) - i - 1
            if 0 <= q <= n:
                H[i, j] = sp.Rational(str(c[q]))
    return float(H.det())


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 8, 10])
def test_hurwitz_det_against_sympy_and_orlando(n):
    rng = np.random.default_rng(n)
    for trial in range(4):
        # Hurwitz polynomials (roots in the left half plane: the Routh path) and others (LU)
        roots = -rng.uniform(0.2, 5, n) + (1j * rng.uniform(0, 3, n) if trial % 2 else 0)
        if trial == 3:
            roots[0] = abs(roots[0].real) + 0.5
        c = np.real(np.poly(np.concatenate([roots[: n // 2], np.conj(roots[: n // 2]), roots[2 * (n // 2) :]])))
        c = np.round(c * rng.uniform(0.5, 2), 12)
        D, scale = hurwitz_det(jnp.asarray(c))
        ref = _sym_hurwitz(c)
        assert float(D) == pytest.approx(ref, rel=1e-9, abs=1e-12 * float(scale))
        assert float(scale) >= abs(ref) * (1 - 1e-12)
        # Orlando: Delta_{n-1} = (-1)^{n(n-1)/2} c0^{n-1} prod_{i<j} (r_i + r_j)
        r = np.roots(c)
        orl = (
            (-1) ** (n * (n - 1) // 2)
            * c[0] ** (n - 1)
            * np.prod([r[i] + r[j] for i in range(n) for j in range(i + 1, n)])
        )
        assert float(D) == pytest.approx(orl.real, rel=1e-7, abs=1e-9 * float(scale))


def test_hurwitz_det_is_jittable_and_vmappable():
    c = jnp.asarray(np.random.default_rng(0).uniform(1, 2, (16, 7)))
    D, s = jax.jit(jax.vmap(hurwitz_det))(c)
    assert D.shape == (16,) and np.all(np.isfinite(np.asarray(s)))
