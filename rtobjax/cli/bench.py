"""``rtobjax bench``: measured throughput, side by side with reference tools."""

from __future__ import annotations

import click

from rtobjax.bench import SECTIONS
from rtobjax.cli.common import make_parent, output_option, write_text_atomic, wrote
from rtobjax.cli.main import cli
from rtobjax.errors import InputError


@cli.command(
    help=f"Run benchmark SECTIONs ({', '.join(SECTIONS)}; default: all) and print Markdown tables.",
    short_help="Measured throughput, side by side with reference tools.",
)
@click.argument("sections", nargs=-1, type=click.Choice(list(SECTIONS)), metavar="[SECTION]...")
@click.option("--quick", is_flag=True, help="Small sizes (a smoke run; numbers are not representative).")
@output_option("Also write the Markdown report here.", "OUT.md", aliases=("--out",))
def bench(sections, quick, output):
    from rtobjax import bench as B

    if output is not None and output.endswith(("/", "\\")):
        raise InputError(f"--output {output}: expected a file name")
    names = list(dict.fromkeys(sections)) or list(SECTIONS)
    parts = [f"machine: {B.machine()}\n"]
    for n in names:
        report = B.run(n, quick=quick)
        click.echo(report)
        parts.append(report)
    if output:
        write_text_atomic(make_parent(output), "\n".join(parts))
        wrote(output)
