"""The ``frequency`` group against python-control, dense frequency sweeps
refined by scalar optimisation, and hand-derived cases.

Tolerances: ``RTOL = 1e-6`` relative (the issue's bound) between rtobjax and
python-control's polynomial methods or a refined numpy evaluation of the
state space. Both sides are exact up to root finding or a 1-D optimisation
whose tolerance (``xatol``) is set far below it.

Definitional differences (documented in rtobjax.numerics.frequency):

- ``gain_margin`` is the UPPER gain margin (least factor > 1 that puts a pole
  on the imaginary axis), so that ``K_p * GM`` is the next unstable gain;
  python-control's ``stability_margins`` returns the crossover whose margin
  is nearest 0 dB, which may be a lower margin (< 1). It is compared with
  the least of python-control's ``returnall`` gain margins above 1.
- the sensitivity peak is compared with a refined dense sweep only:
  python-control's ``sm`` (its stationary points of ``|1 + L|``) includes
  local maxima of ``|1 + L|``, e.g. 1/sm = 1.42 where ``|S| <= 1`` on the
  whole axis (rigid, J=1.64e-3, J_n=1.03e-3, g_d=11.1, g_r=547, K_p=410).
- the delay margin is not in python-control: it is formed from its
  ``returnall`` phase margins and crossover frequencies.
"""

import warnings

import jax
import numpy as np
import pytest
from scipy import optimize

import rtobjax
from rtobjax.analysis.frequency_report import frequency_point
from rtobjax.loops.base import state_space
from rtobjax.numerics.frequency import DROP2, margins, response

control = pytest.importorskip("control")

RTOL = 1e-6
N_STABLE = 1000


def _random_points(loop, n, seed):
    """``n`` points of ``loop`` around its presets: every positive field
    log-uniform in [1/3, 3] x the preset value, nominal fields mismatched the
    same way, observer cut-offs in [10, 1e4] rad/s, K_p in [1, 3000]."""
    rng = np.random.default_rng(seed)
    presets = list(loop.preset_table)
    kw = {f: np.empty(n) for f in loop.field_names}
    for i in range(n):
        p = loop.params(presets[i % len(presets)])
        for f in loop.fields:
            v = float(getattr(p, f.name))
            kw[f.name][i] = v * 3.0 ** rng.uniform(-1, 1) if v > 0 else v
    for g in ("g_d", "g_r"):
        kw[g] = 10.0 ** rng.uniform(1, 4, n)
    kw["K_p"] = 10.0 ** rng.uniform(0, np.log10(3000), n)
    return loop.params_type(**kw)


def _take(p, i):
    return type(p)(*(float(np.asarray(v)[i]) for v in p))


def _ss(loop, p):
    return [np.asarray(x, float) for x in state_space(loop, p)]


def _loop_ss(loop, p):
    """The force loop broken at the gain, from the state matrices alone:
    ``A(K) = A0 + K u v^T`` (rank one), ``L(s) = -K v^T (sI - A0)^-1 u``."""
    k = float(getattr(p, loop.gain))
    A0 = _ss(loop, p._replace(**{loop.gain: 0.0}))[0]
    A1 = _ss(loop, p._replace(**{loop.gain: 1.0}))[0]
    U, s, Vt = np.linalg.svd(A1 - A0)
    assert s[1] <= 1e-9 * s[0]
    u, v = U[:, 0] * s[0], Vt[0]
    return A0, u, -k * v


def _freq_resp(A, b, c, d, w):
    """``c (jwI - A)^-1 b + d`` at each ``w`` by batched numpy solves."""
    n = A.shape[0]
    M = 1j * w[:, None, None] * np.eye(n) - A
    return np.linalg.solve(M, np.broadcast_to(b, (len(w), n))[..., None])[..., 0] @ c + d


