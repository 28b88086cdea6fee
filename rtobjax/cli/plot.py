"""``rtobjax plot`` (any atlas as a picture) and ``rtobjax paper`` (the paper's
study end to end)."""

from __future__ import annotations

from pathlib import Path

import click

from rtobjax.atomic import atomic_output
from rtobjax.cli.common import check_writable, make_parent, output_option, wrote
from rtobjax.cli.main import cli
from rtobjax.errors import InputError

_FORMATS = (".png", ".pdf", ".svg")


def parse_where(items) -> dict[str, float]:
    out: dict[str, float] = {}
    for it in items:
        name, sep, val = it.partition("=")
        name = name.strip()
        if not sep or not name:
            raise InputError(f"--where {it!r}: expected NAME=VALUE, e.g. --where J=0.0072")
        try:
            out[name] = float(val)
        except ValueError:
            raise InputError(f"--where {it!r}: {val!r} is not a number") from None
    return out


def _default_axes(atlas, x, y):
    multi = [k for k, v in atlas.axes.items() if len(v) > 1]
    if x is None:
        x = "g_d" if "g_d" in multi and y != "g_d" else next((k for k in multi if k != y), None)
    if y is None:
        y = "g_r" if "g_r" in multi and x != "g_r" else next((k for k in multi if k != x), None)
    if x is None or y is None:
        raise InputError(f"{atlas.path}: needs two axes with several values to plot (axes: {', '.join(atlas.axes)})")
    return x, y


@cli.command()
@click.argument("atlas_file", metavar="ATLAS.h5")
@click.option("-m", "--metric", default="stable", show_default=True, help="Metric to draw.")
@click.option("--x", "x", default=None, metavar="AXIS", help="Horizontal axis [default: g_d].")
@click.option("--y", "y", default=None, metavar="AXIS", help="Vertical axis [default: g_r].")
@click.option(
    "--where",
    "where",
    multiple=True,
    metavar="NAME=VALUE",
    help="Fix another axis at the grid value VALUE (repeatable); unfixed axes take their first value.",
)
@click.option(
    "--nearest",
    is_flag=True,
    help="Let --where VALUE off the grid take the nearest grid value (said on stderr) instead of an error.",
)
@click.option("--surface", is_flag=True, help="3-D surface instead of a 2-D map.")
@click.option("--facet", default=None, metavar="AXIS", help="Small multiples over the values of AXIS.")
@output_option("Figure to write (.png/.pdf/.svg).", "OUT.png", required=True)
@click.option("--width", type=int, default=None, help="Width in pixels [default 1200; 1800 with --facet].")
@click.option("--height", type=int, default=None, help="Height in pixels [default 900; 1100 with --facet].")
@click.option("--size", default=None, metavar="WxH", help="Both, in pixels, e.g. 1600x1000.")
@click.option("--dpi", type=int, default=150, show_default=True, help="Dots per inch (sets text size vs pixels).")
def plot(atlas_file, metric, x, y, where, nearest, surface, facet, output, width, height, size, dpi):
    """Draw METRIC of ATLAS.h5 over two axes, the others fixed by --where."""
    from rtobjax.reports import plots
    from rtobjax.sweeping.atlas import open_atlas

    out = Path(output)
    if out.suffix.lower() not in _FORMATS:
        raise InputError(f"--output {output}: unknown figure format {out.suffix!r} (use {', '.join(_FORMATS)})")
    check_writable(output)
    if not (20 <= dpi <= 1200):
        raise InputError(f"--dpi {dpi}: expected 20..1200")
    w0, h0 = (1800, 1100) if facet else (1200, 900)
    if size is not None:
        if width is not None or height is not None:
            raise InputError("--size and --width/--height: choose one")
        w, h = plots.parse_size(size)
    else:
        w, h = plots.check_size(width or w0, height or h0)
    wh = parse_where(where)
    with open_atlas(atlas_file) as atlas:
        x, y = _default_axes(atlas, x, y)
        # every input error before drawing
        idx = plots.check_request(atlas, metric, x, y, wh, facet=facet, nearest=nearest)
        for name, value in wh.items():
            if plots.grid_match(atlas.axes[name], value) is None:
                used = float(atlas.axes[name][idx[name]])
                click.echo(f"--where {name}={value:g}: not a grid value; using the nearest, {used:.6g}", err=True)
        kw = {"surface": surface, "size_px": (w, h), "dpi": dpi, "nearest": nearest}
        if facet:
            fig = plots.plot_facets(atlas, metric, x, y, facet, wh, **kw)
        else:
            fig = plots.plot_map(atlas, metric, x, y, wh, **kw)
    _save_atomic(plots, fig, make_parent(out))
    wrote(out)


def _save_atomic(plots, fig, out: Path):
    """Save ``fig`` beside ``out``, then rename: the figure appears whole or not at all."""
    with atomic_output(out) as tmp:
        plots.save(fig, tmp)


@cli.command()
@output_option("Output folder.", "DIR", aliases=("--out",), default="results/paper", show_default=True)
@click.option("--pdf", is_flag=True, help="Also write every figure as PDF.")
@click.option(
    "--grid",
    type=int,
    default=None,
    metavar="N",
    help="Points per g_d / g_r axis (default: the sweep files' 151; env RTOBJAX_PAPER_GRID). For quick runs.",
)
@click.option("--quiet", is_flag=True, help="No progress lines.")
def paper(output, pdf, grid, quiet):
    """Reproduce the paper's study: sweeps, figures, guidelines and REPORT.md in DIR."""
    from rtobjax.reports.paper import run_paper

    check_writable(output, folder=True)
    rep = run_paper(output, pdf=pdf, grid=grid, progress=not quiet)
    wrote(Path(rep).parent, f"{Path(rep).name}, the figures, atlases/ and the guidelines")
