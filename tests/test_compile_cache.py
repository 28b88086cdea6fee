"""The command line's persistent compilation cache (``rtobjax/cli/cache.py``):
where it goes, how it is turned off, and that a second run of a sweep loads
its kernels from it and writes the same atlas."""

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from rtobjax.cli import cache

SWEEP = """
[sweep]
name = "cache"
loop = "rigid"
metrics = ["stability"]

[params]
preset = "hard"
K_p = [400, 1000]
g_d = { geomspace = [10, 10000, 7] }
g_r = { geomspace = [10, 10000, 7] }
"""


def test_folder_from_the_environment(monkeypatch, tmp_path):
    import jax

    monkeypatch.delenv(cache.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir() == tmp_path / "xdg" / "rtobjax" / f"jax-{jax.__version__}"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.cache_dir() == tmp_path / "home" / ".cache" / "rtobjax" / f"jax-{jax.__version__}"
    monkeypatch.setenv(cache.ENV, str(tmp_path / "mine"))
    assert cache.cache_dir() == tmp_path / "mine"
    for off in ("off", "0", "No", "false", ""):
        monkeypatch.setenv(cache.ENV, off)
        assert cache.cache_dir() is None


def test_unwritable_folder_warns_and_runs_without(monkeypatch, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv(cache.ENV, str(blocker / "cache"))  # a folder under a regular file
    assert cache.enable() is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: compile cache") and str(blocker / "cache") in err[0]


def _env(folder):
    env = dict(os.environ)
    # the test suite's own cache (conftest.py) would win over the CLI's
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env.pop("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", None)
    env[cache.ENV] = str(folder)
    return env


def _sweep(tmp_path, out, folder, *extra):
    toml = tmp_path / "cache.toml"
    toml.write_text(SWEEP)
    cmd = [sys.executable, "-c", "from rtobjax.cli.main import main; main()", *extra]
    cmd += ["sweep", str(toml), "-o", str(out), "--quiet"]
    proc = subprocess.run(cmd, env=_env(folder), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr


def _entries(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()} if folder.exists() else set()


def test_second_run_loads_the_kernels_and_writes_the_same_atlas(tmp_path):
    folder = tmp_path / "jax-cache"
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    _sweep(tmp_path, a, folder)
    first = _entries(folder)
    # the stability kernel takes over MIN_COMPILE_SECONDS to compile: it is stored
    assert any("analyze" in name or "stability" in name or name.startswith("jit_") for name in first), first
    _sweep(tmp_path, b, folder)
    assert _entries(folder) == first  # every kernel came from the cache
    with h5py.File(a) as fa, h5py.File(b) as fb:
        names = [k for k in fa if isinstance(fa[k], h5py.Dataset) and fa[k].ndim > 1]
        assert names
        for k in names:
            np.testing.assert_array_equal(fa[k][()], fb[k][()], err_msg=k)


def test_off_writes_nothing(tmp_path):
    # --no-compile-cache (RTOBJAX_COMPILE_CACHE=off goes the same way: cache_dir() is None)
    folder = tmp_path / "never"
    _sweep(tmp_path, tmp_path / "a.h5", folder, "--no-compile-cache")
    assert not folder.exists()


def _kernel_files(folder: Path) -> set[str]:
    d = folder / cache.KERNELS
    return {p.name for p in d.iterdir()} if d.exists() else set()


@pytest.mark.heavy
def test_second_run_loads_its_traced_kernel_and_a_damaged_entry_is_replaced(tmp_path):
    # the first run stores the engine's traced kernel (rtobjax.sweeping.kernel_store),
    # the second loads it; both atlases equal an in-process sweep that never
    # used the store (the library does not), dataset for dataset, bit for bit
    import rtobjax

    folder = tmp_path / "jax-cache"
    a, b, c = tmp_path / "a.h5", tmp_path / "b.h5", tmp_path / "c.h5"
    _sweep(tmp_path, a, folder)
    (entry,) = _kernel_files(folder)
    path = folder / cache.KERNELS / entry
    stamp = path.stat().st_mtime_ns
    _sweep(tmp_path, b, folder)
    assert _kernel_files(folder) == {entry} and path.stat().st_mtime_ns == stamp  # loaded, not written
    # a damaged entry (one payload byte flipped) fails its digest: never loaded;
    # compiled again (JAX's own entries removed: see the next test) and stored
    data = bytearray(path.read_bytes())
    data[-10] ^= 0xFF
    path.write_bytes(bytes(data))
    _drop_jax_entries(folder)
    _sweep(tmp_path, c, folder)
    assert path.read_bytes() != bytes(data)
    d = tmp_path / "d.h5"
    _sweep(tmp_path, d, folder)  # runs the replaced entry
    ref = rtobjax.sweep(rtobjax.parse_sweep(SWEEP, source="cache.toml"))
    for out in (a, b, c, d):
        with h5py.File(out) as f:
            for k, v in ref.items():
                np.testing.assert_array_equal(f[k][()], np.asarray(v), err_msg=f"{out.name}: {k}")


def _drop_jax_entries(folder: Path) -> None:
    for p in folder.iterdir():
        if p.name != cache.KERNELS:
            p.unlink()


@pytest.mark.heavy
def test_a_kernel_served_by_jax_cache_is_compiled_afresh_and_stored(tmp_path):
    # XLA's CPU runtime serializes an executable it loaded from JAX's cache
    # without its compiled functions: a store entry made from one failed when
    # it ran ("NOT_FOUND: Function broadcast_minimum_fusion not found"). Here
    # the store is emptied while JAX's cache keeps the kernel (as after an
    # upgrade of rtobjax): the next run compiles the kernel afresh
    # (kernel_store.FRESH) and stores that, and the run after it loads and
    # runs the entry (no new entry) with the same values
    import rtobjax

    folder = tmp_path / "jax-cache"
    outs = [tmp_path / f"{i}.h5" for i in range(3)]
    _sweep(tmp_path, outs[0], folder)
    first = _kernel_files(folder)
    assert first
    for p in (folder / cache.KERNELS).iterdir():
        p.unlink()
    _sweep(tmp_path, outs[1], folder)
    assert _kernel_files(folder) == first  # the same key: the same entry names
    written = {p.name: p.stat().st_mtime_ns for p in (folder / cache.KERNELS).iterdir()}
    _sweep(tmp_path, outs[2], folder)
    assert {p.name: p.stat().st_mtime_ns for p in (folder / cache.KERNELS).iterdir()} == written  # loaded
    # emptied again (another upgrade): the fresh variant never went into
    # JAX's cache, so JAX serves the plain one again and the store refills
    for p in (folder / cache.KERNELS).iterdir():
        p.unlink()
    outs.append(tmp_path / "3.h5")
    _sweep(tmp_path, outs[3], folder)
    assert _kernel_files(folder) == first
    ref = rtobjax.sweep(rtobjax.parse_sweep(SWEEP, source="cache.toml"))
    for out in outs:
        with h5py.File(out) as f:
            for k, v in ref.items():
                np.testing.assert_array_equal(f[k][()], np.asarray(v), err_msg=f"{out.name}: {k}")


def test_the_store_holds_built_in_loops_only(tmp_path, monkeypatch):
    # a loop that is not the registry's own (a user's loop file may import
    # code the store's key cannot see) is traced every time, never stored
    import dataclasses

    from rtobjax.sweeping import engine, kernel_store
    from rtobjax.sweeping.spec import parse_sweep

    monkeypatch.setattr(kernel_store, "_DIR", tmp_path / "kernels")
    monkeypatch.setattr(engine, "_KERNELS", {})
    spec = parse_sweep(SWEEP.replace('metrics = ["stability"]', 'metrics = ["routh"]'), source="cache.toml")
    mine = dataclasses.replace(spec, loop=dataclasses.replace(spec.loop, name="mine"))
    got = engine.make_kernel(mine, engine.layout_for(mine))(0)
    assert not (tmp_path / "kernels").exists()
    stored = engine.make_kernel(spec, engine.layout_for(spec))(0)
    assert len(list((tmp_path / "kernels").iterdir())) == 1
    for k in got:
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(stored[k]), err_msg=k)


def test_the_store_keeps_its_most_recently_used_entries(tmp_path, monkeypatch):
    # in-process, a small kernel: the store holds MAX_ENTRIES entries; a load
    # marks its entry used, a write removes the least recently used beyond that
    import jax
    import jax.numpy as jnp

    from rtobjax.sweeping import kernel_store

    monkeypatch.setattr(kernel_store, "MAX_ENTRIES", 2)
    monkeypatch.setattr(kernel_store, "_DIR", None)
    kernel_store.set_dir(tmp_path)
    f = jax.jit(lambda x: jnp.sin(x) * 2.0)
    x = jnp.linspace(0.0, 1.0, 8)

    def store(key: str) -> set[str]:
        k = kernel_store.stored(f, (x,), key)
        np.testing.assert_array_equal(np.asarray(k(x)), np.asarray(f(x)))
        return {p.name for p in tmp_path.iterdir()}

    (a,) = store("a")
    (b,) = store("b") - {a}
    os.utime(tmp_path / a, (1000, 1000))  # a older than b
    os.utime(tmp_path / b, (2000, 2000))
    assert store("a") == {a, b}  # loaded (not written): a is now the most recent
    assert (tmp_path / a).stat().st_atime > 2000 and (tmp_path / a).stat().st_mtime == 1000
    (c,) = store("c") - {a, b}
    assert {p.name for p in tmp_path.iterdir()} == {a, c}  # b, the least recently used, went