def _refined_max(f, poles=(), lo=-3.0, hi=7.0, n=4000):
    """``(max, argmax)`` of ``f(w)`` over w = 0 and w in [10^lo, 10^hi]: a dense
    log grid, then a bounded scalar optimisation around each of its local
    maxima and around each lightly damped pole (numpy eigenvalues; a
    resonance a few |Re p| wide sits near |Im p|, where a grid can miss it)."""
    lw = np.linspace(lo, hi, n)
    vals = f(10.0**lw)
    brackets = [
        (10.0 ** lw[max(k - 1, 0)], 10.0 ** lw[min(k + 1, n - 1)])
        for k in range(n)
        if vals[k] >= vals[max(k - 1, 0)] and vals[k] >= vals[min(k + 1, n - 1)]
    ]
    brackets += [
        (max(abs(z.imag) - 5 * abs(z.real), 1e-3), abs(z.imag) + 5 * abs(z.real))
        for z in poles
        if abs(z.imag) > 10 * abs(z.real)
    ]
    best, arg = -np.inf, np.nan
    for a, b in brackets:
        r = optimize.minimize_scalar(
            lambda w: -f(np.array([w]))[0], bounds=(a, b), method="bounded", options={"xatol": 1e-10 * b}
        )
        if -r.fun > best:
            best, arg = float(-r.fun), float(r.x)
    try:
        f0 = float(f(np.array([0.0]))[0])
    except np.linalg.LinAlgError:  # a pole at 0 (the loop's integrator): f -> 0 for 1/|1 + L|
        f0 = -np.inf
    return (f0, 0.0) if f0 >= best else (best, arg)


#: the generic loops compile for 30-60 s each: run on purpose (-m slow)
LOOPS = ["rigid"] + [pytest.param(n, marks=pytest.mark.slow) for n in ("two_inertia", "rigid_sensing")]


def _with_special_points(loop, p):
    """``p`` with two points appended: the README's unstable rigid design
    (J = 0.0072, K_p = 400, soft: f1 > 0 but unstable), and an invalid one."""
    extra = [loop.params("soft", K_p=400.0), loop.params("soft", K_p=-1.0)]
    if loop.name == "rigid":
        extra[0] = loop.params("soft", J=0.0072, K_p=400.0)
    return type(p)(*(np.concatenate([np.asarray(v), [getattr(e, f) for e in extra]]) for f, v in zip(p._fields, p)))


@pytest.fixture(scope="module", params=LOOPS)
def case(request):
    loop = rtobjax.get_loop(request.param)
    p = _with_special_points(loop, _random_points(loop, 2 * N_STABLE + 600, seed=7))
    out = jax.jit(jax.vmap(lambda q: frequency_point(q, loop)))(p)
    out = {k: np.asarray(v) for k, v in out.items()}
    # analyze refuses the invalid (last) point: its report is padded after it
    ref = rtobjax.analyze(type(p)(*(np.asarray(v)[:-1] for v in p)), loop)
    ref = {k: np.append(np.asarray(v), np.zeros((), np.asarray(v).dtype)) for k, v in ref.items()}
    idx = np.flatnonzero(out["stable"] & ~ref["marginal"])[:N_STABLE]
    assert len(idx) == N_STABLE, f"only {len(idx)} stable points"
    return loop, p, out, ref, idx


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    same_inf = np.isinf(a) & np.isinf(b) & (np.sign(a) == np.sign(b))
    both_nan = np.isnan(a) & np.isnan(b)
    with np.errstate(invalid="ignore"):
        err = np.abs(a - b) / np.maximum(np.abs(b), 1e-300)
    return np.where(same_inf | both_nan, 0.0, np.where(np.isnan(err), np.inf, err))


def test_stable_flag_equals_the_stability_group(case):
    loop, p, out, ref, idx = case
    assert np.array_equal(out["stable"], ref["stable"])
    nan_where_unstable = [
        k for k in out if k not in ("stable", "valid") and not np.all(np.isnan(out[k][~ref["stable"]]))
    ]
    assert not nan_where_unstable


