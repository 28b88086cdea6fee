"""Sparse polynomial determinants (rtobjax.numerics.minors) and the loops'
static patterns (rtobjax.loops.base.structure), against sympy's exact
determinants and numpy's eigenvalues."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp

from rtobjax.analysis import analyze, frequency
from rtobjax.analysis.generic import off_structure
from rtobjax.loops import RIGID, TWO_INERTIA, Field, Loop, closed_loop
from rtobjax.loops.base import structure
from rtobjax.loops.examples import FILTERED8
from rtobjax.loops.rigid import dob_rtob_controller
from rtobjax.loops.rigid_sensing import RIGID_SENSING
from rtobjax.numerics.minors import det_poly, expansion_cost
from rtobjax.numerics.polynomial import charpoly, ss_numerator

s = sp.Symbol("s")


@pytest.mark.parametrize("m", [1, 2, 3, 4, 5, 6])
@pytest.mark.parametrize("density", [0.3, 0.6, 1.0])
def test_det_poly_is_sympys_exact_determinant(m, density):
    rng = np.random.default_rng(100 * m + int(10 * density))
    for trial in range(3):
        pat = rng.random((m, m)) < density
        K = rng.integers(-9, 10, (m, m)) * pat  # integers: sympy's determinant is exact
        lead = (1,) * m if trial != 1 else (0,) + (1,) * (m - 1)
        M = sp.diag(*lead) * s - sp.Matrix(K.tolist())
        det = M.det()
        ref = np.zeros(m + 1)
        if det != 0:
            co = sp.Poly(det, s).all_coeffs()
            ref[m + 1 - len(co) :] = [float(x) for x in co]
        got = np.asarray(det_poly(jnp.asarray(K, float), lead, pat))
        # integer entries below 10: every term and partial sum is an exact float
        np.testing.assert_array_equal(got, ref)


def _term_sums(A):
    """Descending coefficients of ``per(sI + |A|)``: for each coefficient of
    ``det(sI - A)``, the sum of the absolute values of its terms (brute force
    over the permutations of every principal submatrix)."""
    m = len(A)
    out = np.zeros(m + 1)
    out[0] = 1.0
    for k in range(1, m + 1):
        for S in itertools.combinations(range(m), k):
            for perm in itertools.permutations(S):
                out[k] += np.prod([abs(A[i, j]) for i, j in zip(S, perm, strict=True)])
    return out


def _exact_charpoly(A):
    """``det(sI - A)`` of the float matrix ``A`` in exact rationals (sympy)."""
    M = sp.Matrix([[sp.Rational(float(x)) for x in row] for row in A])
    co = sp.Poly((s * sp.eye(len(A)) - M).det(method="berkowitz"), s).all_coeffs()
    return np.array([float(x) for x in co])


def test_det_poly_is_invariant_under_diagonal_similarity():
    """D A D^-1 with D over 12 decades: every term of the expansion is the
    same product, so both agree with their exact (sympy) characteristic
    polynomials to within gamma_(2m) of the sum of each coefficient's terms'
    absolute values (the bound of the module docstring), and with each
    other. ``np.poly(-|A|)`` is a cheaper scale (the signed principal minors
    of ``|A|``, at most the terms' sum): the checks against it are stricter."""
    rng = np.random.default_rng(3)
    eps = np.finfo(float).eps
    for m in (4, 6, 8):
        pat = rng.random((m, m)) < 0.5
        A = rng.standard_normal((m, m)) * pat
        D = 10.0 ** rng.uniform(-6, 6, m)
        B = A * D[:, None] / D[None, :]
        a = np.asarray(det_poly(jnp.asarray(A), (1,) * m, pat))
        b = np.asarray(det_poly(jnp.asarray(B), (1,) * m, pat))
        gamma = 2 * m * eps / (1 - 2 * m * eps)
        for x, X in ((a, A), (b, B)):
            assert np.all(np.abs(x - _exact_charpoly(X)) <= gamma * _term_sums(X))
        scale = np.abs(np.poly(-np.abs(A)))
        assert np.all(np.abs(a - b) <= 1e-13 * scale + 1e-300)
        assert np.all(np.abs(a - np.poly(A)) <= 1e-10 * scale)


def test_structurally_zero_determinant_is_zero():
    pat = np.array([[1, 1, 0], [0, 0, 0], [1, 0, 1]], bool)  # an empty row
    K = jnp.asarray(np.where(pat, 2.0, 0.0))
    assert expansion_cost(pat, (0, 0, 0)) == 0
    np.testing.assert_array_equal(np.asarray(det_poly(K, (0, 0, 0), pat)), np.zeros(4))


@pytest.mark.parametrize("loop", [RIGID, TWO_INERTIA, RIGID_SENSING, FILTERED8], ids=lambda x: x.name)
def test_patterns_hold_and_sparse_determinants_match_hessenberg(loop):
    """At random valid points no entry outside the loop's pattern is non-zero,
    and the expanded determinants equal the Householder route's and np.poly."""
    st = structure(loop)
    assert st.analytic  # built from arithmetic only: no per-point check needed
    rng = np.random.default_rng(5)
    base = loop.params(preset=loop.presets[0][0] if loop.presets else None)
    n_pts = 20
    p = type(base)(
        *(jnp.asarray(float(v) * 10 ** rng.uniform(-1, 1, n_pts) if float(v) else np.zeros(n_pts)) for v in base)
    )
    k = loop.signals.index(loop.outputs[0])

    def one(q):
        cl = closed_loop(loop, q)
        return (
            cl.A,
            off_structure(loop, q),
            charpoly(cl.A, pattern=st.A),
            charpoly(cl.A),
            ss_numerator(cl.A, cl.b, cl.C[k], cl.d[k], pattern=(st.A, st.b, st.C[0], st.d[0])),
            ss_numerator(cl.A, cl.b, cl.C[k], cl.d[k]),
        )

    A, off, c_exp, c_hes, n_exp, n_hes = (np.asarray(x) for x in jax.jit(jax.vmap(one))(p))
    assert not np.any((A != 0) & ~st.A[None])
    assert not np.any(off)
    for i in range(n_pts):
        np.testing.assert_allclose(c_exp[i], c_hes[i], rtol=1e-9, atol=1e-12 * np.max(np.abs(c_hes[i])))
        np.testing.assert_allclose(c_exp[i], np.poly(A[i]), rtol=1e-7, atol=1e-10 * np.max(np.abs(c_hes[i])))
        np.testing.assert_allclose(n_exp[i], n_hes[i], rtol=1e-8, atol=1e-11 * np.max(np.abs(n_hes[i])))


def _odd_loop(threshold):
    """``rigid`` whose K_env enters through max(0, K_env - threshold): zero at
    every point structure() draws (near the default), non-zero far above it."""

    def plant(p):
        k = jnp.maximum(p.K_env - threshold, 0.0)
        z = jnp.zeros_like(p.J * k * p.B * p.K_t)
        one = 1.0 + z
        A = jnp.stack([jnp.stack([z, one]), jnp.stack([-k / p.J, -p.B / p.J])])
        B = jnp.stack([z, p.K_t / p.J])
        C = jnp.stack([jnp.stack([one, z]), jnp.stack([z, one]), jnp.stack([k + z, p.B + z])])
        return A, B, C

    return Loop(
        name="odd",
        description="rigid with a piecewise environment",
        fields=RIGID.fields,
        states=RIGID.states,
        plant=plant,
        plant_outputs=RIGID.plant_outputs,
        measurements=RIGID.measurements,
        controller=dob_rtob_controller,
        controller_outputs=RIGID.controller_outputs,
    )


@pytest.mark.heavy
def test_a_point_off_the_pattern_is_flagged_not_wrong():
    loop = _odd_loop(threshold=1e7)
    assert not structure(loop).analytic  # jnp.maximum: checked per point
    assert not structure(loop).A0[1, 0]  # K_env / J taken as structurally zero
    p = loop.params(K_env=np.array([1e4, 1e9]))
    p = type(p)(*(jnp.broadcast_to(jnp.asarray(v, float), (2,)) for v in p))
    out = analyze(p, loop, generic_path=True)
    assert bool(out["valid"][0]) and not bool(out["valid"][1])
    assert np.isnan(float(out["spectral_abscissa"][1]))
    ev = np.linalg.eigvals(np.asarray(closed_loop(loop, jax.tree.map(lambda v: v[0], p)).A))
    # the environment's term is 0 at the valid point: a pole at the origin
    assert abs(float(out["spectral_abscissa"][0]) - ev.real.max()) <= 1e-9 * np.abs(ev).max()
    fr = frequency(p, loop)  # the frequency group reads the same determinants
    assert not bool(fr["valid"][1]) and np.isnan(float(fr["gain_margin"][1]))
    assert bool(fr["valid"][0])


def test_structure_reads_every_field():
    """A field with default 0 (B_n) still gets its entries in the pattern."""
    assert isinstance(RIGID.field("B_n"), Field) and RIGID.field("B_n").default == 0
    p0 = RIGID.params(B_n=0.0)
    p1 = RIGID.params(B_n=3.0)
    dA = np.asarray(closed_loop(RIGID, p1).A) - np.asarray(closed_loop(RIGID, p0).A)
    assert np.any(dA != 0) and not np.any((dA != 0) & ~structure(RIGID).A)
