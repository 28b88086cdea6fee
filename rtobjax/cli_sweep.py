"""``rtobjax sweep`` and ``rtobjax info``."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from .cli import cli
from .errors import InputError


@cli.command()
@click.argument("sweep_file", metavar="SWEEP.toml")
@click.option("-o", "--output", "output", required=True, metavar="ATLAS.h5", help="Atlas to write.")
@click.option("--resume", is_flag=True, help="Continue an interrupted run of the same sweep.")
@click.option("--force", is_flag=True, help="Overwrite an existing atlas or interrupted run.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def sweep(sweep_file, output, resume, force, quiet):
    """Evaluate every point of SWEEP.toml and write the HDF5 atlas."""
    from .engine import Progress
    from .store import run_sweep
    from .sweepspec import load_sweep

    spec = load_sweep(sweep_file)
    if resume and force:
        raise InputError("--resume and --force: choose one")
    prog = None if quiet else _LazyProgress(spec.name)
    out = run_sweep(spec, output, resume=resume, force=force, progress=prog)
    if not quiet:
        click.echo(f"wrote {out} ({spec.size:,} points, {Path(out).stat().st_size / 1e6:.1f} MB)", err=True)
    del Progress


class _LazyProgress:
    def __init__(self, label):
        self.label = label
        self.p = None

    def __call__(self, done, total):
        from .engine import Progress

        if self.p is None:
            self.p = Progress(total, self.label, done=done)
        else:
            self.p(done, total)


def _fmt_axis(name, v, units):
    u = units.get(name, "")
    span = f"{v[0]:g}" if len(v) == 1 else f"{v.min():g} .. {v.max():g}"
    return f"  {name:<6} [{len(v)}] {span} {u}".rstrip()


@cli.command()
@click.argument("atlas_file", metavar="ATLAS.h5")
def info(atlas_file):
    """Axes, metrics and stable fractions of an atlas (or an interrupted run)."""
    from .atlas import open_atlas
    from .store import scratch_dir, scratch_status
    from .summary import summarize

    if not Path(atlas_file).exists():
        st = scratch_status(atlas_file)
        if st is not None:
            click.echo(
                f"{atlas_file}: interrupted sweep, {st['done']}/{st['total']} chunks done "
                f"(journal {scratch_dir(atlas_file)}; finish with `rtobjax sweep ... --resume`)"
            )
            return
    with open_atlas(atlas_file) as a:
        at = a.attrs
        click.echo(f"atlas   {atlas_file}")
        click.echo(
            f"sweep   {at.get('sweep_name')} (sha256 {str(at.get('sweep_sha256'))[:12]}), "
            f"created {at.get('created')}, rtobjax {at.get('rtobjax_version')}"
        )
        click.echo(
            f"points  {int(np.prod(a.shape)):,} = " + " x ".join(f"{k}[{len(v)}]" for k, v in a.axes.items())
        )
        click.echo("axes")
        for k, v in a.axes.items():
            click.echo(_fmt_axis(k, v, a.units))
        click.echo("fixed   " + ", ".join(f"{k}={v:g}" for k, v in a.fixed.items()))
        click.echo("metrics " + ", ".join(a.metrics))
        s = summarize(a)
        if "stable" not in s:
            return
        click.echo(f"stable by the paper's criterion (f1 > 0): {100 * s['stable_paper']:.2f} %")
        click.echo(f"stable by full Routh-Hurwitz:             {100 * s['stable']:.2f} %")
        click.echo(f"paper says stable, actually unstable:     {100 * s['paper_only']:.2f} % of points")
        if s["stable_paper"] > 0:
            click.echo(
                f"  = {100 * s['paper_only'] / s['stable_paper']:.2f} % of the points the paper calls stable"
            )
        click.echo(f"stable but f1 <= 0:                       {100 * s['true_only']:.2f} %")
        if "marginal" in a.metrics:
            click.echo(f"marginal (verdict within rounding):       {100 * s['marginal']:.4f} %")
        if s["paper_only"] > 0:
            click.echo("where they disagree (fraction of points with f1 > 0 but unstable, by axis value):")
            for ax, d in s["by_axis"].items():
                vals, fr = d["values"], d["paper_only"]
                if len(vals) <= 8:
                    cells = ", ".join(f"{v:g}: {100 * f:.1f}%" for v, f in zip(vals, fr))
                else:
                    i = int(np.nanargmax(fr))
                    cells = (
                        f"max {100 * fr[i]:.1f}% at {vals[i]:g}, min {100 * np.nanmin(fr):.1f}%, "
                        f"mean {100 * np.nanmean(fr):.1f}%"
                    )
                click.echo(f"  {ax:<6} {cells}")
