"""Pictures of stability atlases (matplotlib, Agg backend).

Pure plotting: every function here consumes an :class:`rtobjax.Atlas` (or
arrays read from one) and returns a :class:`matplotlib.figure.Figure`;
nothing is computed about the loop here beyond classifying verdicts.

- :func:`plot_map`: a 2-D map of any metric over two chosen axes, the other
  axes fixed by ``where={name: value}`` (the nearest coordinate, or with
  ``nearest=False`` exactly a grid value; an axis left out takes its first
  value), the stability boundary (``stable``, full
  Routh-Hurwitz) drawn solid and the paper's boundary ``f1 = 0`` dashed;
  ``surface=True`` draws a 3-D surface instead.
- :func:`plot_facets`: small multiples of :func:`plot_map` over a third axis,
  one shared colour scale.
- :func:`paper_figure`: the paper's Figs. 4-7 (rows J, columns K_p, 3-D
  surface of f1 over g_d x g_r), coloured by the paper's criterion (yellow
  stable, blue unstable) or by the truth (full Routh-Hurwitz, with the points
  where f1 > 0 but the loop is unstable in red and their area fraction in
  each panel title); :func:`verdict_figure` is the same as 2-D maps.

Colour maps: signed metrics (:data:`SIGNED`) use a diverging map centred at
0 (red where the loop is worse), symmetric-log when they span more than three
decades; other floats use a sequential map (log when positive over more than
three decades); booleans two colours. Axes that are log-spaced (g_d, g_r of
the paper's sweeps) are drawn on log scales (3-D: log10 coordinates with
``10^k`` tick labels). Non-finite values (e.g. ``max_stable_K_p`` where no
gain destabilises the loop) are grey.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field

import matplotlib

matplotlib.use("Agg")

import matplotlib.colors as mcolors  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402

from rtobjax.errors import InputError  # noqa: E402
from rtobjax.metrics import METRICS as METRIC_REGISTRY  # noqa: E402

__all__ = [
    "SIGNED",
    "COLORS",
    "Slice",
    "slice2d",
    "grid_index",
    "grid_match",
    "verdict_classes",
    "plot_map",
    "plot_facets",
    "paper_figure",
    "verdict_figure",
    "save",
    "parse_size",
]

#: Metrics whose sign matters; drawn with a diverging map centred at 0. The
#: value says which sign is bad (drawn red).
SIGNED: dict[str, int] = METRIC_REGISTRY.signed()

#: Verdict colours: the paper's yellow/blue and the truth's third colour.
COLORS = {
    "stable": "#f6c700",  # yellow: stable
    "unstable": "#1f4e9c",  # blue: unstable
    "false_stable": "#d7301f",  # red: f1 > 0 (paper: stable) but unstable
}

_PRETTY = {
    "J": r"$J$",
    "J_n": r"$J_n$",
    "K_t": r"$K_t$",
    "K_tn": r"$K_{tn}$",
    "B": r"$B$",
    "B_n": r"$B_n$",
    "K_env": r"$K_{env}$",
    "g_d": r"$g_{DOB}$",
    "g_r": r"$g_{RTOB}$",
    "K_p": r"$K_p$",
    "T_s": r"$T_s$",
    "f1": r"$f_1$",
    "routh_c1": r"Routh $c_1$",
}


#: UDUNITS spellings shown as engineers write them
_SHOWN_AS = {"0.05 lg(re 1)": "dB", "degree": "deg"}


def _unit_tex(u: str) -> str:
    u = (u or "").strip()
    if not u or u in ("bool", "1"):
        return ""
    if u in _SHOWN_AS:
        return _SHOWN_AS[u]
    # UDUNITS exponents ("kg-1 m-2", "rad s-1", "kg m2") as superscripts
    return re.sub(r"\b([A-Za-z]+)(-?\d+)\b", lambda m: f"{m.group(1)}$^{{{m.group(2)}}}$", u)


def pretty(name: str) -> str:
    """Typeset name of a parameter or metric: the table above, else a symbol
    with a short base and a subscript (``K_s`` -> ``$K_{s}$``, ``w_i``), else
    the name with spaces (``spectral abscissa``)."""
    if name in _PRETTY:
        return _PRETTY[name]
    m = re.fullmatch(r"([A-Za-z]{1,2})_([A-Za-z0-9]+)", name)
    return rf"${m.group(1)}_{{{m.group(2)}}}$" if m else name.replace("_", " ")


def label(name: str, unit: str = "") -> str:
    """``pretty name [unit]`` for an axis or colour bar."""
    u = _unit_tex(unit)
    p = pretty(name)
    return f"{p} [{u}]" if u else p


def value_text(name: str, value: float, unit: str = "") -> str:
    """``name = value unit`` for titles (``$K_{env}$ = 1000 N m rad$^{-1}$``)."""
    u = _unit_tex(unit)
    return f"{pretty(name)} = {_fmt(value)}" + (f" {u}" if u else "")


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _is_log(v: np.ndarray) -> bool:
    v = np.asarray(v, dtype=np.float64)
    if len(v) < 3 or np.any(v <= 0):
        return False
    r = v[1:] / v[:-1]
    return bool(np.ptp(np.log(r)) < 1e-6 * abs(np.log(r).mean()) + 1e-12 and v.max() / v.min() > 20)


def _edges(v: np.ndarray, log: bool) -> np.ndarray:
    w = np.log10(v) if log else np.asarray(v, dtype=np.float64)
    if len(w) == 1:
        e = np.array([w[0] - 0.5, w[0] + 0.5])
    else:
        mid = 0.5 * (w[1:] + w[:-1])
        e = np.concatenate([[2 * w[0] - mid[0]], mid, [2 * w[-1] - mid[-1]]])
    return 10**e if log else e


@dataclass
class Slice:
    """A 2-D cut of an atlas: ``z[i_y, i_x]`` over ``xv`` x ``yv``; ``fixed``
    holds the axis values used for the other axes (nearest coordinate), and
    ``stable``/``stable_paper`` the verdicts on the same cut (None when the
    atlas lacks them)."""

    metric: str
    x: str
    y: str
    xv: np.ndarray
    yv: np.ndarray
    z: np.ndarray
    fixed: dict[str, float]
    kind: str
    unit: str
    long_name: str
    stable: np.ndarray | None = None
    stable_paper: np.ndarray | None = None
    f1: np.ndarray | None = None
    spectral_abscissa: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


#: relative tolerance within which a ``where`` value is a grid value: values
#: printed with 6 significant digits (``rtobjax info``, the error messages) match
GRID_RTOL = 5e-6


def grid_text(ax: np.ndarray, value: float, limit: int = 20) -> str:
    """The grid values of an axis for an error message: all of them up to
    ``limit``, else the ends and the two around ``value``."""
    sa = np.sort(np.asarray(ax, dtype=np.float64))
    txt = [f"{v:.6g}" for v in sa]
    if len(txt) <= limit:
        return ", ".join(txt)
    i = int(np.clip(np.searchsorted(sa, value), 1, len(sa) - 1))
    near = txt[max(i - 1, 3) : min(i + 1, len(txt) - 3)]
    parts = [", ".join(txt[:3]), *([", ".join(near)] if near else []), ", ".join(txt[-3:])]
    return " ... ".join(parts) + f" ({len(txt)} values)"


def grid_match(ax, value: float) -> int | None:
    """Index of the grid value of ``ax`` equal to ``value`` within
    :data:`GRID_RTOL` (or 1e-12 of the axis span, for 0); None when off the grid."""
    ax = np.asarray(ax, dtype=np.float64)
    if ax.size == 0 or not np.isfinite(value):
        return None
    i = int(np.argmin(np.abs(ax - value)))
    span = max(float(ax.max() - ax.min()), float(np.abs(ax).max()), 1e-300)
    d = abs(ax[i] - value)
    return i if d <= GRID_RTOL * max(abs(ax[i]), abs(value)) or d <= 1e-12 * span else None


def grid_index(atlas, name: str, value: float, nearest: bool = False, opt: str = "--where") -> int:
    """Index of ``value`` on the axis ``name`` of ``atlas``: a grid value
    (within :data:`GRID_RTOL`) or, with ``nearest``, the nearest one inside the
    axis' range. One-line InputError naming ``opt`` and listing the grid
    values otherwise."""
    if name not in atlas.axes:
        raise InputError(f"{atlas.path}: {opt} {name}: {name!r} is not an axis (axes: {', '.join(atlas.axes)})")
    ax = np.asarray(atlas.axes[name], dtype=np.float64)
    value = float(value)
    i = grid_match(ax, value)
    if i is not None:
        return i
    lo, hi = float(ax.min()), float(ax.max())
    span = max(hi - lo, abs(hi), 1e-300)
    i = int(np.argmin(np.abs(ax - value)))
    if not (lo - 1e-9 * span <= value <= hi + 1e-9 * span):
        raise InputError(
            f"{atlas.path}: {opt} {name}={value:g} is outside the axis range [{lo:g}, {hi:g}] "
            f"(grid: {grid_text(ax, value)})"
        )
    if nearest:
        return i
    raise InputError(
        f"{atlas.path}: {opt} {name}={value:g} is not a grid value of {name} (grid: {grid_text(ax, value)}); "
        f"give one of them, or add --nearest to use the nearest ({ax[i]:.6g})"
    )


def check_request(
    atlas,
    metric: str,
    x: str,
    y: str,
    where: Mapping[str, float] | None = None,
    facet=None,
    nearest: bool = True,
):
    """Validate a plot request against ``atlas`` (one-line InputError naming
    the bad metric / axis / value); returns the index of every non-plotted axis.
    ``where`` values: the nearest grid value (``nearest``, the default) or
    exactly a grid value (:func:`grid_index`)."""
    if metric not in atlas.metrics:
        raise InputError(f"{atlas.path}: no metric {metric!r} (has {', '.join(atlas.metrics)})")
    where = dict(where or {})
    plotted = [x, y] + ([facet] if facet else [])
    for opt, name in zip(("--x", "--y", "--facet")[: len(plotted)], plotted, strict=True):
        if name not in atlas.axes:
            raise InputError(f"{atlas.path}: {opt} {name!r} is not an axis (axes: {', '.join(atlas.axes)})")
        if len(atlas.axes[name]) < 2 and opt != "--facet":
            raise InputError(f"{atlas.path}: {opt} {name!r} has a single value; choose an axis with several")
    if len(set(plotted)) != len(plotted):
        raise InputError(f"{atlas.path}: --x, --y and --facet must be different axes (got {', '.join(plotted)})")
    idx = {}
    for name, value in where.items():
        if name in plotted:
            raise InputError(f"{atlas.path}: --where {name}: {name} is a plotted axis; it cannot be fixed")
        idx[name] = grid_index(atlas, name, value, nearest=nearest)
    for name in atlas.axes:
        if name not in plotted and name not in idx:
            idx[name] = 0
    return idx


def _cut(atlas, metric, x, y, idx):
    sel = []
    for name in atlas.axes:
        sel.append(slice(None) if name in (x, y) else idx[name])
    d = atlas.dataset(metric)
    z = np.asarray(d[tuple(sel)])
    if atlas.kind(metric) == "bool":
        z = z.astype(bool)
    rest = [n for n in atlas.axes if n in (x, y)]
    if rest == [x, y]:
        z = z.T  # -> [y, x]
    return z


def slice2d(
    atlas, metric: str, x: str, y: str, where: Mapping[str, float] | None = None, _idx=None, nearest: bool = True
) -> Slice:
    """The cut of ``metric`` over axes ``x`` (columns) and ``y`` (rows), the
    other axes at ``where`` (:func:`check_request`)."""
    idx = check_request(atlas, metric, x, y, where, nearest=nearest) if _idx is None else _idx
    z = _cut(atlas, metric, x, y, idx)
    d = atlas.dataset(metric)
    unit = str(d.attrs.get("units", ""))
    long_name = str(d.attrs.get("long_name", metric))
    fixed = {n: float(atlas.axes[n][i]) for n, i in idx.items()}
    s = Slice(metric, x, y, atlas.axes[x], atlas.axes[y], z, fixed, atlas.kind(metric), unit, long_name)
    for m in ("stable", "stable_paper", "f1", "spectral_abscissa"):
        if m in atlas.metrics:
            setattr(s, m, z if m == metric else _cut(atlas, m, x, y, idx))
    return s


def verdict_classes(f1, stable) -> np.ndarray:
    """0: unstable and f1 <= 0; 1: stable; 2: f1 > 0 (paper: stable) but unstable."""
    f1 = np.asarray(f1)
    stable = np.asarray(stable, dtype=bool)
    return np.where(stable, 1, np.where(f1 > 0, 2, 0)).astype(np.int8)


# --------------------------------------------------------------- colour scales


@dataclass
class _Scale:
    cmap: mcolors.Colormap
    norm: mcolors.Normalize
    ticks: list | None = None
    ticklabels: list | None = None
    ztf: object = None  # z transform for 3-D (None: identity)
    zfmt: object = None


def _sym_tf(linthresh):
    return lambda v: np.sign(v) * np.log10(1.0 + np.abs(v) / linthresh)


def _sym_inv(linthresh):
    return lambda t: np.sign(t) * linthresh * (10 ** np.abs(t) - 1.0)


def _decade_ticks(lo, hi, linthresh, nmax=6):
    """Values 0 and +-10^k (k >= log10 linthresh) within [lo, hi], thinned to
    at most ``nmax`` per sign."""
    out = []
    for sign, lim in ((-1, -lo), (1, hi)):
        if lim <= linthresh:
            continue
        k0, k1 = int(np.ceil(np.log10(linthresh) + 1e-9)), int(np.floor(np.log10(lim) + 1e-9))
        ks = list(range(k0, k1 + 1))
        step = max(1, int(np.ceil(len(ks) / nmax)))
        ks = ks[::-1][::step][::-1] if sign > 0 else ks[::-1][::step][::-1]
        out += [sign * 10.0**k for k in ks]
    if lo <= 0 <= hi:
        out.append(0.0)
    return sorted(out)


def _tick_tex(v: float) -> str:
    if v == 0:
        return "0"
    e = np.log10(abs(v))
    if abs(e - round(e)) < 1e-6:
        k = int(round(e))
        if -1 <= k <= 2:
            return f"{v:g}"
        return rf"${'-' if v < 0 else ''}10^{{{k}}}$"
    return f"{v:.3g}"


def _sym_fmt(linthresh):
    inv = _sym_inv(linthresh)

    def f(t, _pos=None):
        return _tick_tex(float(inv(t)))

    return f


def _centred_symlog(vneg, vpos, lt):
    """A norm with 0 at the centre of the colour map, symmetric-log on each side,
    each side scaled to its own data range (so a small negative part still uses
    the full half of the map)."""
    sneg = np.log10(1 + max(vneg, lt) / lt)
    spos = np.log10(1 + max(vpos, lt) / lt)

    def fwd(v):
        v = np.asarray(v, dtype=np.float64)
        a = np.log10(1 + np.abs(v) / lt)
        return np.where(v >= 0, a / spos, -a / sneg)

    def inv(t):
        t = np.asarray(t, dtype=np.float64)
        return np.where(t >= 0, lt * (10 ** (t * spos) - 1), -lt * (10 ** (-t * sneg) - 1))

    return mcolors.FuncNorm((fwd, inv), vmin=-max(vneg, lt), vmax=max(vpos, lt))


def _scale(metric: str, kind: str, zs: list[np.ndarray]) -> _Scale:
    if kind == "bool":
        cmap = mcolors.ListedColormap([COLORS["unstable"], COLORS["stable"]])
        cmap = cmap.with_extremes(bad="lightgrey")
        return _Scale(cmap, mcolors.BoundaryNorm([-0.5, 0.5, 1.5], 2), [0, 1], ["False", "True"])
    fin = np.concatenate([np.asarray(z, dtype=np.float64)[np.isfinite(z)].ravel() for z in zs])
    if fin.size == 0:
        fin = np.array([0.0, 1.0])
    lo, hi = float(fin.min()), float(fin.max())
    if metric in SIGNED:
        bad = SIGNED[metric]
        cmap = plt.get_cmap("RdBu_r" if bad > 0 else "RdBu").copy()
        cmap = cmap.with_extremes(bad="lightgrey")
        vmax = float(np.max(np.abs(fin))) or 1.0
        nz = np.abs(fin[fin != 0])
        lt = float(np.percentile(nz, 5)) if nz.size else vmax
        lt = 10 ** np.floor(np.log10(max(lt, vmax * 1e-6)))
        if vmax / lt > 1e3:
            vneg, vpos = max(-lo, 0.0), max(hi, 0.0)
            norm = _centred_symlog(vneg, vpos, lt)
            ticks = _decade_ticks(-max(vneg, lt), max(vpos, lt), lt)
            return _Scale(cmap, norm, ticks, [_tick_tex(t) for t in ticks], ztf=_sym_tf(lt), zfmt=lt)
        return _Scale(
            cmap,
            mcolors.TwoSlopeNorm(0.0, min(lo, -1e-300), max(hi, 1e-300))
            if lo < 0 < hi
            else mcolors.Normalize(-vmax, vmax),
        )
    cmap = plt.get_cmap("viridis").copy()
    cmap = cmap.with_extremes(bad="lightgrey")
    if hi == lo:
        hi = lo + 1.0
    if lo > 0 and hi / lo > 1e3:
        return _Scale(cmap, mcolors.LogNorm(lo, hi), ztf=np.log10, zfmt="log")
    return _Scale(cmap, mcolors.Normalize(lo, hi))


def _set_zticks(ax, sc_zfmt, zlo, zhi):
    """Tick the (transformed) z axis of a 3-D plot at readable values."""
    from matplotlib.ticker import FixedLocator

    if sc_zfmt is None:
        return
    if sc_zfmt == "log":
        ax.zaxis.set_major_locator(FixedLocator(np.arange(np.ceil(zlo), np.floor(zhi) + 1)))
        ax.zaxis.set_major_formatter(FuncFormatter(_log_fmt))
        return
    lt = float(sc_zfmt)
    tf, inv = _sym_tf(lt), _sym_inv(lt)
    ticks = _decade_ticks(float(inv(zlo)), float(inv(zhi)), lt, nmax=4)
    ax.zaxis.set_major_locator(FixedLocator([float(tf(t)) for t in ticks]))
    ax.zaxis.set_major_formatter(FuncFormatter(_sym_fmt(lt)))


def _log_fmt(t, _pos=None):
    if abs(t - round(t)) < 0.02:
        return rf"$10^{{{int(round(t))}}}$"
    return ""


def _fixed_text(fixed: Mapping[str, float], units: Mapping[str, str]) -> str:
    return ", ".join(value_text(k, v, units.get(k, "")) for k, v in fixed.items())


# ----------------------------------------------------------------- 2-D maps


def _draw_map(ax, s: Slice, sc: _Scale, boundary: bool = True):
    xl, yl = _is_log(s.xv), _is_log(s.yv)
    z = np.ma.masked_invalid(s.z.astype(np.float64))
    m = ax.pcolormesh(
        _edges(s.xv, xl), _edges(s.yv, yl), z, cmap=sc.cmap, norm=sc.norm, shading="flat", rasterized=True
    )
    if xl:
        ax.set_xscale("log")
    if yl:
        ax.set_yscale("log")
    handles = []
    # +inf is a value (a margin or gain limit that never runs out), not a hole like NaN
    # (an unstable or invalid point): hatched white, so the two greys are not confused
    top = np.isposinf(np.asarray(s.z, dtype=np.float64))
    if top.any() and len(s.xv) > 1 and len(s.yv) > 1:
        ax.contourf(s.xv, s.yv, top.astype(float), levels=[0.5, 1.5], colors=["white"], hatches=["//"])
        handles.append(Patch(facecolor="white", edgecolor="0.3", hatch="//", label="+inf (no limit)"))
    if boundary:
        pb = None if s.f1 is None else np.where(np.isfinite(s.f1), s.f1, 0.0)
        for a, style, lab in (
            (_boundary_field(s), "-", "stability boundary (Routh-Hurwitz)"),
            (pb, "--", r"paper's boundary $f_1 = 0$"),
        ):
            if a is None or not (np.nanmin(a) < 0 < np.nanmax(a)):
                continue
            ax.contour(s.xv, s.yv, a, levels=[0.0], colors="k", linestyles=style, linewidths=1.2)
            handles.append(plt.Line2D([], [], color="k", ls=style, lw=1.2, label=lab))
    ax.set_xlabel(label(s.x, _axis_unit(s.x)))
    ax.set_ylabel(label(s.y, _axis_unit(s.y)))
    return m, handles


def _boundary_field(s: Slice):
    """A field whose zero level is the true stability boundary: minus the
    spectral abscissa where the atlas has it (smooth), else stable - 1/2."""
    if s.spectral_abscissa is not None:
        a = -np.asarray(s.spectral_abscissa, dtype=np.float64)
        a = np.where(np.isfinite(a), a, 0.0)
        if s.stable is not None:  # keep the verdict's sign (marginal points, coefficient signs)
            a = np.where(s.stable, np.abs(a) + 1e-300, -np.abs(a) - 1e-300)
        return a if a.min() < 0 < a.max() else None
    if s.stable is not None:
        a = s.stable.astype(float) - 0.5
        return a if a.min() < 0 < a.max() else None
    return None


def _axis_unit(name):
    from rtobjax.loops.rigid.params import UNITS

    return UNITS.get(name, "")


def _metric_label(s: Slice) -> str:
    return label(s.metric, s.unit) if s.kind != "bool" else s.metric


def _colorbar(fig, mappable, sc: _Scale, ax, lab, pad=0.02):
    cb = fig.colorbar(mappable, ax=ax, shrink=0.9, pad=pad)
    if sc.ticks is not None:
        cb.set_ticks(sc.ticks)
        cb.set_ticklabels(sc.ticklabels)
    cb.set_label(lab)
    return cb


def _surface(ax, X, Y, Z, facecolors, stride, **kw):
    """``ax.plot_surface(X, Y, Z, facecolors=..., rstride=cstride=stride,
    **kw)``, its quadrilaterals built with numpy where ``stride`` is 1 and
    every value is finite: matplotlib builds each face and converts each
    face's colour in a Python loop whenever ``facecolors`` is given (a
    151 x 151 panel: 22,500 faces, ~0.7 s; a paper figure has 6 panels). The
    same polygons in the same order, the same colours and shading, so the
    same image (checked byte for byte on the paper's figures)."""
    from mpl_toolkits.mplot3d import art3d

    X, Y, Z = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (X, Y, Z)))
    fc = np.asarray(facecolors, np.float64)
    if stride != 1 or Z.ndim != 2 or min(Z.shape) < 2 or not all(np.isfinite(a).all() for a in (X, Y, Z)):
        return ax.plot_surface(X, Y, Z, facecolors=facecolors, rstride=stride, cstride=stride, **kw)
    had_data = ax.has_data()
    # each face's corners in matplotlib's order (cbook._array_perimeter of the 2 x 2 block)
    corners = [(slice(None, -1), slice(None, -1)), (slice(None, -1), slice(1, None))]
    corners += [(slice(1, None), slice(1, None)), (slice(1, None), slice(None, -1))]
    polys = np.stack([np.stack([a[c].reshape(-1) for c in corners], axis=-1) for a in (X, Y, Z)], axis=-1)
    colset = fc[:-1, :-1].reshape(-1, fc.shape[-1])
    shade = kw.pop("shade", True)
    polyc = art3d.Poly3DCollection(polys, edgecolors=colset, facecolors=colset, shade=shade, **kw)
    ax.add_collection(polyc, autolim="_datalim_only")
    ax.auto_scale_xyz(X, Y, Z, had_data)
    return polyc


