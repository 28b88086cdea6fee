"""The sweep engine against independent references: numpy eigenvalues of the
state matrix at every point, numpy's linspace/geomspace, and invariance under
chunk size and device count."""

import os
import subprocess
import sys
import textwrap

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rtobjax
from rtobjax.errors import InputError
from rtobjax.sweeping.layout import plan
from rtobjax.sweeping.spec import parse_sweep

SMALL = """
[sweep]
name = "small"
metrics = ["stability"]
chunk_size = {chunk}
[params]
preset = "hard"
J = [0.00072, 0.0072]
K_p = [0.1, 400, 1000]
g_d = {{ geomspace = [10, 10000, 13] }}
g_r = {{ linspace = [10, 3000, 11] }}
"""


def small(chunk=50):
    return parse_sweep(SMALL.format(chunk=chunk), source="small.toml")


def test_spec_axes_and_fixed_values():
    s = small()
    assert list(s.axes) == ["J", "K_p", "g_d", "g_r"]
    np.testing.assert_array_equal(s.axes["g_d"], np.geomspace(10, 10000, 13))
    np.testing.assert_array_equal(s.axes["g_r"], np.linspace(10, 3000, 11))
    assert s.shape == (2, 3, 13, 11)
    # Table I with the hard preset of Table II
    assert s.fixed == {"K_t": 0.135, "B": 0.01, "B_n": 0.0, "K_env": 1000.0}


def test_layout_tiles_cover_every_point_once():
    for shape in [(2, 3, 13, 11), (1000,), (7, 3), (5, 1, 4)]:
        for cs in [1, 3, 11, 50, 143, 10**6]:
            lay = plan(shape, cs)
            flat = np.arange(np.prod(shape)).reshape(shape)
            seen = np.zeros(shape, int)
            for c in range(lay.n_chunks):
                start, count, sl = lay.chunk(c)
                blk = flat[sl]
                assert blk.size == count and np.array_equal(blk.ravel(), np.arange(start, start + count))
                assert blk.shape == tuple(min(a, b) for a, b in zip(blk.shape, lay.chunk_shape))
                seen[sl] += 1
            assert (seen == 1).all()
            assert count <= lay.kernel_size < max(cs, 1) + 8


def test_engine_verdict_matches_numpy_eigenvalues_at_every_point():
    s = small()
    out = rtobjax.evaluate(s)
    grids = np.meshgrid(*s.axes.values(), indexing="ij")
    pts = {k: g.ravel() for k, g in zip(s.axes, grids)}
    p = rtobjax.Params.preset("hard", **pts)
    n = grids[0].size
    p = rtobjax.Params(*(jnp.broadcast_to(jnp.asarray(v, dtype=float), (n,)) for v in p))
    A = np.asarray(jax.vmap(lambda q: rtobjax.state_space(q)[0])(p))
    ev = np.linalg.eigvals(A)
    keep = ~out["marginal"].ravel()
    assert keep.mean() > 0.99
    np.testing.assert_array_equal(out["stable"].ravel()[keep], np.all(ev.real < 0, axis=1)[keep])
    np.testing.assert_allclose(out["spectral_abscissa"].ravel(), ev.real.max(axis=1), rtol=1e-7, atol=1e-9)


def _assert_equals_analyze(out, spec, preset):
    """The engine's ``out`` of ``spec`` against ``rtobjax.analyze`` on its grid."""
    a = spec.axes
    ref = rtobjax.analyze(
        rtobjax.Params.preset(
            preset,
            J=a["J"][:, None, None, None],
            K_p=a["K_p"][None, :, None, None],
            g_d=a["g_d"][None, None, :, None],
            g_r=a["g_r"][None, None, None, :],
        )
    )
    for k, v in out.items():
        r = np.asarray(ref[k])
        if v.dtype == bool:
            np.testing.assert_array_equal(v, r, err_msg=k)
        else:
            # XLA may contract a*b+c into an FMA differently in the two programs
            np.testing.assert_allclose(v, r, rtol=1e-11, atol=0, equal_nan=True, err_msg=k)


def test_engine_equals_analyze_on_the_grid():
    s = small()
    _assert_equals_analyze(rtobjax.evaluate(s), s, "hard")


def test_sweeps_of_one_structure_share_a_kernel_not_their_values():
    """A second sweep that differs only in coordinate and fixed values reuses the
    first one's compiled kernel (engine._KERNELS) and still computes its own
    points: compared with rtobjax.analyze on its own grid."""
    from rtobjax.sweeping import engine

    other = SMALL.format(chunk=50).replace('"hard"', '"soft"').replace("[10, 10000, 13]", "[20, 5000, 13]")
    first, second = small(), parse_sweep(other, source="other.toml")
    rtobjax.evaluate(first)
    kept = dict(engine._KERNELS)
    out = rtobjax.evaluate(second)
    assert engine._KERNELS == kept  # no new kernel for the second structure-equal sweep
    _assert_equals_analyze(out, second, "soft")


