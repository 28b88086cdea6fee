"""The Loop seam: the rigid loop's interconnection against the hand-derived
state space, the generic degree-n path against the closed-form quartic and
against numpy eigenvalues of the loop's own state matrix, an 8-state loop
defined outside the package against numpy, and the sweep file's ``loop``."""

import jax
import numpy as np
import pytest
from helpers import RTOL_ROOT, log_uniform

import rtobjax as r
from rtobjax.analysis import generic
from rtobjax.errors import InputError
from rtobjax.loops import RIGID, closed_loop, get_loop
from rtobjax.loops.examples import FILTERED8

N = 100_000


def _flat(p, n):
    return type(p)(*(np.broadcast_to(np.asarray(v, float), (n,)) for v in p))


def _rigid_points(n, seed=0):
    rng = np.random.default_rng(seed)
    J = log_uniform(rng, 1e-4, 1e-1, n)
    return _flat(
        r.Params(
            J=J,
            J_n=J * log_uniform(rng, 0.5, 2.0, n),
            K_t=0.135,
            K_tn=0.135 * log_uniform(rng, 0.8, 1.25, n),
            B=log_uniform(rng, 1e-3, 1e-1, n),
            B_n=rng.uniform(0, 0.01, n),
            K_env=log_uniform(rng, 1.0, 1e4, n),
            g_d=log_uniform(rng, 10, 3000, n),
            g_r=log_uniform(rng, 10, 3000, n),
            K_p=log_uniform(rng, 1, 1e4, n),
        ),
        n,
    )


def _eigs(A):
    return np.linalg.eigvals(np.asarray(A))


def _root_distance(P1, P2):
    """Per row, the largest distance between matched roots of two (N, n)
    complex root sets (the best of all pairings, so order and conjugate
    order do not matter)."""
    import itertools

    n = P1.shape[1]
    best = np.full(P1.shape[0], np.inf)
    for perm in itertools.permutations(range(n)):
        best = np.minimum(best, np.max(np.abs(P1 - P2[:, perm]), axis=1))
    return best


def test_rigid_interconnection_is_the_papers_state_space():
    # closed_loop (plant + controller, interconnected, in the filter states
    # x_d, x_r) against model.state_space (in the estimates' states, written
    # out by hand and re-derived with sympy in test_model.py), moved back by
    # x = Ti z (x_d = tau_dis_hat + J_n g_d omega, x_r = tau_ext_hat + J_n g_r
    # omega): that direction adds no cancellation, so the match is to rounding
    p = _rigid_points(200, seed=3)
    A1, b1 = jax.vmap(lambda q: closed_loop(RIGID, q)[:2])(p)
    A2, b2, c2, _ = (np.asarray(v) for v in jax.vmap(r.state_space)(p))
    n = len(p.J)
    Ti = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    Ti[:, 2, 1] = np.asarray(p.J_n * p.g_d)
    Ti[:, 3, 1] = np.asarray(p.J_n * p.g_r)
    T = Ti.copy()  # the inverse: the two entries negated (exactly)
    T[:, 2:, 1] *= -1.0
    A_back = Ti @ A2 @ T
    scale = np.max(np.abs(A1), axis=(1, 2), keepdims=True)
    assert np.max(np.abs(np.asarray(A1) - A_back) / scale) < 1e-13
    b_back = np.einsum("nij,nj->ni", Ti, b2)
    np.testing.assert_allclose(np.asarray(b1).reshape(n, 4), b_back, rtol=1e-13, atol=0)
    A, b, C, d = jax.vmap(lambda q: r.loops.state_space(RIGID, q))(p)
    # tau_ext_hat: the last state of state_space, x_r - J_n g_r omega in the filter states
    np.testing.assert_array_equal(c2, np.broadcast_to([0.0, 0.0, 0.0, 1.0], c2.shape))
    np.testing.assert_allclose(np.asarray(C[:, 0]), np.einsum("nj,nji->ni", c2, T), rtol=1e-13, atol=1e-300)
    # tau_env = K_env theta + B omega
    np.testing.assert_allclose(np.asarray(C[:, 1, 0]), np.asarray(p.K_env), rtol=0)
    np.testing.assert_allclose(np.asarray(C[:, 1, 1]), np.asarray(p.B), rtol=0)