def _draw_surface(ax, s: Slice, sc: _Scale, boundary=True, stride=1):
    xl, yl = _is_log(s.xv), _is_log(s.yv)
    X, Y = np.meshgrid(np.log10(s.xv) if xl else s.xv, np.log10(s.yv) if yl else s.yv)
    z = s.z.astype(np.float64)
    zt = sc.ztf(z) if sc.ztf is not None else z
    with np.errstate(invalid="ignore"):
        colors = sc.cmap(sc.norm(np.ma.masked_invalid(z)))
    zt = np.where(np.isfinite(zt), zt, np.nan)
    _surface(ax, X, Y, zt, colors, stride, linewidth=0, antialiased=False, shade=False)
    lo, hi = float(np.nanmin(zt)), float(np.nanmax(zt))
    if hi == lo:
        hi = lo + 1.0
    ax.set_zlim(lo, hi)
    if boundary:
        b = _boundary_field(s)
        if b is not None:
            ax.contour(X, Y, b, levels=[0.0], zdir="z", offset=lo, colors="k", linewidths=1.2)
    _log3d(ax, xl, yl)
    _set_zticks(ax, sc.zfmt, lo, hi)
    ax.set_xlabel(label(s.x, _axis_unit(s.x)), labelpad=6)
    ax.set_ylabel(label(s.y, _axis_unit(s.y)), labelpad=6)
    ax.zaxis.set_rotate_label(False)
    ax.set_zlabel(pretty(s.metric), labelpad=8, rotation=0)
    ax.view_init(elev=28, azim=-125)
    sm = plt.cm.ScalarMappable(norm=sc.norm, cmap=sc.cmap)
    return sm


