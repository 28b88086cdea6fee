"""Running a sweep to an atlas file, crash-safe and resumable.

While a sweep runs, finished chunks are journaled in a scratch folder
``ATLAS.h5.part/`` beside the output:

- ``METRIC.raw``: one raw C-order file per metric, sized (and, for a
  single-process run, allocated with ``posix_fallocate``) when the journal is
  created, so a disk that fills later cannot truncate it; each chunk is
  written at its offset with ``os.pwrite``, every byte count checked;
- ``crc.u32``: the chunk's CRC-32 (zlib) over its metrics' bytes, in the
  order of ``meta.json``'s ``metrics``;
- ``done.u8``: one byte per chunk, set right after the chunk's data and CRC
  were written (the journal is ``fdatasync``-ed in the background every
  :data:`SYNC_SECONDS`, which bounds what a power loss costs);
- ``meta.json``: the sweep's sha256, text and layout (written last: a journal
  without it is void), so a resume with another sweep file is refused;
- ``lock``: ``flock``-ed for the run's lifetime (the kernel releases it when
  the process dies, ``kill -9`` included), so a second run on a live output
  is refused.

A process killed at any instant leaves every chunk whose done byte is set
fully written (the page cache outlives the process); ``--resume``, ``info``
and ``merge`` verify each done chunk's CRC, and ``--resume`` recomputes those
that fail (a short write, a disk that filled, a page a power loss took)
with the others that are not done. A fresh run also streams each chunk into
a temporary HDF5 file inside the journal folder (its compression overlaps the
next chunk's computation); a resumed run discards that file and rebuilds the atlas from
the journal. If the disk fills while the atlas streams, the stream is
abandoned (one warning line) and the run goes on into its journal, which was
allocated up front; the atlas is then rebuilt from the journal at the end.
The finished atlas is renamed into place (atomic on POSIX) and the journal
folder removed: a file at the final name is always complete. A run also
removes what killed runs left beside the output (``.ATLAS.h5.PID.tmp`` of a
dead PID).

Before anything is created the journal's and the atlas's sizes are estimated
and checked against the free space of the output's filesystem and the
file-size limit (``check_space``). A full disk (``ENOSPC``, ``EFBIG``,
``EDQUOT``) is reported as one :class:`InputError` line naming the file.

Raw journals beside the HDF5 file: HDF5 is not crash-consistent (a kill during
a metadata flush can leave the whole file unreadable), and the journal costs
one uncompressed pwrite per chunk.
"""

from __future__ import annotations

import errno
import fcntl
import functools
import hashlib
import json
import math
import os
import re
import shutil
import socket
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from rtobjax.errors import InputError
from rtobjax.sweeping import atlas as _atlas
from rtobjax.sweeping import deflate
from rtobjax.sweeping.engine import chunk_points, iter_chunks, layout_for, metric_kinds, require_float32_ok
from rtobjax.sweeping.layout import Layout, plan
from rtobjax.sweeping.spec import SweepSpec, load_sweep

__all__ = ["run_sweep", "scratch_dir", "scratch_status", "merge_parts", "journal_status", "estimate_bytes"]


def _warn(msg: str) -> None:
    """One warning line on stderr (as the progress lines)."""
    import sys

    sys.stderr.write(" ".join(msg.split()) + "\n")
    sys.stderr.flush()


#: journal format: 2 adds ``crc.u32`` and ``lock`` (format 1 journals cannot be verified)
_META_VERSION = 2
#: journal fields that must agree for a resume or a merge
_SAME_SWEEP = ("sweep_sha256", "loop_sha256", "shape", "chunk_shape", "metrics")
#: seconds between the journal's background syncs: what a power loss (not a
#: killed process) can cost, recomputed by ``--resume`` after its CRC check. A
#: sweep shorter than this never waits on the disk, and its journal, removed
#: at the end, may never reach it (BENCHMARKS.md, "The journal's syncs")
SYNC_SECONDS = 30.0
#: errno values that mean "the disk (or the file-size limit, or the quota) is full"
_FULL = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT}
#: the option that skips the free-space check (named in its error)
SPACE_CHECK_HINT = "--no-space-check skips this check"
#: estimated compressed/raw size ratio of atlas datasets under gzip 1 + shuffle
_RATIO = {"bool": 0.02, "float": 0.75}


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


# -- errors ------------------------------------------------------------------


def _disk_full(e: BaseException) -> bool:
    if isinstance(e, OSError) and e.errno in _FULL:
        return True
    text = str(e)  # HDF5's errors carry the errno only in their text
    return bool(
        re.search(rf"errno = ({'|'.join(str(x) for x in _FULL)})\b", text)
        or any(s in text for s in ("No space left", "File too large", "Disk quota exceeded"))
    )


def _io_error(e: BaseException, path, what: str = "write") -> InputError:
    """One line for an OSError (or an HDF5 error) about ``path``."""
    if _disk_full(e):
        code = e.errno if isinstance(e, OSError) and e.errno in _FULL else None
        m = re.search(r"errno = (\d+)", str(e))
        if code is None and m and int(m.group(1)) in _FULL:
            code = int(m.group(1))
        if code is None:
            text = str(e)
            code = errno.EFBIG if "too large" in text else errno.EDQUOT if "quota" in text else errno.ENOSPC
        limit = " (the file-size limit, ulimit -f)" if code == errno.EFBIG else ""
        return InputError(f"{path}: no space left: {os.strerror(code)}{limit}; free some space and rerun with --resume")
    why = " ".join(str(getattr(e, "strerror", None) or e).split())[:160]
    return InputError(f"{path}: cannot {what} ({why})")


def _damaged(path, what: str) -> InputError:
    return InputError(f"{path}: damaged journal: {what}; rerun with --force to start over")


def _pwrite_all(fd: int, data, offset: int, path) -> None:
    """``os.pwrite`` until every byte is written (InputError on failure)."""
    mv = memoryview(data).cast("B")
    while len(mv):
        try:
            n = os.pwrite(fd, mv, offset)
        except InterruptedError:
            continue
        except OSError as e:
            raise _io_error(e, path) from None
        if n <= 0:
            raise _io_error(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), path)
        mv = mv[n:]
        offset += n


def _pread_all(fd: int, n: int, offset: int, path) -> bytes:
    """``n`` bytes at ``offset``, or InputError (a truncated file)."""
    parts, got = [], 0
    while got < n:
        try:
            b = os.pread(fd, n - got, offset + got)
        except OSError as e:
            raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
        if not b:
            raise _damaged(path, f"{got} of {n} bytes at offset {offset} (truncated)")
        parts.append(b)
        got += len(b)
    return b"".join(parts) if len(parts) != 1 else parts[0]


