"""Robust maps of one g_d x g_r plane of an atlas with the ``robust`` group:
probability of stability, certified robust margin and worst-case spectral
abscissa, with the nominal design's stability boundary, the two robust
regions outlined and their best points marked (numbers from
:func:`rtobjax.reports.robustness.uncertain_slices`; this module only draws)."""

from __future__ import annotations

import numpy as np

__all__ = ["robust_figure"]


def _plane(atlas, metric, idx):
    from rtobjax.reports.plots import _cut

    return _cut(atlas, metric, "g_d", "g_r", idx).astype(np.float64)  # [g_r, g_d]


def robust_figure(atlas, u, min_probability=0.99, min_margin=1.0, size_px=(2100, 760), dpi=150):
    """Three panels for the slice ``u`` (an
    :class:`~rtobjax.reports.robustness.UncertainSlice` of ``atlas``)."""
    from matplotlib.colors import Normalize, SymLogNorm

    from rtobjax.reports.plots import _edges, _fixed_text, _new_fig

    idx = {n: 0 for n in atlas.axes}
    for k, v in u.params.items():
        if k in atlas.axes:
            idx[k] = int(np.argmin(np.abs(np.asarray(atlas.axes[k]) - v)))
    g_d, g_r = np.asarray(atlas.axes["g_d"]), np.asarray(atlas.axes["g_r"])
    xe, ye = _edges(g_d, True), _edges(g_r, True)
    P = _plane(atlas, "stable_probability", idx)
    M = _plane(atlas, "robust_margin", idx)
    MU = _plane(atlas, "robust_margin_upper", idx)
    W = _plane(atlas, "worst_spectral_abscissa", idx)
    nominal = _plane(atlas, "stable", idx)
    cap = float(np.nanmax(np.where(np.isinf(MU), M, np.nan))) if np.isinf(MU).any() else float(np.nanmax(M))

    fig = _new_fig(size_px, dpi)
    axs = fig.subplots(1, 3, sharey=True)
    fig.subplots_adjust(left=0.05, right=0.95, bottom=0.14, top=0.77, wspace=0.3)
    lt = max(1.0, float(np.nanpercentile(np.abs(W), 5))) if np.isfinite(W).any() else 1.0
    wmax = float(np.nanmax(np.abs(W[np.isfinite(W)]))) if np.isfinite(W).any() else 1.0
    panels = [
        (P, "stable probability over the samples", Normalize(0, 1), "cividis", P, min_probability,
         f"P >= {min_probability:g}", u.best_by_probability),
        (M, f"certified robust margin (searched up to {cap:g})", Normalize(0, cap), "viridis", M, min_margin,
         f"margin >= {min_margin:g}", u.best_by_margin),
        (W, "worst-case spectral abscissa [1/s]", SymLogNorm(lt, vmin=-wmax, vmax=wmax), "RdBu_r", None, None,
         None, None),
    ]  # fmt: skip
    for ax, (Z, title, norm, cmap, level_of, level, level_label, best) in zip(axs, panels, strict=True):
        mesh = ax.pcolormesh(xe, ye, Z, norm=norm, cmap=cmap, shading="flat", rasterized=True)
        fig.colorbar(mesh, ax=ax, pad=0.02, fraction=0.05)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(title, fontsize="medium")
        ax.set_xlabel("$g_{DOB}$ [rad/s]")
        X, Y = np.meshgrid(g_d, g_r)
        if (nominal > 0).any() and (nominal == 0).any():
            ax.contour(X, Y, nominal, levels=[0.5], colors="k", linewidths=1.0, linestyles="--")
        if level_of is not None and np.nanmin(level_of) < level <= np.nanmax(level_of):
            ax.contour(X, Y, np.nan_to_num(level_of, nan=-1.0), levels=[level], colors="w", linewidths=1.6)
        if best is not None:
            ax.plot(best["g_d"], best["g_r"], marker="*", ms=14, mfc="w", mec="k", ls="none")
        if level_label:
            ax.plot([], [], color="w", lw=1.6, label=level_label)
        ax.plot([], [], color="k", lw=1.0, ls="--", label="nominal stability boundary")
        if best is not None:
            ax.plot([], [], marker="*", ms=10, mfc="w", mec="k", ls="none", label="best point")
        leg = ax.legend(loc="lower left", fontsize="x-small", framealpha=0.85)
        leg.get_frame().set_facecolor("0.85")
    axs[0].set_ylabel("$g_{RTOB}$ [rad/s]")
    unc = "; ".join(
        f"{k} (design {u.params[k]:g}): {next(iter(v))} {v[next(iter(v))]}"
        for k, v in u.uncertainty.items()
        if isinstance(v, dict) and k in u.params
    )
    fixed = {k: v for k, v in u.params.items() if k not in u.uncertainty and k not in ("g_d", "g_r")}
    fig.suptitle(
        f"{atlas.attrs.get('sweep_name', '')}: robustness under uncertain parameters\n"
        f"uncertain: {unc} ({u.uncertainty.get('samples', '?')} samples)\n"
        f"design: {_fixed_text(fixed, atlas.units)}",
        fontsize="medium",
    )
    return fig