def _log3d(ax, xl, yl):
    from matplotlib.ticker import FixedLocator

    for on, axis in ((xl, ax.xaxis), (yl, ax.yaxis)):
        if on:
            lo, hi = axis.get_data_interval()
            axis.set_major_locator(FixedLocator(np.arange(np.ceil(lo - 1e-9), np.floor(hi + 1e-9) + 1)))
            axis.set_major_formatter(FuncFormatter(_log_fmt))


def _new_fig(size_px, dpi, **kw) -> Figure:
    w, h = size_px
    return Figure(figsize=(w / dpi, h / dpi), dpi=dpi, **kw)


def plot_map(
    atlas,
    metric: str,
    x: str = "g_d",
    y: str = "g_r",
    where: Mapping[str, float] | None = None,
    *,
    surface: bool = False,
    boundary: bool = True,
    size_px: tuple[int, int] = (1200, 900),
    dpi: int = 150,
    title: str | None = None,
    nearest: bool = True,
) -> Figure:
    """A 2-D map (or ``surface=True``: a 3-D surface) of ``metric`` over ``x``
    and ``y`` with the other axes at ``where`` (the nearest coordinate; with
    ``nearest=False`` a grid value or an InputError)."""
    s = slice2d(atlas, metric, x, y, where, nearest=nearest)
    sc = _scale(metric, s.kind, [s.z])
    fig = _new_fig(size_px, dpi, layout="constrained")
    if surface:
        ax = fig.add_subplot(projection="3d")
        sm = _draw_surface(ax, s, sc, boundary)
        _colorbar(fig, sm, sc, ax, _metric_label(s), pad=0.08)
        handles = []
    else:
        ax = fig.add_subplot()
        m, handles = _draw_map(ax, s, sc, boundary)
        _colorbar(fig, m, sc, ax, _metric_label(s))
        if handles:
            ax.legend(handles=handles, loc="lower left", fontsize="small", framealpha=0.85)
    env = _env_text(atlas)
    fig.suptitle(title or _title(s), fontsize="large")
    ax.set_title(_fixed_text(s.fixed, atlas.units) + (f"; {env}" if env else ""), fontsize="small")
    return fig