def _sync(fd: int, path) -> None:
    try:
        os.fdatasync(fd)
    except OSError as e:
        if e.errno in (errno.EINVAL, errno.EROFS, errno.ENOTSUP):  # cannot sync this kind of file
            return
        raise _io_error(e, path) from None


# -- the lock -------------------------------------------------------------------


def _holder(fd_or_path) -> str:
    """``pid N on HOST`` as written in a lock file, or ``""``."""
    try:
        if isinstance(fd_or_path, int):
            text = os.pread(fd_or_path, 256, 0).decode("utf-8", "replace")
        else:
            text = Path(fd_or_path).read_bytes()[:256].decode("utf-8", "replace")
    except OSError:
        return ""
    m = re.fullmatch(r"(\d+) (\S+)\s*", text)
    return f"pid {m.group(1)} on {m.group(2)}" if m else ""


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _running(p: Path) -> str | None:
    """Who holds journal ``p``'s lock, if a process of this host that is alive wrote it."""
    try:
        text = (p / "lock").read_bytes()[:256].decode("utf-8", "replace")
    except OSError:
        return None
    m = re.fullmatch(r"(\d+) (\S+)\s*", text)
    if not m or m.group(2) != socket.gethostname() or not _pid_alive(int(m.group(1))):
        return None
    probe = _try_lock(p / "lock", create=False)  # the pid may have been reused: ask the kernel
    if probe is None:
        return f"pid {m.group(1)} on {m.group(2)}"
    os.close(probe)
    return None


