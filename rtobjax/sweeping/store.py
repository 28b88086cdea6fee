"""Running a sweep to an atlas file, crash-safe and resumable.

While a sweep runs, finished chunks are journaled in a scratch folder
``ATLAS.h5.part/`` beside the output: one raw C-order file per metric written
with ``os.pwrite`` at the chunk's offset, then one byte per chunk in
``done.u8``. A process killed at any instant (SIGKILL included) leaves every
chunk whose done-byte is set fully written, since the kernel's page cache
outlives the process; ``--resume`` recomputes only the others. ``meta.json``
records the sweep's sha256 and layout so a resume with another sweep file is
refused. A fresh run also streams each chunk into a temporary HDF5 file inside
the journal folder (its compression overlaps the next chunk's computation); a
resumed run discards that file and rebuilds the atlas from the journal. The
finished atlas is renamed into place (atomic on POSIX) and the journal folder
removed: a file at the final name is always complete.

Raw journals beside the HDF5 file: HDF5 is not crash-consistent (a kill during
a metadata flush can leave the whole file unreadable), and the journal costs
one uncompressed pwrite per chunk.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from rtobjax.errors import InputError
from rtobjax.sweeping import atlas as _atlas
from rtobjax.sweeping.engine import chunk_points, iter_chunks, layout_for, metric_kinds, require_float32_ok
from rtobjax.sweeping.layout import plan
from rtobjax.sweeping.spec import SweepSpec, load_sweep

__all__ = ["run_sweep", "scratch_dir", "scratch_status"]

_META_VERSION = 1
#: journal fields that must agree for a resume or a merge
_SAME_SWEEP = ("sweep_sha256", "loop_sha256", "shape", "chunk_shape", "metrics")


def scratch_dir(out: str | Path, share: tuple[int, int] | None = None) -> Path:
    """Journal folder of ``out``: ``ATLAS.h5.part``, or ``ATLAS.h5.p{i}of{n}.part``
    for process ``i`` of ``n`` in a multi-process sweep."""
    out = Path(out)
    if share is None or share[1] == 1:
        return out.with_name(out.name + ".part")
    return out.with_name(f"{out.name}.p{share[0]}of{share[1]}.part")


def _check_out(out: Path):
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"--output {out}: folder {parent} does not exist")
    if out.is_dir():
        raise InputError(f"--output {out}: is a folder")


class _Journal:
    def __init__(self, path: Path, spec: SweepSpec, layout, dtypes, create: bool, tag: str = ""):
        self.path = path
        self.dtypes = dtypes
        self.n_chunks = layout.n_chunks
        meta = {
            "version": _META_VERSION,
            "sweep_sha256": spec.sha256,
            "loop_sha256": spec.loop.sha256,
            "shape": list(spec.shape),
            "chunk_shape": list(layout.chunk_shape),
            "metrics": {k: np.dtype(v).str for k, v in dtypes.items()},
            "tag": tag,
            "sweep_text": spec.text,
            "sweep_source": spec.source,
        }
        if create:
            path.mkdir()
            self.fds = {}
            for k, d in dtypes.items():
                fd = os.open(path / f"{k}.raw", os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
                os.ftruncate(fd, spec.size * np.dtype(d).itemsize)
                self.fds[k] = fd
            self.done_fd = os.open(path / "done.u8", os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
            os.ftruncate(self.done_fd, self.n_chunks)
            tmp = path / "meta.json.tmp"
            tmp.write_text(json.dumps(meta))
            os.replace(tmp, path / "meta.json")  # written last: a journal without it is void
        else:
            try:
                old = json.loads((path / "meta.json").read_text())
            except (OSError, ValueError):
                raise InputError(f"{path}: damaged or incomplete journal; rerun with --force") from None
            for key in _SAME_SWEEP + ("tag",):
                if old.get(key) != meta[key]:
                    what = {"sweep_sha256": "sweep file", "loop_sha256": "loop (its file changed)"}.get(key, key)
                    raise InputError(f"{path}: --resume: journal is from a different {what}; rerun with --force")
            self.fds = {k: os.open(path / f"{k}.raw", os.O_RDWR) for k in dtypes}
            self.done_fd = os.open(path / "done.u8", os.O_RDWR)

    def done_mask(self) -> np.ndarray:
        b = os.pread(self.done_fd, self.n_chunks, 0)
        return np.frombuffer(b, dtype=np.uint8).astype(bool)

    def write(self, c: int, start: int, res: dict[str, np.ndarray]):
        for k, v in res.items():
            arr = np.ascontiguousarray(v, dtype=self.dtypes[k])
            os.pwrite(self.fds[k], arr.tobytes(), start * arr.itemsize)
        os.pwrite(self.done_fd, b"\x01", c)  # only after the data

    def read(self, k: str, start: int, count: int) -> np.ndarray:
        d = np.dtype(self.dtypes[k])
        b = os.pread(self.fds[k], count * d.itemsize, start * d.itemsize)
        return np.frombuffer(b, dtype=d)

    def close(self):
        for fd in self.fds.values():
            os.close(fd)
        os.close(self.done_fd)


def journal_status(p: Path) -> dict | None:
    """``{"done", "total", "share", "sweep_sha256"}`` of one journal folder
    (``total``: chunks of its share), or None if it is not one."""
    try:
        meta = json.loads((p / "meta.json").read_text())
        done = np.frombuffer((p / "done.u8").read_bytes(), dtype=np.uint8)
    except (OSError, ValueError, KeyError):
        return None
    i, n = _share_of(meta)
    mine = np.arange(i, done.size, n)
    return {
        "done": int(done[mine].sum()),
        "total": int(mine.size),
        "share": (i, n),
        "sweep_sha256": meta["sweep_sha256"],
        "path": p,
    }


def _share_of(meta: dict) -> tuple[int, int]:
    tag = meta.get("tag") or "0/1"
    i, n = (int(x) for x in tag.split("/"))
    return i, n


def scratch_status(out: str | Path) -> list[dict]:
    """Status of every journal of ``out`` (single-process and per-process parts)."""
    out = Path(out)
    found = [scratch_dir(out)] + sorted(out.parent.glob(f"{out.name}.p*of*.part"))
    return [st for st in (journal_status(p) for p in found if p.is_dir()) if st is not None]


def run_sweep(
    spec: SweepSpec | str | Path,
    out: str | Path,
    *,
    resume: bool = False,
    force: bool = False,
    devices=None,
    progress: Callable[[int, int], None] | None = None,
    chunks: list[int] | None = None,
    finalize: bool = True,
    share: tuple[int, int] | None = None,
) -> Path:
    """Evaluate ``spec`` (a SweepSpec or a sweep-file path) and write the atlas
    ``out``. ``resume`` continues an interrupted run of the same sweep;
    ``force`` overwrites an existing atlas or journal.

    ``share = (i, n)``: this is process ``i`` of ``n`` of a multi-process sweep;
    it evaluates chunks ``i, i + n, i + 2n, ...`` into its own journal
    ``ATLAS.h5.p{i}of{n}.part`` and leaves it there (``finalize`` is ignored);
    :func:`merge_parts` writes the atlas from all of them. ``chunks``
    restricts a single-process run to some chunks; with ``finalize`` False the
    journal is kept. Returns ``out``.
    """
    if not isinstance(spec, SweepSpec):
        spec = load_sweep(spec)
    out = Path(out)
    _check_out(out)
    multi = share is not None and share[1] > 1
    if multi:
        i, n = share
        if not (0 <= i < n):
            raise InputError(f"--process-id {i}: must be in [0, {n})")
        finalize = False
    part = scratch_dir(out, share)
    if out.exists() and not force and (finalize or multi):
        raise InputError(f"--output {out}: already exists; use --force to overwrite")
    if part.exists() and not (resume or force):
        raise InputError(f"--output {out}: an interrupted sweep left {part}; use --resume or --force")
    require_float32_ok(spec)
    layout = layout_for(spec, devices)
    dtypes = spec.outputs()
    kinds = metric_kinds(spec)
    create = not (resume and part.exists())
    if create and part.exists():
        shutil.rmtree(part)
    tag = f"{share[0]}/{share[1]}" if multi else ""
    journal = _Journal(part, spec, layout, dtypes, create=create, tag=tag)
    # A fresh single-process run streams the atlas into a temporary HDF5 file
    # as chunks arrive: compression overlaps the next chunk's (asynchronous)
    # computation. The journal stays the crash-safe record; a resumed run
    # rebuilds the atlas from it instead.
    stream = None
    tmp = part / "atlas.h5.tmp"  # inside the journal: a killed run leaves no litter beside the output
    try:
        done = journal.done_mask()
        if multi:
            wanted = range(share[0], layout.n_chunks, share[1])
        else:
            wanted = range(layout.n_chunks) if chunks is None else chunks
        todo = [c for c in wanted if not done[c]]
        tmp.unlink(missing_ok=True)  # a killed run's half-written stream is void
        if finalize and create and chunks is None:
            stream = _atlas.create(str(tmp), spec, layout, kinds)
            t_write = 0.0
        pts_done = sum(layout.chunk(c)[1] for c in wanted if done[c])
        total = sum(layout.chunk(c)[1] for c in wanted)
        if progress:
            progress(pts_done, total)
        t_loop = time.perf_counter()
        t_first = None
        for c, start, count, res in iter_chunks(spec, todo, layout, devices):
            journal.write(c, start, res)
            if t_first is None:  # includes compilation
                t_first = (time.perf_counter() - t_loop, count)
            if stream is not None:
                t0 = time.perf_counter()
                _write_tile(stream, layout, c, res)
                t_write += time.perf_counter() - t0
            if progress:
                pts_done += count
                progress(pts_done, total)
        if finalize:
            if not journal.done_mask().all():
                raise InputError(f"{part}: not every chunk is done; run the remaining shares first")
            if stream is not None:
                write_trajectories(stream, spec)
                stream.attrs["write_seconds"] = t_write
                stream.attrs["loop_seconds"] = time.perf_counter() - t_loop
                if t_first is not None:
                    stream.attrs["first_chunk_seconds"] = t_first[0]
                    stream.attrs["first_chunk_points"] = t_first[1]
                stream.close()
                stream = None
                os.replace(tmp, out)
            else:
                write_atlas_from_journal(spec, layout, journal, kinds, out)
    finally:
        journal.close()
        if stream is not None:
            stream.close()
        tmp.unlink(missing_ok=True)
    if finalize:
        shutil.rmtree(part)
    return out


def merge_parts(parts: list[str | Path], out: str | Path, *, force: bool = False) -> Path:
    """Write the atlas ``out`` from the journals of a multi-process sweep (the
    data are copied into one HDF5 file, not linked as virtual datasets, so the
    atlas stands alone). Refuses, writing nothing, when the parts come from
    different sweeps or layouts, a process' part is missing, or a chunk is not
    done; on success the parts are removed."""
    out = Path(out)
    _check_out(out)
    if out.exists() and not force:
        raise InputError(f"--output {out}: already exists; use --force to overwrite")
    if not parts:
        raise InputError("merge: no parts given")
    metas = []
    for p in parts:
        p = Path(p)
        try:
            meta = json.loads((p / "meta.json").read_text())
        except (OSError, ValueError):
            raise InputError(f"{p}: not an rtobjax sweep part (no readable meta.json)") from None
        metas.append((p, meta))
    p0, m0 = metas[0]
    for p, m in metas[1:]:
        for key in _SAME_SWEEP:
            if m.get(key) != m0.get(key):
                what = "sweep" if key == "sweep_sha256" else key
                raise InputError(f"{p}: from a different {what} than {p0}; nothing merged")
    shares = {}
    for p, m in metas:
        i, n = _share_of(m)
        if n != _share_of(m0)[1]:
            raise InputError(f"{p}: part of a {n}-process run, {p0} of a {_share_of(m0)[1]}-process run")
        if i in shares:
            raise InputError(f"{p}: process {i}'s part given twice (also {shares[i]})")
        shares[i] = p
    n = _share_of(m0)[1]
    missing = sorted(set(range(n)) - set(shares))
    if missing:
        raise InputError(f"merge: part of process {missing[0]} of {n} is missing; nothing merged")
    spec = parse_sweep_meta(m0)
    layout = plan(spec.shape, chunk_points(spec), 1)
    dtypes = spec.outputs()
    journals = [_Journal(p, spec, layout, dtypes, create=False, tag=m["tag"]) for p, m in metas]
    try:
        covered = np.zeros(layout.n_chunks, bool)
        for j in journals:
            covered |= j.done_mask()
        if not covered.all():
            c = int(np.argmin(covered))
            raise InputError(
                f"merge: chunk {c} is not done (process {c % n}, {shares[c % n]}); resume it first; nothing merged"
            )
        write_atlas_from_journal(spec, layout, journals, metric_kinds(spec), out)
    finally:
        for j in journals:
            j.close()
    for p, _ in metas:
        shutil.rmtree(p)
    return out


def parse_sweep_meta(meta: dict) -> SweepSpec:
    from rtobjax.sweeping.spec import parse_sweep

    src = meta.get("sweep_source", "<journal>")
    return parse_sweep(meta["sweep_text"], source=src, default_name=Path(src).stem)


def wait_for_parts(out: str | Path, n: int, timeout: float, poll: float = 0.5) -> list[Path]:
    """Block until the ``n`` part journals of ``out`` are all done (the
    coordinator's end-of-sweep barrier, on the shared filesystem rather than
    through a collective, so no CPU collectives backend is needed)."""
    t0 = time.monotonic()
    paths = [scratch_dir(out, (i, n)) for i in range(n)]
    while True:
        st = [journal_status(p) for p in paths]
        if all(s is not None and s["done"] == s["total"] for s in st):
            return paths
        if time.monotonic() - t0 > timeout:
            lag = [str(p) for p, s in zip(paths, st) if s is None or s["done"] < s["total"]]
            raise InputError(f"--merge-timeout: parts still unfinished after {timeout:g} s: {', '.join(lag)}")
        time.sleep(poll)


def _write_tile(f, layout, c: int, flat: dict[str, np.ndarray]):
    """Write chunk ``c``'s flat per-metric arrays into its hyperslab (one HDF5 chunk)."""
    sl = layout.chunk(c)[2]
    shape = tuple(x.stop - x.start for x in sl)
    for k, v in flat.items():
        f[k][sl] = v.reshape(shape)