_TITLES = {
    "f1": r"$f_1$: the paper's eq. (3), Routh $s^2$ element",
    "routh_c1": r"Routh $s^1$ element $c_1$",
    "spectral_abscissa": "spectral abscissa: largest real part of the closed-loop poles",
}


def _title(s: Slice) -> str:
    return _TITLES.get(s.metric, s.long_name)


def _env_text(atlas) -> str:
    keep = [k for k in ("K_env", "B") if k in atlas.fixed]
    return ", ".join(value_text(k, atlas.fixed[k], atlas.units.get(k, "")) for k in keep)


def plot_facets(
    atlas,
    metric: str,
    x: str,
    y: str,
    facet: str,
    where: Mapping[str, float] | None = None,
    *,
    surface: bool = False,
    boundary: bool = True,
    size_px: tuple[int, int] = (1800, 1100),
    dpi: int = 150,
    max_panels: int = 16,
    title: str | None = None,
    nearest: bool = True,
) -> Figure:
    """Small multiples of :func:`plot_map` over the values of ``facet`` (at most
    ``max_panels``, evenly picked), sharing one colour scale."""
    idx = check_request(atlas, metric, x, y, where, facet=facet, nearest=nearest)
    vals = atlas.axes[facet]
    picks = np.unique(np.round(np.linspace(0, len(vals) - 1, min(len(vals), max_panels))).astype(int))
    slices = []
    for k in picks:
        slices.append(slice2d(atlas, metric, x, y, _idx={**idx, facet: int(k)}))
    sc = _scale(metric, slices[0].kind, [s.z for s in slices])
    n = len(slices)

    def score(c):
        r = int(np.ceil(n / c))
        return min(size_px[0] / c, 1.3 * size_px[1] / r)

    ncols = max(range(1, n + 1), key=score)
    nrows = int(np.ceil(n / ncols))
    fig = _new_fig(size_px, dpi, layout="constrained")
    kw = {"projection": "3d"} if surface else {}
    axes = [fig.add_subplot(nrows, ncols, i + 1, **kw) for i in range(n)]
    handles = []
    mappable = None
    for ax, s in zip(axes, slices, strict=True):
        if surface:
            mappable = _draw_surface(ax, s, sc, boundary)
        else:
            mappable, h = _draw_map(ax, s, sc, boundary)
            handles = handles or h
        ax.set_title(value_text(facet, s.fixed[facet], atlas.units.get(facet, "")), fontsize="medium")
    _colorbar(fig, mappable, sc, axes, _metric_label(slices[0]))
    others = {k: v for k, v in slices[0].fixed.items() if k != facet}
    sub = "; ".join(t for t in (_fixed_text(others, atlas.units), _env_text(atlas)) if t)
    fig.suptitle((title or _title(slices[0])) + (f"\n{sub}" if sub else ""), fontsize="large")
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize="small")
    return fig


