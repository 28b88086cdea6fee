"""``rtobjax guidelines``: design guidelines and the paper's claims from atlases."""

from __future__ import annotations

import math
from pathlib import Path

import click

from rtobjax.cli.common import check_writable, make_parent, output_option, safe, write_text_atomic, wrote
from rtobjax.cli.main import cli
from rtobjax.errors import InputError


@cli.command("guidelines")
@click.argument("atlas_files", nargs=-1, required=True, metavar="ATLAS.h5 [ATLAS2.h5 ...]")
@output_option("Write the Markdown report here (default: stdout).", "OUT.md", aliases=("--md",), name="md_out")
@click.option("--json", "json_out", metavar="OUT.json", help="Write the JSON report here.")
@click.option(
    "--kp-factor",
    type=float,
    default=2.0,
    show_default=True,
    help="Requirement: first_unstable_K_p (max_stable_K_p in older atlases) >= FACTOR * K_p.",
)
@click.option(
    "--min-bandwidth",
    type=float,
    default=None,
    help="Requirement: the atlas's bandwidth metric >= this [its unit, rad/s].",
)
@click.option("--bandwidth-metric", default=None, help="Name of the bandwidth metric (default: auto).")
@click.option("--max-cutoff", type=float, default=None, help="Requirement: g_d, g_r <= this [rad/s].")
@click.option("--min-gain-margin", type=float, default=6.0, show_default=True, help="Performance requirement [dB].")
@click.option("--min-phase-margin", type=float, default=45.0, show_default=True, help="Performance requirement [deg].")
@click.option("--max-sensitivity-peak", type=float, default=2.0, show_default=True, help="Performance requirement: Ms.")
@click.option(
    "--min-probability",
    type=float,
    default=0.99,
    show_default=True,
    help="Robust region by probability: stable_probability >= this (atlases with the robust group).",
)
@click.option(
    "--min-margin",
    type=float,
    default=1.0,
    show_default=True,
    help="Robust region by certified margin: robust_margin >= this (atlases with the robust group).",
)
@click.option(
    "--robust-plot",
    metavar="OUT.png",
    help="Draw the robust maps: probability, certified margin, worst case (atlases with the robust group).",
)
@click.option(
    "--pareto-plot",
    metavar="OUT.png",
    help="Draw the Pareto fronts of force bandwidth vs gain margin (atlases with the frequency group).",
)
def guidelines_cmd(
    atlas_files,
    md_out,
    json_out,
    kp_factor,
    min_bandwidth,
    bandwidth_metric,
    max_cutoff,
    min_gain_margin,
    min_phase_margin,
    max_sensitivity_peak,
    min_probability,
    min_margin,
    robust_plot,
    pareto_plot,
):
    """Design guidelines per slice, robust regions and the paper's claims checked."""
    from rtobjax.reports.guidelines import guidelines, to_markdown
    from rtobjax.sweeping.atlas import open_atlas

    if kp_factor is not None and not (kp_factor > 0 and math.isfinite(kp_factor)):
        raise InputError(f"--kp-factor {kp_factor:g}: must be a finite number > 0")
    if min_bandwidth is not None and not (min_bandwidth >= 0 and math.isfinite(min_bandwidth)):
        raise InputError(f"--min-bandwidth {min_bandwidth:g}: must be a finite number >= 0 [rad/s]")
    if max_cutoff is not None and not (max_cutoff > 0 and math.isfinite(max_cutoff)):
        raise InputError(f"--max-cutoff {max_cutoff:g}: must be a finite number > 0 [rad/s]")
    for opt, v in (("--min-gain-margin", min_gain_margin), ("--min-phase-margin", min_phase_margin)):
        if not math.isfinite(v):
            raise InputError(f"{opt} {v:g}: must be a finite number")
    if not (max_sensitivity_peak >= 1 and math.isfinite(max_sensitivity_peak)):
        raise InputError(f"--max-sensitivity-peak {max_sensitivity_peak:g}: must be a finite number >= 1 (Ms >= 1)")
    if not (0 <= min_probability <= 1):
        raise InputError(f"--min-probability {min_probability:g}: must be in [0, 1]")
    if not (min_margin >= 0 and math.isfinite(min_margin)):
        raise InputError(f"--min-margin {min_margin:g}: must be a finite number >= 0")
    margins = {
        "min_gain_margin": min_gain_margin,
        "min_phase_margin": min_phase_margin,
        "max_sensitivity_peak": max_sensitivity_peak,
    }
    outputs = (("--output", md_out), ("--json", json_out), ("--pareto-plot", pareto_plot),
               ("--robust-plot", robust_plot))  # fmt: skip
    for opt, path in outputs:
        if path is not None:
            check_writable(path, opt)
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
            margins=margins,
            min_probability=min_probability,
            min_margin=min_margin,
        )
        md = to_markdown(g)
        js = g.to_json() if json_out else None
        fig = _pareto(g) if pareto_plot else None
        rfig = _robust_figure(opened, g) if robust_plot else None
    finally:
        for a in opened:
            a.close()
    for opt, path in outputs:
        if path:
            make_parent(path, opt)
    for f, path in ((fig, pareto_plot), (rfig, robust_plot)):
        if f is not None:
            from rtobjax.atomic import atomic_output
            from rtobjax.reports import plots

            with atomic_output(Path(path)) as tmp:
                plots.save(f, tmp)
            wrote(path)
    if json_out:
        write_text_atomic(json_out, js + "\n")
        wrote(json_out)
    if md_out:
        write_text_atomic(md_out, md)
        wrote(md_out)
    else:
        click.echo(safe(md), nl=False)


def _robust_figure(atlases, g):
    """The robust maps of the first atlas with the robust group (InputError if none)."""
    from rtobjax.reports.robust_figures import robust_figure

    for a in atlases:
        us = [u for u in g.uncertain if u.atlas == a.path]
        if us:
            return robust_figure(a, us[0], g.options["min_probability"], g.options["min_margin"])
    raise InputError("--robust-plot: no atlas has the robust group (stable_probability, robust_margin)")


def _pareto(g):
    """The Pareto-front figure of guidelines ``g``: one panel per atlas, a
    line per slice (InputError when no slice has the frequency group)."""
    from rtobjax.reports.performance_figures import pareto_figure

    groups = {}
    for s in g.slices:
        if s.performance is None:
            continue
        fixed = ", ".join(f"{k} = {s.params[k]:g}" for k in s.index)
        pts = [(p["force_bandwidth"], p["gain_margin"]) for p in s.performance["pareto"]]
        groups.setdefault(Path(s.atlas).name, []).append({"label": fixed or "all", "points": pts, "nominal": None})
    if not groups:
        raise InputError("--pareto-plot: no atlas has the frequency group (force bandwidth, margins)")
    return pareto_figure(list(groups.items()), size_px=(max(900, 600 * len(groups)), 700))
