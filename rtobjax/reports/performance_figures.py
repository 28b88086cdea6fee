"""Performance over the paper's g_d x g_r panels, from atlases with the
``frequency`` group: force-bandwidth and gain-margin maps with the margin
requirements outlined, the nominal design located on the trade-off, and the
Pareto front of force bandwidth against gain margin.

:func:`panel_performance` computes the numbers (no plotting); the figures
and the paper's report only consume them. Requirements are those of
:mod:`rtobjax.reports.performance` (defaults GM >= 6 dB, PM >= 45 deg,
Ms <= 2, on stable points that are not marginal).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rtobjax.reports import performance

__all__ = [
    "NOMINAL_CUTOFF",
    "panel_performance",
    "bandwidth_figure",
    "margin_figure",
    "paper_fronts",
    "pareto_figure",
]

#: the paper's nominal design, g_d = g_r = 300 rad/s
NOMINAL_CUTOFF = 300.0
_PLANES = performance.METRICS


def panel_performance(atlas, limits: dict[str, float] | None = None) -> list[dict[str, Any]]:
    """Per (J, K_p) panel of a paper atlas (axes J, K_p, g_d, g_r): the
    planes (``[g_d, g_r]`` arrays, NaN where unstable), ``meets`` (the
    requirements), ``pareto`` and ``best`` (of
    :func:`performance.plane_performance`: the front's points, and the
    largest force bandwidth meeting the requirements or None), ``nominal``
    (the grid point nearest g_d = g_r = 300 rad/s, with its metrics, whether it meets the requirements
    and whether a point of the panel dominates it: at least its force
    bandwidth and gain margin, one of them larger) and ``best_no_worse``: the
    largest force bandwidth among points with at least the nominal's gain
    margin and phase margin and at most its Ms."""
    from rtobjax.reports.plots import _cut

    lim = {**performance.DEFAULTS, **(limits or {})}
    g_d, g_r = np.asarray(atlas.axes["g_d"]), np.asarray(atlas.axes["g_r"])
    i0 = int(np.argmin(np.abs(np.log(g_d / NOMINAL_CUTOFF))))
    j0 = int(np.argmin(np.abs(np.log(g_r / NOMINAL_CUTOFF))))
    out = []
    for a, jv in enumerate(atlas.axes["J"]):
        for b, kp in enumerate(atlas.axes["K_p"]):
            idx = {n: 0 for n in atlas.axes}
            idx.update(J=a, K_p=b)
            # [g_d, g_r] planes (plots._cut returns [its y, its x])
            pl = {m: _cut(atlas, m, "g_r", "g_d", idx) for m in _PLANES}
            good = _cut(atlas, "stable", "g_r", "g_d", idx).astype(bool)
            if "marginal" in atlas.metrics:
                good &= ~_cut(atlas, "marginal", "g_r", "g_d", idx).astype(bool)
            bw, gm, pm, ms = (pl[k] for k in ("force_bandwidth", "gain_margin", "phase_margin", "sensitivity_peak"))
            meets = performance.meets_requirements(pl, good, lim)
            plane = performance.plane_performance(pl, good, g_d, g_r, lim)

            def point(i, j, pl=pl):
                return {"g_d": float(g_d[i]), "g_r": float(g_r[j]), **{k: float(pl[k][i, j]) for k in _PLANES}}

            nom = point(i0, j0)
            nom["stable"] = bool(good[i0, j0])
            nom["meets"] = bool(meets[i0, j0])
            no_worse = None
            nom["dominated"] = False
            if nom["stable"]:
                with np.errstate(invalid="ignore"):
                    ge = good & np.isfinite(bw) & (bw >= bw[i0, j0]) & (gm >= gm[i0, j0])
                    nom["dominated"] = bool((ge & ((bw > bw[i0, j0]) | (gm > gm[i0, j0]))).any())
                    nw = good & np.isfinite(bw) & (gm >= gm[i0, j0]) & (pm >= pm[i0, j0]) & (ms <= ms[i0, j0])
                ii, jj = np.nonzero(nw)
                k = int(np.argmax(bw[ii, jj]))
                no_worse = point(int(ii[k]), int(jj[k]))
            out.append(
                {
                    "J": float(jv),
                    "K_p": float(kp),
                    "planes": pl,
                    "good": good,
                    "meets": meets,
                    "pareto": plane["pareto"],
                    "best": plane["best"],
                    "nominal": nom,
                    "best_no_worse": no_worse,
                }
            )
    return out


def _fmt(v: float) -> str:
    return f"{v:g}"


def _num(v: float) -> str:
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}"


def _panel_axes(fig, panels, ncols):
    nrows = -(-len(panels) // ncols)
    return fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False), nrows


def _map_figure(atlas, panels, metric, cbar_label, norm, cmap, title, size_px, dpi, contours, mark_best):
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    from rtobjax.reports.plots import _edges, label

    ncols = len(atlas.axes["K_p"])
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi, layout="constrained")
    axes, nrows = _panel_axes(fig, panels, ncols)
    g_d, g_r = np.asarray(atlas.axes["g_d"]), np.asarray(atlas.axes["g_r"])
    cm = plt.get_cmap(cmap).with_extremes(bad="#c8c8c8")
    mesh = None
    for k, pp in enumerate(panels):
        ax = axes[k // ncols][k % ncols]
        z = np.where(np.isposinf(pp["planes"][metric]), norm.vmax, pp["planes"][metric])
        mesh = ax.pcolormesh(_edges(g_d, True), _edges(g_r, True), z.T, cmap=cm, norm=norm, rasterized=True)
        if np.isposinf(pp["planes"][metric]).any():
            ax.contourf(
                g_d,
                g_r,
                np.isposinf(pp["planes"][metric]).T.astype(float),
                levels=[0.5, 1.5],
                colors="none",
                hatches=["//"],
            )
        for mask, color, lw, ls, _label in contours(pp):
            if mask.any() and not mask.all():
                ax.contour(g_d, g_r, mask.T.astype(float), levels=[0.5], colors=color, linewidths=lw, linestyles=ls)
        ax.set_xscale("log")
        ax.set_yscale("log")
        nom = pp["nominal"]
        ax.plot([nom["g_d"]], [nom["g_r"]], marker="o", ms=7, mfc="white", mec="k", ls="none")
        if mark_best and pp["best"] is not None:
            ax.plot([pp["best"]["g_d"]], [pp["best"]["g_r"]], marker="*", ms=13, mfc="white", mec="k", ls="none")
        letter = "abcdefghijklmnopqrstuvwxyz"[k]
        nom, best = pp["nominal"], pp["best"]
        line2 = (
            f"nominal {_num(nom['force_bandwidth'])} rad/s, {_num(nom['gain_margin'])} dB"
            if nom["stable"]
            else "nominal unstable"
        )
        line2 += (
            f"; best {_num(best['force_bandwidth'])} rad/s, {_num(best['gain_margin'])} dB"
            if best is not None
            else "; none meets the margins"
        )
        ax.set_title(f"({letter}) $J$ = {_fmt(pp['J'])}, $K_p$ = {_fmt(pp['K_p'])}\n{line2}", fontsize="small")
        if k // ncols == nrows - 1:
            ax.set_xlabel(label("g_d", "rad/s"))
        if k % ncols == 0:
            ax.set_ylabel(label("g_r", "rad/s"))
    fig.colorbar(mesh, ax=axes, label=cbar_label, shrink=0.9)
    handles = [Patch(color="#c8c8c8", label="unstable")]
    handles += [
        plt.Line2D([], [], color=color, lw=lw, ls=ls, label=text) for _m, color, lw, ls, text in contours(panels[0])
    ]
    handles.append(plt.Line2D([], [], marker="o", mfc="white", mec="k", ls="none", label="nominal 300 rad/s"))
    if mark_best:
        handles.append(
            plt.Line2D(
                [],
                [],
                marker="*",
                ms=11,
                mfc="white",
                mec="k",
                ls="none",
                label="largest bandwidth meeting the margins",
            )
        )
    if any(np.isposinf(pp["planes"][metric]).any() for pp in panels):
        handles.append(Patch(facecolor="none", hatch="//", label="inf (no gain destabilises)"))
    fig.legend(
        handles=handles, loc="outside lower center", ncols=min(len(handles), 4), fontsize="medium", frameon=False
    )
    fig.suptitle(title, fontsize="large")
    return fig


def _contour_styles(lim):
    """``pp -> [(mask, colour, line width, line style, legend text)]``."""
    req = performance.requirement_text(lim).replace("stable, not marginal, ", "")

    def contours(pp):
        pl = pp["planes"]
        with np.errstate(invalid="ignore"):
            return [
                (pp["meets"], "k", 1.6, "solid", f"meets {req}"),
                (
                    pl["gain_margin"] >= lim["min_gain_margin"],
                    "tab:red",
                    1.0,
                    "dashed",
                    f"GM = {lim['min_gain_margin']:g} dB",
                ),
                (
                    pl["phase_margin"] >= lim["min_phase_margin"],
                    "tab:cyan",
                    1.0,
                    "dotted",
                    f"PM = {lim['min_phase_margin']:g} deg",
                ),
            ]

    return contours


def bandwidth_figure(atlas, panels, limits=None, title="", size_px=(1950, 1150), dpi=150):
    """Force bandwidth over g_d x g_r per panel (log colour; grey: unstable),
    the region meeting the margin requirements outlined (solid), the GM and
    PM levels dashed/dotted, the nominal design (circle) and the panel's
    largest bandwidth meeting the margins (star)."""
    from matplotlib.colors import LogNorm

    lim = {**performance.DEFAULTS, **(limits or {})}
    bw = np.concatenate([pp["planes"]["force_bandwidth"].ravel() for pp in panels])
    bw = bw[np.isfinite(bw) & (bw > 0)]
    norm = LogNorm(vmin=max(bw.min(), bw.max() * 1e-4), vmax=bw.max()) if bw.size else LogNorm(1, 10)
    return _map_figure(
        atlas,
        panels,
        "force_bandwidth",
        "force bandwidth of $\\tau_{env}/\\tau_{cmd}$ [rad/s]",
        norm,
        "viridis",
        title + "\nforce bandwidth (-3 dB)",
        size_px,
        dpi,
        _contour_styles(lim),
        True,
    )


def margin_figure(atlas, panels, limits=None, title="", size_px=(1950, 1150), dpi=150):
    """Gain margin [dB] of the force loop broken at K_p per panel (colour
    clipped to 0..40 dB; hatched: infinite), with the requirement contours
    and the nominal design as in :func:`bandwidth_figure`."""
    from matplotlib.colors import Normalize

    lim = {**performance.DEFAULTS, **(limits or {})}
    return _map_figure(
        atlas,
        panels,
        "gain_margin",
        "gain margin [dB]",
        Normalize(0.0, 40.0),
        "magma",
        title + "\ngain margin of the force loop broken at $K_p$",
        size_px,
        dpi,
        _contour_styles(lim),
        True,
    )


def paper_fronts(panels) -> list[dict[str, Any]]:
    """:func:`pareto_figure` lines from :func:`panel_performance` panels."""
    out = []
    for pp in panels:
        nom = pp["nominal"]
        out.append(
            {
                "label": f"$J$ = {_fmt(pp['J'])}, $K_p$ = {_fmt(pp['K_p'])}",
                "points": [(p["force_bandwidth"], p["gain_margin"]) for p in pp["pareto"]],
                "nominal": (nom["force_bandwidth"], nom["gain_margin"]) if nom["stable"] else None,
            }
        )
    return out


def pareto_figure(groups, title=None, size_px=(1800, 700), dpi=150):
    """Pareto fronts of force bandwidth vs gain margin: one axes per
    ``(title, lines)`` group, each line a dict ``{label, points: [(bandwidth
    [rad/s], gain margin [dB])], nominal: (bandwidth, gain margin) or None}``
    (the nominal design as a circle of the line's colour); an infinite gain
    margin is drawn at 60 dB."""
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi, layout="constrained")
    axes = fig.subplots(1, len(groups), squeeze=False)[0]
    colors = plt.get_cmap("tab10").colors
    for ax, (sub, lines) in zip(axes, groups):
        for c, ln in enumerate(lines):
            pts = np.array(sorted(ln["points"]))
            if not len(pts):
                continue
            col = colors[c % len(colors)]
            # ascending bandwidth, descending margin: the best margin at a
            # bandwidth b is that of the next front point at or above b
            ax.step(
                pts[:, 0],
                np.minimum(pts[:, 1], 60.0),
                where="pre",
                color=col,
                lw=1.2,
                marker=".",
                ms=3,
                label=ln["label"],
            )
            if ln.get("nominal") is not None:
                ax.plot([ln["nominal"][0]], [min(ln["nominal"][1], 60.0)], "o", mfc=col, mec="k", ms=6)
        ax.set_xscale("log")
        ax.set_xlabel("force bandwidth [rad/s]")
        ax.set_title(sub, fontsize="medium")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("gain margin [dB] (inf shown at 60)")
    handles, labels = axes[0].get_legend_handles_labels()
    if labels:
        fig.legend(
            handles,
            labels,
            loc="outside lower center",
            ncols=max(1, min(len(labels), size_px[0] // 400)),
            fontsize="medium",
            frameon=False,
        )
    fig.suptitle(title or "Pareto fronts of force bandwidth vs gain margin over g_d x g_r", fontsize="large")
    return fig
