"""The sweep engine: every point of a sweep's Cartesian product, in chunks.

One kernel of ``layout.kernel_size`` points is compiled once per sweep and
called for every chunk (the last one padded), so memory is bounded by the
chunk size whatever the sweep's size. With several local JAX devices the
chunk's points are sharded across them (``jax.sharding``). The kernel takes
the chunk's leading indices and split-axis offset, builds the axis values by
broadcasting coordinate slices and vmaps the metric groups' per-point
functions. Dispatch is asynchronous: chunk ``i + 1`` is computing while chunk
``i`` is written.

Two sinks consume the chunks: :func:`evaluate` keeps them in memory (small
sweeps, tests, notebooks), :func:`rtobjax.store.run_sweep` journals them to
disk and writes the HDF5 atlas.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.errors import InputError
from rtobjax.loops import LOOPS
from rtobjax.metrics import EXTRA_PARAMS, get_group
from rtobjax.numerics.batch import BLOCK, CPU_OPTIONS, blocked
from rtobjax.sweeping import kernel_store
from rtobjax.sweeping.layout import Layout, plan
from rtobjax.sweeping.spec import SweepSpec

__all__ = [
    "make_kernel",
    "iter_chunks",
    "evaluate",
    "layout_for",
    "default_workers",
    "check_float32",
    "require_float32_ok",
]


#: points per sub-block of a time-group tile (the scan's working set stays in cache)
TIME_BLOCK = 4096
#: groups whose per-point work is a lax.scan, which XLA runs on one thread
SCAN_GROUPS = ("time", "time_digital")


def scan_bound(spec: SweepSpec) -> bool:
    """Whether the sweep's cost is a time-domain scan (one XLA thread per call)."""
    return any(g in SCAN_GROUPS for g in spec.groups)


def default_workers(spec: SweepSpec, devices=None) -> int:
    """Threads :func:`iter_chunks` computes chunks on: one per core for
    scan-bound sweeps and groups with a ``batch`` function (``robust``: its
    margin is a per-point ``lax.map``) on a single CPU device (XLA runs a
    scan on one thread; two concurrent scans measured 2x, two robust chunks
    1.55x), else 1 (XLA already spreads the
    elementwise kernels over the cores, and several devices are sharded)."""
    devices = list(devices if devices is not None else jax.local_devices())
    serial = scan_bound(spec) or any(get_group(g).batch is not None for g in spec.groups)
    if len(devices) != 1 or devices[0].platform != "cpu" or not serial:
        return 1
    from rtobjax.simulation.simulate import default_workers as cores

    return cores()


#: chunk-size cap of scan-bound sweeps: chunks of a few sub-blocks keep every
#: worker thread busy (a time-domain chunk of 16384 points x 2000 steps is
#: still ~0.3 s of work, so the per-chunk overhead stays negligible)
TIME_CHUNK = 4 * TIME_BLOCK


#: point x sample evaluations per chunk of a sweep with uncertainty samples:
#: the samples' coefficient arrays of a chunk (5-13 floats each) stay
#: within a few hundred MB
CHUNK_SAMPLES = 1 << 22


