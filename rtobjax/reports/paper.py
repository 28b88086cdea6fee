"""``rtobjax paper``: the paper's study end to end.

1. Runs the four shipped sweeps of Figs. 4-7 (``sweeps/paper_fig*.toml``,
   installed as the package data ``rtobjax._sweeps``) into atlases
   ``OUT/atlases/fig*.h5``.
2. Draws, per environment, the paper's figure (3-D surfaces of f1 coloured by
   the paper's criterion), the truth beside it (coloured by full
   Routh-Hurwitz, f1 > 0 but unstable in red) and the top view of the truth
   (2-D verdict maps), plus one summary chart over all environments; from
   the ``frequency`` group, maps of force bandwidth and gain margin with the
   margin requirements outlined, and the Pareto fronts of force bandwidth vs
   gain margin (:mod:`rtobjax.reports.performance_figures`).
3. Simulates the time-domain scenarios of Figs. 8 and 9 with
   :func:`rtobjax.simulate.simulate` (continuous linear loop, exact
   first-order-hold discretisation) and draws them, each curve labelled with
   the verdict of its closed-loop poles.
4. Writes the design guidelines of the four atlases, ``OUT/GUIDELINES.md``
   and ``OUT/guidelines.json`` (:func:`write_guidelines`: what
   ``rtobjax guidelines`` writes), and ``OUT/REPORT.md``: every figure with a
   sentence of what it shows and the numbers behind it, all computed from the
   atlases and simulations of this run, then the guidelines section.

Grid size: the shipped sweeps have 151 x 151 points in g_d x g_r. For quick
runs (tests, previews) ``grid=N`` (CLI ``--grid N``, or the environment
variable ``RTOBJAX_PAPER_GRID=N``) replaces that count by N in both axes; the
range (10 .. 1e4 rad/s) is kept. The report states the grid used.

Choices where the paper is silent (Figs. 8, 9), documented in the report:
unit step force command (1 N m at t = 0), horizon 1 s, 4000 steps; Table I
parameters (J = 0.00072 kg m^2, soft environment, g_d = g_r = 300 rad/s)
unless a scenario changes them; the values changed are listed in
:data:`SCENARIOS`. Fig. 9's two repairs (g_d alone, g_r alone) are picked
from the Fig. 4 atlas: along the line through the nominal point, the grid
value with the most negative spectral abscissa.
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtobjax.atomic import write_text_atomic
from rtobjax.errors import InputError
from rtobjax.reports import performance
from rtobjax.reports import performance_figures as pf
from rtobjax.reports.render import Renderer, render_one

__all__ = [
    "ENVIRONMENTS",
    "SCENARIOS",
    "run_paper",
    "guidelines_section",
    "write_guidelines",
    "paper_sweep",
    "time_domain",
]

#: (figure key, environment, sweep file, paper figure name)
ENVIRONMENTS = [
    ("fig4_soft", "soft", "paper_fig4_soft.toml", "Fig. 4"),
    ("fig5_medium", "medium", "paper_fig5_medium.toml", "Fig. 5"),
    ("fig6_hard", "hard", "paper_fig6_hard.toml", "Fig. 6"),
    ("fig7_hardest", "hardest", "paper_fig7_hardest.toml", "Fig. 7"),
]

#: Table I point the time-domain scenarios start from.
NOMINAL = {"J": 0.00072, "K_env": 10.0, "B": 0.01, "g_d": 300.0, "g_r": 300.0, "K_p": 400.0}

#: Figs. 8a-c: (key, caption, the parameter varied, its values, other changes)
SCENARIOS = [
    ("fig8a", "controller gain K_p", "K_p", [100.0, 1000.0, 3000.0], {}),
    ("fig8b", "inertia J", "J", [0.00072, 0.0036, 0.0072], {}),
    ("fig8c", "environment stiffness K_env", "K_env", [10.0, 100.0, 1000.0], {"K_p": 1800.0}),
]
#: Fig. 9: the unstable high-inertia loop restabilised
FIG9_BASE = {"J": 0.0072, "K_p": 400.0}
T_END, N_STEPS = 1.0, 4000

_GRID_ENV = "RTOBJAX_PAPER_GRID"


def _sweeps_dir():
    """The shipped sweep files: the package data ``rtobjax._sweeps``, which
    setup.py maps onto the repository's ``sweeps/`` folder (a
    :class:`importlib.resources.abc.Traversable`, a :class:`Path` on disk)."""
    from importlib import resources

    try:
        return resources.files("rtobjax._sweeps")
    except ModuleNotFoundError:
        raise InputError(
            "the paper's sweep files are not installed (no package rtobjax._sweeps): "
            "reinstall rtobjax (pip install . or pip install -e .)"
        ) from None


def _grid(grid) -> int | None:
    if grid is None:
        env = os.environ.get(_GRID_ENV)
        if not env:
            return None
        try:
            grid = int(env)
        except ValueError:
            raise InputError(f"{_GRID_ENV}={env!r}: expected an integer") from None
    if isinstance(grid, bool) or int(grid) != grid or not (5 <= int(grid) <= 2001):
        raise InputError(f"--grid {grid!r}: expected an integer 5..2001")
    return int(grid)


def paper_sweep(filename: str, grid: int | None = None, frequency: bool = False):
    """The SweepSpec of a shipped paper sweep, its g_d/g_r point count set to
    ``grid`` when given, and the ``frequency`` group added to its metrics
    when ``frequency`` (what :func:`run_paper` runs: the shipped files ask
    for the stability group only, the quick sweep of the README)."""
    from rtobjax.sweeping.spec import parse_sweep

    root = _sweeps_dir()
    path = root / filename
    if not path.is_file():
        raise InputError(f"{filename}: not among the installed sweep files ({root})")
    text = path.read_text(encoding="utf-8")
    if grid is not None:
        pat = re.compile(r"^(\s*g_[dr]\s*=\s*\{\s*geomspace\s*=\s*\[[^,\]]+,[^,\]]+,\s*)(\d+)(\s*\])", re.M)
        text, n = pat.subn(lambda m: f"{m.group(1)}{grid}{m.group(3)}", text)
        if n != 2:
            raise InputError(f"{path}: expected geomspace g_d and g_r axes to resize, found {n}")
    if frequency:
        text, n = re.subn(r'^metrics = \["stability"\]', 'metrics = ["stability", "frequency"]', text, flags=re.M)
        if n != 1:
            raise InputError(f'{path}: expected the line metrics = ["stability"] to add the frequency group')
    return parse_sweep(text, source=str(path), default_name=Path(filename).stem)


def _progress(enabled, total, label, unit="points", compiling="compiling the kernel..."):
    """A progress line (:class:`rtobjax.sweeping.engine.Progress`) counting
    ``unit``, with the ``compiling`` status until the first count; None when
    not ``enabled``."""
    if not enabled:
        return None
    from rtobjax.sweeping.engine import Progress

    return Progress(total, label, unit=unit, compiling=compiling)


# ------------------------------------------------------------ atlas numbers


def _panel_numbers(atlas):
    """Per (J, K_p) panel: fractions and the verdict at the nominal 300/300."""
    from rtobjax.reports.plots import paper_panels, verdict_classes

    rows = []
    for jv, kp, s in paper_panels(atlas):
        c = verdict_classes(s.z, s.stable)
        ix, iy = int(np.argmin(np.abs(s.xv - 300))), int(np.argmin(np.abs(s.yv - 300)))
        rows.append(
            {
                "J": jv,
                "K_p": kp,
                "paper": float(np.mean(s.z > 0)),
                "true": float(np.mean(c == 1)),
                "false": float(np.mean(c == 2)),
                "nom_g": (float(s.xv[ix]), float(s.yv[iy])),
                "nom_class": int(c[iy, ix]),
                "nom_sa": float(s.spectral_abscissa[iy, ix]) if s.spectral_abscissa is not None else float("nan"),
            }
        )
    return rows


_CLASS = {0: "unstable (f1 <= 0)", 1: "stable", 2: "**unstable, though f1 > 0**"}


def _pct(x):
    return f"{100 * x:.1f} %"


# ---------------------------------------------------------- time domain


@dataclass
class Run:
    label: str
    params: dict
    t: np.ndarray
    y: np.ndarray
    stable: bool
    stable_paper: bool
    sa: float


def time_domain(params_list, progress=None):
    """Simulate each dict of Params fields (one batch) with a unit step;
    returns ``(t, tau_ext_hat[n_runs, n_t], analyze results)``.
    ``progress``: a :class:`rtobjax.sweeping.engine.Status`, told while the
    batch compiles and runs (one XLA call: no count in between)."""
    from rtobjax.loops.rigid.params import Params
    from rtobjax.loops.rigid.stability import analyze
    from rtobjax.simulation.simulate import Command, simulate

    fields = sorted({k for p in params_list for k in p})
    batch = {k: np.array([p.get(k, NOMINAL.get(k)) for p in params_list], dtype=np.float64) for k in fields}
    P = Params(**batch)
    n = len(params_list)
    if progress:
        progress(f"compiling the kernel and simulating {n} step responses x {N_STEPS + 1} samples...")
    tr = simulate(P, Command(shape="step", amplitude=1.0), t_end=T_END, n_steps=N_STEPS)
    y = np.asarray(tr.tau_ext_hat)
    res = analyze(P)
    if progress:
        progress.done(f"{n} runs")
    return np.asarray(tr.t), y, {k: np.asarray(v) for k, v in res.items()}


def _fig9_choices(atlas_fig4):
    """From the Fig. 4 atlas at FIG9_BASE: the g_d (g_r held at 300) and the g_r
    (g_d held at 300) with the most negative spectral abscissa."""
    from rtobjax.reports.plots import slice2d

    s = slice2d(atlas_fig4, "spectral_abscissa", "g_d", "g_r", FIG9_BASE)
    ix, iy = int(np.argmin(np.abs(s.xv - 300))), int(np.argmin(np.abs(s.yv - 300)))
    row = np.where(s.stable[iy, :], s.z[iy, :], np.inf)
    col = np.where(s.stable[:, ix], s.z[:, ix], np.inf)
    gd = float(s.xv[int(np.argmin(row))]) if np.isfinite(row).any() else None
    gr = float(s.yv[int(np.argmin(col))]) if np.isfinite(col).any() else None
    return gd, gr


def _td_figure(title, runs, size_px=(1500, 1000), dpi=150):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi, layout="constrained")
    ax = fig.add_subplot()
    colors = ["#1b7837", "#2166ac", "#b2182b", "#762a83", "#e08214"]
    ax.axhline(1.0, color="0.5", lw=1, ls=":", label=r"command $\tau_{cmd}$ = 1 N m")
    ylo, yhi = -0.6, 2.2
    for k, r in enumerate(runs):
        verdict = "stable" if r.stable else "UNSTABLE"
        paper = "" if r.stable == r.stable_paper else (" (paper's $f_1$: stable)" if r.stable_paper else "")
        y = np.asarray(r.y, dtype=np.float64).copy()
        out = np.flatnonzero(~np.isfinite(y) | (y < ylo) | (y > yhi))
        note = ""
        c = colors[k % len(colors)]
        if out.size:  # draw up to where it leaves the window, then mark it
            k0 = int(out[0])
            note = f"; leaves the plot at {r.t[k0] * 1e3:.0f} ms"
            y[k0 + 1 :] = np.nan
            ax.plot([r.t[k0] * 1e3], [np.clip(r.y[k0], ylo, yhi)], marker="X", ms=9, color=c, ls="none")
        lab = f"{r.label}: {verdict}, max Re(p) = {r.sa:+.3g} 1/s{paper}{note}"
        ax.plot(r.t * 1e3, y, color=c, lw=1.6, label=lab, ls="-" if r.stable else "--")
    ax.set_ylim(ylo, yhi)
    ax.set_xlim(0, runs[0].t[-1] * 1e3)
    ax.set_xlabel("time [ms]")
    ax.set_ylabel(r"RTOB estimate $\hat\tau_{ext}$ [N m]")
    ax.grid(True, alpha=0.3)
    fig.legend(loc="outside lower center", fontsize="small", frameon=False, ncols=1)
    ax.set_title(title)
    return fig


def _fmt_params(p):
    return ", ".join(f"{k} = {v:g}" for k, v in p.items())


# ----------------------------------------------------------------- report


def guidelines_section(atlas_paths) -> str | None:
    """The hook for the design guidelines: Markdown from
    :func:`rtobjax.reports.guidelines.guidelines_markdown` (atlas paths in, Markdown
    out), or None when that module or function does not exist."""
    try:
        from rtobjax.reports import guidelines
    except ImportError:
        return None
    fn = getattr(guidelines, "guidelines_markdown", None)
    if fn is None:
        return None
    return fn([str(p) for p in atlas_paths], level=2)


#: written by :func:`write_guidelines` into the output folder
GUIDELINES_FILES = ("GUIDELINES.md", "guidelines.json")


def write_guidelines(atlas_paths, out) -> str:
    """Write ``out/GUIDELINES.md`` and ``out/guidelines.json``, what
    ``rtobjax guidelines ATLAS... --md GUIDELINES.md --json guidelines.json``
    writes with its default options; returns the Markdown (REPORT.md's
    guidelines section)."""
    from rtobjax.reports.guidelines import guidelines, to_markdown
    from rtobjax.sweeping.atlas import open_atlas

    opened = []
    try:
        for p in atlas_paths:
            opened.append(open_atlas(str(p)))
        g = guidelines(opened)
        md, js = to_markdown(g, level=2), g.to_json()
    finally:
        for a in opened:
            a.close()
    out = Path(out)
    write_text_atomic(out / GUIDELINES_FILES[0], md)
    write_text_atomic(out / GUIDELINES_FILES[1], js + "\n")
    return md


def run_paper(
    out="results/paper",
    *,
    pdf: bool = False,
    grid: int | None = None,
    progress: bool = True,
    only: tuple[str, ...] | None = None,
) -> Path:
    """Run the whole study into ``out``; returns the path of REPORT.md.

    ``grid``: points per g_d/g_r axis (default: the sweep files'; see the
    module docstring); ``only``: a subset of the :data:`ENVIRONMENTS` keys
    (for quick tests; ``fig4_soft`` is always kept, Fig. 9 needs it)."""
    from rtobjax.sweeping.atlas import open_atlas
    from rtobjax.sweeping.store import run_sweep

    t_start = time.perf_counter()
    grid = _grid(grid)
    out = Path(out)
    try:
        (out / "atlases").mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--output {out}: cannot create the folder ({e.strerror})") from None
    envs = ENVIRONMENTS
    if only is not None:
        bad = [k for k in only if k not in {e[0] for e in ENVIRONMENTS}]
        if bad:
            raise InputError(f"only: unknown figure {bad[0]!r} (known: {', '.join(e[0] for e in ENVIRONMENTS)})")
        envs = [e for e in ENVIRONMENTS if e[0] in only or e[0] == "fig4_soft"]
    specs = [(key, env, fig, paper_sweep(fname, grid, frequency=True)) for key, env, fname, fig in envs]
    timings = {}

    # 1. sweeps
    paths = {}
    t0 = time.perf_counter()
    for key, _env, _fig, spec in specs:
        p = out / "atlases" / f"{key}.h5"
        run_sweep(spec, p, force=True, progress=_progress(progress, spec.size, f"sweep {key}"))
        paths[key] = p
    timings["sweeps"] = time.perf_counter() - t0

    # 2. figures: drawn by worker processes (rtobjax.reports.render) while
    # this process simulates the time domain (3)
    t0 = time.perf_counter()
    numbers, perf, jobs, shape = {}, {}, [], None
    for key, _env, fig_name, _spec in specs:
        with open_atlas(paths[key]) as a:
            shape = a.shape
            numbers[key] = _panel_numbers(a)
            title = f"{fig_name}: {_desc(a)}"
            if performance.available(a.metrics):
                perf[key] = pf.panel_performance(a)
        path = str(paths[key])
        jobs += [
            (_atlas_figure, ("paper", path, title), out / f"{key}_paper"),
            (_atlas_figure, ("truth", path, title), out / f"{key}_truth"),
            (_atlas_figure, ("maps", path, title), out / f"{key}_maps"),
        ]
        if key in perf:
            jobs += [
                (_atlas_figure, ("bandwidth", path, title, perf[key]), out / f"{key}_bandwidth"),
                (_atlas_figure, ("margins", path, title, perf[key]), out / f"{key}_margins"),
            ]
    jobs.append((_summary_figure, (specs, numbers), out / "summary_fractions"))
    if perf:
        groups = [(f"{fig} ({env})", pf.paper_fronts(perf[k])) for k, env, fig, _s in specs if k in perf]
        title = "Pareto fronts of force bandwidth vs gain margin over g_d x g_r (circles: nominal 300 rad/s)"
        jobs.append((pf.pareto_figure, (groups, title), out / "pareto"))
    with Renderer(jobs, pdf=pdf) as figures:
        # 3. time domain
        t1 = time.perf_counter()
        td = _time_domain_all(paths["fig4_soft"], out, pdf, progress)
        timings["time domain"] = time.perf_counter() - t1
        figures.wait(_progress(progress, len(jobs), "figures", unit="figures", compiling=None))
    timings["figures"] = time.perf_counter() - t0

    # 4. report
    t0 = time.perf_counter()
    gl = None
    gl_err = None
    try:
        gl = write_guidelines([paths[k] for k, *_ in specs], out)
    except Exception as e:  # noqa: BLE001 - another module's failure must not lose the figures
        gl_err = f"{type(e).__name__}: {' '.join(str(e).split())[:300]}"
        for name in GUIDELINES_FILES:  # no stale guidelines from an earlier run beside this report
            (out / name).unlink(missing_ok=True)
    timings["guidelines"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    text = _report(specs, numbers, td, shape, grid, timings, gl, gl_err, pdf, perf)
    rep = out / "REPORT.md"
    write_text_atomic(rep, text)
    return rep


def _atlas_figure(kind: str, path: str, title: str, panels=None):
    """One figure of the paper atlas at ``path`` (a :mod:`rtobjax.reports.render`
    job: module level, picklable arguments): ``paper``/``truth``
    (:func:`~rtobjax.reports.plots.paper_figure`), ``maps``
    (:func:`~rtobjax.reports.plots.verdict_figure`), ``bandwidth``/``margins``
    (of :func:`~rtobjax.reports.performance_figures.panel_performance`'s ``panels``)."""
    from rtobjax.reports import plots
    from rtobjax.sweeping.atlas import open_atlas

    with open_atlas(path) as a:
        if kind in ("paper", "truth"):
            return plots.paper_figure(a, truth=kind == "truth", title=title)
        if kind == "maps":
            return plots.verdict_figure(a, title=title)
        if kind == "bandwidth":
            return pf.bandwidth_figure(a, panels, title=title)
        if kind == "margins":
            return pf.margin_figure(a, panels, title=title)
    raise ValueError(f"unknown figure kind {kind!r}")


def _summary_figure(specs, numbers, size_px=(1800, 800), dpi=150):
    from matplotlib.figure import Figure

    from rtobjax.reports.plots import COLORS

    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi, layout="constrained")
    axs = fig.subplots(1, len(specs), sharey=True, squeeze=False)[0]
    for ax, (key, env, fig_name, _s) in zip(axs, specs, strict=True):
        rows = numbers[key]
        x = np.arange(len(rows))
        tr = np.array([r["true"] for r in rows]) * 100
        fa = np.array([r["false"] for r in rows]) * 100
        un = 100 - tr - fa
        ax.bar(x, tr, color=COLORS["stable"], label="stable")
        ax.bar(x, fa, bottom=tr, color=COLORS["false_stable"], label=r"$f_1>0$ but unstable")
        ax.bar(x, un, bottom=tr + fa, color=COLORS["unstable"], label=r"unstable, $f_1 \leq 0$")
        ax.set_xticks(x, [f"{r['K_p']:g}" for r in rows], fontsize="small")
        for jv in sorted({r["J"] for r in rows}):
            xs = [k for k, r in enumerate(rows) if r["J"] == jv]
            ax.text(
                np.mean(xs),
                -0.07,
                f"J = {jv:g}",
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="top",
                fontsize="small",
            )
            if xs[0] > 0:
                ax.axvline(xs[0] - 0.5, color="k", lw=0.8)
        ax.set_title(f"{fig_name}: {env}")
        ax.set_ylim(0, 100)
    axs[0].set_ylabel(r"share of the $g_{DOB} \times g_{RTOB}$ plane [%]")
    h, lab = axs[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncols=3, frameon=False)
    kps = ", ".join(f"{v:g}" for v in dict.fromkeys(r["K_p"] for r in numbers[specs[0][0]]))
    fig.suptitle(
        "Verdict shares per panel of Figs. 4-7 (log-log plane 10 .. 10$^4$ rad/s); "
        f"bars: $P$ = {kps} for each $J$ [kg m$^2$]"
    )
    return fig