def write_atlas_from_journal(spec, layout, journals, kinds, out: Path):
    """Compress the journaled chunks into ``out`` (via a temporary file)."""
    if not isinstance(journals, (list, tuple)):
        journals = [journals]
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    t0 = time.perf_counter()
    try:
        masks = [j.done_mask() for j in journals]
        with _atlas.create(str(tmp), spec, layout, kinds) as f:
            for c in range(layout.n_chunks):
                start, count, _ = layout.chunk(c)
                j = next(j for j, m in zip(journals, masks) if m[c])
                _write_tile(f, layout, c, {k: j.read(k, start, count) for k in spec.outputs()})
            write_trajectories(f, spec)
            f.attrs["write_seconds"] = time.perf_counter() - t0
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def sweep(spec: SweepSpec | str | Path, out: str | Path | None = None, **kwargs):
    """The sweep engine from Python: with ``out``, write the atlas there (as
    ``rtobjax sweep``; keyword arguments as :func:`run_sweep`) and return its
    path; without, return a :class:`~rtobjax.sweeping.labelled.SweepResult`
    in memory (a mapping ``{metric: array of spec.shape}`` with axes, units
    and ``.to_xarray()``). ``spec``: a :class:`SweepSpec`, a sweep file's
    path, or a dict with the sweep file's tables."""
    from rtobjax.sweeping.engine import evaluate
    from rtobjax.sweeping.labelled import SweepResult
    from rtobjax.sweeping.spec import parse_sweep

    if isinstance(spec, Mapping):
        spec = parse_sweep(spec)
    elif not isinstance(spec, SweepSpec):
        spec = load_sweep(spec)
    if out is None:
        return SweepResult(spec, evaluate(spec, devices=kwargs.get("devices"), progress=kwargs.get("progress")))
    return run_sweep(spec, out, **kwargs)


