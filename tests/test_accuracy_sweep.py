"""The accuracy sweep of issue 15 (``-m slow``; run with ``-s`` to see the
numbers that BENCHMARKS.md quotes, each line starting ``ACCURACY``).

Over the wide ranges of ``tests/test_wide_range.py`` (J 1e-6..1, K_env 0 and
1e-9..1e6, g_d and g_r 1..1e6, K_p 1e-3..1e5, with mismatch), 1e6 points per
K_env range:

- verdict/abscissa contradictions: ``stable`` against the sign of
  ``spectral_abscissa`` outside ``marginal``;
- pole errors: every pole against numpy's batched ``eigvals`` of the
  companion matrix (LAPACK, an independent algorithm); where the two differ by
  more than 1e-9 relative to ``max(|r|, eps cond(r) |r|)``, mpmath's 50-digit
  roots decide which is wrong (numpy's QR is backward stable, not
  componentwise accurate for roots spanning many decades);
- ``first_unstable_K_p`` of the closed form against the generic path on 1e5
  points, and both against the exact boundary (bisection on 40-digit roots)
  where they differ;
- hold matrices of ``expm_hold`` on :func:`rtobjax.state_space`'s loop
  against ``scipy.linalg.expm`` of the augmented matrix (and mpmath at the
  worst points), and false ``diverged`` of the linear step response at
  stable points (numpy eigenvalues decide stability).
"""

import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
import scipy.linalg
from test_wide_range import _points, _scaled_errors

import rtobjax as r
from rtobjax.simulation.simulate import DEFAULT_GRID

pytestmark = pytest.mark.slow

EPS = np.finfo(float).eps


def _companion_roots(C):
    a = C[:, 1:] / C[:, :1]
    n = a.shape[1]
    M = np.zeros((len(C), n, n))
    M[:, 0, :] = -a
    M[:, np.arange(1, n), np.arange(n - 1)] = 1.0
    return np.linalg.eigvals(M)