def _time_domain_all(fig4_path, out, pdf, progress):
    from rtobjax.sweeping.atlas import open_atlas

    with open_atlas(fig4_path) as a:
        gd9, gr9 = _fig9_choices(a)
    groups = []
    for key, caption, name, values, extra in SCENARIOS:
        base = {**NOMINAL, **extra}
        groups.append(
            (
                key,
                f"Fig. 8{key[-1]}: step response while {caption} changes",
                name,
                [{**base, name: v} for v in values],
                [f"{name} = {v:g}" for v in values],
            )
        )
    b9 = {**NOMINAL, **FIG9_BASE}
    p9 = [b9]
    l9 = ["g_d = g_r = 300 (nominal)"]
    if gd9 is not None:
        p9.append({**b9, "g_d": gd9})
        l9.append(f"g_d = {gd9:.4g}, g_r = 300")
    if gr9 is not None:
        p9.append({**b9, "g_r": gr9})
        l9.append(f"g_d = 300, g_r = {gr9:.4g}")
    groups.append(("fig9", "Fig. 9: the high-inertia loop restabilised by changing g_d or g_r alone", None, p9, l9))
    allp = [p for g in groups for p in g[3]]
    from rtobjax.sweeping.engine import Status

    t, y, res = time_domain(allp, progress=Status("time domain") if progress else None)
    fig_bar = _progress(progress, len(groups), "time-domain figures", unit="figures", compiling=None)
    k = 0
    td = []
    for key, title, name, plist, labels in groups:
        runs = []
        for p, lab in zip(plist, labels, strict=True):
            runs.append(
                Run(
                    lab,
                    p,
                    t,
                    y[k],
                    bool(res["stable"][k]),
                    bool(res["stable_paper"][k]),
                    float(res["spectral_abscissa"][k]),
                )
            )
            k += 1
        fixed = {kk: v for kk, v in plist[0].items() if name is None or kk != name}
        if key == "fig9":
            fixed = {kk: v for kk, v in fixed.items() if kk not in ("g_d", "g_r")}
        render_one(_td_figure, (f"{title}\n{_fmt_params(fixed)}", runs), out / key, pdf)
        td.append((key, title, fixed, runs))
        if fig_bar:
            fig_bar(len(td), len(groups))
    return td