@pytest.mark.parametrize("chunk,group", [(1, "routh"), (7, "routh"), (143, "routh"), (10**6, "stability")])
def test_result_independent_of_chunk_size(chunk, group):
    def spec(c):
        return parse_sweep(SMALL.format(chunk=c).replace('"stability"', f'"{group}"'))

    ref = rtobjax.evaluate(spec(50))
    out = rtobjax.evaluate(spec(chunk))
    for k in ref:
        np.testing.assert_array_equal(out[k], ref[k], err_msg=k)


def test_paper_sweep_independent_of_chunk_size():
    # A paper-sized tile (2 x 3 x 151 x 151 points, more than one 16384-point
    # block) at two chunk sizes: every value bit-identical. A kernel that
    # rebuilt its blocks differently passed the small sweep above and moved
    # 5 of these points by 1 ulp (BENCHMARKS.md, "Row sub-blocks").
    from pathlib import Path

    text = (Path(__file__).parents[1] / "sweeps" / "paper_fig4_soft.toml").read_text()
    ref = rtobjax.evaluate(parse_sweep(text, source="paper_fig4_soft.toml"))
    out = rtobjax.evaluate(parse_sweep(text.replace("[sweep]", "[sweep]\nchunk_size = 50000", 1), source="x.toml"))
    for k in ref:
        np.testing.assert_array_equal(out[k], ref[k], err_msg=k)


def test_result_independent_of_device_count(tmp_path):
    """Two forced host devices (a fresh process: XLA reads the flag at start-up)."""
    (tmp_path / "s.toml").write_text(SMALL.format(chunk=64))
    code = textwrap.dedent(
        f"""
        import jax, rtobjax
        assert len(jax.devices()) == 2, jax.devices()
        rtobjax.run_sweep({str(tmp_path / "s.toml")!r}, {str(tmp_path / "two.h5")!r})
        """
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=300)
    rtobjax.run_sweep(str(tmp_path / "s.toml"), tmp_path / "one.h5")
    with h5py.File(tmp_path / "one.h5") as a, h5py.File(tmp_path / "two.h5") as b:
        for k in rtobjax.METRICS:
            np.testing.assert_array_equal(a[k][()], b[k][()], err_msg=k)


def test_J_n_follows_swept_J_point_by_point():
    s = parse_sweep(
        """
        [params]
        J = [0.00072, 0.0072]
        g_d = [100, 300]
        """
    )
    out = rtobjax.evaluate(s)
    for i, J in enumerate(s.axes["J"]):
        for k, g in enumerate(s.axes["g_d"]):
            ref = rtobjax.analyze(rtobjax.Params(J=J, J_n=J, g_d=g))
            assert out["stable"][i, k] == bool(ref["stable"])
            assert out["minimum_phase"][i, k]  # J_n == J exactly: no inertia mismatch


def test_compression_modes_change_filters_not_values(tmp_path):
    # gzip + shuffle is lossless: every mode stores the same values
    files = {}
    for mode in ("all", "bools", "none"):
        line = f'metrics = ["stability"]\ncompression = "{mode}"'
        text = SMALL.format(chunk=50).replace('metrics = ["stability"]', line)
        files[mode] = rtobjax.sweep(parse_sweep(text, source="small.toml"), tmp_path / f"{mode}.h5")
    with h5py.File(files["all"]) as a, h5py.File(files["bools"]) as b, h5py.File(files["none"]) as c:
        assert b.attrs["compression"] == "bools" and a.attrs["compression"] == "all"
        for k in ("f1", "stable", "max_stable_K_p", "valid"):
            want = "gzip" if k in ("stable", "valid") else None
            assert a[k].compression == "gzip" and b[k].compression == want and c[k].compression is None, k
            assert a[k].shuffle and b[k].shuffle == (want is not None)
            np.testing.assert_array_equal(a[k][...], b[k][...])
            np.testing.assert_array_equal(a[k][...], c[k][...])


