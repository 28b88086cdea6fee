"""``rtobjax bench robust``: the ``robust`` group on the example sweep
(``sweeps/paper_uncertain.toml``: 151 x 151 designs x 10,000 samples of
the ``rigid`` loop, 2.3e8 loop evaluations; target <= 60 s on 2 cores), as
a user runs it: ``rtobjax sweep`` in a subprocess with the compile cache
off (end to end, compilation included) and on (warm), then the kernel's
points x samples per second after compilation, with the margin and without
it, and the certificate's gap over the finite margins."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rtobjax.bench import machine

SWEEP = Path(__file__).resolve().parents[2] / "sweeps" / "paper_uncertain.toml"


def _cli_run(text: str, cache: str) -> tuple[float, Path, str]:
    d = Path(tempfile.mkdtemp(prefix="rtobjax-bench-robust-"))
    f = d / "sweep.toml"
    f.write_text(text)
    out = d / "atlas.h5"
    env = {**os.environ, "RTOBJAX_COMPILE_CACHE": cache}
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "rtobjax", "sweep", str(f), "-o", str(out), "--quiet"], env=env,
                       capture_output=True, text=True)  # fmt: skip
    dt = time.perf_counter() - t
    if r.returncode != 0:
        raise RuntimeError(r.stderr.strip())
    return dt, out, str(d)


def _kernel_rate(text: str, margin: bool) -> float:
    """Points x samples per second of the engine's chunks after the first
    (compiling) one."""
    from rtobjax.sweeping.engine import iter_chunks, layout_for
    from rtobjax.sweeping.spec import parse_sweep

    if not margin:
        text += "\n[options.robust]\nmargin = false\n"
    spec = parse_sweep(text)
    lay = layout_for(spec)
    t_first = None
    done = 0
    for _, _, count, _ in iter_chunks(spec, range(lay.n_chunks), lay):
        if t_first is None:
            t_first = time.perf_counter()
            continue
        done += count
    return done * spec.uncertainty.n / (time.perf_counter() - t_first)


def run(quick: bool = False) -> str:
    import h5py
    import numpy as np

    text = SWEEP.read_text()
    if quick:
        text = text.replace("151]", "41]")
    cold, out, d = _cli_run(text, "off")
    warm, out2, _ = _cli_run(text, str(Path(d) / "cache"))
    warm2, _, _ = _cli_run(text, str(Path(d) / "cache"))
    with h5py.File(out) as h:
        lo, up = h["robust_margin"][()], h["robust_margin_upper"][()]
        n_pts = lo.size
    fin = np.isfinite(up) & (up > 0)
    gap = (up[fin] - lo[fin]) / up[fin]
    from rtobjax.sweeping.spec import parse_sweep

    n_s = parse_sweep(text).uncertainty.n
    evals = n_pts * n_s
    r_all = _kernel_rate(text, True)
    r_samples = _kernel_rate(text, False)
    return "\n".join(
        [
            "## robust: probability, worst case and certified margin under uncertainty"
            + (" (--quick: 41 x 41 designs)" if quick else ""),
            "",
            f"machine: {machine()}; command: `rtobjax bench robust`; sweep: {SWEEP.name}"
            f"{' with 41 x 41 designs' if quick else ''} ({n_pts} designs x {n_s} samples = {evals:.3g} loop "
            "evaluations)",
            "",
            "| measure | value |",
            "|---|---|",
            f"| `rtobjax sweep`, compile cache off (end to end) | {cold:.1f} s ({evals / cold / 1e6:.2f} M "
            "point-samples/s) |",
            f"| `rtobjax sweep`, compile cache warm (after a run of {warm:.1f} s that fills it) | {warm2:.1f} s |",
            f"| kernel after compilation, whole group | {r_all / 1e6:.2f} M point-samples/s |",
            f"| kernel after compilation, margin off | {r_samples / 1e6:.2f} M point-samples/s |",
            f"| designs: nominal unstable / certified over the searched box / finite margin | "
            f"{int((up == 0).sum())} / {int(np.isinf(up).sum())} / {int(fin.sum())} |",
            f"| certificate gap (upper - lower) / upper over the finite margins: median, 99th pct, max | "
            f"{np.median(gap):.2e}, {np.percentile(gap, 99):.2e}, {gap.max():.2e} |",
            f"| finite margins with gap <= 1e-3 | {100 * np.mean(gap <= 1e-3):.2f} % |",
            "",
        ]
    )
