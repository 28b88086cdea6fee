"""``rtobjax guidelines``: design guidelines and the paper's claims from atlases."""

from __future__ import annotations

from pathlib import Path

import click

from rtobjax.cli.common import make_parent, output_option, write_text_atomic, wrote
from rtobjax.cli.main import cli
from rtobjax.errors import InputError


def _check_out(opt: str, path: str | None):
    if path is None:
        return
    p = Path(path)
    if p.is_dir() or path.endswith(("/", "\\")):
        raise InputError(f"{opt} {path}: is a folder; expected a file name")


@cli.command("guidelines")
@click.argument("atlas_files", nargs=-1, required=True, metavar="ATLAS.h5 [ATLAS2.h5 ...]")
@output_option("Write the Markdown report here (default: stdout).", "OUT.md", aliases=("--md",), name="md_out")
@click.option("--json", "json_out", metavar="OUT.json", help="Write the JSON report here.")
@click.option(
    "--kp-factor",
    type=float,
    default=2.0,
    show_default=True,
    help="Requirement: max_stable_K_p >= FACTOR * K_p.",
)
@click.option(
    "--min-bandwidth",
    type=float,
    default=None,
    help="Requirement: the atlas's bandwidth metric >= this [its unit, rad/s].",
)
@click.option("--bandwidth-metric", default=None, help="Name of the bandwidth metric (default: auto).")
@click.option("--max-cutoff", type=float, default=None, help="Requirement: g_d, g_r <= this [rad/s].")
def guidelines_cmd(atlas_files, md_out, json_out, kp_factor, min_bandwidth, bandwidth_metric, max_cutoff):
    """Design guidelines per slice, robust regions and the paper's claims checked."""
    from rtobjax.reports.guidelines import guidelines, to_markdown
    from rtobjax.sweeping.atlas import open_atlas

    if kp_factor is not None and not kp_factor > 0:
        raise InputError(f"--kp-factor {kp_factor:g}: must be > 0")
    _check_out("--output", md_out)
    _check_out("--json", json_out)
    if md_out is not None and json_out is not None and Path(md_out).resolve() == Path(json_out).resolve():
        raise InputError(f"--output and --json: the same file {md_out}")
    opened = []
    try:
        for path in atlas_files:
            opened.append(open_atlas(path))
        g = guidelines(
            opened,
            kp_factor=kp_factor,
            min_bandwidth=min_bandwidth,
            bandwidth_metric=bandwidth_metric,
            max_cutoff=max_cutoff,
        )
        md = to_markdown(g)
        js = g.to_json() if json_out else None
    finally:
        for a in opened:
            a.close()
    for opt, path in (("--json", json_out), ("--output", md_out)):
        if path:
            make_parent(path, opt)
    if json_out:
        write_text_atomic(json_out, js + "\n")
        wrote(json_out)
    if md_out:
        write_text_atomic(md_out, md)
        wrote(md_out)
    else:
        click.echo(md, nl=False)