def _report(specs, numbers, td, shape, grid, timings, gl, gl_err, pdf, perf=None) -> str:
    from rtobjax import __version__

    ng = shape[-1] if shape else "?"
    L = []
    L.append("# The paper's study, reproduced: REPORT\n")
    L.append(
        f"Made by `rtobjax paper` (rtobjax {__version__}) in {timings['total']:.0f} s "
        f"(sweeps {timings['sweeps']:.0f} s; the figures {timings['figures']:.0f} s, drawn in worker "
        f"processes while this one simulated the time domain in {timings['time domain']:.0f} s). "
        "Paper: *Study of Stability Variations in Reaction Torque Observer based Force Controllers*. "
        "Every number below is computed from the atlases in `atlases/` and the simulations of this run.\n"
    )
    L.append(
        f"Sweeps: the shipped `sweeps/paper_fig*.toml`, J x K_p x g_d "
        f"x g_r = 2 x 3 x {ng} x {ng} points each, "
        "g_d and g_r log-spaced over 10 .. 10^4 rad/s (the paper does not give its axes' range)"
        + (f"; **reduced grid ({grid} per axis)**" if grid else "")
        + ". Fractions are shares of grid points, i.e. of the area of the log-log g_d x g_r plane. "
        "*Paper-stable*: the paper's criterion f1 > 0 (eq. 3). *Stable*: full Routh-Hurwitz "
        "(all coefficients, f1 and the s^1 element c1 positive), which agrees with the poles.\n"
    )
    # overall table
    L.append("## Summary\n")
    L.append(
        "| figure | environment | paper-stable | stable | f1 > 0 but unstable | "
        "share of paper-stable points that are unstable |"
    )
    L.append("|---|---|---|---|---|---|")
    for key, env, fig_name, spec in specs:
        rows = numbers[key]
        p = np.mean([r["paper"] for r in rows])
        s = np.mean([r["true"] for r in rows])
        f = np.mean([r["false"] for r in rows])
        L.append(
            f"| {fig_name} | {env} (K_env = {spec.fixed['K_env']:g}, B = {spec.fixed['B']:g}) | {_pct(p)} | "
            f"{_pct(s)} | {_pct(f)} | {_pct(f / p) if p else 'n/a'} |"
        )
    allf = [r["false"] for k in numbers for r in numbers[k]]
    worst = max(((k, r) for k in numbers for r in numbers[k]), key=lambda kr: kr[1]["false"])
    L.append("")
    L.append(
        f"![verdict shares](summary_fractions.png)\n\nVerdict shares "
        f"of every panel of Figs. 4-7: the paper's "
        f"criterion calls on average {_pct(np.mean(allf))} of each plane stable where the loop is unstable, "
        f"at worst {_pct(worst[1]['false'])} ({worst[0]}, J = "
        f"{worst[1]['J']:g}, K_p = {worst[1]['K_p']:g}).\n"
    )
    for key, env, fig_name, spec in specs:
        rows = numbers[key]
        L.append(
            f"## {fig_name}: {env} environment (K_env = {spec.fixed['K_env']:g} N m/rad, "
            f"B = {spec.fixed['B']:g} N m s/rad)\n"
        )
        L.append(
            f"| the paper's figure (f1, coloured by f1 > 0) | the truth (full Routh-Hurwitz) |\n|---|---|\n"
            f"| ![{key} paper]({key}_paper.png) | ![{key} truth]({key}_truth.png) |\n"
        )
        lo = rows[0]
        hi_rows = [r for r in rows if r["J"] == max(x["J"] for x in rows)]
        lo_rows = [r for r in rows if r["J"] == min(x["J"] for x in rows)]
        sent = (
            f"Left, as in the paper: the surface of f1 over g_d x g_r, yellow where f1 > 0. Right, the same "
            f"surface coloured by the true verdict. For J = {lo_rows[0]['J']:g} the stable share falls from "
            f"{_pct(lo_rows[0]['true'])} at K_p = {lo_rows[0]['K_p']:g} to {_pct(lo_rows[-1]['true'])} at "
            f"K_p = {lo_rows[-1]['K_p']:g}; for J = {hi_rows[0]['J']:g} from {_pct(hi_rows[0]['true'])} to "
            f"{_pct(hi_rows[-1]['true'])}, while f1 > 0 still covers "
            f"{_pct(hi_rows[-1]['paper'])} of that last "
            f"panel."
        )
        del lo
        L.append(sent + "\n")
        L.append(
            f"![{key} maps]({key}_maps.png)\n\nTop view of the truth, with the paper's boundary f1 = 0 "
            "dashed and the nominal design g_d = g_r = 300 rad/s marked (its verdict in the table).\n"
        )
        L.append(
            "| panel | J [kg m^2] | K_p | paper-stable | stable | f1 > 0 but unstable | "
            "nominal 300/300 rad/s (nearest grid point) |"
        )
        L.append("|---|---|---|---|---|---|---|")
        for i, r in enumerate(rows):
            g = r["nom_g"]
            L.append(
                f"| ({'abcdef'[i]}) | {r['J']:g} | {r['K_p']:g} | {_pct(r['paper'])} | {_pct(r['true'])} | "
                f"{_pct(r['false'])} | {_CLASS[r['nom_class']]}, max Re(p) = {r['nom_sa']:+.3g} 1/s "
                f"at ({g[0]:.4g}, {g[1]:.4g}) |"
            )
        L.append("")
    if perf:
        L += _performance_section(specs, perf)
    L.append("## Figs. 8 and 9: time domain\n")
    L.append(
        f"Continuous linear loop (`rtobjax.simulate.simulate`, exact "
        f"first-order-hold discretisation), unit step "
        f"force command at t = 0, {T_END:g} s horizon, {N_STEPS} steps. The paper gives neither command nor "
        "horizon nor the exact values of its runs; we start from Table I (J = 0.00072 kg m^2, K_t = 0.135, "
        "B = 0.01, K_env = 10, g_d = g_r = 300 rad/s) with K_p = 400 "
        "and change one thing at a time. The legend "
        "gives each run's verdict from its closed-loop poles (max "
        "Re(p), the spectral abscissa); dashed curves "
        "are unstable. The plotted output is the RTOB estimate; the y axis is clipped at -0.6 .. 2.2 N m.\n"
    )
    for key, title, fixed, runs in td:
        L.append(f"### {title}\n")
        L.append(f"![{key}]({key}.png)\n")
        parts = []
        for r in runs:
            v = "stable" if r.stable else "unstable"
            extra = " although f1 > 0" if (not r.stable and r.stable_paper) else ""
            parts.append(
                f"{r.label}: {v}{extra} (max Re(p) = {r.sa:+.3g} 1/s, final |tau_ext_hat| = {abs(r.y[-1]):.3g} N m)"
            )
        L.append("Fixed: " + _fmt_params(fixed) + ". " + "; ".join(parts) + ".\n")
    if gl_err:
        L.append("## Design guidelines\n")
        L.append(f"The guidelines (`rtobjax.reports.paper.write_guidelines`) failed: `{gl_err}`.\n")
    elif gl:
        L.append(gl.rstrip() + "\n")
    L.append("## Files\n")
    L.append(
        "`atlases/fig*.h5`: the four atlases (open with `rtobjax.open_atlas` or `rtobjax info`); "
        "`*_paper.png`, `*_truth.png`, `*_maps.png`: Figs. 4-7; "
        + ("`*_bandwidth.png`, `*_margins.png`, `pareto.png`: bandwidth and margins; " if perf else "")
        + "`fig8[abc].png`, `fig9.png`: time domain"
        + ("" if gl_err else "; `GUIDELINES.md`, `guidelines.json`: the design guidelines (`rtobjax guidelines`)")
        + ("; PDFs beside each PNG" if pdf else "")
        + ". Redraw any atlas with e.g. "
        "`rtobjax plot atlases/fig4_soft.h5 --metric spectral_abscissa --where J=0.0072 --where K_p=400 "
        "-o sa.png`.\n"
    )
    return "\n".join(L)