# ------------------------------------------------------- the paper's figures


def _panel_stats(f1, stable):
    c = verdict_classes(f1, stable)
    return {
        "paper_stable": float(np.mean(f1 > 0)),
        "stable": float(np.mean(c == 1)),
        "false_stable": float(np.mean(c == 2)),
    }


def paper_panels(atlas, x="g_d", y="g_r", rows="J", cols="K_p"):
    """The paper's panel grid: ``[(row_value, col_value, Slice of f1)]`` row by row."""
    for m in ("f1", "stable"):
        if m not in atlas.metrics:
            raise InputError(f"{atlas.path}: no metric {m!r}: a paper figure needs the stability group")
    out = []
    for rv in atlas.axes[rows]:
        for cv in atlas.axes[cols]:
            idx = check_request(atlas, "f1", x, y, {rows: rv, cols: cv})
            out.append((float(rv), float(cv), slice2d(atlas, "f1", x, y, _idx=idx)))
    return out


def paper_figure(
    atlas,
    truth: bool = False,
    title: str | None = None,
    *,
    size_px: tuple[int, int] = (2100, 1300),
    dpi: int = 150,
    stride: int = 1,
    elev: float = 28,
    azim: float = -125,
) -> Figure:
    """The paper's Figs. 4-7: rows J, columns K_p, a 3-D surface of f1 over
    g_d x g_r (log10 axes, symmetric-log f1 axis). ``truth=False``: yellow
    where the paper's criterion f1 > 0 says stable, blue where not.
    ``truth=True``: yellow where the loop is stable by full Routh-Hurwitz, blue
    where unstable with f1 <= 0, red where f1 > 0 but the loop is unstable;
    the red area fraction (of the panel, in the log-log plane) in the title."""
    panels = paper_panels(atlas)
    ncols = len(atlas.axes["K_p"])
    nrows = len(atlas.axes["J"])
    fig = _new_fig(size_px, dpi)
    allf = np.concatenate([s.z.ravel() for *_, s in panels])
    lt = 1.0
    tf = _sym_tf(lt)
    zlo, zhi = float(np.nanmin(tf(allf))), float(np.nanmax(tf(allf)))
    letters = "abcdefghijklmnopqrstuvwxyz"
    cols = {0: COLORS["unstable"], 1: COLORS["stable"], 2: COLORS["false_stable"]}
    lut = np.array([mcolors.to_rgba(cols[k]) for k in range(3)])
    for k, (jv, kp, s) in enumerate(panels):
        ax = fig.add_subplot(nrows, ncols, k + 1, projection="3d", computed_zorder=False)
        X, Y = np.meshgrid(np.log10(s.xv), np.log10(s.yv))
        if truth:
            cls = verdict_classes(s.z, s.stable)
        else:
            cls = (s.z > 0).astype(np.int8)
        _surface(
            ax,
            X,
            Y,
            tf(s.z),
            lut[cls],
            stride,
            linewidth=0,
            antialiased=False,
            shade=True,
            lightsource=mcolors.LightSource(azdeg=300, altdeg=55),
        )
        ax.view_init(elev=elev, azim=azim)
        ax.set_zlim(zlo, zhi)
        _log3d(ax, True, True)
        _set_zticks(ax, lt, zlo, zhi)
        ax.set_xlabel(label("g_d", "rad/s"), labelpad=4, fontsize="small")
        ax.set_ylabel(label("g_r", "rad/s"), labelpad=4, fontsize="small")
        ax.zaxis.set_rotate_label(False)
        ax.set_zlabel(r"$f_1$", labelpad=4, fontsize="medium", rotation=0)
        ax.tick_params(labelsize="x-small", pad=1)
        st = _panel_stats(s.z, s.stable)
        head = f"({letters[k]}) $J$ = {_fmt(jv)}, $P$ = {_fmt(kp)}"
        if truth:
            head += f"\n$f_1>0$ but unstable: {100 * st['false_stable']:.1f} %"
        else:
            head += f"\n$f_1>0$ (paper: stable): {100 * st['paper_stable']:.1f} %"
        ax.set_title(head, fontsize="medium", pad=0)
    if truth:
        handles = [
            Patch(color=COLORS["stable"], label="stable (full Routh-Hurwitz)"),
            Patch(color=COLORS["false_stable"], label=r"$f_1 > 0$ but unstable (paper's criterion wrong)"),
            Patch(color=COLORS["unstable"], label=r"unstable, $f_1 \leq 0$"),
        ]
    else:
        handles = [
            Patch(color=COLORS["stable"], label=r"$f_1 > 0$: stable by the paper's criterion"),
            Patch(color=COLORS["unstable"], label=r"$f_1 \leq 0$: unstable"),
        ]
    fig.legend(handles=handles, loc="lower center", ncols=len(handles), fontsize="medium", frameon=False)
    env = _env_text(atlas)
    kind = "the truth (full Routh-Hurwitz)" if truth else "the paper's criterion $f_1 > 0$ (eq. 3)"
    fig.suptitle((title or atlas.attrs.get("sweep_description", "") or env) + f"\ncoloured by {kind}", fontsize="large")
    fig.subplots_adjust(left=0.01, right=0.97, bottom=0.07, top=0.87, wspace=0.08, hspace=0.18)
    return fig


