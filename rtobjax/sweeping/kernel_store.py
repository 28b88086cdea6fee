"""Traced sweep kernels kept on disk (``jax.export``), beside JAX's compile cache.

JAX's persistent compilation cache keeps compiled programs, but a process
must still trace a kernel in Python before it can look its program up: for
the generic path of the six-state ``two_inertia`` loop ~2.5 s of a warm
run's ~6.5 s start (BENCHMARKS.md). With a store folder set, the engine keeps
each kernel it traces as a serialized :class:`jax.export.Exported` (its
StableHLO and calling convention) and a later process loads it instead of
tracing; the program it then compiles is the stored one, so the compile
cache serves it too. Both the run that stores and the runs that load
execute the stored program, so they compute the same bits.

Only the command line sets a folder (inside its compile cache folder, see
:mod:`rtobjax.cli.cache`); a library import never does.

What an entry is keyed on (a sha256 over all of it): the kernel's structure
(loop name, metric groups and options, axis names and lengths, fixed
fields, dtypes, layout, devices), its argument shapes, the text of every
module of the installed rtobjax package, and the jax and jaxlib versions. A
changed source file, JAX or structure gives another entry. Only built-in
loops are stored: a user's loop file may import code this key does not see.

An entry is ``sha256(payload) hex + newline + payload``; one whose digest
does not match (a partial write, a damaged disk) is ignored and replaced,
never deserialized. Entries are written to a temporary name and renamed
into place. Any failure to store or load (no ``flatbuffers``, an unwritable
folder) leaves the kernel as traced: the store changes only the start-up
time, never a value.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

__all__ = ["set_dir", "get_dir", "source_digest", "stored"]

_DIR: Path | None = None


def set_dir(folder: str | Path | None) -> None:
    """Keep traced kernels under ``folder`` (``None``: do not)."""
    global _DIR
    _DIR = None if folder is None else Path(folder)


def get_dir() -> Path | None:
    """The folder :func:`set_dir` set, or ``None``."""
    return _DIR


@functools.cache
def source_digest() -> str:
    """sha256 over the relative path and text of every ``.py`` file of the
    rtobjax package (sorted), and the jax and jaxlib versions."""
    import jax
    import jaxlib

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    h.update(f"jax {jax.__version__} jaxlib {jaxlib.__version__}".encode())
    return h.hexdigest()


def _read(path: Path) -> bytes | None:
    try:
        data = path.read_bytes()
    except OSError:
        return None
    head, sep, payload = data.partition(b"\n")
    if not sep or hashlib.sha256(payload).hexdigest().encode() != head:
        return None
    return payload


def _write(path: Path, payload: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def stored(jitted, args, key: str, compiler_options=None):
    """``jitted`` (a ``jax.jit`` function) as the program stored for ``key``
    and the shapes of ``args``: loaded from the store folder when an intact
    entry is there, else exported from ``jitted`` and stored. Returns a
    jitted callable of the same arguments, or ``jitted`` itself when no
    folder is set or the store fails (see the module docstring)."""
    folder = _DIR
    if folder is None:
        return jitted
    try:
        import jax
        from jax import export

        specs = jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), args)
        name = hashlib.sha256(f"{key}\0{specs!r}\0{source_digest()}".encode()).hexdigest()
        path = folder / f"kernel-{name}.jaxexport"
        payload = _read(path)
        exp = None
        if payload is not None:
            try:
                exp = export.deserialize(bytearray(payload))
            except Exception:  # an entry this JAX cannot read: export it again
                exp = None
        if exp is None:
            exp = export.export(jitted)(*specs)
            try:
                _write(path, bytes(exp.serialize()))
            except Exception:  # OSError; ImportError without flatbuffers
                pass
        return jax.jit(exp.call, compiler_options=compiler_options)
    except Exception:  # the store changes start-up time only: run as traced
        return jitted