@pytest.mark.heavy
def test_bandwidth_against_python_control(case):
    loop, p, out, ref, idx = case
    worst = {"force_bandwidth": 0.0, "estimate_bandwidth": 0.0}
    outside = 0
    for i in idx:
        A, b, C, d = _ss(loop, _take(p, i))
        for key, row in (("estimate_bandwidth", 0), ("force_bandwidth", 1)):
            # python-control's own ss -> tf conversion first: its bandwidth on a
            # TransferFunction is 10x faster than on a StateSpace (same method)
            bw = control.bandwidth(control.tf(control.ss(A, b[:, None], C[row : row + 1], d[row : row + 1])))
            if np.isinf(bw) and np.isfinite(out[key][i]):
                # python-control searches its default frequency range only;
                # check the crossing it did not reach on a dense grid
                outside += 1
                w = out[key][i] * np.linspace(1e-6, 1.0, 20001)
                mag = np.abs(_freq_resp(A, b, C[row], d[row], np.concatenate([[0.0], w])))
                level = 10 ** (-3 / 20) * mag[0]
                assert abs(mag[-1] / level - 1) <= 1e-9 and np.all(mag[1:-100] > level)
                continue
            worst[key] = max(worst[key], float(_rel(out[key][i], bw)))
    assert max(worst.values()) <= RTOL, worst
    assert outside <= 0.01 * len(idx)


@pytest.mark.heavy
def test_margins_against_python_control(case):
    loop, p, out, ref, idx = case
    worst = {
        "gain_margin": 0.0,
        "phase_margin": 0.0,
        "gain_crossover_frequency": 0.0,
        "delay_margin": 0.0,
        "phase_crossover_frequency": 0.0,
    }
    for i in idx:
        A0, u, v = _loop_ss(loop, _take(p, i))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gm, pm, sm, wpc, wgc, wms = control.stability_margins(
                control.ss(A0, u[:, None], v[None, :], 0.0), returnall=True
            )
        up = gm > 1
        gm_ref = np.min(gm[up]) if up.any() else np.inf
        wpc_ref = wpc[up][np.argmin(gm[up])] if up.any() else np.nan
        worst["gain_margin"] = max(worst["gain_margin"], float(_rel(10 ** (out["gain_margin"][i] / 20), gm_ref)))
        if up.any():
            worst["phase_crossover_frequency"] = max(
                worst["phase_crossover_frequency"], float(_rel(out["phase_crossover_frequency"][i], wpc_ref))
            )
        if len(pm):
            j = int(np.argmin(np.abs(pm)))
            dm_ref = np.min(np.radians(np.remainder(pm, 360.0)) / wgc)
            worst["phase_margin"] = max(worst["phase_margin"], float(_rel(out["phase_margin"][i], pm[j])))
            worst["gain_crossover_frequency"] = max(
                worst["gain_crossover_frequency"], float(_rel(out["gain_crossover_frequency"][i], wgc[j]))
            )
            worst["delay_margin"] = max(worst["delay_margin"], float(_rel(out["delay_margin"][i], dm_ref)))
        else:
            assert np.isinf(out["phase_margin"][i]) and np.isinf(out["delay_margin"][i])
    assert max(worst.values()) <= RTOL, worst


@pytest.mark.slow  # ~25 s; the peaks are checked against python-control in the heavy tier (CI)
def test_peaks_against_a_refined_dense_sweep(case):
    """Peak gains and the sensitivity peak against a 4000-point log grid over
    10 decades refined by bounded optimisation (:func:`_refined_max`), on
    numpy solves of the state space (no polynomial of rtobjax involved).
    The grid alone missed a peak of |S| at 1176 rad/s, 0.1 % above the grid's
    best (rigid, J=1.71e-3, K_env=2364, g_d=43, g_r=27, K_p=65: a pole pair
    with damping 0.003)."""
    loop, p, out, ref, idx = case
    worst = {"force_peak": 0.0, "estimate_peak": 0.0, "sensitivity_peak": 0.0}
    sharp = []
    for i in idx[:300]:
        q = _take(p, i)
        A, b, C, d = _ss(loop, q)
        poles = np.linalg.eigvals(A)
        for key, row in (("estimate_peak", 0), ("force_peak", 1)):
            peak, _w = _refined_max(lambda w, A=A, b=b, c=C[row], d=d[row]: np.abs(_freq_resp(A, b, c, d, w)), poles)
            worst[key] = max(worst[key], float(_rel(10 ** (out[key][i] / 20), peak)))
        A0, u, v = _loop_ss(loop, q)
        ms, _w = _refined_max(lambda w, A0=A0, u=u, v=v: 1 / np.abs(1 + _freq_resp(A0, u, v, 0.0, w)), poles)
        err = float(_rel(out["sensitivity_peak"][i], ms))
        if loop.name == "rigid_sensing" and err > RTOL:
            sharp.append(err)
            continue
        worst["sensitivity_peak"] = max(worst["sensitivity_peak"], err)
    assert max(worst.values()) <= RTOL, worst
    # Known limit: rigid_sensing's |S| condition has degree 14 in w^2, above the
    # root finder's tuned degree 12; at 1 of these 300 points (a pole pair with
    # damping 0.0017 at 1893 rad/s, Ms = 1.0007) its stationary point is missed:
    # Ms comes out 8.4e-6 low (7e-4 before the widening bracket of
    # rtobjax.numerics.frequency._max_ratio). Bounded here so that a change is seen.
    assert len(sharp) <= 1 and max(sharp, default=0.0) <= 2e-5, sharp


