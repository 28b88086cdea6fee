"""``rtobjax sweep`` and ``rtobjax info``."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from rtobjax.cli.common import check_writable, safe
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
    "--init-timeout",
    type=float,
    default=300.0,
    show_default=True,
    help="Seconds a process waits for all the others to join (multi-process only); then one error line.",
)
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
    init_timeout,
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
    check_writable(output)
    share = None
    if distributed or coordinator or num_processes is not None or process_id is not None:
        share = _init_distributed(coordinator, num_processes, process_id, init_timeout)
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


def _check_coordinator(coordinator: str) -> str:
    """``HOST:PORT`` (``[IPv6]:PORT`` too), checked before JAX sees it."""
    bad = f"--coordinator {coordinator!r}: expected HOST:PORT with a port in 1..65535, e.g. node01:12345"
    host, sep, port = coordinator.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise InputError(bad)
    if any(c.isspace() or not c.isprintable() for c in host) or any(c in host for c in "/@?#[]"):
        raise InputError(bad)
    return coordinator


#: the rule for a process that died in a multi-process sweep
RESTART_RULE = "restart every process with --resume (the parts continue where they stopped)"


def _init_distributed(coordinator, num_processes, process_id, init_timeout=300.0):
    """``jax.distributed.initialize`` with every option checked first, and a
    bounded wait: a process whose peers never join (a lone restart after
    another process died: JAX's coordination service does not take a
    restarted process back into a running job) exits with one error line
    after ``init_timeout`` s, saying to restart every process. JAX's own
    deadline ends the process with a fatal log rather than an exception, so
    a watchdog thread (the call releases the GIL) ends it first."""
    import os
    import sys
    import threading

    import jax

    if not (init_timeout > 0 and init_timeout < 1e7):
        raise InputError(f"--init-timeout {init_timeout:g}: must be > 0 [s]")
    kw = {}
    if coordinator is not None:
        kw["coordinator_address"] = _check_coordinator(coordinator)
    if num_processes is not None:
        if num_processes < 1:
            raise InputError(f"--num-processes {num_processes}: must be >= 1")
        kw["num_processes"] = num_processes
    if process_id is not None:
        if process_id < 0 or (num_processes is not None and process_id >= num_processes):
            hi = f"[0, {num_processes})" if num_processes is not None else ">= 0"
            raise InputError(f"--process-id {process_id}: must be in {hi}")
        kw["process_id"] = process_id
    who = f"process {process_id}" if process_id is not None else "this process"
    msg = (
        f"rtobjax: error: --distributed: {who} waited {init_timeout:g} s (--init-timeout) and not every "
        f"process joined{f' the coordinator {coordinator}' if coordinator else ''}; if a process died, "
        f"{RESTART_RULE}: a lone restarted process cannot rejoin"
    )

    def give_up():
        try:
            sys.stderr.write(msg + "\n")
            sys.stderr.flush()
        finally:
            os._exit(2)

    timer = threading.Timer(init_timeout, give_up)
    timer.daemon = True
    timer.start()
    try:
        # JAX's deadline after ours, so that the watchdog speaks first
        jax.distributed.initialize(**kw, initialization_timeout=int(init_timeout) + 60)
    except (ValueError, RuntimeError) as e:
        raise InputError(f"--distributed: jax.distributed.initialize failed: {e}; {RESTART_RULE}") from None
    finally:
        timer.cancel()
    return jax.process_index(), jax.process_count()


@cli.command()
@click.argument("parts", nargs=-1, required=True, metavar="PART...")
@click.option("-o", "--output", "output", required=True, metavar="ATLAS.h5", help="Atlas to write.")
@click.option("--force", is_flag=True, help="Overwrite an existing atlas.")
@click.option("--no-space-check", is_flag=True, help="Merge even if the atlas may not fit on the output's disk.")
def merge(parts, output, force, no_space_check):
    """Merge the per-process parts (ATLAS.h5.p{i}of{n}.part) of a multi-process sweep."""
    from rtobjax.sweeping.store import merge_parts

    check_writable(output)
    merge_parts(list(parts), output, force=force, check_space=not no_space_check)
    click.echo(f"wrote {output}", err=True)


def _echo(line: str) -> None:
    """A line of ``info``: what it prints is read from a file, so escaped (:func:`safe`)."""
    click.echo(safe(line))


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
            _echo(f"{atlas_file}: sweep not finished; finish with `rtobjax sweep ... --resume`")
            for st in sts:
                i, n = st["share"]
                who = "single process" if n == 1 else f"process {i} of {n}"
                _echo(f"  {st['path']}: {who}, {st['done']}/{st['total']} chunks done")
            return
    with open_atlas(atlas_file) as a:
        at = a.attrs
        _echo(f"atlas   {atlas_file}")
        _echo(
            f"sweep   {at.get('sweep_name')} (sha256 {str(at.get('sweep_sha256'))[:12]}), "
            f"created {at.get('created')}, rtobjax {at.get('rtobjax_version')}"
        )
        _echo(f"loop    {a.loop} (sha256 {str(at.get('loop_sha256', ''))[:12]})")
        desc = str(at.get("loop_description", ""))
        if desc:
            _echo("\n".join("        " + ln for ln in desc.splitlines()[1:]))
        _echo(f"points  {int(np.prod(a.shape)):,} = " + " x ".join(f"{k}[{len(v)}]" for k, v in a.axes.items()))
        _echo("axes")
        for k, v in a.axes.items():
            _echo(_fmt_axis(k, v, a.units))
        _echo("fixed   " + ", ".join(f"{k}={v:g}" for k, v in a.fixed.items()))
        _echo("metrics " + ", ".join(a.metrics))
        s = summarize(a)
        if "stable" not in s:
            if "stable" in a.metrics:
                _echo(f"stable by full Routh-Hurwitz:             {100 * stable_fraction(a):.2f} %")
            return
        _echo(f"stable by the paper's criterion (f1 > 0): {100 * s['stable_paper']:.2f} %")
        _echo(f"stable by full Routh-Hurwitz:             {100 * s['stable']:.2f} %")
        _echo(f"paper says stable, actually unstable:     {100 * s['paper_only']:.2f} % of points")
        if s["stable_paper"] > 0:
            _echo(f"  = {100 * s['paper_only'] / s['stable_paper']:.2f} % of the points the paper calls stable")
        _echo(f"stable but f1 <= 0:                       {100 * s['true_only']:.2f} %")
        if "marginal" in a.metrics:
            _echo(f"marginal (verdict within rounding):       {100 * s['marginal']:.4f} %")
        if s["paper_only"] > 0:
            _echo("where they disagree (fraction of points with f1 > 0 but unstable, by axis value):")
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
                _echo(f"  {ax:<6} {cells}")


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
