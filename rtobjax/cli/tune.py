"""``rtobjax tune``: the best design for a tune file (rtobjax.tuning)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from rtobjax.cli.common import check_writable, make_parent, output_option, write_text_atomic, wrote
from rtobjax.cli.main import cli
from rtobjax.errors import InputError


def _fmt(v) -> str:
    return f"{v:.6g}" if isinstance(v, float) and math.isfinite(v) else str(v)


def summary(result) -> str:
    """The result as the lines ``rtobjax tune`` prints."""
    s = result.spec
    lines = [f"{s.name}: {s.sense} {s.objective} (worst case over {len(s.cases)} case(s)), loop {s.loop.name}"]
    lines.append(f"  constraints: {', '.join(str(c) for c in s.constraints) or 'none'}")
    lines.append(f"  {result.message}")
    lines.append(
        f"  starts: {result.starts} ({result.initially_feasible} feasible as drawn, {result.feasible_starts} "
        f"feasible at the end, {result.converged} converged to {result.distinct_optima} distinct optima); "
        f"{result.iterations} iterations, {result.seconds:.1f} s"
    )
    lines.append("  design: " + ", ".join(f"{k} = {_fmt(v)} {s.loop.field(k).unit}" for k, v in result.design.items()))
    lines.append(f"  worst-case {s.objective}: {_fmt(result.objective)}")
    keys = list(dict.fromkeys([s.objective] + [c.metric for c in s.constraints]))
    for name, m in result.cases.items():
        lines.append(f"  case {name}: " + ", ".join(f"{k} = {_fmt(m[k])}" for k in keys if k in m))
    return "\n".join(lines)


@cli.command("tune")
@click.argument("tune_file", metavar="TUNE.toml")
@output_option("Write the result as JSON here.", "RESULT.json")
@click.option(
    "--plot", "plot_out", metavar="OUT.png", help="Draw the best design on the objective's map and its step responses."
)
@click.option("--starts", type=int, default=None, help="Override the file's number of starts.")
@click.option("--seed", type=int, default=None, help="Override the file's seed.")
def tune_cmd(tune_file, output, plot_out, starts, seed):
    """Find the design variables that maximise (or minimise) a metric's worst case
    over the file's cases, with every constraint met in every case."""
    from rtobjax.tuning import load_tune, tune

    spec = load_tune(tune_file)
    if starts is not None and not (1 <= starts <= 1 << 16):
        raise InputError(f"--starts {starts}: must be in [1, 65536]")
    if seed is not None and seed < 0:
        raise InputError(f"--seed {seed}: must be >= 0")
    for opt, path in (("--output", output), ("--plot", plot_out)):
        if path is not None:
            check_writable(path, opt)
    if output and plot_out and Path(output).resolve() == Path(plot_out).resolve():
        raise InputError(f"--output and --plot: the same file {output}")
    result = tune(spec, starts=starts, seed=seed)
    click.echo(summary(result))
    fig = None
    if plot_out:
        from rtobjax.reports.tune_figures import tune_figure
        from rtobjax.tuning.views import design_map, step_responses

        fig = tune_figure(result, design_map(result), step_responses(result))
    if output:
        write_text_atomic(make_parent(output), json.dumps(result.to_dict(), indent=2) + "\n")
        wrote(output)
    if fig is not None:
        from rtobjax.atomic import atomic_output
        from rtobjax.reports import plots

        make_parent(plot_out, "--plot")
        with atomic_output(Path(plot_out)) as tmp:
            plots.save(fig, tmp)
        wrote(plot_out)
