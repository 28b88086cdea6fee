"""``rtobjax sweep`` and ``rtobjax info``."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from rtobjax.cli.main import cli
from rtobjax.errors import InputError


@cli.command()
@click.argument("sweep_file", metavar="SWEEP.toml")
@click.option("-o", "--output", "output", required=True, metavar="ATLAS.h5", help="Atlas to write.")
@click.option("--resume", is_flag=True, help="Continue an interrupted run of the same sweep.")
@click.option("--force", is_flag=True, help="Overwrite an existing atlas or interrupted run.")
@click.option("--quiet", is_flag=True, help="No progress lines.")
@click.option(
    "--distributed",
    is_flag=True,
    help="Multi-process run on jax.distributed; coordinator, process count and id from the options below "
    "or, when absent, from the cluster launcher's environment (SLURM, Open MPI, ...).",
)
@click.option("--coordinator", metavar="HOST:PORT", help="Address of process 0 (implies --distributed).")
@click.option("--num-processes", type=int, help="Number of processes (implies --distributed).")
@click.option("--process-id", type=int, help="This process' index (implies --distributed).")
@click.option(
    "--merge-timeout",
    type=float,
    default=7 * 24 * 3600.0,
    show_default=True,
    help="Seconds process 0 waits for the other parts before merging.",
)
@click.option("--no-merge", is_flag=True, help="Leave the parts for `rtobjax merge` (multi-process only).")
@click.option(
    "--no-space-check", is_flag=True, help="Start even if the journal and atlas may not fit on the output's disk."
)
def sweep(
    sweep_file,
    output,
    resume,
    force,
    quiet,
    distributed,
    coordinator,
    num_processes,
    process_id,
    merge_timeout,
    no_merge,
    no_space_check,
):
    """Evaluate every point of SWEEP.toml and write the HDF5 atlas."""
    from rtobjax.sweeping.spec import load_sweep
    from rtobjax.sweeping.store import merge_parts, run_sweep, wait_for_parts

    if resume and force:
        raise InputError("--resume and --force: choose one")
    spec = load_sweep(sweep_file)
    share = None
    if distributed or coordinator or num_processes is not None or process_id is not None:
        share = _init_distributed(coordinator, num_processes, process_id)
    label = spec.name if share is None else f"{spec.name} [process {share[0]}/{share[1]}]"
    prog = None if quiet else _LazyProgress(label)
    _make_parent(output)
    run_sweep(spec, output, resume=resume, force=force, progress=prog, share=share, check_space=not no_space_check)
    if share is not None and share[1] > 1:
        if share[0] != 0 or no_merge:
            if not quiet:
                click.echo(f"process {share[0]}: share done; parts merge on process 0", err=True)
            return
        parts = wait_for_parts(output, share[1], merge_timeout)
        merge_parts(parts, output, force=force, check_space=not no_space_check)
    size = Path(output).stat().st_size / 1e6  # "wrote" even with --quiet (it silences progress)
    click.echo(f"wrote {output} ({spec.size:,} points, {size:.1f} MB)", err=True)


def _make_parent(output):
    """Create the missing parent folders of ``-o`` (as users expect of an output path)."""
    parent = Path(output).parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--output {output}: cannot create folder {parent} ({e.strerror or e})") from None


def _init_distributed(coordinator, num_processes, process_id):
    import jax

    kw = {}
    if coordinator:
        kw["coordinator_address"] = coordinator
    if num_processes is not None:
        if num_processes < 1:
            raise InputError(f"--num-processes {num_processes}: must be >= 1")
        kw["num_processes"] = num_processes
    if process_id is not None:
        if num_processes is not None and not (0 <= process_id < num_processes):
            raise InputError(f"--process-id {process_id}: must be in [0, {num_processes})")
        kw["process_id"] = process_id
    try:
        jax.distributed.initialize(**kw)
    except (ValueError, RuntimeError) as e:
        raise InputError(f"--distributed: jax.distributed.initialize failed: {e}") from None
    return jax.process_index(), jax.process_count()


@cli.command()
@click.argument("parts", nargs=-1, required=True, metavar="PART...")
@click.option("-o", "--output", "output", required=True, metavar="ATLAS.h5", help="Atlas to write.")
@click.option("--force", is_flag=True, help="Overwrite an existing atlas.")
@click.option("--no-space-check", is_flag=True, help="Merge even if the atlas may not fit on the output's disk.")
def merge(parts, output, force, no_space_check):
    """Merge the per-process parts (ATLAS.h5.p{i}of{n}.part) of a multi-process sweep."""
    from rtobjax.sweeping.store import merge_parts

    merge_parts(list(parts), output, force=force, check_space=not no_space_check)
    click.echo(f"wrote {output}", err=True)


class _LazyProgress:
    def __init__(self, label):
        self.label = label
        self.p = None

    def __call__(self, done, total):
        from rtobjax.sweeping.engine import Progress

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
    from rtobjax.sweeping.atlas import open_atlas
    from rtobjax.sweeping.store import scratch_status
    from rtobjax.sweeping.summary import stable_fraction, summarize

    if not Path(atlas_file).exists():
        sts = scratch_status(atlas_file)
        if sts:
            click.echo(f"{atlas_file}: sweep not finished; finish with `rtobjax sweep ... --resume`")
            for st in sts:
                i, n = st["share"]
                who = "single process" if n == 1 else f"process {i} of {n}"
                click.echo(f"  {st['path']}: {who}, {st['done']}/{st['total']} chunks done")
            return
    with open_atlas(atlas_file) as a:
        at = a.attrs
        click.echo(f"atlas   {atlas_file}")
        click.echo(
            f"sweep   {at.get('sweep_name')} (sha256 {str(at.get('sweep_sha256'))[:12]}), "
            f"created {at.get('created')}, rtobjax {at.get('rtobjax_version')}"
        )
        click.echo(f"loop    {a.loop} (sha256 {str(at.get('loop_sha256', ''))[:12]})")
        desc = str(at.get("loop_description", ""))
        if desc:
            click.echo("\n".join("        " + ln for ln in desc.splitlines()[1:]))
        click.echo(f"points  {int(np.prod(a.shape)):,} = " + " x ".join(f"{k}[{len(v)}]" for k, v in a.axes.items()))
        click.echo("axes")
        for k, v in a.axes.items():
            click.echo(_fmt_axis(k, v, a.units))
        click.echo("fixed   " + ", ".join(f"{k}={v:g}" for k, v in a.fixed.items()))
        click.echo("metrics " + ", ".join(a.metrics))
        s = summarize(a)
        if "stable" not in s:
            if "stable" in a.metrics:
                click.echo(f"stable by full Routh-Hurwitz:             {100 * stable_fraction(a):.2f} %")
            return
        click.echo(f"stable by the paper's criterion (f1 > 0): {100 * s['stable_paper']:.2f} %")
        click.echo(f"stable by full Routh-Hurwitz:             {100 * s['stable']:.2f} %")
        click.echo(f"paper says stable, actually unstable:     {100 * s['paper_only']:.2f} % of points")
        if s["stable_paper"] > 0:
            click.echo(f"  = {100 * s['paper_only'] / s['stable_paper']:.2f} % of the points the paper calls stable")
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


@cli.command()
@click.argument("name", required=False)
def loops(name):
    """List the built-in loops (or describe loop NAME): fields with units,
    bounds and defaults, presets, states, outputs and equations."""
    from rtobjax.loops import LOOPS, get_loop

    if name is not None:
        click.echo(get_loop(name).describe())
        return
    for i, loop in enumerate(LOOPS.values()):
        if i:
            click.echo("")
        click.echo(loop.describe())