def _g(v) -> str:
    return "inf" if v == float("inf") else f"{v:.3g}"


def _performance_section(specs, perf) -> list[str]:
    """REPORT lines: where the nominal design sits on the bandwidth/margin
    trade-off of each panel (numbers from pf.panel_performance)."""
    lim = performance.DEFAULTS
    L = ["## Bandwidth and margins: how good the stable designs are\n"]
    L.append(
        "From the `frequency` group of the same atlases (`rtobjax.frequency`): the force bandwidth is the "
        "-3 dB frequency of tau_env/tau_cmd (Katsura et al., IEEE TIE 2006); the margins are those of the "
        "force loop broken at K_p (`L = K_p Q/P`), so `K_p 10^(GM/20)` is the first unstable gain. "
        f"*Meets the margins*: {performance.requirement_text(lim)} (the defaults of `rtobjax guidelines`). "
        "The nominal design is the grid point nearest g_d = g_r = 300 rad/s. *Best with no worse margins*: "
        "the largest force bandwidth in the panel among points whose gain and phase margins are at least, "
        "and Ms at most, the nominal's.\n"
    )
    rows = [(k, pp) for k, *_ in specs if k in perf for pp in perf[k]]
    stable = [pp for _k, pp in rows if pp["nominal"]["stable"]]
    meets = [pp for pp in stable if pp["nominal"]["meets"]]
    dom = [pp for pp in stable if pp["nominal"]["dominated"]]
    gains = [pp["best_no_worse"]["force_bandwidth"] / pp["nominal"]["force_bandwidth"] for pp in stable]
    lo_kp = [pp for pp in stable if pp["K_p"] == min(r["K_p"] for _k, r in rows)]
    L.append(
        f"**Where the paper's nominal design sits.** Of the {len(rows)} panels of Figs. 4-7, the nominal "
        f"g_d = g_r = 300 rad/s is stable in {len(stable)} and meets the margins in {len(meets)}. In {len(dom)} "
        f"of the {len(stable)} panels where it is stable it is not on the Pareto front of force bandwidth vs "
        "gain margin: another cut-off pair has at least its bandwidth and its gain margin, one of them larger."
        + (
            f" Keeping every margin no worse than the nominal's, the best pair of the panel raises the force "
            f"bandwidth by a factor of {np.median(gains):.3g} (median over those panels; "
            f"{min(gains):.3g} .. {max(gains):.3g}); the nominal's own gain margin there is "
            f"{_g(min(pp['nominal']['gain_margin'] for pp in stable))} .. "
            f"{_g(max(pp['nominal']['gain_margin'] for pp in stable))} dB."
            if stable
            else ""
        )
        + (
            f" At K_p = {lo_kp[0]['K_p']:g} the force loop is slow whatever the cut-offs (nominal "
            f"{_g(min(pp['nominal']['force_bandwidth'] for pp in lo_kp))} .. "
            f"{_g(max(pp['nominal']['force_bandwidth'] for pp in lo_kp))} rad/s)."
            if lo_kp
            else ""
        )
        + "\n"
    )
    L.append("![Pareto fronts](pareto.png)\n")
    for key, env, fig_name, _spec in specs:
        if key not in perf:
            continue
        L.append(f"### {fig_name}: {env} environment\n")
        L.append(
            f"| force bandwidth | gain margin |\n|---|---|\n"
            f"| ![{key} bandwidth]({key}_bandwidth.png) | ![{key} margins]({key}_margins.png) |\n"
        )
        L.append(
            "| panel | J [kg m^2] | K_p | nominal: bandwidth [rad/s], GM [dB], PM [deg], Ms | meets the margins | "
            "best meeting the margins (g_d, g_r): bandwidth, GM | best with no worse margins: bandwidth (x nominal) |"
        )
        L.append("|---|---|---|---|---|---|---|")
        for i, pp in enumerate(perf[key]):
            n, b, w = pp["nominal"], pp["best"], pp["best_no_worse"]
            nom = (
                f"{_g(n['force_bandwidth'])}, {_g(n['gain_margin'])}, {_g(n['phase_margin'])}, "
                f"{_g(n['sensitivity_peak'])}"
                if n["stable"]
                else "unstable"
            )
            best = (
                f"({b['g_d']:.4g}, {b['g_r']:.4g}): {_g(b['force_bandwidth'])}, {_g(b['gain_margin'])}"
                if b is not None
                else "none"
            )
            nw = f"{_g(w['force_bandwidth'])} ({w['force_bandwidth'] / n['force_bandwidth']:.3g}x)" if w else "n/a"
            L.append(
                f"| ({'abcdef'[i]}) | {pp['J']:g} | {pp['K_p']:g} | {nom} | {'yes' if n['meets'] else 'no'} | "
                f"{best} | {nw} |"
            )
        L.append("")
    return L


def _desc(atlas) -> str:
    d = str(atlas.attrs.get("sweep_description", ""))
    return d.split(": ", 1)[-1]
