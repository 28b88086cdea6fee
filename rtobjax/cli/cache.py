"""JAX's persistent compilation cache for the command line (issue 16).

A sweep spends its first seconds compiling its kernels (20-30 s for an
8-state loop's generic path); with the cache on, a second run of the same
sweep shape loads them from disk instead. Only the command line turns it on
(a library import never changes JAX's global configuration).

Where: ``$RTOBJAX_COMPILE_CACHE`` if it names a folder, else
``$XDG_CACHE_HOME/rtobjax/jax-<jax version>`` (``~/.cache`` without
``XDG_CACHE_HOME``). ``RTOBJAX_COMPILE_CACHE=off`` (or ``0``, ``no``,
``false``) or ``rtobjax --no-compile-cache ...`` turns it off, and a
``JAX_COMPILATION_CACHE_DIR`` the user set wins over both. The folder is
per JAX version because compiled programs are only valid for the jaxlib
that wrote them (JAX keys its entries on the version too; the folder just
keeps old versions' entries apart, to be deleted by hand).

As JAX's documentation warns, the cache is trusted code: keep it in a folder
only you can write to (the default is in your home).

Only kernels that took at least :data:`MIN_COMPILE_SECONDS` to compile are
stored, so the cache holds the sweep kernels, not every small helper.

The sweep engine's compiled kernels go to the sub-folder :data:`KERNELS`
(:mod:`rtobjax.sweeping.kernel_store`), so that a second run skips the
trace and the lowering as well as the compile; ``--no-compile-cache``
turns both off.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["ENV", "KERNELS", "MIN_COMPILE_SECONDS", "cache_dir", "enable"]

#: the environment variable: a folder, or off/0/no/false
ENV = "RTOBJAX_COMPILE_CACHE"

#: kernels compiled faster than this are not written to the cache [s]
MIN_COMPILE_SECONDS = 0.5

#: the sub-folder of compiled sweep kernels (:mod:`rtobjax.sweeping.kernel_store`)
KERNELS = "kernels"

_OFF = {"", "0", "off", "no", "false"}


def cache_dir() -> Path | None:
    """The cache folder the environment asks for, or ``None`` when it is off."""
    import jax

    v = os.environ.get(ENV)
    if v is not None and v.strip().lower() in _OFF:
        return None
    if v:
        return Path(v).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rtobjax" / f"jax-{jax.__version__}"


def enable(on: bool = True) -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir` (before
    anything is compiled). Returns the folder in use, or ``None``: off, or the
    folder cannot be created (one warning line on stderr naming it; the run
    goes on without a cache, which changes only its speed)."""
    import click
    import jax

    from rtobjax.sweeping import kernel_store

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        d = Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
        kernel_store.set_dir(d / KERNELS if on else None)
        return d
    d = cache_dir() if on else None
    if d is None:
        kernel_store.set_dir(None)
        return None
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        click.echo(
            f"warning: compile cache {d}: cannot create it ({e.strerror or e}); running without one "
            f"(set {ENV} to another folder or to off)",
            err=True,
        )
        return None
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    kernel_store.set_dir(d / KERNELS)
    return d
