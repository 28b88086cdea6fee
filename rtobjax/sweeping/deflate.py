"""HDF5's shuffle + deflate filters, applied outside HDF5: in threads, with ISA-L.

HDF5 runs a dataset's filters on one thread, inside its library lock: on a
2-core machine the default gzip level 1 of a stability sweep took most of
its wall time (``BENCHMARKS.md``, "Sweep engine"). The atlas writer
(:mod:`rtobjax.sweeping.store`) instead filters each chunk here, in a
thread pool (zlib and ISA-L release the GIL), and hands the bytes to
``h5py``'s ``write_direct_chunk``. The stored chunk is what HDF5's own
filters store -- the shuffle transposition, then a zlib stream -- so every
HDF5 / netCDF-4 reader decodes it through the dataset's ordinary filter
pipeline (``tests/test_sweep.py`` compares every dataset with the HDF5
filter path, under both compressors).

The compressor is ISA-L (``isal.isal_zlib``, a project dependency where its
wheels exist: x86-64 and ARM64) when importable, else the standard
library's zlib. On the 2-core development machine ISA-L's level 1 deflated a
stability atlas' shuffled chunks at 61 ns per point against zlib's 573, and
the atlases came out 3 % (``routh``, float32) to 7 % (``stability``) larger
(BENCHMARKS.md, "ISA-L"). Its output is an ordinary zlib stream (RFC 1950):
the values read back do not depend on which compressor wrote them.
``RTOBJAX_DEFLATE=zlib`` (or ``isal``) forces one. CRC-32 (the journal's
checksums) also comes from ISA-L when installed: the same polynomial and
values as ``zlib.crc32``, measured 6x faster.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable

import numpy as np

from rtobjax.errors import InputError

#: environment variable that forces a compressor: ``isal`` or ``zlib`` (unset: ISA-L when installed)
ENV = "RTOBJAX_DEFLATE"

try:
    from isal import isal_zlib as _isal
except ImportError:  # no wheel for this platform: the standard library's zlib
    _isal = None

#: CRC-32 (ISO 3309, zlib's) of a buffer, continuing from ``value``: ``crc32(data, value=0) -> int``
crc32: Callable = _isal.crc32 if _isal is not None else zlib.crc32


def backend() -> str:
    """The compressor chunks are deflated with: ``"isal"`` or ``"zlib"``.
    Raises :class:`InputError` naming ``RTOBJAX_DEFLATE`` when it holds
    anything else, or asks for ISA-L where it is not installed."""
    want = os.environ.get(ENV, "").strip().lower()
    if want not in ("", "isal", "zlib"):
        raise InputError(f"{ENV}={os.environ[ENV]!r}: expected isal or zlib (or unset: ISA-L when installed)")
    if want == "zlib":
        return "zlib"
    if _isal is None:
        if want == "isal":
            raise InputError(f"{ENV}=isal: the isal package is not installed here (pip install isal)")
        return "zlib"
    return "isal"


def compressor(level: int) -> Callable[[bytes], bytes]:
    """``bytes -> zlib stream`` at gzip ``level`` (1..9, as HDF5's deflate
    filter records it). ISA-L has levels 0..3; 1-3 map to its 1, 4-6 to 2,
    7-9 to 3 (its 0 is faster but compressed shuffled floats ~20 % worse).
    Level 0 (stored blocks) is always zlib's."""
    if backend() == "isal" and level > 0:
        lvl = min(3, (level + 2) // 3)
        return lambda b: _isal.compress(b, lvl)
    return lambda b: zlib.compress(b, level)


def shuffle_deflate_level(d, chunk_shape) -> int | None:
    """The gzip level when dataset ``d``'s filter pipeline is exactly shuffle
    then deflate (what :mod:`rtobjax.sweeping.atlas` creates) on chunks of
    ``chunk_shape``, so its chunks can be filtered here; else ``None`` (HDF5
    filters them itself)."""
    if d.chunks != tuple(chunk_shape) or d.compression != "gzip" or not d.shuffle:
        return None
    if d.fletcher32 or d.scaleoffset is not None:
        return None
    plist = d.id.get_create_plist()
    if plist.get_nfilters() != 2 or [plist.get_filter(i)[0] for i in range(2)] != [2, 1]:  # H5Z_FILTER_SHUFFLE, DEFLATE
        return None
    return int(d.compression_opts)


def filtered_chunk(v: np.ndarray, shape, chunk_shape, compress: Callable[[bytes], bytes]) -> bytes:
    """One chunk's bytes as HDF5's shuffle + deflate filters store them.

    ``v``: the chunk's values, flat, ``prod(shape)`` of them; ``shape``: the
    chunk's extent in the dataset, padded here to ``chunk_shape`` (an edge
    chunk: HDF5 stores whole chunks and never reads the padding). The bytes
    are shuffled (byte ``j`` of every element together: H5Z shuffle's
    transposition) and deflated by ``compress`` (H5Z deflate is zlib's
    ``compress2``, the same stream format)."""
    a = v.reshape(shape)
    if tuple(shape) != tuple(chunk_shape):
        full = np.zeros(chunk_shape, a.dtype)
        full[tuple(slice(0, n) for n in shape)] = a
        a = full
    a = np.ascontiguousarray(a)
    raw = a.view(np.uint8).reshape(-1, a.dtype.itemsize).T.tobytes() if a.dtype.itemsize > 1 else a.tobytes()
    return compress(raw)


_POOL: list = []


def workers() -> int:
    """Threads in :func:`pool`: one per core (:func:`default_workers`)."""
    from rtobjax.simulation.simulate import default_workers

    return max(1, default_workers())


def pool():
    """The threads that filter chunks (created on first use, then shared)."""
    if not _POOL:
        from concurrent.futures import ThreadPoolExecutor

        _POOL.append(ThreadPoolExecutor(workers(), thread_name_prefix="rtobjax-deflate"))
    return _POOL[0]