def test_generic_path_equals_closed_form_on_rigid():
    p = _rigid_points(N)
    fast = r.analyze(p)
    gen = r.analyze(p, generic_path=True)
    off = ~np.asarray(fast["marginal"]) & ~np.asarray(gen["marginal"])
    assert off.mean() > 0.99
    np.testing.assert_array_equal(np.asarray(gen["stable"])[off], np.asarray(fast["stable"])[off])
    np.testing.assert_array_equal(np.asarray(gen["minimum_phase"]), np.asarray(fast["minimum_phase"]))
    # poles to 1e-9 relative to the pole scale (largest modulus)
    P1 = np.asarray(r.poles(p))
    P2 = np.asarray(jax.jit(jax.vmap(lambda q: generic.poles_point(q, RIGID, closed_form=False)))(p))
    scale = np.max(np.abs(P1), axis=1)
    err = _root_distance(P1, P2) / scale
    assert np.max(err) < RTOL_ROOT, (np.sum(err > RTOL_ROOT), np.max(err))
    m1, m2 = np.asarray(fast["max_stable_K_p"]), np.asarray(gen["max_stable_K_p"])
    fin = np.isfinite(m1) & (m1 > 0)
    np.testing.assert_array_equal(np.isinf(m1), np.isinf(m2))
    np.testing.assert_array_equal(m1 == 0, m2 == 0)
    rel = np.abs(m2[fin] - m1[fin]) / m1[fin]
    # the state-space path forms the mismatch dJ = J - kappa J_n inside its
    # determinants: where dJ nearly cancels, Q's s^3 coefficient (~ dJ) keeps
    # fewer digits (measured: 12 of 1e5 points above 1e-9, at most 6e-8)
    assert np.quantile(rel, 0.999) < RTOL_ROOT and np.max(rel) < 1e-6, (np.sum(rel > RTOL_ROOT), rel.max())


def test_rigid_closed_form_numerators_are_the_state_space_transfers():
    # N_i(jw) / c(jw) of the "numerators" fast path against C_i (jw I - A)^-1 b
    # + d of the interconnected state space (numpy's solve) at frequencies
    # spanning the poles; 1e-8 relative: the solve's error grows with the
    # state matrix's condition number (entries up to ~1e7 here)
    p = _rigid_points(500, seed=4)
    fast = RIGID.fast_path("numerators")
    N = np.asarray(jax.vmap(fast)(p))
    c = np.asarray(jax.vmap(RIGID.char_poly)(p))
    A, b, C, d = (np.asarray(v) for v in jax.vmap(lambda q: r.loops.state_space(RIGID, q))(p))
    scale = np.abs(np.linalg.eigvals(A)).max(axis=1)
    for f in (1e-2, 0.3, 1.0, 3.0, 1e2):
        s = 1j * f * scale
        x = np.linalg.solve(s[:, None, None] * np.eye(4) - A, b[..., None].astype(complex))[..., 0]
        ref = np.einsum("noj,nj->no", C, x) + d
        val = np.stack([np.polyval(N[:, i].T, s) for i in (0, 1)], axis=1) / np.polyval(c.T, s)[:, None]
        err = np.abs(val - ref) / np.abs(ref)
        assert np.max(err) < 1e-8, (f, np.max(err))


def test_generic_path_against_numpy_eigenvalues_of_the_state_matrix():
    p = _rigid_points(N, seed=1)
    gen = r.analyze(p, generic_path=True)
    ev = _eigs(jax.vmap(lambda q: closed_loop(RIGID, q).A)(p))
    absc = ev.real.max(axis=1)
    scale = np.abs(ev).max(axis=1)
    off = ~np.asarray(gen["marginal"])
    truth = absc < 0
    # outside the marginal band the verdicts agree; a numpy abscissa within
    # rounding of 0 (1e-9 of the pole scale) cannot decide either
    clear = off & (np.abs(absc) > 1e-9 * scale)
    np.testing.assert_array_equal(np.asarray(gen["stable"])[clear], truth[clear])
    assert np.max(np.abs(np.asarray(gen["spectral_abscissa"]) - absc) / scale) < 1e-9


def _filtered_points(n, seed=0):
    rng = np.random.default_rng(seed)
    J = log_uniform(rng, 1e-4, 1e-2, n)
    return _flat(
        FILTERED8.params(
            J=J,
            J_n=J * log_uniform(rng, 0.7, 1.4, n),
            K_env=log_uniform(rng, 1.0, 1e3, n),
            g_d=log_uniform(rng, 10, 3000, n),
            g_r=log_uniform(rng, 10, 3000, n),
            K_p=log_uniform(rng, 1, 3e3, n),
            w_i=log_uniform(rng, 500, 2e4, n),
            w_v=log_uniform(rng, 300, 1e4, n),
        ),
        n,
    )


# ~35 s of compile; the built-in loops are checked against numpy eigenvalues by default (above) and in
# CI's heavy tier (tests/test_two_inertia.py, tests/test_rigid_sensing.py)
@pytest.mark.slow
def test_eight_state_loop_against_numpy():
    p = _filtered_points(20_000)
    gen = r.analyze(p, FILTERED8)
    ev = _eigs(jax.vmap(lambda q: closed_loop(FILTERED8, q).A)(p))
    assert ev.shape[1] == 8
    absc = ev.real.max(axis=1)
    scale = np.abs(ev).max(axis=1)
    clear = ~np.asarray(gen["marginal"]) & (np.abs(absc) > 1e-9 * scale)
    st = np.asarray(gen["stable"])
    assert 0.05 < st.mean() < 0.95  # both verdicts occur
    np.testing.assert_array_equal(st[clear], (absc < 0)[clear])
    assert np.max(np.abs(np.asarray(gen["spectral_abscissa"]) - absc) / scale) < 1e-9