def verdict_figure(
    atlas,
    title: str | None = None,
    *,
    size_px: tuple[int, int] = (1800, 1150),
    dpi: int = 150,
) -> Figure:
    """Top view of :func:`paper_figure` (truth): 2-D maps over g_d x g_r
    (log axes) of the three verdict classes, the paper's boundary f1 = 0
    dashed, the nominal design g_d = g_r = 300 rad/s marked."""
    panels = paper_panels(atlas)
    ncols = len(atlas.axes["K_p"])
    nrows = len(atlas.axes["J"])
    fig = _new_fig(size_px, dpi, layout="constrained")
    cmap = mcolors.ListedColormap([COLORS["unstable"], COLORS["stable"], COLORS["false_stable"]])
    norm = mcolors.BoundaryNorm([-0.5, 0.5, 1.5, 2.5], 3)
    letters = "abcdefghijklmnopqrstuvwxyz"
    axes = fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)
    for k, (jv, kp, s) in enumerate(panels):
        ax = axes[k // ncols][k % ncols]
        cls = verdict_classes(s.z, s.stable)
        ax.pcolormesh(_edges(s.xv, True), _edges(s.yv, True), cls, cmap=cmap, norm=norm, rasterized=True)
        ax.set_xscale("log")
        ax.set_yscale("log")
        if s.z.min() < 0 < s.z.max():
            ax.contour(s.xv, s.yv, s.z, levels=[0.0], colors="k", linestyles="--", linewidths=1.0)
        ax.plot([300], [300], marker="o", ms=6, mfc="white", mec="k", ls="none")
        st = _panel_stats(s.z, s.stable)
        ax.set_title(
            f"({letters[k]}) $J$ = {_fmt(jv)}, $P$ = {_fmt(kp)}\nstable {100 * st['stable']:.1f} %, "
            f"$f_1>0$ but unstable {100 * st['false_stable']:.1f} %",
            fontsize="medium",
        )
        if k // ncols == nrows - 1:
            ax.set_xlabel(label("g_d", "rad/s"))
        if k % ncols == 0:
            ax.set_ylabel(label("g_r", "rad/s"))
    handles = [
        Patch(color=COLORS["stable"], label="stable (full Routh-Hurwitz)"),
        Patch(color=COLORS["false_stable"], label=r"$f_1 > 0$ but unstable"),
        Patch(color=COLORS["unstable"], label=r"unstable, $f_1 \leq 0$"),
        plt.Line2D([], [], color="k", ls="--", label=r"paper's boundary $f_1 = 0$"),
        plt.Line2D([], [], marker="o", mfc="white", mec="k", ls="none", label="nominal 300 rad/s"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize="medium", frameon=False)
    env = _env_text(atlas)
    fig.suptitle(
        (title or atlas.attrs.get("sweep_description", "") or env) + "\nverdict maps (top view of the truth figure)",
        fontsize="large",
    )
    return fig


# --------------------------------------------------------------------- output


def parse_size(text: str) -> tuple[int, int]:
    """``"1200x900"`` -> (1200, 900) pixels (InputError on bad text)."""
    try:
        w, h = (int(p) for p in str(text).lower().split("x"))
    except ValueError:
        raise InputError(f"--size {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 1200x900") from None
    return check_size(w, h, "--size")


def check_size(w: int, h: int, opt: str = "--width/--height") -> tuple[int, int]:
    if not (50 <= w <= 10000 and 50 <= h <= 10000):
        raise InputError(f"{opt}: {w}x{h} pixels is outside 50..10000 per side")
    return int(w), int(h)


def save(fig: Figure, path, dpi: int | None = None) -> None:
    """Write ``fig`` (PNG/PDF/SVG by suffix) at exactly its pixel size (no
    tight bounding box, so the requested size is kept)."""
    fig.savefig(str(path), dpi=dpi or fig.dpi)
    plt.close(fig)