def _try_lock(path: Path, create: bool = True) -> int | None:
    """An fd holding an exclusive flock on ``path``, or None when another
    process holds it. Filesystems without locks (some cluster mounts) give a
    warning and an unlocked fd."""
    fd = os.open(path, os.O_RDWR | (os.O_CREAT if create else 0), 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    except OSError as e:
        if e.errno in (errno.ENOLCK, errno.ENOSYS, errno.EOPNOTSUPP, errno.EINVAL):
            _warn(f"rtobjax: warning: {path}: cannot lock ({e.strerror}); runs on this output are not exclusive")
            return fd
        os.close(fd)
        raise
    return fd


def _busy(out: Path, part: Path, who: str) -> InputError:
    by = f" ({who})" if who else ""
    return InputError(
        f"--output {out}: another rtobjax run{by} is using it ({part} is locked); "
        "wait for it to finish or stop it (a killed run's lock is released by the system)"
    )


def _lock_journal(part: Path, out: Path) -> tuple[int, bool]:
    """Create (if needed) and lock the journal folder ``part``:
    ``(fd, created)``; InputError when another process holds it."""
    for _ in range(50):
        created = False
        try:
            part.mkdir()
            created = True
        except FileExistsError:
            if not part.is_dir():
                raise InputError(f"--output {out}: {part} exists and is not a folder; remove it") from None
        except OSError as e:
            raise _io_error(e, part, "create the journal folder") from None
        lock = part / "lock"
        try:
            fd = _try_lock(lock)
        except FileNotFoundError:
            continue  # a finishing run just removed the folder: start over
        except OSError as e:
            if created:
                shutil.rmtree(part, ignore_errors=True)
            raise _io_error(e, lock, "create the lock file") from None
        if fd is None:
            raise _busy(out, part, _holder(lock))
        try:  # the file locked must still be the folder's (a finishing run renames it away)
            st, mine = os.stat(lock), os.fstat(fd)
            same = (st.st_ino, st.st_dev) == (mine.st_ino, mine.st_dev)
        except FileNotFoundError:
            same = False
        if not same:
            os.close(fd)
            continue
        try:
            os.ftruncate(fd, 0)
            _pwrite_all(fd, f"{os.getpid()} {socket.gethostname()}\n".encode(), 0, lock)
        except (OSError, InputError) as e:
            os.close(fd)
            if created:
                shutil.rmtree(part, ignore_errors=True)
            raise e if isinstance(e, InputError) else _io_error(e, lock) from None
        return fd, created
    raise InputError(f"--output {out}: could not lock {part} (it keeps changing)")


def _has_journal(part: Path) -> bool:
    """Whether ``part`` holds anything but its lock (an interrupted run's journal)."""
    try:
        return any(p.name != "lock" for p in part.iterdir())
    except OSError:
        return False


def _clear(part: Path) -> None:
    """Remove everything in ``part`` but its lock."""
    for p in part.iterdir():
        if p.name == "lock":
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def _discard(part: Path, fd: int | None) -> None:
    """Remove the locked journal folder ``part`` and release ``fd``: renamed
    away first (so no other run ever locks a folder being deleted), then
    deleted once unlocked (NFS cannot delete a file still open)."""
    trash = part.with_name(f".{part.name}.{os.getpid()}.trash")
    try:
        os.replace(part, trash)
    except OSError:
        trash = part
    if fd is not None:
        os.close(fd)
    shutil.rmtree(trash, ignore_errors=True)


def _clean_stale(out: Path) -> None:
    """Remove what killed runs left beside ``out``: the hidden atlas
    ``.ATLAS.h5.PID.tmp`` of a rebuild or merge and ``.ATLAS.h5*.part.PID.trash``
    folders, when process PID (of this host) is dead."""
    pat = re.compile(rf"\.{re.escape(out.name)}(\.p\d+of\d+)?(\.part)?\.(\d+)\.(tmp|trash)")
    try:
        entries = list(out.parent.iterdir()) if str(out.parent) else list(Path(".").iterdir())
    except OSError:
        return
    for p in entries:
        m = pat.fullmatch(p.name)
        if not m or _pid_alive(int(m.group(3))):
            continue
        if (m.group(4) == "tmp") == bool(m.group(2)):
            continue  # .tmp files have no .part, .trash folders do
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
        except OSError:
            pass


# -- the journal ----------------------------------------------------------------


def _layout_of(meta: dict) -> Layout:
    """The tiling a journal's ``shape`` and ``chunk_shape`` describe."""
    shape, cs = tuple(meta["shape"]), tuple(meta["chunk_shape"])
    split = next((j for j in range(len(shape) - 1, -1, -1) if cs[j] != shape[j]), 0)
    if any(c != 1 for c in cs[:split]) or not (1 <= cs[split] <= shape[split]):
        raise ValueError("chunk_shape does not tile shape")
    return Layout(shape, split, cs[split])


def _read_meta(p: Path) -> dict:
    """A journal's ``meta.json``, validated (InputError naming what is wrong)."""
    f = p / "meta.json"
    try:
        raw = f.read_bytes()
    except FileNotFoundError:
        raise InputError(
            f"{p}: incomplete journal (no meta.json: the run was stopped while creating it); "
            "rerun with --force to start over"
        ) from None
    except OSError as e:
        raise InputError(f"{f}: cannot read ({e.strerror or e})") from None
    try:
        meta = json.loads(raw.decode("utf-8"))
    except (ValueError, UnicodeDecodeError):
        raise _damaged(f, "not valid JSON") from None
    if not isinstance(meta, dict):
        raise _damaged(f, "not a JSON object")
    ver = meta.get("version")
    if ver != _META_VERSION:
        if isinstance(ver, int) and not isinstance(ver, bool) and 1 <= ver < _META_VERSION:
            raise InputError(
                f"{f}: journal format {ver} of an older rtobjax (no checksums, cannot be verified); "
                "rerun with --force to start over"
            )
        raise _damaged(f, f"unknown journal format {ver!r}")

    def ints(v, lo):
        return isinstance(v, list) and v and all(isinstance(x, int) and not isinstance(x, bool) and x >= lo for x in v)

    for key in ("sweep_sha256", "loop_sha256", "sweep_text", "sweep_source", "tag"):
        if not isinstance(meta.get(key), str):
            raise _damaged(f, f"field {key!r} is missing or not a string")
    if hashlib.sha256(meta["sweep_text"].encode()).hexdigest() != meta["sweep_sha256"]:
        raise _damaged(f, "'sweep_sha256' does not match 'sweep_text'")
    if not ints(meta.get("shape"), 1) or not ints(meta.get("chunk_shape"), 1):
        raise _damaged(f, "'shape' and 'chunk_shape' must be lists of integers >= 1")
    if len(meta["shape"]) != len(meta["chunk_shape"]) or math.prod(meta["shape"]) >= 2**60:
        raise _damaged(f, "'shape' and 'chunk_shape' do not agree")
    try:
        _layout_of(meta)
    except ValueError:
        raise _damaged(f, "'chunk_shape' does not tile 'shape'") from None
    m = meta.get("metrics")
    if not isinstance(m, dict) or not m:
        raise _damaged(f, "'metrics' must be a non-empty object")
    for k, d in m.items():
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", k) or not isinstance(d, str):
            raise _damaged(f, f"bad metric entry {k!r}")
        try:
            dt = np.dtype(d)
        except TypeError:
            raise _damaged(f, f"metric {k!r}: unknown dtype {d!r}") from None
        if dt.kind not in "uif" or dt.itemsize > 8:
            raise _damaged(f, f"metric {k!r}: unsupported dtype {d!r}")
    tag = meta["tag"]
    if tag:
        t = re.fullmatch(r"(\d{1,6})/(\d{1,6})", tag)
        if not t or not (0 <= int(t.group(1)) < int(t.group(2))):
            raise _damaged(f, f"bad process tag {tag!r} (expected 'i/n' with 0 <= i < n)")
    return meta


def _share_of(meta: dict) -> tuple[int, int]:
    tag = meta.get("tag") or "0/1"
    i, n = (int(x) for x in tag.split("/"))
    return i, n


def _expected_sizes(meta: dict) -> dict[str, int]:
    """Byte size of every journal file a (validated) ``meta`` implies."""
    size = math.prod(meta["shape"])
    n = _layout_of(meta).n_chunks
    out = {f"{k}.raw": size * np.dtype(d).itemsize for k, d in meta["metrics"].items()}
    out["done.u8"] = n
    out["crc.u32"] = 4 * n
    return out


def _check_files(p: Path, meta: dict) -> None:
    for name, want in _expected_sizes(meta).items():
        f = p / name
        try:
            st = os.stat(f)
        except FileNotFoundError:
            raise _damaged(f, "missing") from None
        except OSError as e:
            raise InputError(f"{f}: cannot read ({e.strerror or e})") from None
        if st.st_size != want:
            raise _damaged(f, f"{st.st_size} bytes, expected {want}")


class _Files:
    """The data files of a journal folder (read access)."""

    def __init__(self, path: Path, layout, dtypes):
        self.path = Path(path)
        self.dtypes = {k: np.dtype(v) for k, v in dtypes.items()}
        self.layout = layout
        self.n_chunks = layout.n_chunks
        self.fds: dict[str, int] = {}
        self.done_fd = self.crc_fd = None

    def _open_file(self, name: str, flags: int) -> int:
        try:
            return os.open(self.path / name, flags, 0o644)
        except OSError as e:
            raise _io_error(e, self.path / name, "open") from None

    def _open_all(self, flags: int):
        self.fds = {k: self._open_file(f"{k}.raw", flags) for k in self.dtypes}
        self.done_fd = self._open_file("done.u8", flags)
        self.crc_fd = self._open_file("crc.u32", flags)

    def _all_fds(self):
        return [fd for fd in (*self.fds.values(), self.done_fd, self.crc_fd) if fd is not None]

    def done_mask(self) -> np.ndarray:
        """Chunks whose done byte is set (not verified)."""
        b = _pread_all(self.done_fd, self.n_chunks, 0, self.path / "done.u8")
        return np.frombuffer(b, dtype=np.uint8) != 0

    def crcs(self) -> np.ndarray:
        b = _pread_all(self.crc_fd, 4 * self.n_chunks, 0, self.path / "crc.u32")
        return np.frombuffer(b, dtype="<u4")

    def _chunk(self, c: int) -> tuple[dict[str, np.ndarray], int]:
        start, count, _ = self.layout.chunk(c)
        res, crc = {}, 0
        for k, d in self.dtypes.items():
            b = _pread_all(self.fds[k], count * d.itemsize, start * d.itemsize, self.path / f"{k}.raw")
            crc = deflate.crc32(b, crc)
            res[k] = np.frombuffer(b, dtype=d)
        return res, crc

    def verified_mask(self) -> tuple[np.ndarray, np.ndarray]:
        """``(ok, bad)``: done chunks whose CRC matches, done chunks whose CRC does not."""
        done = self.done_mask()
        crcs = self.crcs()
        ok = done.copy()
        for c in np.flatnonzero(done):
            if self._chunk(int(c))[1] != int(crcs[c]):
                ok[c] = False
        return ok, done & ~ok

    def read_chunk(self, c: int, crcs: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Chunk ``c``'s data, verified against its CRC (``crcs``: the CRCs, read once)."""
        res, crc = self._chunk(c)
        want = int((self.crcs() if crcs is None else crcs)[c])
        if crc != want:
            raise InputError(
                f"{self.path}: chunk {c} no longer matches its checksum (its data changed on disk); "
                "rerun with --resume to recompute it"
            )
        return res

    def close(self, flush: bool = False):
        for fd in self._all_fds():
            os.close(fd)
        self.fds, self.done_fd, self.crc_fd = {}, None, None


_SYNCER: list = []


def _syncer():
    """The thread journals sync on: not the deflate pool, whose threads would
    otherwise wait on the disk instead of compressing."""
    if not _SYNCER:
        from concurrent.futures import ThreadPoolExecutor

        _SYNCER.append(ThreadPoolExecutor(1, thread_name_prefix="rtobjax-sync"))
    return _SYNCER[0]


class _Journal(_Files):
    """A journal being written (created, or opened for a resume or a merge)."""

    def __init__(
        self,
        path: Path,
        spec: SweepSpec,
        layout,
        dtypes,
        create: bool,
        tag: str = "",
        allocate: bool = False,
        hint: str = "rerun with --force",
    ):
        super().__init__(path, layout, dtypes)
        self._flusher = None
        self.t_flush = time.monotonic()
        meta = {
            "version": _META_VERSION,
            "sweep_sha256": spec.sha256,
            "loop_sha256": spec.loop.sha256,
            "shape": list(spec.shape),
            "chunk_shape": list(layout.chunk_shape),
            "metrics": {k: v.str for k, v in self.dtypes.items()},
            "tag": tag,
            "crc": "zlib.crc32 of each chunk over its metrics' bytes, in the order of 'metrics' (crc.u32)",
            "sweep_text": spec.text,
            "sweep_source": spec.source,
        }
        try:
            if create:
                self._create(spec, meta, allocate)
            else:
                self._open(meta, hint)
        except BaseException:
            self.close(flush=False)
            raise

    def _create(self, spec, meta, allocate):
        p = self.path
        for k, d in self.dtypes.items():
            fd = self.fds[k] = self._open_file(f"{k}.raw", os.O_RDWR | os.O_CREAT | os.O_TRUNC)
            n = spec.size * d.itemsize
            try:
                os.ftruncate(fd, n)
                if allocate and n:
                    try:  # reserve the space now: a disk that fills later cannot truncate the journal
                        os.posix_fallocate(fd, 0, n)
                    except OSError as e:
                        if e.errno not in (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                            raise
            except OSError as e:
                raise _io_error(e, p / f"{k}.raw", "create the journal file") from None
        for name, n in (("done.u8", self.n_chunks), ("crc.u32", 4 * self.n_chunks)):
            fd = self._open_file(name, os.O_RDWR | os.O_CREAT | os.O_TRUNC)
            if name == "done.u8":
                self.done_fd = fd
            else:
                self.crc_fd = fd
            try:
                os.ftruncate(fd, n)
            except OSError as e:
                raise _io_error(e, p / name, "create the journal file") from None
        tmp = p / "meta.json.tmp"
        try:
            tmp.write_text(json.dumps(meta))
            for fd in self._all_fds():
                os.fsync(fd)
            os.replace(tmp, p / "meta.json")  # written last: a journal without it is void
        except OSError as e:
            raise _io_error(e, tmp, "write") from None

    def _open(self, meta, hint):
        p = self.path
        old = _read_meta(p)
        for key in _SAME_SWEEP + ("tag",):
            if old.get(key) != meta[key]:
                what = {"sweep_sha256": "sweep file", "loop_sha256": "loop (its file changed)"}.get(key, key)
                raise InputError(f"{p}: journal is from a different {what}; {hint}")
        _check_files(p, old)
        self._open_all(os.O_RDWR)

    def write(self, c: int, start: int, res: dict[str, np.ndarray]):
        """Write chunk ``c``'s data, then its CRC, then its done byte. A
        process killed at any point leaves every done chunk whole (the page
        cache outlives it); what a power loss takes is caught by the CRCs
        that ``--resume`` verifies. Every :data:`SYNC_SECONDS` the journal is
        also synced (:meth:`flush`) in the background."""
        crc = 0
        for k, d in self.dtypes.items():
            arr = np.ascontiguousarray(res[k], dtype=d)
            _pwrite_all(self.fds[k], arr, start * d.itemsize, self.path / f"{k}.raw")
            crc = deflate.crc32(arr, crc)
        _pwrite_all(self.crc_fd, np.array([crc], dtype="<u4"), 4 * c, self.path / "crc.u32")
        _pwrite_all(self.done_fd, b"\x01", c, self.path / "done.u8")  # only after the data and its CRC
        if time.monotonic() - self.t_flush >= SYNC_SECONDS:
            self.flush(wait=False)

    def flush(self, wait: bool = True):
        """Sync the journal's files to the disk (bounds what a power loss
        costs; nothing else depends on it). ``wait=False`` (the periodic sync
        of :meth:`write`) does it on the journal's own sync thread, and does
        nothing while an earlier one is still syncing, so the sweep never
        waits on the disk; its error is raised by the next flush or by
        :meth:`close`."""
        if not wait and self._flusher is not None and not self._flusher.done():
            return
        self._join()
        if wait:
            self._sync_all()
        else:
            self._flusher = _syncer().submit(self._sync_all)
        self.t_flush = time.monotonic()

    def _sync_all(self) -> None:
        for k, fd in self.fds.items():
            _sync(fd, self.path / f"{k}.raw")
        _sync(self.crc_fd, self.path / "crc.u32")
        _sync(self.done_fd, self.path / "done.u8")

    def _join(self) -> None:
        """Wait for the background flush; raise its error."""
        fut, self._flusher = self._flusher, None
        if fut is not None:
            fut.result()

    def undo(self, chunks) -> None:
        """Clear the done bytes of ``chunks`` (failed verification)."""
        for c in chunks:
            _pwrite_all(self.done_fd, b"\x00", int(c), self.path / "done.u8")

    def close(self, flush: bool = True):
        try:
            if flush and self.done_fd is not None:
                self.flush()
        finally:
            try:
                self._join()  # never close the files under a running flush
            except InputError:
                if flush:
                    raise
            finally:
                super().close()


def journal_status(p: Path, verify: bool = False) -> dict | None:
    """``{"done", "total", "damaged", "share", "sweep_sha256", "path",
    "running"}`` of one journal folder (``total``: chunks of its share;
    ``done``: chunks done, those whose CRC fails not counted when ``verify``;
    ``damaged``: those; ``running``, when ``verify``: ``"pid N on HOST"`` of
    a live run of this host holding it, else None). None when ``p`` is no
    journal or one still being created (no ``meta.json`` yet: always when not
    ``verify``, while its run is alive when ``verify``); InputError when it
    is damaged."""
    p = Path(p)
    if not p.is_dir():
        return None
    if not _has_journal(p):
        return None
    if not (p / "meta.json").exists() and (not verify or _running(p)):
        return None  # being created
    meta = _read_meta(p)
    _check_files(p, meta)
    layout = _layout_of(meta)
    i, n = _share_of(meta)
    try:
        done = np.frombuffer(_pread_file(p / "done.u8", layout.n_chunks), dtype=np.uint8) != 0
    except OSError as e:
        raise InputError(f"{p / 'done.u8'}: cannot read ({e.strerror or e})") from None
    bad = np.zeros_like(done)
    if verify and done.any():
        files = _Files(p, layout, meta["metrics"])
        try:
            files._open_all(os.O_RDONLY)
            done, bad = files.verified_mask()
        finally:
            files.close()
    mine = np.arange(i, layout.n_chunks, n)
    return {
        "done": int(done[mine].sum()),
        "total": int(mine.size),
        "damaged": int(bad[mine].sum()),
        "share": (i, n),
        "sweep_sha256": meta["sweep_sha256"],
        "path": p,
        "running": _running(p) if verify else None,
    }


def _pread_file(f: Path, n: int) -> bytes:
    fd = os.open(f, os.O_RDONLY)
    try:
        return _pread_all(fd, n, 0, f)
    finally:
        os.close(fd)


def scratch_status(out: str | Path, verify: bool = True) -> list[dict]:
    """Status of every journal of ``out`` (single-process and per-process
    parts; see :func:`journal_status`), each done chunk's CRC verified."""
    out = Path(out)
    found = [scratch_dir(out)] + sorted(out.parent.glob(f"{out.name}.p*of*.part"))
    return [st for st in (journal_status(p, verify=verify) for p in found if p.is_dir()) if st is not None]


# -- space -------------------------------------------------------------------------


def estimate_bytes(spec: SweepSpec, layout=None, share: tuple[int, int] | None = None) -> dict[str, int]:
    """``{"journal", "atlas", "largest"}``: bytes of the (share's) journal,
    an estimate of the compressed atlas, and the largest single file (a
    journal's metric file, or the atlas)."""
    layout = layout or plan(spec.shape, chunk_points(spec), 1)
    dtypes = spec.outputs()
    kinds = metric_kinds(spec)
    n = spec.size
    frac = 1.0
    if share is not None and share[1] > 1:
        frac = len(range(share[0], layout.n_chunks, share[1])) / layout.n_chunks
    journal = int(n * sum(np.dtype(d).itemsize for d in dtypes.values()) * frac) + 5 * layout.n_chunks + 4096
    mode = getattr(spec, "compression", "all")
    atlas = (64 << 10) + 100 * layout.n_chunks * len(dtypes)  # metadata, and each chunk's index entry
    for k, d in dtypes.items():
        raw = n * np.dtype(d).itemsize
        gz = mode == "all" or (mode == "bools" and kinds[k] == "bool")
        atlas += int(raw * (_RATIO[kinds[k]] if gz else 1.0))
    atlas += 8 * sum(spec.shape) + 4 * len(spec.text)
    largest = max([atlas] + [int(n * np.dtype(d).itemsize) for d in dtypes.values()])
    return {"journal": journal, "atlas": atlas, "largest": largest}


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} EB"  # pragma: no cover


def _du(p: Path) -> int:
    """Bytes allocated to the files in folder ``p``."""
    try:
        return sum(f.stat().st_blocks * 512 for f in p.iterdir() if f.is_file())
    except OSError:
        return 0


def _check_space(out: Path, need: dict[str, int], largest: int, freed: int = 0) -> None:
    """InputError when the files ``need`` (``{what: bytes}``) will not fit on
    ``out``'s filesystem (``freed``: bytes the run deletes first) or one file
    exceeds the file-size limit."""
    parent = out.parent if str(out.parent) else Path(".")
    total = sum(need.values())
    try:
        free = shutil.disk_usage(parent).free + freed
    except OSError:
        free = None
    if free is not None and total > free:
        parts = " + ".join(f"{k} {'~' if k == 'atlas' else ''}{_fmt_bytes(v)}" for k, v in need.items() if v)
        raise InputError(
            f"--output {out}: not enough free space: the sweep needs about {_fmt_bytes(total)} ({parts}), "
            f"{_fmt_bytes(free)} free on {parent}; free some space or choose another --output ({SPACE_CHECK_HINT})"
        )
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    except (ImportError, OSError, ValueError):  # pragma: no cover
        return
    if soft != resource.RLIM_INFINITY and largest > soft:
        raise InputError(
            f"--output {out}: a file of the sweep needs about {_fmt_bytes(largest)}, above the file-size "
            f"limit (ulimit -f) of {_fmt_bytes(soft)}; raise the limit ({SPACE_CHECK_HINT})"
        )


# -- running -----------------------------------------------------------------------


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
    check_space: bool = True,
) -> Path:
    """Evaluate ``spec`` (a SweepSpec or a sweep-file path) and write the atlas
    ``out``. ``resume`` continues an interrupted run of the same sweep (done
    chunks whose checksum fails are recomputed); ``force`` overwrites an
    existing atlas or journal. A run on an output another live run holds is
    refused. ``check_space``: refuse, before creating anything, a sweep whose
    journal and atlas (estimated) exceed the free space or the file-size limit.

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

    def refuse_existing():
        if out.exists() and not force and (finalize or multi):
            raise InputError(f"--output {out}: already exists; use --force to overwrite")

    refuse_existing()
    if part.exists() and not part.is_dir():
        raise InputError(f"--output {out}: {part} exists and is not a folder; remove it")
    if part.is_dir() and not (resume or force) and _has_journal(part):
        who = _running(part)
        if who:
            raise _busy(out, part, who)
        raise InputError(f"--output {out}: an interrupted sweep left {part}; use --resume or --force")
    require_float32_ok(spec)
    deflate.backend()  # a bad RTOBJAX_DEFLATE fails here, before anything exists
    layout = layout_for(spec, devices)
    dtypes = spec.outputs()
    kinds = metric_kinds(spec)
    tag = f"{share[0]}/{share[1]}" if multi else ""
    est = estimate_bytes(spec, layout, share if multi else None)
    had = part.is_dir() and _has_journal(part)
    if check_space and not (resume and had):  # before anything is created
        need = {"journal": est["journal"], "atlas": est["atlas"] if finalize else 0}
        _check_space(out, need, est["largest"], freed=_du(part) if had else 0)

    lock_fd, _ = _lock_journal(part, out)
    hdf = _HDF5Errors().__enter__()
    ok = False  # whether the run succeeded (its HDF5 files all closed)
    journal = None
    created = False
    keep = True  # whether the journal folder survives an error
    stream = None
    tmp = part / "atlas.h5.tmp"  # inside the journal: a killed run leaves no litter beside the output
    try:
        had = _has_journal(part)
        refuse_existing()
        if had and not (resume or force):
            raise InputError(f"--output {out}: an interrupted sweep left {part}; use --resume or --force")
        if finalize:
            _clean_stale(out)
        create = not (resume and had)
        if create and had:
            _clear(part)  # --force: the old journal goes
        if check_space and create:  # again, under the lock
            _check_space(out, {"journal": est["journal"], "atlas": est["atlas"] if finalize else 0}, est["largest"])
        keep = not create
        created = create
        journal = _Journal(part, spec, layout, dtypes, create=create, tag=tag, allocate=create and not multi)
        # A fresh single-process run streams the atlas into a temporary HDF5 file
        # as chunks arrive: compression overlaps the next chunk's (asynchronous)
        # computation. The journal stays the crash-safe record; a resumed run
        # rebuilds the atlas from it instead.
        if create:
            done = journal.done_mask()
        else:
            done, bad = journal.verified_mask()
            if bad.any():
                idx = np.flatnonzero(bad)
                shown = ", ".join(str(int(c)) for c in idx[:8]) + (", ..." if idx.size > 8 else "")
                _warn(
                    f"rtobjax: warning: {part}: {idx.size} journaled chunk(s) failed their checksum "
                    f"(chunk {shown}); recomputing them"
                )
                journal.undo(idx)
        if multi:
            wanted = range(share[0], layout.n_chunks, share[1])
        else:
            wanted = range(layout.n_chunks) if chunks is None else chunks
        todo = [c for c in wanted if not done[c]]
        tmp.unlink(missing_ok=True)  # a killed run's half-written stream is void
        if check_space and not create:
            left = 0 if not multi else int(est["journal"] * len(todo) / max(len(wanted), 1))
            _check_space(out, {"journal": left, "atlas": est["atlas"] if finalize else 0}, est["largest"])
        if finalize and create and chunks is None:
            stream = _Stream(tmp, spec, layout, kinds, hdf)
        pts_done = sum(layout.chunk(c)[1] for c in wanted if done[c])
        total = sum(layout.chunk(c)[1] for c in wanted)
        if progress:
            progress(pts_done, total)
        t_loop = time.perf_counter()
        t_first = None
        for c, start, count, res in iter_chunks(spec, todo, layout, devices):
            journal.write(c, start, res)
            keep = True  # work is journaled: keep it for --resume
            if t_first is None:  # includes compilation; and when, in Unix time
                t_first = (time.perf_counter() - t_loop, count, time.time())
            if stream is not None:
                stream.write(c, res)
            if progress:
                pts_done += count
                progress(pts_done, total)
        # A fresh run's streamed atlas holds every chunk: it is finished without
        # waiting for the journal's last sync (a process killed from here on
        # leaves every chunk done in the page cache, for --resume); the journal
        # is synced only when the atlas has to be written from it.
        streamed = stream is not None and stream.f is not None
        if not streamed:
            journal.flush()
        if finalize:
            if not streamed and not journal.done_mask().all():
                raise InputError(f"{part}: not every chunk is done; run the remaining shares first")
            attrs = {"write_seconds": 0.0, "loop_seconds": time.perf_counter() - t_loop}
            if t_first is not None:
                attrs["first_chunk_seconds"], attrs["first_chunk_points"], attrs["first_chunk_done_at"] = t_first
            if streamed and not stream.finish(spec, out, attrs):
                streamed = False  # abandoned (a full disk): the atlas comes from the journal
                journal.flush()
            if not streamed:
                write_atlas_from_journal(spec, layout, journal, kinds, out)
        ok = True
    except BaseException:
        if stream is not None:
            stream.discard()
        tmp.unlink(missing_ok=True)
        if journal is not None:
            try:
                journal.close()  # sets the done bytes of what was written
            except InputError:
                pass
            journal = None
        if (created and not keep) or not _has_journal(part):
            _discard(part, lock_fd)  # nothing journaled: leave nothing behind
        else:
            os.close(lock_fd)
        raise
    finally:
        hdf.release(failed=not ok)
    journal.close(flush=not streamed)
    if finalize:
        _discard(part, lock_fd)
    else:
        os.close(lock_fd)
    return out


class _HDF5Errors:
    """Collects, instead of printing, the errors h5py can only report as
    "unraisable": closing a dataset or a file writes HDF5's caches, and a
    full disk then fails inside a destructor (a chunk silently lost)."""

    def __init__(self):
        self.errors: list[BaseException] = []
        self._hooks = None

    def __enter__(self):
        import sys

        self._hooks = (sys.unraisablehook, sys.excepthook)
        prev_unraisable, prev_except = self._hooks

        def unraisable(u):
            if "h5py" in str(u.object) and isinstance(u.exc_value, (OSError, RuntimeError)):
                self.errors.append(u.exc_value)
            else:
                prev_unraisable(u)

        def excepthook(t, v, tb):  # Cython prints a destructor's traceback through it first
            if isinstance(v, (OSError, RuntimeError)) and _hdf5_io(v):
                self.errors.append(v)
            else:
                prev_except(t, v, tb)

        sys.unraisablehook, sys.excepthook = unraisable, excepthook
        return self

    def __exit__(self, *exc):
        self.release(failed=exc[0] is not None)

    def release(self, failed: bool = True) -> None:
        """Restore the hooks. ``failed``: the run raised, so h5py objects may
        be left in reference cycles (an error's frames): they are collected
        now, quietly (freed during interpreter shutdown they crash it). A run
        that succeeded closed its files itself and skips the full collection
        (~0.35 s with JAX's objects alive)."""
        import gc
        import sys

        if self._hooks is not None:
            if failed or self.errors:
                gc.collect()
            for e in self.errors:
                _forget(e)
            sys.unraisablehook, sys.excepthook = self._hooks
            self._hooks = None


def _forget(e: BaseException) -> BaseException:
    """``e`` without its traceback and context (whose frames may hold h5py objects)."""
    e.__traceback__ = None
    e.__context__ = None
    return e


def _hdf5_io(e: BaseException) -> bool:
    text = str(e)
    return _disk_full(e) or "file write failed" in text or "Can't decrement id ref count" in text


class _Stream:
    """The atlas a fresh run streams into ``tmp`` as its chunks arrive. On an
    I/O error (a full disk) it is abandoned with a warning and the run goes on
    into its journal (allocated when it was created); the atlas is then
    rebuilt from the journal at the end."""

    def __init__(self, tmp: Path, spec, layout, kinds, hdf: _HDF5Errors):
        self.tmp, self.layout, self.hdf = tmp, layout, hdf
        self.f = None
        self.ds: dict = {}
        self.tiles = None
        self.failed = False
        self.t_write = 0.0

        def open_():
            self.f = _atlas.create(str(tmp), spec, layout, kinds)
            self.ds = _datasets(self.f, spec)
            self.tiles = _TileWriter(self.ds, layout)

        self._try(open_)

    def _try(self, fn) -> None:
        n = len(self.hdf.errors)
        err = None
        try:
            fn()
        except (OSError, RuntimeError) as e:
            if not (isinstance(e, OSError) or _hdf5_io(e)):
                raise
            err = _forget(e)
        if err is None and len(self.hdf.errors) > n:
            err = self.hdf.errors[n]
        if err is not None:
            self.abandon(err)

    def write(self, c: int, res) -> None:
        if self.f is None:
            return
        t0 = time.perf_counter()
        self._try(lambda: self.tiles.submit(c, lambda: res))
        self.t_write += time.perf_counter() - t0

    def abandon(self, e: BaseException) -> None:
        self.discard()
        if not self.failed:
            self.failed = True
            why = str(_io_error(e, self.tmp))
            _warn(
                f"rtobjax: warning: {why.split('; ')[0]}; the atlas is not streamed any more: "
                "the sweep goes on into its journal and writes the atlas from it at the end"
            )

    def discard(self) -> None:
        if self.tiles is not None:
            self.tiles.cancel()
            self.tiles = None
        if self.f is not None:
            _close_quietly(self.f, self.ds)
            self.f = None
        self.tmp.unlink(missing_ok=True)

    def finish(self, spec, out: Path, attrs: dict) -> bool:
        """Complete the atlas and rename it to ``out``; False when abandoned."""
        if self.f is None:
            return False

        def fin():
            t0 = time.perf_counter()
            self.tiles.drain()
            self.t_write += time.perf_counter() - t0
            write_trajectories(self.f, spec)
            attrs["write_seconds"] = self.t_write
            for k, v in attrs.items():
                self.f.attrs[k] = v
            self.f.flush()  # a full disk fails here, with every object still open
            self.ds.clear()
            self.f.close()
            self.f = None

        self._try(fin)
        if self.failed:
            return False
        try:
            os.replace(self.tmp, out)
        except OSError as e:
            raise _io_error(e, out, "rename the atlas into place") from None
        return True


def _close_quietly(f, datasets: dict | None = None) -> None:
    """Close an HDF5 file being discarded after an I/O error, errors ignored.
    Closing makes HDF5 write its caches, and an object it fails to close
    crashes the process at exit; so the file's descriptor is first pointed at
    /dev/null, then its open ``datasets`` are dropped and the file closed."""
    try:
        fd = f.id.get_vfd_handle()
        null = os.open(os.devnull, os.O_RDWR)
        try:
            os.dup2(null, fd)
        finally:
            os.close(null)
    except Exception:  # noqa: BLE001 - not a sec2 file, or already closed
        pass
    if datasets:
        datasets.clear()
    try:
        f.close()
    except Exception as e:  # noqa: BLE001 - the file is discarded; its first error was reported
        _forget(e)


def _lock_part(p: Path, out: Path, wait: float) -> int:
    """Lock a part of a merge; a part whose run is still finishing (all its
    chunks done) is waited for up to ``wait`` seconds."""
    t0 = time.monotonic()
    while True:
        try:
            fd = _try_lock(p / "lock")
        except OSError as e:
            raise _io_error(e, p / "lock", "lock") from None
        if fd is not None:
            return fd
        st = journal_status(p)
        if st is None or st["done"] < st["total"] or time.monotonic() - t0 > wait:
            raise _busy(out, p, _holder(p / "lock"))
        time.sleep(0.2)


def merge_parts(
    parts: list[str | Path], out: str | Path, *, force: bool = False, check_space: bool = True, wait: float = 60.0
) -> Path:
    """Write the atlas ``out`` from the journals of a multi-process sweep (the
    data are copied into one HDF5 file, not linked as virtual datasets, so the
    atlas stands alone). Refuses, writing nothing, when the parts come from
    different sweeps or layouts, a process' part is missing or in use, a chunk
    is not done or fails its checksum; on success the parts are removed."""
    out = Path(out)
    _check_out(out)
    if out.exists() and not force:
        raise InputError(f"--output {out}: already exists; use --force to overwrite")
    deflate.backend()
    if not parts:
        raise InputError("merge: no parts given")
    metas = []
    for p in parts:
        p = Path(p)
        if not p.is_dir() or not (p / "meta.json").exists():
            raise InputError(f"{p}: not an rtobjax sweep part (no readable meta.json)")
        metas.append((p, _read_meta(p)))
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
    spec = parse_sweep_meta(m0, p0)
    layout = plan(spec.shape, chunk_points(spec), 1)
    dtypes = spec.outputs()
    locks: list[int] = []
    journals: list[_Journal] = []
    try:
        for p, _ in metas:
            locks.append(_lock_part(p, out, wait))
        for p, m in metas:
            journals.append(_Journal(p, spec, layout, dtypes, create=False, tag=m["tag"], hint="nothing merged"))
        covered = np.zeros(layout.n_chunks, bool)
        for j, (p, m) in zip(journals, metas):
            ok, bad = j.verified_mask()
            if bad.any():
                c = int(np.flatnonzero(bad)[0])
                raise InputError(
                    f"{p}: chunk {c} fails its checksum ({int(bad.sum())} chunk(s) damaged); "
                    "rerun that process with --resume to recompute them; nothing merged"
                )
            i, _ = _share_of(m)
            covered |= ok & (np.arange(layout.n_chunks) % n == i)
        if not covered.all():
            c = int(np.argmin(covered))
            raise InputError(
                f"merge: chunk {c} is not done (process {c % n}, {shares[c % n]}); resume it first; nothing merged"
            )
        if check_space:
            est = estimate_bytes(spec, layout)
            _check_space(out, {"atlas": est["atlas"]}, est["atlas"])
        _clean_stale(out)
        write_atlas_from_journal(spec, layout, journals, metric_kinds(spec), out)
    except BaseException:
        for j in journals:
            j.close(flush=False)
        for fd in locks:
            os.close(fd)
        raise
    for j in journals:
        j.close(flush=False)
    for (p, _), fd in zip(metas, locks):
        _discard(p, fd)
    return out


def parse_sweep_meta(meta: dict, where: Path | None = None) -> SweepSpec:
    """The sweep a journal's (validated) meta records."""
    from rtobjax.sweeping.spec import parse_sweep

    src = meta.get("sweep_source", "<journal>")
    try:
        spec = parse_sweep(meta["sweep_text"], source=src, default_name=Path(src).stem)
    except InputError as e:
        raise InputError(f"{where or src}: the journal's sweep no longer parses: {e}") from None
    if where is not None and spec.sha256 != meta["sweep_sha256"]:
        raise _damaged(Path(where) / "meta.json", "'sweep_sha256' does not match 'sweep_text'")
    return spec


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


def _datasets(f, spec) -> dict:
    """The metric datasets of an atlas being written, opened once: a dataset
    closed while the disk is full (its chunk cache unwritable) leaves HDF5
    in a state that crashes the process at exit."""
    return {k: f[k] for k in spec.outputs()}


class _TileWriter:
    """Chunks into the metric datasets ``ds`` (``{metric: dataset}``) of an
    atlas being written, in order, each filtered in the deflate pool
    (:mod:`rtobjax.sweeping.deflate`) while the caller goes on: up to
    ``depth`` chunks are in flight (two per pool thread), so compression
    overlaps the next chunks' compute and journal writes.

    Gzip + shuffle metrics are written with ``write_direct_chunk`` (HDF5's
    own filter pass is single-threaded: most of a stability sweep's time);
    the file is the same, read through the dataset's filters by every HDF5
    reader (``tests/test_sweep.py`` compares every dataset with the filter
    path). Only the calling thread touches HDF5."""

    def __init__(self, ds: dict, layout):
        self.ds, self.layout = ds, layout
        self.levels = {k: deflate.shuffle_deflate_level(d, layout.chunk_shape) for k, d in ds.items()}
        self.compress = {v: deflate.compressor(v) for v in set(self.levels.values()) if v is not None}
        self.pool = deflate.pool()
        self.depth = 2 * deflate.workers()
        self.pending: deque = deque()

    def _prepare(self, c: int, load) -> tuple:
        sl = self.layout.chunk(c)[2]
        shape = tuple(x.stop - x.start for x in sl)
        out = {}
        for k, v in load().items():
            lvl = self.levels[k]
            out[k] = v if lvl is None else deflate.filtered_chunk(v, shape, self.layout.chunk_shape, self.compress[lvl])
        return sl, shape, out

    def _put(self, fut) -> None:
        sl, shape, out = fut.result()
        offset = tuple(x.start for x in sl)
        for k, v in out.items():
            if self.levels[k] is None:
                self.ds[k][sl] = v.reshape(shape)
            else:
                self.ds[k].id.write_direct_chunk(offset, v)

    def submit(self, c: int, load) -> None:
        """Queue chunk ``c``; ``load()`` (run in a pool thread) returns its
        flat ``{metric: (count,) array}``. Writes the oldest queued chunks
        while more than ``depth`` are in flight."""
        self.pending.append(self.pool.submit(self._prepare, c, load))
        while len(self.pending) > self.depth:
            self._put(self.pending.popleft())

    def drain(self) -> None:
        """Write every queued chunk."""
        while self.pending:
            self._put(self.pending.popleft())

    def cancel(self) -> None:
        """Drop the queued chunks (an error: the file is discarded)."""
        for f in self.pending:
            f.cancel()
        for f in self.pending:  # a running one still holds its arrays: let it finish
            if not f.cancelled():
                f.exception()
        self.pending.clear()


def write_atlas_from_journal(spec, layout, journals, kinds, out: Path):
    """Compress the journaled chunks into ``out`` (via a temporary file
    ``.ATLAS.h5.PID.tmp`` beside it), each chunk verified against its CRC."""
    if not isinstance(journals, (list, tuple)):
        journals = [journals]
    out = Path(out)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    t0 = time.perf_counter()
    f = tiles = None
    ds: dict = {}
    err = None
    with _HDF5Errors() as hdf:
        try:
            masks = [j.done_mask() for j in journals]
            crcs = [j.crcs() for j in journals]
            f = _atlas.create(str(tmp), spec, layout, kinds)
            ds = _datasets(f, spec)
            tiles = _TileWriter(ds, layout)  # chunks read, verified and filtered in threads
            for c in range(layout.n_chunks):
                i = next(i for i, m in enumerate(masks) if m[c])
                tiles.submit(c, functools.partial(journals[i].read_chunk, c, crcs[i]))
                if hdf.errors:
                    raise hdf.errors[0]
            tiles.drain()
            if hdf.errors:
                raise hdf.errors[0]
            write_trajectories(f, spec)
            f.attrs["write_seconds"] = time.perf_counter() - t0
            f.flush()  # a full disk fails here, with every object still open
            ds.clear()
            f.close()
            f = None
            if hdf.errors:
                raise hdf.errors[0]
            os.replace(tmp, out)
        except BaseException as e:
            if tiles is not None:
                tiles.cancel()
            if f is not None:
                _close_quietly(f, ds)
                f = None
            tmp.unlink(missing_ok=True)
            if not (isinstance(e, OSError) or (isinstance(e, RuntimeError) and _hdf5_io(e))):
                raise
            err = _io_error(_forget(e), tmp)
    if err is not None:
        raise err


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
    # elapsed seconds, not instants: no CF standard_name "time" (it needs "s since DATE")
    t.attrs.update({"units": "s", "long_name": "time since the step"})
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