def test_eight_state_loop_tends_to_rigid():
    q = FILTERED8.params(preset="hard", K_p=400.0, J_n=0.0009, w_i=1e7, w_v=1e7)
    rig = r.Params.preset("hard", K_p=400.0, J_n=0.0009)
    slow = np.sort_complex(np.asarray(r.poles(rig)))
    ev = _eigs(closed_loop(FILTERED8, q).A)
    near = ev[np.abs(ev) < 1e5]
    np.testing.assert_allclose(np.sort_complex(near), slow, rtol=1e-3)


@pytest.mark.heavy
def test_max_stable_gain_of_eight_state_loop_by_bisection():
    # the exact gain limit against a dense gain scan with numpy eigenvalues
    base = FILTERED8.params(preset="medium", K_p=1.0, J_n=0.0009, w_i=3000.0, w_v=2000.0)
    got = float(r.analyze(base, FILTERED8)["max_stable_K_p"])
    ks = np.geomspace(1e-3, 1e6, 4000)
    A = jax.vmap(lambda k: closed_loop(FILTERED8, base._replace(K_p=k)).A)(ks)
    stable = _eigs(A).real.max(axis=1) < 0
    assert stable[0] and not stable.all()
    last = ks[np.nonzero(stable)[0].max()]
    nxt = ks[np.nonzero(stable)[0].max() + 1]
    assert last <= got * (1 + 1e-9) and got <= nxt * (1 + 1e-9)
    # refine: just below is stable, just above is not
    lo = np.max(_eigs(closed_loop(FILTERED8, base._replace(K_p=got * (1 - 1e-6))).A).real)
    hi = np.max(_eigs(closed_loop(FILTERED8, base._replace(K_p=got * (1 + 1e-6))).A).real)
    assert lo < 0 < hi


def test_affine_gain_check():
    generic.check_affine(RIGID)
    generic.check_affine(FILTERED8)
    sq = FILTERED8.__class__(**{**FILTERED8.__dict__, "name": "squared", "params_type": None})
    # a loop whose gain enters squared is refused
    bad = sq.__class__(
        **{
            **sq.__dict__,
            "controller": lambda p: FILTERED8.controller(p._replace(K_p=p.K_p * p.K_p)),
            "params_type": None,
        }
    )
    with pytest.raises(InputError, match="not affine in the gain K_p"):
        generic.check_affine(bad)


def test_sweep_names_its_loop(tmp_path):
    spec = r.parse_sweep('[sweep]\nloop = "rigid"\n[params]\ng_d = [100, 200]\n', source="s.toml")
    assert spec.loop is RIGID
    with pytest.raises(InputError, match=r"s\.toml: sweep\.loop: unknown loop 'nope'"):
        r.parse_sweep('[sweep]\nloop = "nope"\n[params]\ng_d = [100, 200]\n', source="s.toml")
    with pytest.raises(InputError, match="unknown loop"):
        get_loop("nope")


def test_registry_is_the_source_of_units_and_long_names():
    reg = r.METRIC_REGISTRY
    for g in r.GROUPS.values():
        for m in g.metrics:
            assert reg[m.name].kind == m.kind
            if m.kind == "float":
                assert reg[m.name].unit, m.name
            assert reg[m.name].long_name != m.name


def test_readme_loop_walkthrough():
    # the README's "a loop of your own" block, executed as written, against
    # numpy eigenvalues of its interconnected state matrix
    import pathlib
    import re

    text = (pathlib.Path(__file__).parents[1] / "README.md").read_text()
    block = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "MINI = Loop(" in b)
    ns: dict = {}
    exec(block, ns)
    mini = ns["MINI"]
    p = _flat(mini.params(g_r=np.geomspace(10, 1e4, 400), K_p=np.geomspace(1, 1e4, 400)), 400)
    out = r.analyze(p, mini)
    ev = _eigs(jax.vmap(lambda q: closed_loop(mini, q).A)(p))
    np.testing.assert_array_equal(np.asarray(out["stable"]), ev.real.max(axis=1) < 0)
    scale = np.abs(ev).max(axis=1)
    assert np.max(np.abs(np.asarray(out["spectral_abscissa"]) - ev.real.max(axis=1)) / scale) < 1e-9


# ~20 s; minimum_phase is checked against numpy's roots of the numerators by default (tests/test_stability.py)
@pytest.mark.slow
def test_zeros_of_each_output_against_scipy():
    import scipy.signal as ss

    p = _rigid_points(50, seed=5)
    for out in ("tau_ext_hat", "tau_env"):
        z = np.asarray(r.zeros(p, RIGID, out))
        for i in range(0, 50, 7):
            q = type(p)(*(np.asarray(v)[i] for v in p))
            A, b, C, d = r.loops.state_space(RIGID, q)
            k = RIGID.outputs.index(out)
            num, _ = ss.ss2tf(np.asarray(A), np.asarray(b)[:, None], np.asarray(C)[k : k + 1], [[float(d[k])]])
            ref = np.roots(np.trim_zeros(num[0], "f"))
            got = z[i][np.isfinite(z[i])]
            assert got.size == ref.size, (out, got, ref)
            scale = np.max(np.abs(ref))
            assert np.max(_root_distance(got[None, :], ref[None, :])) < 1e-8 * scale
