"""Sweep-engine benchmark: a 1e8-point atlas end to end, against the bare kernel.

Measures, in one run on this machine:

1. the bare metric-group kernel (``jax.vmap`` of the group's per-point
   function over flat arrays, jitted, no engine) in points/s;
2. the engine's kernel over real chunks (index -> values -> metrics -> host);
3. ``rtobjax sweep sweeps/large_1e8.toml`` as a subprocess: wall time, peak
   resident memory (``RUSAGE_CHILDREN``), file size, the atlas write pass'
   throughput; and its points/s against (1);
4. HDF5 filter choices on the same data: none, gzip 1 + shuffle, gzip 4 +
   shuffle (size and write time).

``--quick`` uses a 1e6-point version of the sweep.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import h5py
import jax
import numpy as np

from rtobjax.metrics import get_group
from rtobjax.sweeping.engine import layout_for, make_kernel
from rtobjax.sweeping.spec import parse_sweep

from . import best_of, random_points

#: the shipped 1e8-point sweep: package data ``rtobjax._sweeps`` (the repository's ``sweeps/``)
SWEEP = resources.files("rtobjax._sweeps") / "large_1e8.toml"
#: the flexible joint's 1e8-point Routh atlas (issue 13's target: <= 90 s on 2 cores)
JOINT_SWEEP = resources.files("rtobjax._sweeps") / "joint_routh_1e8.toml"


def _bare_kernel(group: str, n: int) -> float:
    from rtobjax.loops import get_loop

    p = random_points(n)
    fn, loop = get_group(group).fn, get_loop("rigid")
    f = jax.jit(jax.vmap(lambda q: fn(loop, q, {})))
    best = best_of(lambda: jax.block_until_ready(f(p)))
    return n / best


def _engine_kernel(spec, n_chunks: int = 5) -> float:
    lay = layout_for(spec)
    k = make_kernel(spec, lay)
    jax.block_until_ready(k(0))
    t = time.perf_counter()
    for c in range(min(n_chunks, lay.n_chunks)):
        {m: np.asarray(v) for m, v in k(c).items()}
    return min(n_chunks, lay.n_chunks) * lay.kernel_size / (time.perf_counter() - t)


#: runs its arguments and writes their peak resident memory [KiB] to the file
#: ``argv[1]``. A child started from this (large) bench process would be charged
#: the parent's resident memory at its exec (Linux carries the old address
#: space's high-water mark into ``ru_maxrss``); started from this small
#: process, the figure is the sweep's own
_PEAK_RSS = (
    "import resource, subprocess, sys; r = subprocess.run(sys.argv[2:]); "
    "open(sys.argv[1], 'w').write(str(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)); "
    "sys.exit(r.returncode)"
)


def _cli_sweep(sweep_path: Path, out: Path, cache: Path | None = None) -> dict:
    """One ``rtobjax sweep`` subprocess; ``cache``: its compile-cache folder
    (``RTOBJAX_COMPILE_CACHE``; default: the user's own)."""
    env = dict(os.environ)
    if cache is not None:
        env["RTOBJAX_COMPILE_CACHE"] = str(cache)
    rss = out.with_name(out.name + ".rss")
    t, launched = time.perf_counter(), time.time()
    subprocess.run(
        [sys.executable, "-c", _PEAK_RSS, str(rss), sys.executable, "-m", "rtobjax", "sweep", str(sweep_path)]
        + ["-o", str(out), "--force", "--quiet"],
        check=True,
        env=env,
    )
    wall = time.perf_counter() - t
    peak = int(rss.read_text())
    rss.unlink()
    with h5py.File(out) as f:
        write_s = float(f.attrs["write_seconds"])
        loop = float(f.attrs["loop_seconds"]) - float(f.attrs["first_chunk_seconds"])
        after = f["stable"].size - int(f.attrs["first_chunk_points"])  # 0 when one chunk holds the sweep
        steady = after / loop if loop > 0 and after > 0 else float("nan")
        raw = sum(f[k].size * f[k].dtype.itemsize for k in f if k not in f.attrs["dims"])
        done_at = float(f.attrs["first_chunk_done_at"])
    return {
        "wall": wall,
        # launch -> first chunk computed (start-up, parse, compile or cache
        # load), from the clock time the sweep recorded (not the wall time
        # less the loop: that keeps the tail after it, drain, close, rename)
        "first": done_at - launched,
        "peak_mb": peak / 1024,
        "size_mb": out.stat().st_size / 1e6,
        "raw_mb": raw / 1e6,
        "write_s": write_s,
        "steady": steady,
    }


#: a generic-path sweep (the two-inertia loop's degree-n numerics), whose
#: start-up is mostly XLA compile: the compile cache's other case
GENERIC_SWEEP = """
[sweep]
name = "bench-generic"
loop = "two_inertia"
metrics = ["stability"]
[params]
preset = "hard"
K_p = [400, 1000]
g_d = { geomspace = [10, 10000, 61] }
g_r = { geomspace = [10, 10000, 61] }
"""


def _cold_warm(text: str, d: Path) -> tuple[dict, dict]:
    """The sweep ``text`` run twice in the new folder ``d``, on one
    compile-cache folder that is empty before the first run (the first run
    compiles, the second loads); the cache is ``d / "cache"``."""
    d.mkdir()
    sp = d / "sweep.toml"
    sp.write_text(text)
    return _cli_sweep(sp, d / "atlas.h5", d / "cache"), _cli_sweep(sp, d / "atlas.h5", d / "cache")


def _joint_check(spec, path: Path, n: int = 20_000, seed: int = 0) -> tuple[int, int, int]:
    """``(checked, disagreements, marginal)`` of ``n`` random points of the
    atlas ``path`` of the ``two_inertia`` sweep ``spec``: its ``stable``
    verdict against the sign of numpy's largest eigenvalue real part of the
    loop's state matrix at each point's float64 coordinates; points flagged
    ``marginal``, or whose abscissa is within 1e-9 of the pole scale, decide
    nothing and are left out of ``checked``."""
    from rtobjax.loops import get_loop
    from rtobjax.loops.base import state_space

    loop = get_loop(spec.loop.name)
    rng = np.random.default_rng(seed)
    idx = np.unravel_index(rng.choice(spec.size, n, replace=False), spec.shape)
    with h5py.File(path) as f:
        stable, marginal = f["stable"][()][idx], f["marginal"][()][idx]
    vals = {k: np.asarray(v, np.float64)[i] for (k, v), i in zip(spec.axes.items(), idx, strict=True)}
    vals.update({k: v for k, v in spec.fixed.items() if k in loop.field_names})
    p = jax.tree.map(lambda a: np.broadcast_to(np.asarray(a, np.float64), (n,)), loop.params(**vals))
    A = np.asarray(jax.jit(jax.vmap(lambda q: state_space(loop, q)[0]))(p))
    ev = np.linalg.eigvals(A)
    absc, scale = ev.real.max(axis=1), np.abs(ev).max(axis=1)
    clear = ~marginal & (np.abs(absc) > 1e-9 * scale)
    return int(clear.sum()), int((stable[clear] != (absc < 0)[clear]).sum()), int(marginal.sum())


def _grid_params(spec):
    """Every point of ``spec``'s grid as flat ``(N,)`` fields of the rigid
    loop's Params (the sweep's fixed values included), in the atlas' order."""
    import jax.numpy as jnp

    from rtobjax.loops.rigid.params import Params

    grids = np.meshgrid(*(np.asarray(v, np.float64) for v in spec.axes.values()), indexing="ij")
    vals = {k: g.reshape(-1) for k, g in zip(spec.axes, grids, strict=True)}
    vals.update({k: v for k, v in spec.fixed.items() if k in Params._fields})
    return Params(*(jnp.asarray(v, dtype=jnp.float64) for v in Params.preset("hard", **vals)))


def _analyze_pps(spec) -> float:
    """``rtobjax.analyze`` (blocked, vectorised, compiled) on every point of ``spec``, points/s."""
    import rtobjax

    p = _grid_params(spec)
    return spec.size / best_of(lambda: jax.block_until_ready(rtobjax.analyze(p)), repeats=2)


def _filters(path: Path) -> list[tuple[str, float, float]]:
    rows = []
    with h5py.File(path) as f:
        shape, chunks = f["stable"].shape, f["stable"].chunks  # the metrics: not axes, scalars or groups
        data = {k: v[()] for k, v in f.items() if isinstance(v, h5py.Dataset) and v.shape == shape}
    for label, kw in [
        ("none", {}),
        ("gzip 1 + shuffle (default)", {"compression": "gzip", "compression_opts": 1, "shuffle": True}),
        ("gzip 4 + shuffle", {"compression": "gzip", "compression_opts": 4, "shuffle": True}),
    ]:
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "x.h5"
            t = time.perf_counter()
            with h5py.File(p, "w") as g:
                for k, v in data.items():
                    g.create_dataset(k, data=v, chunks=chunks, **kw)
            rows.append((label, p.stat().st_size / 1e6, time.perf_counter() - t))
    return rows


def run(quick: bool = False) -> str:
    text = SWEEP.read_text()
    if quick:
        text = text.replace("g_d = { geomspace = [10, 10000, 100] }", "g_d = { geomspace = [10, 10000, 10] }")
        text = text.replace("g_r = { geomspace = [10, 10000, 100] }", "g_r = { geomspace = [10, 10000, 10] }")
    spec = parse_sweep(text, source=str(SWEEP))
    group = spec.groups[0]
    bare = _bare_kernel(group, min(spec.chunk_size, 1 << 20))
    eng = _engine_kernel(spec)
    with tempfile.TemporaryDirectory(dir=os.environ.get("RTOBJAX_BENCH_DIR")) as d:
        sp = Path(d) / "sweep.toml"
        sp.write_text(text)
        res = _cli_sweep(sp, Path(d) / "atlas.h5")
        filt = _filters(Path(d) / "atlas.h5") if spec.size <= 2e7 else None
        if filt is None:  # filters on a 1e7-point slice of the same sweep
            small = text.replace("g_d = { geomspace = [10, 10000, 100] }", "g_d = { geomspace = [10, 10000, 10] }")
            sp.write_text(small)
            _cli_sweep(sp, Path(d) / "small.h5")
            filt = _filters(Path(d) / "small.h5")
    # the full analyze report: a 1e7-point slice of the same sweep (1e6 with --quick)
    st_text = text.replace('metrics = ["routh"]', 'metrics = ["stability"]').replace('dtype = "float32"\n', "")
    st_text = st_text.replace("chunk_size = 1000000\n", "")  # the default 2**18: analyze's temporaries are large
    st_text = st_text.replace("g_d = { geomspace = [10, 10000, 100] }", "g_d = { geomspace = [10, 10000, 10] }")
    st_spec = parse_sweep(st_text, source=str(SWEEP))
    st_bare = _bare_kernel("stability", min(st_spec.chunk_size, 1 << 20))
    st_analyze = _analyze_pps(st_spec)
    with tempfile.TemporaryDirectory(dir=os.environ.get("RTOBJAX_BENCH_DIR")) as d:
        st_res, warm = _cold_warm(st_text, Path(d) / "stability")
        # the same with gzip on the booleans only (float metrics raw), warm cache
        sp = Path(d) / "bools.toml"
        sp.write_text(st_text.replace('metrics = ["stability"]', 'metrics = ["stability"]\ncompression = "bools"'))
        bo_res = _cli_sweep(sp, Path(d) / "bools.h5", Path(d) / "stability" / "cache")
        g_cold, g_warm = _cold_warm(GENERIC_SWEEP, Path(d) / "generic")
    joint = None if quick else parse_sweep(JOINT_SWEEP.read_text(), source=str(JOINT_SWEEP))
    if joint is not None:
        with tempfile.TemporaryDirectory(dir=os.environ.get("RTOBJAX_BENCH_DIR")) as d:
            j_res = _cli_sweep(Path(JOINT_SWEEP), Path(d) / "joint.h5", Path(d) / "cache")  # empty cache
            j_checked, j_bad, j_marg = _joint_check(joint, Path(d) / "joint.h5")
    st_pps = st_spec.size / st_res["wall"]
    bo_pps = st_spec.size / bo_res["wall"]
    n = spec.size
    pps = n / res["wall"]
    steady_x = st_analyze / st_res["steady"]
    e2e_x = st_analyze / st_pps
    sooner = st_res["first"] / warm["first"]
    yes = {True: "met", False: "**not met**"}
    lines = [
        f"### Sweep engine targets ({'quick, ' if quick else ''}issue 16)",
        "",
        "command: `rtobjax bench sweep" + (" --quick" if quick else "") + "`",
        "",
        "| target | measured | |",
        "|---|---|---|",
        f"| `stability`, {st_spec.size:.0e} points, default gzip: after the first chunk within 1.5x of "
        f"`rtobjax.analyze` on the same points | {st_res['steady'] / 1e6:.2f} vs {st_analyze / 1e6:.2f} M points/s: "
        f"{steady_x:.2f}x | {yes[steady_x <= 1.5]} |",
        f"| the same end to end (start-up, compile with an empty cache) within 2.5x | "
        f"{st_pps / 1e6:.2f} M points/s ({st_res['wall']:.1f} s): {e2e_x:.2f}x | {yes[e2e_x <= 2.5]} |",
        f"| `{group}`, {n:.0e} points: wall <= 8 s | {res['wall']:.1f} s | {yes[res['wall'] <= 8]} |",
        f"| `{group}`, {n:.0e} points: peak RSS <= 1.5 GB | {res['peak_mb']:.0f} MB | {yes[res['peak_mb'] <= 1536]} |",
        f"| a second identical sweep reaches its first computed chunk >= 2x sooner (compile cache) | "
        f"{st_res['first']:.1f} s, then {warm['first']:.1f} s: {sooner:.1f}x (`stability`, rigid closed form) | "
        f"{yes[sooner >= 2]} |",
        *(
            []
            if joint is None
            else [
                f"| issue 13: `two_inertia` `routh`, {joint.size:.0e} points (`sweeps/joint_routh_1e8.toml`, empty "
                f"compile cache): wall <= 90 s | {j_res['wall']:.1f} s, peak RSS {j_res['peak_mb']:.0f} MB; "
                f"{j_bad} of {j_checked:,} random points disagree with numpy eigenvalues of the state matrix "
                f"({j_marg} marginal left out) | {yes[j_res['wall'] <= 90 and j_bad == 0]} |"
            ]
        ),
        f"| the same, a generic-path loop (`two_inertia`, 2 x 61 x 61 points) | "
        f"{g_cold['first']:.1f} s, then {g_warm['first']:.1f} s: {g_cold['first'] / g_warm['first']:.1f}x | "
        f"{yes[g_cold['first'] / g_warm['first'] >= 2]} |",
        "",
        f"### Sweep engine ({'quick, ' if quick else ''}{n:.0e} points, group `{group}`, floats {spec.dtype})",
        "",
        "command: `rtobjax bench sweep" + (" --quick" if quick else "") + "`",
        "",
        "| measure | value |",
        "|---|---|",
        f"| bare `{group}` kernel (vmap, jit, flat arrays) | {bare / 1e6:.1f} M points/s |",
        f"| engine kernel over chunks (values built, results on host) | {eng / 1e6:.1f} M points/s |",
        f"| `rtobjax sweep` wall time (incl. start-up, compile, journal, HDF5) | {res['wall']:.1f} s |",
        f"| `rtobjax sweep` points/s end to end | {pps / 1e6:.2f} M points/s ({bare / pps:.1f}x below bare) |",
        f"| `rtobjax sweep` points/s after the first chunk (compiled; incl. journal and HDF5 writes) | "
        f"{res['steady'] / 1e6:.2f} M points/s ({bare / res['steady']:.1f}x below bare) |",
        f"| peak resident memory of `rtobjax sweep` | {res['peak_mb']:.0f} MB |",
        f"| atlas size on disk (uncompressed {res['raw_mb']:.0f} MB) | {res['size_mb']:.0f} MB |",
        f"| atlas write pass (journal -> gzip HDF5) | {res['write_s']:.1f} s, "
        f"{res['raw_mb'] / res['write_s']:.0f} MB/s |",
        "",
        f"The full `stability` group (`rtobjax.analyze`), {st_spec.size:.0e} points of the same axes, floats float64:",
        "",
        "| measure | value |",
        "|---|---|",
        f"| bare `stability` kernel (vmap(analyze_point), jit, flat arrays) | {st_bare / 1e6:.2f} M points/s |",
        f"| `rtobjax.analyze` on the same points (blocked, compiled) | {st_analyze / 1e6:.2f} M points/s |",
        f"| `rtobjax sweep` wall time (empty compile cache) | {st_res['wall']:.1f} s |",
        f"| `rtobjax sweep` wall time (second run: compile cache warm) | {warm['wall']:.1f} s |",
        f"| launch -> first chunk computed: first run, second run | {st_res['first']:.1f} s, {warm['first']:.1f} s |",
        f"| `rtobjax sweep` points/s end to end | {st_pps / 1e6:.2f} M points/s ({st_bare / st_pps:.2f}x below bare) |",
        f"| `rtobjax sweep` points/s after the first chunk (compiled; incl. journal and HDF5 writes) | "
        f"{st_res['steady'] / 1e6:.2f} M points/s ({st_bare / st_res['steady']:.2f}x below bare) |",
        f"| peak resident memory | {st_res['peak_mb']:.0f} MB |",
        f"| atlas size on disk (uncompressed {st_res['raw_mb']:.0f} MB) | {st_res['size_mb']:.0f} MB |",
        f'| with `compression = "bools"`: wall time | {bo_res["wall"]:.1f} s |',
        f'| with `compression = "bools"`: points/s end to end | {bo_pps / 1e6:.2f} M points/s '
        f"({st_bare / bo_pps:.2f}x below bare) |",
        f'| with `compression = "bools"`: points/s after the first chunk | '
        f"{bo_res['steady'] / 1e6:.2f} M points/s ({st_bare / bo_res['steady']:.2f}x below bare) |",
        f'| with `compression = "bools"`: atlas size, peak memory | {bo_res["size_mb"]:.0f} MB, '
        f"{bo_res['peak_mb']:.0f} MB |",
        "",
        "HDF5 filters on the same data (size, write time):",
        "",
        "| filters | size | write time |",
        "|---|---|---|",
    ]
    lines += [f"| {lab} | {mb:.1f} MB | {s:.2f} s |" for lab, mb, s in filt]
    return "\n".join(lines) + "\n"