def test_gain_margin_is_the_exact_gain_limit(case):
    """``K_p 10^(GM/20)`` is the next gain at which a pole reaches the axis:
    ``first_unstable_K_p`` where the loop is stable on (0, K_p], and
    ``max_stable_K_p`` where the stable set is one interval."""
    loop, p, out, ref, idx = case
    k = np.asarray(p.K_p)[idx]
    kgm = k * 10 ** (out["gain_margin"][idx] / 20)
    from_zero = ref["first_unstable_K_p"][idx] >= k
    assert from_zero.mean() > 0.9
    assert np.max(_rel(kgm[from_zero], ref["first_unstable_K_p"][idx][from_zero])) <= 1e-8
    interval = from_zero & (ref["first_unstable_K_p"][idx] == ref["max_stable_K_p"][idx])
    assert np.max(_rel(kgm[interval], ref["max_stable_K_p"][idx][interval])) <= 1e-8


def test_second_order_hand_case():
    """``T = w0^2 / (s^2 + 2 zeta w0 s + w0^2)``: the -3 dB point from the
    quadratic in u^2 = (w/w0)^2, and the resonance 1/(2 zeta sqrt(1-zeta^2)) at
    w0 sqrt(1-2 zeta^2), down to zeta = 1e-4 (a peak 1e-4 w0 wide that a
    frequency grid would step over)."""
    w0 = 37.0
    for zeta in (1e-4, 0.05, 0.3, 0.9):
        num = np.array([0.0, 0.0, w0**2])
        den = np.array([1.0, 2 * zeta * w0, w0**2])
        r = jax.jit(response)(num, den)
        a = 2 - 4 * zeta**2
        u2 = a / 2 + np.sqrt(a * a / 4 - 1 + 1 / DROP2)
        assert abs(float(r.bandwidth) - w0 * np.sqrt(u2)) <= 1e-12 * w0
        if zeta < 1 / np.sqrt(2):
            assert abs(float(r.peak) * 2 * zeta * np.sqrt(1 - zeta**2) - 1) <= 1e-10
            assert abs(float(r.peak_frequency) - w0 * np.sqrt(1 - 2 * zeta**2)) <= 1e-9 * w0
        else:
            assert float(r.peak) == pytest.approx(1.0, abs=1e-14) and float(r.peak_frequency) == 0.0


def test_third_order_loop_hand_case():
    """``L = K / (s (s+1) (s+2))``: phase crossover at sqrt(2), gain margin
    6/K; the gain crossover from w^6 + 5 w^4 + 4 w^2 = K^2."""
    p = np.array([1.0, 3.0, 2.0, 0.0])
    q = np.array([0.0, 0.0, 0.0, 1.0])
    for k in (0.5, 1.0, 3.0):
        m = jax.jit(margins)(p, q, k)
        assert float(m.gain_margin) == pytest.approx(6.0 / k, rel=1e-12)
        assert float(m.phase_crossover_frequency) == pytest.approx(np.sqrt(2.0), rel=1e-12)
        x = [r.real for r in np.roots([1.0, 5.0, 4.0, -k * k]) if abs(r.imag) < 1e-12 and r.real > 0]
        w = np.sqrt(x[0])
        pm = 180.0 - 90.0 - np.degrees(np.arctan(w) + np.arctan(w / 2))
        assert float(m.gain_crossover_frequency) == pytest.approx(w, rel=1e-12)
        assert float(m.phase_margin) == pytest.approx(pm, rel=1e-10)
        assert float(m.delay_margin) == pytest.approx(np.radians(pm) / w, rel=1e-10)