def _cond(C, z):
    """Componentwise condition number of each root ``z`` (N, 4) of ``C`` (N, 5)."""
    k = np.arange(4, -1, -1)
    num = np.sum(np.abs(C)[:, None, :] * np.abs(z)[:, :, None] ** k, axis=-1)
    dC = C[:, :-1] * np.arange(4, 0, -1)
    dp = np.sum(dC[:, None, :] * z[:, :, None] ** np.arange(3, -1, -1), axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return num / np.abs(z * dp)


def _pair(got, ref):
    """``got`` reordered to match ``ref`` row by row (greedy nearest)."""
    out = np.empty_like(ref)
    for j in range(ref.shape[1]):
        d = np.abs(got - ref[:, j : j + 1])
        k = np.argmin(d, axis=1)
        out[:, j] = got[np.arange(len(got)), k]
        got = got.copy()
        got[np.arange(len(got)), k] = np.inf
    return out


@pytest.mark.parametrize("k_env", ["wide", "small", "zero"])
def test_poles_and_verdicts_1e6(k_env):
    n = 1_000_000
    p = _points(n, {"wide": 31, "small": 32, "zero": 33}[k_env], k_env)
    a = r.analyze(p)
    st, mg = np.asarray(a["stable"], bool), np.asarray(a["marginal"], bool)
    sa = np.asarray(a["spectral_abscissa"])
    contra = int((~mg & (st != (sa < 0))).sum())
    C = np.stack([np.asarray(x) for x in r.char_poly(p)], 1)
    got = np.asarray(r.poles(p))
    ref = _companion_roots(C)
    got = _pair(got, ref)
    cond = _cond(C, ref)
    scale = np.maximum(np.abs(ref), np.where(np.isfinite(cond), EPS * cond * np.abs(ref), 0))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(got == ref, 0.0, np.abs(got - ref) / scale)
    suspects = np.where(np.nanmax(rel, axis=1) > 1e-9)[0]
    # mpmath decides (capped: the suspects are numpy's as often as ours)
    checked = suspects[:2000]
    ours_wrong = [i for i in checked if max(_scaled_errors(C[i], np.asarray(r.poles(_one(p, i))))) > 1e-9]
    print(
        f"ACCURACY poles/verdicts K_env={k_env}: {n} points, {contra} contradictions outside marginal "
        f"({int(mg.sum())} marginal); {len(suspects)} points where rtobjax and numpy eigvals differ by > 1e-9 "
        f"(condition-scaled); of {len(checked)} checked with mpmath (50 digits), rtobjax wrong at {len(ours_wrong)}"
    )
    assert contra == 0
    assert not ours_wrong


def _one(p, i):
    return type(p)(*(jnp.asarray(v)[i] for v in p))


def _mp_unstable(q, k):
    """Whether ``c(k) = P + k Q`` (rtobjax's float P, Q, summed in 40 digits)
    has a root in the closed right half plane (mpmath roots)."""
    P, Q = r.char_poly_kp(q)
    with mpmath.workdps(40):
        k = mpmath.mpf(k)
        cc = [mpmath.mpf(float(a)) + k * mpmath.mpf(float(b)) for a, b in zip(P, Q, strict=True)]
        return max(mpmath.re(z) for z in mpmath.polyroots(cc, maxsteps=300, extraprec=300)) >= 0


def test_first_unstable_K_p_1e5():
    n = 100_000
    p = _points(n, 41, "wide")
    a = r.analyze(p)
    g = r.analyze(p, generic_path=True)
    x, y = np.asarray(a["first_unstable_K_p"]), np.asarray(g["first_unstable_K_p"])
    ke = np.asarray(p.K_env)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where((x == y) | (np.isinf(x) & np.isinf(y)), 0.0, np.abs(x - y) / np.abs(x))
    differ = np.where((rel > 1e-9) & (ke > 0))[0]
    # K_env = 0: a pole at 0 for every K_p, so 0 is exact (the closed form's
    # answer); the generic path sees a0 as rounding noise there
    zero_ok = bool(np.all(x[ke == 0] == 0))
    # the exact boundary by bisection on 40-digit roots decides, on a sample
    errs_c, errs_g = [], []
    for i in differ[:60]:
        q = _one(p, i)
        lo, hi = min(x[i], y[i]) * (1 - 1e-6), max(x[i], y[i]) * (1 + 1e-6)
        if _mp_unstable(q, lo) or not _mp_unstable(q, hi):
            continue  # another breakpoint nearby: skip (counted below)
        for _ in range(45):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if _mp_unstable(q, mid) else (mid, hi)
        errs_c.append(abs(x[i] - lo) / lo)
        errs_g.append(abs(y[i] - lo) / lo)
    print(
        f"ACCURACY first_unstable_K_p, {n} wide points: K_env = 0 all exactly 0: {zero_ok}; closed form and "
        f"generic path differ by > 1e-9 at {len(differ)} points with K_env > 0; of {len(errs_c)} bisected on "
        f"40-digit roots, closed-form error max {max(errs_c, default=0):.1e}, generic path max "
        f"{max(errs_g, default=0):.1e} (relative)"
    )
    assert zero_ok
    assert max(errs_c, default=0) <= 1e-9


def test_hold_matrices_vs_scipy():
    from rtobjax.numerics.expm import expm_hold

    rng = np.random.default_rng(51)
    n = 20_000
    p = _points(n, 52, "wide")
    A, b = (np.asarray(x) for x in _state_spaces(p))
    h = 10.0 ** rng.uniform(-6, -2, n)
    E, W = (np.asarray(x) for x in _vmap_hold(expm_hold)(jnp.asarray(A), jnp.asarray(b), jnp.asarray(h)))
    nn = A.shape[1]
    M = np.zeros((n, nn + 2, nn + 2))
    M[:, :nn, :nn] = A * h[:, None, None]
    M[:, :nn, nn] = b * h[:, None]
    M[:, nn, nn + 1] = 1.0
    X = scipy.linalg.expm(M)
    Er, Wr = X[:, :nn, :nn], X[:, :nn, nn:]
    err_E = np.abs(E - Er).max(axis=(1, 2)) / np.abs(Er).max(axis=(1, 2))
    err_W = np.abs(W - Wr).max(axis=(1, 2)) / np.maximum(np.abs(Wr).max(axis=(1, 2)), 1e-300)
    norm = np.abs(M[:, :nn, :nn]).sum(axis=1).max(axis=1)
    # stable points (an unstable loop's expm overflows or is as ill
    # conditioned as its growth e^(|lambda| h)); the range is
    # ||A h||_1 up to 1e11, and the estimates' realisation stays below it
    stable = np.linalg.eigvals(A).real.max(axis=1) < 0
    ok = stable & (norm <= 1e11)
    print(
        f"ACCURACY hold matrices (state_space), {int(ok.sum())} stable wide points with ||A h||_1 "
        f"{norm[ok].min():.1e}..{norm[ok].max():.1e}: max relative error E {np.nanmax(err_E[ok]):.1e}, "
        f"W {np.nanmax(err_W[ok]):.1e} (max-norm, vs scipy.linalg.expm), NaN at {int(np.isnan(err_E[ok]).sum())}; "
        f"{int((stable & (norm > 1e11)).sum())} stable points beyond 1e11"
    )
    bins = [(0, 1e3), (1e3, 1e7), (1e7, 1e11)]
    by_bin = []
    for lo, hi in bins:
        m = ok & (norm > lo) & (norm <= hi)
        by_bin.append(f"{lo:.0e}..{hi:.0e}: {int(m.sum())} points, max {np.max(err_E[m], initial=0):.1e}")
    print("ACCURACY hold matrices by ||A h||_1: " + "; ".join(by_bin))
    assert not np.isnan(err_E[ok]).any()
    m = ok & (norm <= 1e3)
    assert err_E[m].max() <= 1e-12 and err_W[m].max() <= 1e-12
    # Beyond, no float64 method reaches 1e-12: the exponential's relative
    # condition number is at least ~||A h|| (a perturbation u ||A h|| of the
    # input moves the slow modes' e^(lambda h) by as much), so the worst
    # points are judged against 60-digit mpmath of the same float matrix,
    # within a small multiple of cond * u
    worst = np.argsort(np.where(ok, np.maximum(err_E, err_W), -1.0))[-4:]
    for k in worst:
        with mpmath.workdps(60):
            Xm = np.array(mpmath.expm(mpmath.matrix(M[k].tolist())).tolist(), dtype=float)
        Em, Wm = Xm[:nn, :nn], Xm[:nn, nn:]
        ours = max(np.abs(E[k] - Em).max() / np.abs(Em).max(), np.abs(W[k] - Wm).max() / np.abs(Wm).max())
        theirs = max(np.abs(Er[k] - Em).max() / np.abs(Em).max(), np.abs(Wr[k] - Wm).max() / np.abs(Wm).max())
        cond = scipy.linalg.expm_cond(M[k])
        print(
            f"ACCURACY hold matrices vs mpmath at ||A h||_1 {norm[k]:.1e} (expm_cond {cond:.1e}): "
            f"ours {ours:.1e}, scipy {theirs:.1e}"
        )
        assert ours <= 1e-12 + 10.0 * cond * EPS / 2


def _state_spaces(p):
    import jax

    return jax.vmap(lambda q: r.state_space(q)[:2])(p)


def _closed_loops(p):
    import jax

    return jax.vmap(lambda q: r.closed_loop(r.RIGID, q))(p)


def _vmap_hold(fn):
    import jax

    return jax.jit(jax.vmap(lambda A, b, h: fn(A, b, h, 2)))


def test_false_diverged_linear():
    n = 20_000
    p = _points(n, 61, "wide")
    eig = np.linalg.eigvals(np.asarray(_closed_loops(p).A)).real.max(axis=1)
    a = r.analyze(p)
    stable = (eig < 0) & ~np.asarray(a["marginal"], bool)
    m = r.time_metrics(p)
    div = np.asarray(m["diverged"], bool)
    false_div = div & stable
    # settled: the slowest mode decayed by e^-10 within the window, so growth
    # at its end cannot be physical
    settled = stable & (np.asarray(a["spectral_abscissa"]) * float(DEFAULT_GRID.t_end) < -10)
    print(
        f"ACCURACY linear step response, {n} wide points: {int(stable.sum())} stable, {int(false_div.sum())} "
        f"flagged diverged ({int((false_div & settled).sum())} of them settled within the window)"
    )
    assert int((false_div & settled).sum()) == 0


def test_trajectories_vs_lsim_wide():
    # the README's "matches scipy.signal.lsim to 1e-8" over the wide ranges;
    # where the two differ by more, a 50-digit run of the same recursion
    # (mpmath expm of the augmented matrix, exact arithmetic steps) decides
    import scipy.signal as ss

    n = 400
    p = _points(n, 77, "wide")
    a = r.analyze(p)
    stable = np.asarray(a["stable"]) & ~np.asarray(a["marginal"])
    tr = r.simulate(p)
    t, ys = np.asarray(tr.t), np.asarray(tr.tau_ext_hat)
    u = np.broadcast_to(np.asarray(tr.tau_cmd), ys.shape)
    wrong, far = 0, []
    for k in np.flatnonzero(stable):
        q = r.Params(*(np.asarray(v)[k] if np.ndim(v) else v for v in p))
        A, b, c, _ = (np.asarray(v) for v in r.state_space(q))
        _, y, _ = ss.lsim(ss.StateSpace(A, b[:, None], c[None, :], np.zeros((1, 1))), u[k], t)
        scale = np.max(np.abs(y))
        if np.max(np.abs(ys[k] - y)) <= 1e-8 * scale:
            continue
        h = t[1] - t[0]
        M = np.zeros((6, 6))
        M[:4, :4], M[:4, 4], M[4, 5] = A * h, b * h, 1.0
        with mpmath.workdps(50):
            X = mpmath.expm(mpmath.matrix(M.tolist()))
            Ad, g1 = X[:4, :4], X[:4, 5]
            g0 = X[:4, 4] - g1
            x, ref = mpmath.matrix(4, 1), [0.0]
            for j in range(len(t) - 1):
                x = Ad * x + g0 * float(u[k, j]) + g1 * float(u[k, j + 1])
                ref.append(float(x[3, 0]))
        ref = np.array(ref)
        ours = np.max(np.abs(ys[k] - ref)) / scale
        theirs = np.max(np.abs(y - ref)) / scale
        far.append(f"{ours:.1e} (lsim {theirs:.1e})")
        wrong += ours > 1e-9
    print(
        f"ACCURACY trajectories vs scipy.signal.lsim, {int(stable.sum())} stable wide points: "
        f"{len(far)} differ by > 1e-8 relative; against 50-digit runs there, ours " + ", ".join(far)
    )
    assert wrong == 0
