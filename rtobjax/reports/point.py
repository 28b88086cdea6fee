"""One design point's report: every metric (stability, frequency, time) and
a figure of its step response, Bode diagrams of ``T`` and ``L``, Nyquist
diagram of ``L``, pole-zero map and root locus over the loop's gain.

:func:`point_report` computes (it consumes a sweep's loop, fixed values and
time options, and the point's axis values); :func:`point_figure` draws a
report. The metrics come from the engine's own groups, so they equal the
atlas'; the curves are numpy evaluations of the loop's state space for
display (the metrics never come from a curve).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rtobjax.loops.base import Loop, closed_loop

__all__ = ["broken_loop", "point_report", "point_figure"]


def broken_loop(loop: Loop, p):
    """``(A_0, u, v)`` with ``A(K) = A_0 + K u v^T`` (numpy, one point;
    ``dA/dK`` of rank one): the force loop broken at the loop's gain is
    ``L(s) = -K v^T (sI - A_0)^-1 u``, whose unity negative feedback is the
    closed loop. Raises ``ValueError`` if ``dA/dK`` is not of rank one."""
    A0 = np.asarray(closed_loop(loop, p._replace(**{loop.gain: 0.0})).A, dtype=float)
    A1 = np.asarray(closed_loop(loop, p._replace(**{loop.gain: 1.0})).A, dtype=float)
    U, s, Vt = np.linalg.svd(A1 - A0)
    if s[0] == 0 or (len(s) > 1 and s[1] > 1e-9 * s[0]):
        raise ValueError(f"loop {loop.name}: dA/d{loop.gain} is not of rank one")
    return A0, U[:, 0] * s[0], Vt[0]


def _resp(A, b, c, d, w):
    n = A.shape[0]
    M = 1j * w[:, None, None] * np.eye(n) - A
    return np.linalg.solve(M, np.broadcast_to(b.astype(complex), (len(w), n))[..., None])[..., 0] @ c + d


def _scalars(d) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        a = np.asarray(v)
        out[k] = bool(a) if a.dtype == bool else float(a)
    return out


def point_report(loop: Loop, params, time_options: dict | None = None) -> dict[str, Any]:
    """Everything about one point (``params``: the loop's NamedTuple, scalar
    fields): ``metrics`` (``{group: {metric: value}}`` for ``stability``,
    ``frequency`` and ``time``), and the curves the figure draws: ``step``
    (t, tau_cmd, the outputs), ``bode`` (w [rad/s], complex T of each output,
    L), ``poles``, ``zeros`` (of ``tau_ext_hat / tau_cmd``), ``locus`` (gains
    and the poles at each). ``time_options``: the sweep's ``[options.time]``
    (step, horizon, steps)."""
    import jax

    from rtobjax.analysis import analyze_point
    from rtobjax.analysis.frequency_report import frequency_point
    from rtobjax.analysis.generic import zeros_point
    from rtobjax.metrics.time import time_settings
    from rtobjax.simulation import loop_time
    from rtobjax.simulation.simulate import metric_options

    cmd, grid, _nl, mkw, _o = time_settings(time_options or {})
    stability = _scalars(jax.jit(lambda q: analyze_point(q, loop))(params))
    frequency = _scalars(jax.jit(lambda q: frequency_point(q, loop))(params))
    time = _scalars(
        jax.jit(lambda q: loop_time.linear_metrics_point(loop, q, cmd, grid, metric_options(cmd, grid.n_steps, **mkw)))(
            params
        )
    )
    traj = jax.jit(lambda q: loop_time.simulate_point(loop, q, cmd, grid))(params)
    traj = {k: np.asarray(v) for k, v in traj.items()}
    cl = closed_loop(loop, params)
    A, b, C, d = (np.asarray(x, dtype=float) for x in cl)
    poles = np.linalg.eigvals(A)
    zeros = np.asarray(jax.jit(lambda q: zeros_point(q, loop, loop.outputs[0]))(params))
    zeros = zeros[np.isfinite(zeros)]
    scale = max(np.max(np.abs(poles)), 1.0)
    w = np.logspace(math.log10(scale) - 5, math.log10(scale) + 2, 1500)
    bode = {"w": w}
    for o in loop.outputs:
        j = loop.signals.index(o)
        bode[o] = _resp(A, b, C[j], d[j], w)
    A0, u, v = broken_loop(loop, params)
    k = float(getattr(params, loop.gain))
    bode["L"] = _resp(A0, u, -k * v, 0.0, w)
    kmax = stability.get("max_stable_K_p", math.nan)
    top = max(1e3 * k, 10 * kmax) if math.isfinite(kmax) and kmax > 0 else 1e3 * max(k, 1e-3)
    gains = np.geomspace(max(k, 1e-3) * 1e-3, top, 400)
    locus = np.linalg.eigvals(A0[None] + gains[:, None, None] * np.outer(u, v)[None])
    return {
        "loop": loop.name,
        "params": {f: float(getattr(params, f)) for f in loop.field_names},
        "units": dict(loop.units),
        "gain": loop.gain,
        "metrics": {"stability": stability, "frequency": frequency, "time": time},
        "step": {"t": traj["t"], "tau_cmd": traj["tau_cmd"], **{o: traj[o] for o in loop.outputs}},
        "bode": bode,
        "poles": poles,
        "zeros": zeros,
        "locus": (gains, locus),
        "locus_limit": np.linalg.eigvals(A0 + kmax * np.outer(u, v)) if math.isfinite(kmax) else None,
    }


def _phase_deg(z):
    return np.degrees(np.unwrap(np.angle(z)))


def point_figure(rep: dict[str, Any], size_px=(1500, 950), dpi: int = 100):
    """The report's six panels (matplotlib Figure)."""
    import matplotlib.pyplot as plt

    from rtobjax.reports.plots import pretty

    m = {k: v for g in rep["metrics"].values() for k, v in g.items()}
    fig, ax = plt.subplots(2, 3, figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    ax = ax.ravel()
    gain = rep["gain"]
    outs = [k for k in rep["step"] if k not in ("t", "tau_cmd")]
    # 1. step response
    s = rep["step"]
    a = ax[0]
    a.plot(s["t"], s["tau_cmd"], "k:", lw=1, label="tau_cmd")
    for o in outs:
        a.plot(s["t"], s[o], lw=1.4, label=o)
    tm = rep["metrics"]["time"]
    for key, style in (("rise_time", "--"), ("settling_time", "-.")):
        v = tm.get(key, math.nan)
        if math.isfinite(v):
            a.axvline(v, color="0.4", ls=style, lw=0.8, label=f"{key.replace('_', ' ')} {v:.3g} s")
    if math.isfinite(tm.get("peak_time", math.nan)):
        a.plot([tm["peak_time"]], [tm["peak_force"]], "rv", ms=6, label=f"overshoot {tm['overshoot']:.3g}")
    a.set(xlabel="t [s]", ylabel="force [N m]", title="step response")
    a.legend(fontsize=7)
    # 2. Bode magnitude
    b = rep["bode"]
    w = b["w"]
    a = ax[1]
    for o in outs:
        a.semilogx(w, 20 * np.log10(np.abs(b[o])), label=f"{o}/tau_cmd")
    a.semilogx(w, 20 * np.log10(np.abs(b["L"])), "k", lw=1, label="L")
    for key, lab in (("force_bandwidth", "force bandwidth"), ("gain_crossover_frequency", "gain crossover")):
        v = m.get(key, math.nan)
        if math.isfinite(v):
            a.axvline(v, ls="--", lw=0.8, color="0.4")
            a.annotate(f"{lab} {v:.3g}", (v, 0), fontsize=7, rotation=90, va="bottom")
    a.axhline(0, color="0.7", lw=0.6)
    a.set(xlabel="w [rad s$^{-1}$]", ylabel="gain [dB]", title="Bode: T and L")
    a.legend(fontsize=7)
    # 3. Bode phase of L
    a = ax[2]
    a.semilogx(w, _phase_deg(b["L"]), "k", lw=1, label="L")
    for o in outs:
        a.semilogx(w, _phase_deg(b[o]), lw=1, label=f"{o}/tau_cmd")
    a.axhline(-180, color="r", lw=0.6)
    if m.get("stable"):
        gm, pm, dm = (m.get(k, math.nan) for k in ("gain_margin", "phase_margin", "delay_margin"))
        title = f"phase: GM {gm:.3g} dB, PM {pm:.3g} deg, delay margin {dm:.3g} s"
    else:
        title = "phase (unstable: no margins)"
    a.set(xlabel="w [rad s$^{-1}$]", ylabel="phase [deg]", title=title)
    a.title.set_fontsize(9)
    a.legend(fontsize=7)
    # 4. Nyquist of L
    a = ax[3]
    L = b["L"]
    a.plot(L.real, L.imag, "k", lw=1)
    a.plot(L.real, -L.imag, "k--", lw=0.6)
    a.plot([-1], [0], "r+", ms=12, mew=2)
    ms = m.get("sensitivity_peak", math.nan)
    if math.isfinite(ms):
        a.add_patch(plt.Circle((-1, 0), 1 / ms, fill=False, color="r", ls=":", lw=0.8))
    lim = max(2.5, 1.2 * (1 / ms if math.isfinite(ms) else 1))
    a.set(xlim=(-lim, lim), ylim=(-lim, lim), aspect="equal", xlabel="Re L", ylabel="Im L")
    a.set_title(f"Nyquist of L (circle: 1/Ms, Ms = {ms:.3g})" if math.isfinite(ms) else "Nyquist of L", fontsize=9)
    # 5. pole-zero map
    a = ax[4]
    p, z = rep["poles"], rep["zeros"]
    a.plot(p.real, p.imag, "x", color="C3", ms=8, label="poles")
    if len(z):
        a.plot(z.real, z.imag, "o", mfc="none", color="C0", ms=7, label=f"zeros of {outs[0]}")
    a.axvline(0, color="0.6", lw=0.6)
    a.set_xscale("symlog", linthresh=1.0)
    a.set(xlabel="Re s [s$^{-1}$]", ylabel="Im s [rad s$^{-1}$]", title="pole-zero map")
    a.legend(fontsize=7)
    # 6. root locus over the gain
    a = ax[5]
    gains, locus = rep["locus"]
    a.scatter(locus.real.ravel(), locus.imag.ravel(), c=np.repeat(np.log10(gains), locus.shape[1]), s=2, cmap="viridis")
    a.plot(p.real, p.imag, "x", color="C3", ms=8, label=f"{gain} = {rep['params'][gain]:.4g}")
    lim_p = rep["locus_limit"]
    kmax = m.get("max_stable_K_p", math.nan)
    if lim_p is not None:
        a.plot(lim_p.real, lim_p.imag, "*", color="k", ms=10, label=f"max stable {gain} = {kmax:.4g}")
    a.axvline(0, color="0.6", lw=0.6)
    a.set_xscale("symlog", linthresh=1.0)
    a.set(xlabel="Re s [s$^{-1}$]", ylabel="Im s [rad s$^{-1}$]")
    a.set_title(f"root locus over {gain} (colour: log10 {gain})")
    a.legend(fontsize=7)
    par = ", ".join(f"{pretty(k)}={v:.4g}" for k, v in rep["params"].items())
    verdict = "stable" if m.get("stable") else "UNSTABLE"
    fig.suptitle(f"{rep['loop']}: {verdict}; {par}", fontsize=10)
    fig.tight_layout()
    return fig