def write_trajectories(f, spec: SweepSpec):
    """Store the step responses of the sweep's ``[trajectories]`` points in the
    atlas group ``/trajectories``, a netCDF-4 group with its own dimensions:
    ``point`` (n_points) and ``time`` (n_t, coordinate [s]); one
    (point, time) variable per signal of the loop (and ``tau_cmd``) with its
    unit; each axis' value per point, ``NAME`` (point,), and its grid index,
    ``NAME_index``. The loop is the continuous linear one under a unit step
    (:func:`rtobjax.simulation.loop_time.simulate_point`)."""
    tr = spec.trajectories
    if not tr:
        return
    import jax

    from rtobjax.simulation.base import Command, check_grid
    from rtobjax.simulation.loop_time import simulate_point
    from rtobjax.sweeping.atlas import param_meanings, param_units

    loop = spec.loop
    names = list(spec.axes)
    index = np.asarray(tr["index"], dtype=np.int64)  # (n_points, n_axes)
    values = {**spec.fixed, **{k: np.asarray(spec.axes[k])[index[:, a]] for a, k in enumerate(names)}}
    n_pts = index.shape[0]
    p = loop.params(
        **{k: np.broadcast_to(np.asarray(v, np.float64), (n_pts,)) for k, v in values.items() if k in loop.field_names}
    )
    grid = check_grid(tr["t_end"], tr["n_steps"])
    out = jax.jit(jax.vmap(lambda q: simulate_point(loop, q, Command(), grid)))(p)
    dec = tr["decimate"]
    units, meanings = param_units(loop), param_meanings(loop)
    g = f.create_group("trajectories", track_order=True)
    g.attrs["command"] = "unit step at t = 0 [N m]"
    g.attrs["loop"] = f"{loop.name}, continuous, linear (rtobjax.simulation.loop_time.simulate_point)"
    g.attrs["decimate"] = dec
    g.attrs["t_end"] = tr["t_end"]
    g.attrs["n_steps"] = tr["n_steps"]
    t = g.create_dataset("time", data=np.asarray(out["t"])[0, ::dec])
    t.make_scale("time")
    t.attrs.update({"units": "s", "standard_name": "time", "long_name": "time since the step", "axis": "T"})
    pt = g.create_dataset("point", data=np.arange(n_pts, dtype=np.int64))
    pt.make_scale("point")
    pt.attrs.update({"units": "1", "long_name": "index of the [trajectories] point"})
    for sig in ("tau_cmd",) + tuple(loop.signals):
        d = g.create_dataset(sig, data=np.asarray(out[sig])[:, ::dec])
        d.dims[0].attach_scale(pt)
        d.dims[1].attach_scale(t)
        d.attrs["units"] = loop.signal_unit(sig) or "1"
        d.attrs["long_name"] = "force command" if sig == "tau_cmd" else f"signal {sig} of loop {loop.name}"
        d.attrs["coordinates"] = " ".join(names)
    for a, k in enumerate(names):
        d = g.create_dataset(k, data=np.asarray(values[k], np.float64))
        d.dims[0].attach_scale(pt)
        d.attrs.update({"units": units.get(k, "1"), "long_name": meanings.get(k, k)})
        d = g.create_dataset(f"{k}_index", data=index[:, a])
        d.dims[0].attach_scale(pt)
        d.attrs.update({"units": "1", "long_name": f"index of {k} on the atlas axis {k}"})