def chunk_points(spec: SweepSpec) -> int:
    """Points per chunk: ``chunk_size`` (an upper bound), at most
    :data:`TIME_CHUNK` for scan-bound sweeps, at most ``CHUNK_SAMPLES / n``
    (and at least 64) with ``n`` uncertainty samples per point."""
    size = min(spec.chunk_size, TIME_CHUNK) if scan_bound(spec) else spec.chunk_size
    if spec.uncertainty is not None:
        size = min(size, max(64, CHUNK_SAMPLES // spec.uncertainty.n))
    return size


def layout_for(spec: SweepSpec, devices=None) -> Layout:
    """The tiling of ``spec`` over ``devices`` (default: the local devices)."""
    devices = devices if devices is not None else jax.local_devices()
    return plan(spec.shape, chunk_points(spec), len(devices))


def _extra(spec: SweepSpec, grp, values) -> dict:
    extra = {k: values[k] for k in grp.extra_params}
    extra.update(spec.options.get(grp.name, {}))
    if grp.uncertain:
        extra["uncertainty"] = spec.uncertainty
    return extra


def _point_fn(spec: SweepSpec, groups=None):
    groups = [get_group(g) for g in spec.groups] if groups is None else groups
    loop = spec.loop
    fields = loop.field_names

    def point(values: dict[str, jnp.ndarray]):
        p = loop.params(**{k: values[k] for k in fields if k in values})
        out: dict[str, jnp.ndarray] = {}
        for grp in groups:
            for k, v in grp.fn(loop, p, _extra(spec, grp, values)).items():
                out.setdefault(k, v)
        return out

    return point


def _batch_fn(spec: SweepSpec):
    """``fn(values) -> {metric: (N,)}`` over a batch of points: ``vmap`` of the
    per-point groups, and the groups with a ``batch`` function called on the
    whole batch."""
    groups = [get_group(g) for g in spec.groups]
    per_point = [g for g in groups if g.batch is None]
    point = _point_fn(spec, per_point)
    loop = spec.loop

    def fn(values):
        out = dict(jax.vmap(point)(values)) if per_point else {}
        for grp in groups:
            if grp.batch is not None:
                p = loop.params(**{k: values[k] for k in loop.field_names if k in values})
                for k, v in grp.batch(loop, p, _extra(spec, grp, values)).items():
                    out.setdefault(k, v)
        return out

    return fn


def make_kernel(spec: SweepSpec, layout: Layout, devices=None):
    """Compiled ``kernel(chunk) -> {metric: (kernel_size,) array}`` in the
    storage dtypes (bools as uint8).

    A chunk is one tile of the layout: its leading indices are constants and
    its points form the block ``(tile, *trailing axes)``, so the kernel builds
    each axis' values by broadcasting a (dynamic) slice of the coordinates; no
    integer division or gather per point (``unravel_index`` over int64 costs
    more than the Routh-Hurwitz test itself on a CPU).

    The coordinates and the fixed values are arguments of the compiled
    program, so sweeps of one structure (loop, groups and options, axis names
    and lengths, fixed fields, dtypes, layout, devices) share one traced and
    compiled kernel within a process (:func:`_structure`): the paper job's four
    figures trace and compile it once, not four times.
    """
    devices = list(devices if devices is not None else jax.local_devices())
    k, runs = layout.split_axis, layout.tiles_per_run
    coords = []
    for i, v in enumerate(spec.axes.values()):
        v = np.asarray(v, dtype=np.float64)
        if i == k:  # pad the split axis so the last tile's slice stays in bounds
            v = np.concatenate([v, np.full(runs * layout.tile - len(v), v[-1])])
        coords.append(jnp.asarray(v))
    coords = tuple(coords)
    fixed = {n: v for n, v in spec.fixed.items() if n in spec.loop.field_names or n in EXTRA_PARAMS}
    fixed_vals = jnp.asarray(list(fixed.values()), dtype=jnp.float64)
    names = tuple(fixed)
    key = _structure(spec, layout, devices, names)
    tile = layout.tile

    def args(c: int):
        lead, t = _lead_index(layout, c)
        return jnp.asarray(lead, dtype=jnp.int32), jnp.int32(t * tile), fixed_vals, coords

    if key is None:
        jitted = _jitted(spec, layout, devices, names)
    else:
        jitted = _cached(key, spec, layout, devices, names, args(0))

    def call(c: int):
        return jitted(*args(c))

    return call


def _structure(spec: SweepSpec, layout: Layout, devices, fixed_names: tuple) -> tuple | None:
    """What the compiled kernel depends on besides its arguments (the
    coordinates and fixed values), as a hashable key; None for a sweep with
    uncertainty samples (its draw is a constant of the program: not shared)."""
    import json

    if spec.uncertainty is not None:
        return None
    dtypes = tuple((m, np.dtype(d).str) for m, d in spec.outputs().items())
    options = json.dumps(spec.options, sort_keys=True, default=repr)
    shape = tuple(len(v) for v in spec.axes.values())
    return (
        spec.loop, tuple(spec.groups), options, tuple(spec.axes), shape, fixed_names, dtypes,
        np.dtype(spec.compute_dtype).str, layout, tuple(devices),
    )  # fmt: skip


#: compiled kernels kept per process, by :func:`_structure`
_KERNELS: dict = {}
_KERNELS_KEPT = 8


def _cached(key, spec, layout, devices, fixed_names: tuple, example_args):
    if key not in _KERNELS:
        while len(_KERNELS) >= _KERNELS_KEPT:
            _KERNELS.pop(next(iter(_KERNELS)))
        kernel = _jitted(spec, layout, devices, fixed_names)
        if len(devices) == 1 and LOOPS.get(spec.loop.name) is spec.loop:
            # a built-in loop on one device: the compiled kernel is kept on disk
            # when the command line set a store (rtobjax.sweeping.kernel_store)
            text = repr((spec.loop.name, *key[1:-1], tuple(f"{d.platform}:{d.id}" for d in devices)))
            kernel = kernel_store.stored(kernel, example_args, text)
        _KERNELS[key] = kernel
    return _KERNELS[key]


def _jitted(spec: SweepSpec, layout: Layout, devices, fixed_names: tuple):
    """The jitted ``kernel(lead, k0, fixed_vals, coords)`` of :func:`make_kernel`."""
    names = list(spec.axes)
    k = layout.split_axis
    tile = layout.tile
    block = (tile,) + spec.shape[k + 1 :]
    n_block = math.prod(block)
    size = layout.kernel_size
    dtypes = spec.outputs()
    batch = _batch_fn(spec)
    sub = math.gcd(size, TIME_BLOCK) if scan_bound(spec) and len(devices) == 1 else None
    if sub is not None and (sub < 256 or sub == size):
        sub = None
    cdtype = jnp.dtype(spec.compute_dtype)
    sharding = None
    if len(devices) > 1:
        mesh = jax.sharding.Mesh(np.array(devices), ("points",))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("points"))

    cpu = sharding is None and devices[0].platform == "cpu"
    # the report's kernels pass intermediates through memory: on a CPU, in
    # cache-sized blocks, as rtobjax.analyze (numerics.batch.blocked; a GPU
    # runs the whole tile at once); cheap elementwise groups run flat
    in_blocks = cpu and size > BLOCK and any(get_group(g).blocked for g in spec.groups)

    def axis_values(c, i, lead, k0):
        if i < k:
            v = jnp.broadcast_to(c[lead[i]], block)
        else:
            if i == k:
                c = jax.lax.dynamic_slice(c, (k0,), (tile,))
            shp = [1] * len(block)
            shp[i - k] = c.shape[0]
            v = jnp.broadcast_to(c.reshape(shp), block)
        v = v.reshape(-1)
        if size > n_block:  # device/SIMD padding: repeat the last point
            v = jnp.concatenate([v, jnp.broadcast_to(v[-1], (size - n_block,))])
        return v

    # fixed values and coordinates are arguments, not constants baked into
    # the program, so XLA cannot fold them into expressions differently from
    # rtobjax.analyze, and sweeps of one structure share the program
    def kernel(lead, k0, fixed_vals, coords):
        values = {name: axis_values(coords[i], i, lead, k0) for i, name in enumerate(names)}
        for i, n in enumerate(fixed_names):
            values[n] = jnp.broadcast_to(fixed_vals[i], (size,))
        if sharding is not None:
            values = {n: jax.lax.with_sharding_constraint(v, sharding) for n, v in values.items()}
        values = {n: v.astype(cdtype) for n, v in values.items()}
        if sub is not None:
            # time groups: a lax.scan over a whole tile is cache-bound; run it
            # over cache-sized sub-blocks (as rtobjax.simulate.time_metrics)
            blocks = jax.lax.map(batch, {n: v.reshape(size // sub, sub) for n, v in values.items()})
            out = {m: v.reshape(-1) for m, v in blocks.items()}
        elif in_blocks:
            keys = list(values)
            out = blocked(lambda q: batch(dict(zip(keys, q, strict=True))), tuple(values[n] for n in keys))
        else:
            out = batch(values)
        return {m: out[m].astype(dtypes[m]) for m in dtypes}

    return jax.jit(kernel, compiler_options=CPU_OPTIONS if cpu else None)


def _lead_index(layout: Layout, c: int):
    lead, t = divmod(c, layout.tiles_per_run)
    idx = []
    for d in reversed(layout.shape[: layout.split_axis]):
        lead, r = divmod(lead, d)
        idx.append(r)
    return idx[::-1] or [0], t


def iter_chunks(
    spec: SweepSpec,
    chunks: Iterable[int],
    layout: Layout | None = None,
    devices=None,
) -> Iterator[tuple[int, int, int, dict[str, np.ndarray]]]:
    """Yield ``(chunk, flat_start, count, {metric: (count,) numpy array})`` for
    the given chunk numbers, in order, one chunk computing ahead of the one
    yielded; with :func:`default_workers` > 1, that many threads compute
    chunks concurrently (results do not depend on it: the kernels are
    elementwise over points)."""
    layout = layout or layout_for(spec, devices)
    kernel = make_kernel(spec, layout, devices)
    workers = default_workers(spec, devices)
    if workers > 1:
        yield from _threaded(kernel, layout, chunks, workers)
        return
    pending = None
    for c in chunks:
        start, count, _ = layout.chunk(c)
        fut = kernel(c)
        if pending is not None:
            yield _materialize(*pending)
        pending = (c, start, count, fut)
    if pending is not None:
        yield _materialize(*pending)


def _threaded(kernel, layout, chunks, workers):
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    def job(c):
        start, count, _ = layout.chunk(c)
        return _materialize(c, start, count, kernel(c))

    chunks = iter(chunks)
    first = next(chunks, None)
    if first is None:
        return
    # the first chunk alone: it compiles the kernel, once, not once per worker
    yield job(first)
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futs: deque = deque()
        try:
            for c in chunks:
                futs.append(pool.submit(job, c))
                if len(futs) > workers:
                    yield futs.popleft().result()
            while futs:
                yield futs.popleft().result()
        finally:  # the consumer stopped early (error, interrupt): drop what is queued
            for f in futs:
                f.cancel()


def _materialize(c, start, count, fut):
    return c, start, count, {k: np.asarray(v)[:count] for k, v in fut.items()}


def evaluate(
    spec: SweepSpec, devices=None, progress: Callable[[int, int], None] | None = None
) -> dict[str, np.ndarray]:
    """The whole sweep in memory: ``{metric: array of spec.shape}`` (bools as
    bool). For sweeps that fit in RAM; use :func:`rtobjax.run_sweep` otherwise."""
    require_float32_ok(spec)
    layout = layout_for(spec, devices)
    outs = {k: np.empty(spec.size, dtype=d) for k, d in spec.outputs().items()}
    done = 0
    for _, start, count, res in iter_chunks(spec, range(layout.n_chunks), layout, devices):
        for k, v in res.items():
            outs[k][start : start + count] = v
        done += count
        if progress:
            progress(done, spec.size)
    bools = {k for k, g in metric_kinds(spec).items() if g == "bool"}
    return {k: (v.astype(bool) if k in bools else v).reshape(spec.shape) for k, v in outs.items()}


def metric_kinds(spec: SweepSpec) -> dict[str, str]:
    out: dict[str, str] = {}
    for g in spec.groups:
        for k, kind in get_group(g).outputs(spec.loop, spec).items():
            out.setdefault(k, kind)
    return out


def _write_line(out, line: str, final: bool) -> None:
    """Write a status line to ``out.stream``: on a terminal rewritten in place
    (``out.width`` remembers the last line's length, so a shorter one blanks
    its tail), elsewhere one line per update."""
    if out.tty:
        pad = " " * max(0, out.width - len(line))
        out.stream.write("\r" + line + pad + ("\n" if final else ""))
        out.width = 0 if final else len(line)
    else:
        out.stream.write(line + "\n")
    out.stream.flush()


class Progress:
    """Progress line on stderr: percentage, ``done/total unit``, rate and ETA (a
    new line every few seconds when stderr is not a terminal, so logs stay
    readable).

    ``compiling``: a status shown until the first count arrives (the first
    chunk of a sweep compiles the kernel), so that no 0 % line with an ETA that
    includes compile time is printed; the rate and the ETA are then measured
    from that first count on. ``None`` for work without compilation (figures).
    """

    def __init__(
        self,
        total: int,
        label: str = "sweep",
        stream=None,
        done: int = 0,
        unit: str = "points",
        compiling: str | None = "compiling the kernel...",
    ):
        import sys

        self.total, self.label, self.unit = total, label, unit
        self.stream = stream or sys.stderr
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.t0 = self.t_start = time.perf_counter()
        self.start_done = done
        self.last = 0.0
        self.width = 0
        self.compiling = bool(compiling) and done < total
        if self.compiling:
            self._write(f"{label}: {compiling}", final=False)
        else:
            self(done, total)

    def _write(self, line: str, final: bool):
        _write_line(self, line, final)

    def __call__(self, done: int, total: int):
        now = time.perf_counter()
        final = done >= total
        first = False
        if self.compiling:
            if done <= self.start_done and not final:
                return
            # the first count: compiling is over; measure the rate from here
            self.compiling, first = False, True
            note = f" (compiled and ran the first part in {now - self.t0:.1f} s)"
            self.t0, self.start_done = now, done
        if not (final or first) and now - self.last < (0.2 if self.tty else 5.0):
            return
        self.last = now
        el = now - self.t0
        rate = (done - self.start_done) / el if el > 0 and done > self.start_done else float("nan")
        eta = (total - done) / rate if rate > 0 else float("nan")
        frac = done / total if total else 1.0
        bar = "#" * int(30 * frac)
        line = f"{self.label} [{bar:<30}] {100 * frac:5.1f}% {_count(done)}/{_count(total)} {self.unit}"
        if final:
            line += f" in {now - self.t_start:.1f} s"
        elif np.isfinite(eta):  # no rate yet (the first count): no ETA
            line += f" {rate:.3g} {self.unit}/s ETA {format_eta(eta)}"
        if first and not final:
            line += note
        self._write(line, final)


def format_eta(seconds: float) -> str:
    """``HH:MM:SS``, with days in front past 24 h (``3d 04:05:06``)."""
    s = int(round(max(0.0, seconds)))
    d, s = divmod(s, 86400)
    hms = f"{s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}"
    return f"{d}d {hms}" if d else hms


def _count(n) -> str:
    return f"{int(n)}" if float(n).is_integer() and abs(n) < 100000 else f"{n:.3g}"


class Status:
    """One status line on stderr for work without a count (compiling a
    kernel): ``label: text...``, then ``label: done in X s`` (on a terminal the
    line is rewritten in place). Disabled: does nothing."""

    def __init__(self, label: str, enabled: bool = True, stream=None):
        import sys

        self.label, self.enabled = label, enabled
        self.stream = stream or sys.stderr
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.t0 = time.perf_counter()
        self.width = 0

    def __call__(self, text: str, final: bool = False) -> None:
        if not self.enabled:
            return
        _write_line(self, f"{self.label}: {text}", final)

    def done(self, text: str = "") -> None:
        el = time.perf_counter() - self.t0
        self(f"{text + ', ' if text else ''}done in {el:.1f} s", final=True)


def check_float32(spec: SweepSpec, n: int = 8192, seed: int = 0) -> dict:
    """Validate a float32 sweep against float64 on ``n`` points drawn
    uniformly (seeded) from the sweep: returns ``{"points": n, "disagree":
    {bool metric: count}, "fraction": worst fraction}``. The engine refuses a
    float32 sweep whose worst fraction exceeds ``spec.float32_tolerance``.

    float32 has ~7 digits: the Hurwitz determinants near the boundary, sums of
    products spanning up to 1e20 in the paper's ranges, lose all of them, so
    verdicts there flip; how often depends on how much of the sweep lies near
    the boundary, hence a check per sweep rather than a global promise.
    """
    rng = np.random.default_rng(seed)
    n = int(min(n, spec.size))
    flat = rng.choice(spec.size, size=n, replace=False) if n < spec.size else np.arange(spec.size)
    sub = np.unravel_index(flat, spec.shape)
    values = {name: np.asarray(ax)[i] for (name, ax), i in zip(spec.axes.items(), sub)}
    for k, v in spec.fixed.items():
        if k in spec.loop.field_names or k in EXTRA_PARAMS:
            values[k] = np.full(n, v)
    point = _point_fn(spec)
    f = jax.jit(jax.vmap(point))
    o64 = f({k: jnp.asarray(v, dtype=jnp.float64) for k, v in values.items()})
    o32 = f({k: jnp.asarray(v, dtype=jnp.float32) for k, v in values.items()})
    kinds = metric_kinds(spec)
    dis = {k: int(np.sum(np.asarray(o64[k]) != np.asarray(o32[k]))) for k in kinds if kinds[k] == "bool"}
    # `marginal` is a float64 rounding band (1e-9): in float32 it means nothing
    verdicts = [v for k, v in dis.items() if k != "marginal"]
    return {"points": n, "disagree": dis, "fraction": max(verdicts, default=0) / max(n, 1)}


def require_float32_ok(spec: SweepSpec) -> None:
    """For a ``compute_dtype = "float32"`` sweep, run :func:`check_float32` and
    raise ``InputError`` when the disagreement exceeds the sweep's
    ``float32_tolerance``; otherwise record the check in ``spec.float32_check``
    (the atlas stores it). Nothing to do for float64 sweeps."""
    if spec.compute_dtype != "float32":
        return
    chk = check_float32(spec)
    if chk["fraction"] > spec.float32_tolerance:
        bad = ", ".join(f"{k} {v}" for k, v in chk["disagree"].items() if v)
        raise InputError(
            f"{spec.source}: sweep.compute_dtype: float32 verdicts differ from float64 at "
            f"{100 * chk['fraction']:.2f} % of {chk['points']} validation points ({bad}), above "
            f"float32_tolerance = {spec.float32_tolerance:g}; use float64"
        )
    spec.float32_check = chk
