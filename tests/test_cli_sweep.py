"""``rtobjax sweep`` / ``rtobjax info`` as a user meets them: the atlas format
(read back with xarray), crash-safety under SIGKILL, and one-line errors."""

import contextlib
import hashlib
import io
import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

import rtobjax
from rtobjax.cli.main import main

SWEEP = """
[sweep]
name = "cli-small"
metrics = ["stability"]
chunk_size = 40
[params]
preset = "medium"
J = [0.00072, 0.0072]
K_p = 400
g_d = { geomspace = [10, 10000, 9] }
g_r = { geomspace = [10, 10000, 8] }
"""


def run_cli(*args):
    """Run the CLI in-process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(args))
        except SystemExit as e:
            code = e.code or 0
    return code, out.getvalue(), err.getvalue()


@pytest.fixture
def sweep_file(tmp_path):
    p = tmp_path / "small.toml"
    p.write_text(SWEEP)
    return p


def test_atlas_format_and_xarray(sweep_file, tmp_path):
    xr = pytest.importorskip("xarray")
    out = tmp_path / "a.h5"
    code, _, err = run_cli("sweep", str(sweep_file), "-o", str(out), "--quiet")
    assert code == 0, err
    assert not (tmp_path / "a.h5.part").exists()
    with h5py.File(out) as f:
        assert f.attrs["sweep_sha256"] == hashlib.sha256(SWEEP.encode()).hexdigest()
        assert f.attrs["sweep_text"] == SWEEP
        assert f.attrs["rtobjax_version"] == rtobjax.__version__
        assert json.loads(f.attrs["fixed_params"]) == {
            "K_t": 0.135,
            "B": 0.01,
            "B_n": 0.0,
            "K_env": 100.0,
            "K_p": 400.0,
        }
        assert f.attrs["K_env"] == 100.0
        assert json.loads(f.attrs["units"])["g_d"] == "rad s-1"
        assert f["stable"].dtype == np.uint8 and f["f1"].dtype == np.float64
        assert f["stable"].chunks is not None and f["stable"].compression == "gzip"
        assert f["g_d"].attrs["CLASS"] == b"DIMENSION_SCALE"
    ds = xr.open_dataset(out, engine="h5netcdf")
    try:
        assert list(ds["stable"].dims) == ["J", "g_d", "g_r"]
        np.testing.assert_array_equal(ds["g_d"].values, np.geomspace(10, 10000, 9))
        # an independent spot check of one point through xarray's labels
        v = ds["f1"].sel(J=0.0072, g_d=10.0, g_r=10000.0).item()
        ref = rtobjax.analyze(rtobjax.Params.preset("medium", J=0.0072, K_p=400.0, g_d=10.0, g_r=10000.0))
        np.testing.assert_allclose(v, float(ref["f1"]), rtol=1e-11)
    finally:
        ds.close()


def test_info_reports_fractions(sweep_file, tmp_path):
    out = tmp_path / "a.h5"
    assert run_cli("sweep", str(sweep_file), "-o", str(out), "--quiet")[0] == 0
    code, text, _ = run_cli("info", str(out))
    assert code == 0
    with h5py.File(out) as f:
        st, sp = f["stable"][()].astype(bool), f["stable_paper"][()].astype(bool)
    assert f"{100 * sp.mean():.2f} %" in text
    assert f"{100 * st.mean():.2f} %" in text
    assert f"{100 * (sp & ~st).mean():.2f} % of points" in text
    assert "J[2] x g_d[9] x g_r[8]" in text


def test_existing_output_needs_force(sweep_file, tmp_path):
    out = tmp_path / "a.h5"
    assert run_cli("sweep", str(sweep_file), "-o", str(out), "--quiet")[0] == 0
    before = out.stat().st_mtime_ns
    code, _, err = run_cli("sweep", str(sweep_file), "-o", str(out), "--quiet")
    assert code == 2 and "--force" in err and len(err.strip().splitlines()) == 1
    assert out.stat().st_mtime_ns == before
    assert run_cli("sweep", str(sweep_file), "-o", str(out), "--quiet", "--force")[0] == 0


BAD = [
    ("[params]\nfoo = [1, 2]\n", "params.foo", "unknown parameter"),
    ('[params]\ng_d = "fast"\n', "params.g_d", "must be a number"),
    ("[params]\ng_d = [1, true]\n", "params.g_d", "numbers"),
    ("[params]\ng_d = []\n", "params.g_d", "empty list"),
    ("[params]\ng_d = { linspace = [100, 10, 5] }\n", "params.g_d.linspace", "reversed range"),
    ("[params]\ng_d = { linspace = [10, 10, 5] }\n", "params.g_d.linspace", "empty range"),
    ("[params]\ng_d = { geomspace = [1, 10, 0] }\n", "params.g_d.geomspace", "n must be >= 1"),
    ("[params]\ng_d = { geomspace = [1, 10, 2.5] }\n", "params.g_d.geomspace", "integer"),
    ("[params]\ng_d = { logspace = [1, 10, 5] }\n", "params.g_d", "linspace"),
    ("[params]\nJ = [0.001, -0.001]\n", "params.J", "increasing"),
    ("[params]\nJ = [0, 0.001]\n", "params.J", "must be > 0"),
    ("[params]\ng_d = [1, 2]\ng_r = 0\n", "params.g_r", "must be > 0"),
    ("[params]\ng_d = [1, 2]\nK_env = -5\n", "params.K_env", "must be >= 0"),
    ('[params]\npreset = "jelly"\ng_d = [1, 2]\n', "params.preset", "unknown preset"),
    ('[sweep]\nmetrics = ["stability", "colour"]\n[params]\ng_d = [1, 2]\n', "sweep.metrics", "colour"),
    ("[sweep]\nchunk_size = 0\n[params]\ng_d = [1, 2]\n", "sweep.chunk_size", ">= 1"),
    ('[sweep]\ndtype = "float16"\n[params]\ng_d = [1, 2]\n', "sweep.dtype", "float64"),
    ('[sweep]\ncompression = "zstd"\n[params]\ng_d = [1, 2]\n', "sweep.compression", "bools"),
    ("[params]\ng_d = [1, 2\n", "malformed TOML", ""),
    ("[params]\nK_p = 3\n", "params", "nothing is swept"),
    ("[sweeps]\n[params]\ng_d = [1, 2]\n", "sweeps", "unknown table"),
    # group options and loops are checked when the file is parsed, before any journal exists
    ('[sweep]\nmetrics = ["time"]\n[params]\ng_d = [1, 2]\n[options.time]\nt_end = -1\n', "options.time.t_end", "> 0"),
    (
        '[sweep]\nmetrics = ["time"]\n[params]\ng_d = [1, 2]\n[options.time]\nn_steps = 3\n',
        "options.time.n_steps",
        ">= 10",
    ),
    (
        '[sweep]\nmetrics = ["time"]\n[params]\ng_d = [1, 2]\n[options.time]\nshape = "saw"\n',
        "options.time.shape",
        "saw",
    ),
    (
        '[sweep]\nmetrics = ["digital"]\n[params]\ng_d = [1, 2]\nT_s = 1e-3\n[options.digital]\nmethod = "euler"\n',
        "options.digital.method",
        "euler",
    ),
    ('[sweep]\nmetrics = ["time_digital"]\n[params]\ng_d = [1, 2]\nT_s = 0.5\n', "params.T_s", "too large"),
    ('[sweep]\nmetrics = ["time", "time_digital"]\n[params]\ng_d = [1, 2]\nT_s = 1e-3\n', "sweep.metrics", "both"),
    ('[sweep]\nloop = "flexible"\n[params]\ng_d = [1, 2]\n', "sweep.loop", "unknown loop"),
    ("[params]\ng_d = [1, 2]\n[trajectories]\npoints = [{ g_d = 1 }]\nn_steps = 5\n", "trajectories.n_steps", ">= 10"),
]


@pytest.mark.parametrize("text,field,what", BAD)
def test_bad_sweep_file_one_line_exit_2_no_output(tmp_path, text, field, what):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    out = tmp_path / "out.h5"
    code, stdout, err = run_cli("sweep", str(p), "-o", str(out))
    lines = err.strip().splitlines()
    assert code == 2
    assert len(lines) == 1, err
    assert str(p) in lines[0] and field in lines[0] and what in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == [p]  # nothing written (no atlas, no ATLAS.h5.part/)


def test_output_in_missing_folder(sweep_file, tmp_path):
    # the missing folders of -o are created (the README's results/large/large_1e8.h5)
    out = tmp_path / "nope" / "deeper" / "a.h5"
    code, _, err = run_cli("sweep", str(sweep_file), "-o", str(out), "--quiet")
    assert code == 0, err
    with rtobjax.open_atlas(out) as a:
        assert "stable" in a.metrics


def test_missing_sweep_file(tmp_path):
    code, _, err = run_cli("sweep", str(tmp_path / "none.toml"), "-o", str(tmp_path / "a.h5"))
    assert code == 2 and "none.toml" in err and len(err.strip().splitlines()) == 1


def test_info_on_non_atlas(tmp_path):
    p = tmp_path / "x.h5"
    with h5py.File(p, "w") as f:
        f["a"] = [1, 2]
    code, _, err = run_cli("info", str(p))
    assert code == 2 and "not an rtobjax atlas" in err
    q = tmp_path / "t.h5"
    q.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)  # a truncated HDF5 file
    code, _, err = run_cli("info", str(q))
    assert code == 2 and str(q) in err and len(err.strip().splitlines()) == 1


KILL_SWEEP = """
[sweep]
name = "kill"
metrics = ["stability"]
chunk_size = 64
[params]
preset = "hard"
J = [0.00072, 0.0072]
K_p = [0.1, 400, 1000]
g_d = {{ geomspace = [10, 10000, {n}] }}
g_r = {{ geomspace = [10, 10000, 64] }}
"""


def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    """Kill -9 a running sweep midway, resume it, compare with a clean run."""
    sweep = tmp_path / "k.toml"
    sweep.write_text(KILL_SWEEP.format(n=300))  # 2*3*300 = 1800 chunks
    out = tmp_path / "k.h5"
    done = tmp_path / "k.h5.part" / "done.u8"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rtobjax", "sweep", str(sweep), "-o", str(out), "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    t0 = time.time()
    n_done = 0
    while time.time() - t0 < 240:
        if done.exists():
            # a done byte appears as soon as its chunk is journaled
            n_done = int(np.frombuffer(done.read_bytes(), np.uint8).sum())
            if n_done >= 1:
                break
        if proc.poll() is not None:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "sweep finished before it could be killed; make it longer"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    total = 1800
    n_done = int(np.frombuffer(done.read_bytes(), np.uint8).sum())
    assert 0 < n_done < total
    assert not out.exists()  # nothing at the final name
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    code, text, _ = run_cli("info", str(out))
    assert code == 0 and f"single process, {n_done}/{total} chunks done" in text
    # resuming without --resume is refused, with it completes
    assert run_cli("sweep", str(sweep), "-o", str(out), "--quiet")[0] == 2
    code, _, err = run_cli("sweep", str(sweep), "-o", str(out), "--quiet", "--resume")
    assert code == 0, err
    ref = tmp_path / "ref.h5"
    assert run_cli("sweep", str(sweep), "-o", str(ref), "--quiet")[0] == 0
    with h5py.File(out) as a, h5py.File(ref) as b:
        for k in rtobjax.METRICS:
            np.testing.assert_array_equal(a[k][()], b[k][()], err_msg=k)
    assert not (tmp_path / "k.h5.part").exists()


def test_resume_with_another_sweep_is_refused(tmp_path):
    sweep = tmp_path / "k.toml"
    sweep.write_text(KILL_SWEEP.format(n=4))
    out = tmp_path / "k.h5"
    spec = rtobjax.load_sweep(sweep)
    rtobjax.run_sweep(spec, out, chunks=[0, 1], finalize=False)  # an "interrupted" run
    sweep.write_text(KILL_SWEEP.format(n=5))
    code, _, err = run_cli("sweep", str(sweep), "-o", str(out), "--resume", "--quiet")
    assert code == 2 and "different" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_bare_command_prints_help():
    code, out, err = run_cli()
    assert code == 0 and "Usage: rtobjax" in out and "sweep" in out and not err