@pytest.mark.parametrize("backend", ["isal", "zlib"])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_direct_chunk_writes_equal_the_hdf5_filter_path(tmp_path, monkeypatch, dtype, backend):
    # chunks shuffled and deflated by rtobjax (threads, write_direct_chunk;
    # ISA-L or zlib), streamed and from a journal (a resumed run's pass),
    # against HDF5's own filters (the shuffle_deflate_level fallback); edge
    # chunks (chunk 50 does not divide the axis) and uint8 flags included
    import zlib

    from rtobjax.sweeping import deflate, store

    if backend == "isal" and deflate._isal is None:
        pytest.skip("isal has no wheel for this platform: only the zlib fallback runs here")
    monkeypatch.setenv(deflate.ENV, backend)
    assert deflate.backend() == backend
    text = SMALL.format(chunk=50).replace('metrics = ["stability"]', f'metrics = ["stability"]\ndtype = "{dtype}"')
    spec = parse_sweep(text, source="small.toml")
    direct = rtobjax.sweep(spec, tmp_path / "direct.h5")
    journal = store.run_sweep(spec, tmp_path / "journal.h5", finalize=False)
    store.run_sweep(spec, journal, resume=True)  # every chunk journaled: the atlas is written from the journal
    calls = []
    monkeypatch.setattr(deflate, "shuffle_deflate_level", lambda d, cs: calls.append(d.name) or None)
    plain = rtobjax.sweep(spec, tmp_path / "plain.h5")
    assert calls  # the fallback ran
    with h5py.File(direct) as a, h5py.File(journal) as j, h5py.File(plain) as b:
        names = [k for k in b if isinstance(b[k], h5py.Dataset)]
        for f in (a, j):
            assert set(names) == {k for k in f if isinstance(f[k], h5py.Dataset)}
            for k in names:
                assert (f[k].compression, f[k].compression_opts, f[k].shuffle) == (
                    b[k].compression,
                    b[k].compression_opts,
                    b[k].shuffle,
                ), k
                assert f[k].dtype == b[k].dtype and f[k].chunks == b[k].chunks, k
                np.testing.assert_array_equal(f[k][...], b[k][...], err_msg=k)
        f1 = a["f1"]
        assert any(n % c for n, c in zip(f1.shape, f1.chunks, strict=True))  # an edge chunk was written
        # the stored bytes are a standard zlib stream of the shuffled chunk, whoever wrote them
        _, blob = f1.id.read_direct_chunk((0,) * f1.ndim)
        raw = np.frombuffer(zlib.decompress(blob), np.uint8).reshape(f1.dtype.itemsize, -1).T.copy()
        np.testing.assert_array_equal(raw.view(f1.dtype).reshape(f1.chunks), f1[tuple(slice(0, c) for c in f1.chunks)])


def test_bad_deflate_backend_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    from rtobjax.sweeping import deflate

    monkeypatch.setenv(deflate.ENV, "lz4")
    spec = parse_sweep(SMALL.format(chunk=50), source="small.toml")
    with pytest.raises(InputError, match="RTOBJAX_DEFLATE='lz4': expected isal or zlib"):
        rtobjax.sweep(spec, tmp_path / "a.h5")
    assert list(tmp_path.iterdir()) == []


TIME_SWEEP = """
[sweep]
name = "time-small"
metrics = ["time"]
chunk_size = {chunk}
[params]
preset = "medium"
K_p = {{ linspace = [50, 1000, 9] }}
g_d = {{ geomspace = [100, 1000, 1024] }}
[options.time]
t_end = 0.2
n_steps = 200
"""


# the 64-point chunks (~20 s: a compile per thread layout) run with -m slow
@pytest.mark.heavy
@pytest.mark.parametrize("chunk", [pytest.param(64, marks=pytest.mark.slow), 100000])
def test_time_group_threads_and_blocks_match_time_metrics(chunk, monkeypatch):
    # the engine runs scan-bound sweeps on one thread per core and in
    # sub-blocks; neither may change a value, and the values must equal
    # time_metrics (a separate code path) at every grid point
    import rtobjax.sweeping.engine as eng
    from rtobjax.simulation.simulate import time_metrics

    spec = parse_sweep(TIME_SWEEP.format(chunk=chunk), source="t.toml")
    lay = eng.layout_for(spec)
    # chunk 64: many chunks for the threads; 100000: capped to one 9216-point
    # chunk, evaluated in 1024-point sub-blocks
    assert lay.n_chunks > 100 if chunk == 64 else (lay.n_chunks == 1 and lay.kernel_size == 9216)
    outs = {}
    for w in (1, 2):
        monkeypatch.setattr(eng, "default_workers", lambda spec, devices=None, w=w: w)
        outs[w] = rtobjax.evaluate(spec)
    K, G = np.meshgrid(spec.axes["K_p"], spec.axes["g_d"], indexing="ij")
    ref = time_metrics(rtobjax.Params.preset("medium", K_p=K, g_d=G), t_end=0.2, n_steps=200)
    # the two programs round differently (~1 ulp in tau_ext_hat), so: metrics
    # that cancel against yfinal get an absolute tolerance in their unit, and
    # a threshold time may move by one sample where a sample ties a threshold
    dt = 0.2 / 200
    atol = {"overshoot": 1e-9, "undershoot": 1e-9, "steady_state_error": 1e-12, "iae": 1e-12}
    atol.update(dict.fromkeys(("rise_time", "settling_time", "peak_time"), dt * 1.000001))
    for k, v in outs[1].items():
        np.testing.assert_array_equal(v, outs[2][k], err_msg=k)
        np.testing.assert_allclose(v, ref[k], rtol=1e-9, atol=atol.get(k, 0.0), equal_nan=True, err_msg=k)