def test_unstable_and_invalid_points_are_nan(case):
    loop, p, out, ref, idx = case
    unstable, invalid = len(out["stable"]) - 2, len(out["stable"]) - 1
    if loop.name == "rigid":
        assert not out["stable"][unstable] and out["valid"][unstable]
        assert all(np.isnan(v[unstable]) for k, v in out.items() if k not in ("stable", "valid"))
    assert not out["valid"][invalid] and not out["stable"][invalid]
    assert all(np.isnan(v[invalid]) for k, v in out.items() if k not in ("stable", "valid"))


def test_analysis_frequency_stays_the_function():
    # the report's module is not named like the function: importing it (as
    # the first call does) must not rebind rtobjax.analysis.frequency
    # (checked without computing: a call's first step, _frequency_point, is
    # where the import happens; compiling the report cost this test ~20 s)
    import rtobjax.analysis as an

    fn = an.frequency
    import rtobjax.analysis.frequency_report  # noqa: F401

    an._frequency_point.cache_clear()
    an._frequency_point(rtobjax.RIGID)  # imports the report module
    assert an.frequency is fn and callable(an.frequency)
    assert rtobjax.frequency is fn


#: points of `rtobjax bench frequency`'s set (hard environment, J_n = J)
#: with a low sensitivity peak (Ms 1.00004-1.07, g_d near 10 rad/s) that
#: earlier rules got wrong:
#: - flat peaks: with 2 Newton steps on the slope of the expanded stationary
#:   polynomial, Ms came out 2.5-4.1 % low at the first three; at the fourth
#:   no root of that polynomial lies near the maximum (8e-4 low until the
#:   grid candidate of rtobjax.numerics.frequency._max_ratio);
#: - peaks of a closed-loop pole of damping 0.013-0.015 near a zero of |S|'s
#:   numerator: the polynomial's root lies a half-width from the maximum,
#:   out of reach of Newton and of a fixed 1 % bracket (1.3 %, 1.5 % and
#:   1.7e-5 low until the widening bracket and the bisection steps)
FLAT_MS = [
    dict(J=0.0003145444307733931, g_d=10.805689157242021, g_r=153.2329192884139, K_p=23.74702973655951),
    dict(J=0.00041358855170499945, g_d=10.953705315353515, g_r=489.7022549681168, K_p=12.437382889434776),
    dict(J=0.001653860093994415, g_d=14.479890576706442, g_r=289.70010667622205, K_p=0.5916157817764132),
    dict(J=0.00042661909086860294, g_d=10.060239463821192, g_r=29.582501727301526, K_p=9.639398114994892),
    dict(J=0.00019878667081960974, g_d=10.16527961584104, g_r=36.46184073324645, K_p=121.16401447933254),
    dict(J=0.00021421639703801527, g_d=11.20289711584543, g_r=41.92368659191907, K_p=116.53496075976399),
    dict(J=0.00016224480190636615, g_d=10.440521697840172, g_r=46.245446894336865, K_p=0.35516209545914396),
]


@pytest.mark.heavy
def test_flat_sensitivity_peaks_against_a_refined_dense_sweep():
    loop = rtobjax.get_loop("rigid")
    errs = []
    for kw in FLAT_MS:
        p = loop.params("hard", **kw)
        got = float(rtobjax.frequency(p, loop)["sensitivity_peak"])
        A0, u, v = _loop_ss(loop, p)
        poles = np.linalg.eigvals(_ss(loop, p)[0])
        ms, _w = _refined_max(lambda w, A0=A0, u=u, v=v: 1 / np.abs(1 + _freq_resp(A0, u, v, 0.0, w)), poles)
        assert got <= ms * (1 + 1e-12), (kw, got, ms)  # a value of |S| on the axis, never above its maximum
        errs.append(float(_rel(got, ms)))
    assert max(errs) <= 1e-9, errs
