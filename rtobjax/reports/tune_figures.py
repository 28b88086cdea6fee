"""The figure of ``rtobjax tune --plot``: the worst-case objective over the
plane of the first two design variables (from :func:`rtobjax.tuning.views.design_map`),
the feasible region outlined and the infeasible one greyed, the best design
and the converged starts marked; beside it, the best design's step responses
per case (:func:`rtobjax.tuning.views.step_responses`)."""

from __future__ import annotations

import numpy as np

__all__ = ["tune_figure"]


def tune_figure(result, gmap, steps, size_px=(1300, 580), dpi=100):
    import matplotlib.colors as mcolors
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    from rtobjax.metrics import METRICS
    from rtobjax.reports.plots import _edges, label

    spec = result.spec
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi, layout="constrained")
    ax, ax2 = fig.subplots(1, 2, width_ratios=[1.15, 1])
    names = list(gmap.axes)
    obj_label = label(spec.objective, METRICS.unit(spec.objective))
    worst = "worst case " if len(spec.cases) > 1 else ""
    z = np.where(np.isfinite(gmap.objective), gmap.objective, np.nan)
    fin = z[np.isfinite(z)]
    var = {v.name: v for v in spec.variables}
    if len(names) >= 2:
        x, y = (np.asarray(gmap.axes[n]) for n in names[:2])
        logx, logy = (var[n].scale == "log" for n in names[:2])
        zz = z.reshape(len(x), len(y))
        feas = gmap.feasible.reshape(len(x), len(y))
        pos = fin.size and np.all(fin > 0) and fin.max() / fin.min() > 30
        norm = mcolors.LogNorm(fin.min(), fin.max()) if pos else mcolors.Normalize(*(np.nanpercentile(fin, [1, 99])))
        cm = plt.get_cmap("viridis").with_extremes(bad=(0, 0, 0, 0))
        ax.set_facecolor("#d0d0d0")
        ex, ey = _edges(x, logx), _edges(y, logy)
        # feasible points in full colour, infeasible ones faded, undefined ones grey
        ax.pcolormesh(ex, ey, np.where(feas, np.nan, zz).T, cmap=cm, norm=norm, alpha=0.25, rasterized=True)
        mesh = ax.pcolormesh(ex, ey, np.ma.masked_where(~feas.T, zz.T), cmap=cm, norm=norm, rasterized=True)
        if feas.any() and not feas.all():
            ax.contour(x, y, feas.T.astype(float), levels=[0.5], colors="k", linewidths=1.2)
        fig.colorbar(mesh, ax=ax, label=worst + obj_label, pad=0.02)
        if len(spec.variables) == 2 and result.U is not None and result.feasible_mask is not None:
            idx = np.nonzero(result.feasible_mask)[0]
            pts = np.array([[v.to_value(result.U[i, j]) for j, v in enumerate(spec.variables)] for i in idx])
            if len(pts):
                ax.plot(pts[:, 0], pts[:, 1], ".", color="tab:orange", ms=3, alpha=0.6, label="feasible starts' ends")
        bx, by = (result.design[n] for n in names[:2])
        ax.plot([bx], [by], marker="*", color="red", mec="k", ms=16, ls="none",
                label="best design" if result.feasible else "least violating")  # fmt: skip
        ax.set_xscale("log" if logx else "linear")
        ax.set_yscale("log" if logy else "linear")
        ax.set_xlabel(label(names[0], spec.loop.field(names[0]).unit))
        ax.set_ylabel(label(names[1], spec.loop.field(names[1]).unit))
        handles, labels = ax.get_legend_handles_labels()
        handles.append(Patch(facecolor=cm(0.6), alpha=0.25, label="infeasible in a case (faded)"))
        handles.append(Patch(facecolor="#d0d0d0", label="objective undefined (unstable)"))
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.0, -0.13), ncol=2, fontsize=8, frameon=False)
        if not feas.any():
            ax.text(0.5, 0.02, "no grid point is feasible: the feasible set is thinner than the grid",
                    transform=ax.transAxes, ha="center", va="bottom", fontsize=8,
                    bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"})  # fmt: skip
    else:
        x = np.asarray(gmap.axes[names[0]])
        feas = gmap.feasible.reshape(-1)
        ax.plot(x, z.reshape(-1), color="0.4", lw=1, label=worst + "objective")
        ax.plot(x, np.where(feas, z.reshape(-1), np.nan), color="tab:blue", lw=2.5, label="feasible")
        ax.axvline(result.design[names[0]], color="red", ls="--", label="best design")
        ax.set_xscale("log" if var[names[0]].scale == "log" else "linear")
        ax.set_xlabel(label(names[0], spec.loop.field(names[0]).unit))
        ax.set_ylabel(obj_label)
        ax.legend(fontsize=8)
    held = [f"{k} = {v:.4g}" for k, v in result.design.items() if k not in names[:2]]
    best = ", ".join(f"{k} = {v:.4g}" for k, v in result.design.items())
    ax.set_title(f"{spec.name}: {spec.sense} {spec.objective}\nbest: {best}"
                 + (f" (plane at {', '.join(held)})" if held else ""), fontsize=10)  # fmt: skip
    t = steps["t"]
    for i, (name, _vals) in enumerate(spec.cases):
        col = f"C{i}"
        sig = steps[name]
        ax2.plot(t, sig["tau_env"], color=col, lw=1.8, label=f"{name}: tau_env")
        if "tau_ext_hat" in sig:
            ax2.plot(t, sig["tau_ext_hat"], color=col, lw=1, ls="--", label=f"{name}: tau_ext_hat")
    ax2.axhline(1.0, color="0.5", lw=0.8, ls=":")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("torque [N m] (unit step command)")
    which = "best" if result.feasible else "least-violating"
    ax2.set_title(f"step responses of the {which} design", fontsize=10)
    ax2.legend(fontsize=8, ncol=2 if len(spec.cases) > 2 else 1)
    ax2.grid(alpha=0.3)
    return fig
