"""``rtobjax point``: one design point's metrics and report figure."""

from __future__ import annotations

import json
import math
import types
from pathlib import Path

import click

from rtobjax.atomic import atomic_output
from rtobjax.cli.common import check_writable, make_parent, output_option, write_text_atomic, wrote
from rtobjax.cli.main import cli
from rtobjax.cli.plot import parse_where
from rtobjax.errors import InputError


def _spec_of(source: str):
    """The sweep of a sweep file, or the one an atlas records."""
    from rtobjax.sweeping.spec import load_sweep, parse_sweep

    if Path(source).suffix.lower() in (".h5", ".hdf5", ".nc"):
        from rtobjax.sweeping.atlas import open_atlas

        with open_atlas(source) as atlas:
            text = atlas.attrs.get("sweep_text")
        if not isinstance(text, str):
            raise InputError(f"{source}: the atlas records no sweep text (written by an older rtobjax)")
        return parse_sweep(text, source=source)
    return load_sweep(source)


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return x


@cli.command(short_help="One design point: every metric, and a figure of its responses.")
@click.argument("source", metavar="SWEEP.toml|ATLAS.h5", type=click.Path(dir_okay=False))
@click.option(
    "--where",
    "where",
    multiple=True,
    metavar="NAME=VALUE",
    help="A grid value of each axis of the sweep (every axis; repeat the option).",
)
@click.option(
    "--nearest",
    is_flag=True,
    help="Let a --where VALUE off the grid take the nearest grid value (said on stderr) instead of an error.",
)
@output_option("The figure (PNG, PDF or SVG).", "POINT.png")
@click.option("--json", "json_out", default=None, metavar="POINT.json", help="Every metric of the point as JSON.")
def point(source, where, nearest, output, json_out):
    """Report one point of SOURCE (a sweep file, or an atlas): its stability,
    frequency and time metrics, and a figure of its step response, Bode
    diagrams of T and L, Nyquist diagram of L, pole-zero map and root locus
    over the loop's gain. Every axis of the sweep must be given by --where
    with a value on its grid. Non-finite values are null (NaN) or "inf" in
    the JSON."""
    from rtobjax.reports import plots
    from rtobjax.reports.point import point_figure, point_report

    if output is None and json_out is None:
        raise InputError("give -o POINT.png and/or --json POINT.json")
    for path, opt in ((output, "--output"), (json_out, "--json")):
        if path is not None:
            check_writable(path, opt)
    if not Path(source).is_file():
        raise InputError(f"{source}: no such file")
    spec = _spec_of(source)
    grid = types.SimpleNamespace(path=source, axes=spec.axes)
    wh = parse_where(where)
    values = {}
    for name, value in wh.items():
        i = plots.grid_index(grid, name, value, nearest=nearest)  # InputError for a name that is not an axis
        values[name] = float(spec.axes[name][i])
        if values[name] != value and plots.grid_match(spec.axes[name], value) is None:
            click.echo(f"--where {name}={value:g}: not a grid value; using the nearest, {values[name]:.6g}", err=True)
    for name, ax in spec.axes.items():
        if name not in values:
            raise InputError(
                f"{source}: axis {name} needs --where {name}=VALUE (grid: {plots.grid_text(ax, float(ax[0]))})"
            )
    loop = spec.loop
    kw = {k: v for k, v in {**spec.fixed, **values}.items() if k in loop.field_names}
    p = loop.params(**kw)
    try:
        rep = point_report(loop, p, spec.options.get("time"))
    except ValueError as e:
        raise InputError(f"{source}: {e}") from None
    if json_out is not None:
        doc = {k: rep[k] for k in ("loop", "params", "units", "gain", "metrics")}
        doc["source"] = str(source)
        write_text_atomic(make_parent(json_out, "--json"), json.dumps(_json_safe(doc), indent=2) + "\n")
        wrote(json_out)
    if output is not None:
        fig = point_figure(rep)
        with atomic_output(make_parent(output)) as tmp:
            plots.save(fig, tmp)
        wrote(output)
