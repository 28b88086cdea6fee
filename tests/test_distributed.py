"""Multi-process sweeps on jax.distributed (two local CPU processes), merging
parts, and the merge's refusals."""

import os
import socket
import subprocess
import sys

import h5py
import numpy as np
import pytest

import rtobjax
from rtobjax.errors import InputError
from rtobjax.sweeping.store import merge_parts, run_sweep, scratch_dir, scratch_status

SWEEP = """
[sweep]
metrics = ["stability"]
chunk_size = 64
[params]
preset = "hard"
J = [0.00072, 0.0072]
K_p = [400, 1000]
g_d = {{ geomspace = [10, 10000, {n}] }}
g_r = {{ geomspace = [10, 10000, 16] }}
"""


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def same_atlas(a, b):
    with h5py.File(a) as f, h5py.File(b) as g:
        for k in rtobjax.METRICS:
            np.testing.assert_array_equal(f[k][()], g[k][()], err_msg=k)
        assert f.attrs["sweep_sha256"] == g.attrs["sweep_sha256"]


def test_two_processes_on_jax_distributed_equal_one(tmp_path):
    sweep = tmp_path / "s.toml"
    sweep.write_text(SWEEP.format(n=20))
    out = tmp_path / "d.h5"
    port = free_port()
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "rtobjax",
                "sweep",
                str(sweep),
                "-o",
                str(out),
                "--quiet",
                "--coordinator",
                f"127.0.0.1:{port}",
                "--num-processes",
                "2",
                "--process-id",
                str(i),
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    ref = tmp_path / "ref.h5"
    run_sweep(str(sweep), ref)
    same_atlas(out, ref)
    assert not list(tmp_path.glob("*.part"))


class Stop(Exception):
    pass


@pytest.mark.slow  # ~22 s; two processes on jax.distributed run by default
def test_parts_resume_and_merge_in_any_order(tmp_path):
    sweep = tmp_path / "s.toml"
    sweep.write_text(SWEEP.format(n=12))
    out = tmp_path / "m.h5"
    spec = rtobjax.load_sweep(sweep)
    run_sweep(spec, out, share=(1, 3))
    calls = []

    def interrupt(done, total):  # process 0 dies after a few chunks
        calls.append(done)
        if len(calls) > 3:
            raise Stop

    with pytest.raises(Stop):
        run_sweep(spec, out, share=(0, 3), progress=interrupt)
    st = {s["share"]: s for s in scratch_status(out)}
    assert 0 < st[(0, 3)]["done"] < st[(0, 3)]["total"] and st[(1, 3)]["done"] == st[(1, 3)]["total"]
    run_sweep(spec, out, share=(2, 3))
    parts = [scratch_dir(out, (i, 3)) for i in (2, 0, 1)]
    with pytest.raises(InputError, match="chunk .* is not done"):
        merge_parts(parts, out)
    assert not out.exists()
    run_sweep(spec, out, share=(0, 3), resume=True)  # the restarted process continues its share
    merge_parts(parts, out)
    ref = tmp_path / "ref.h5"
    run_sweep(spec, ref)
    same_atlas(out, ref)


def test_merge_refuses_missing_or_foreign_parts(tmp_path):
    a = tmp_path / "a.toml"
    a.write_text(SWEEP.format(n=6))
    b = tmp_path / "b.toml"
    b.write_text(SWEEP.format(n=6).replace("K_p = [400, 1000]", "K_p = [400, 2000]"))
    out = tmp_path / "x.h5"
    run_sweep(str(a), out, share=(0, 2))
    with pytest.raises(InputError, match="part of process 1 of 2 is missing"):
        merge_parts([scratch_dir(out, (0, 2))], out)
    other = tmp_path / "y.h5"
    run_sweep(str(b), other, share=(1, 2))
    with pytest.raises(InputError, match="from a different sweep"):
        merge_parts([scratch_dir(out, (0, 2)), scratch_dir(other, (1, 2))], out)
    with pytest.raises(InputError, match="not an rtobjax sweep part"):
        merge_parts([tmp_path], out)
    assert not out.exists() and scratch_dir(out, (0, 2)).exists()
