"""Adversarial tests of the sweep journal and the atlas reader (issue 19): a
disk that fills (RLIMIT_FSIZE, small tmpfs mounts), two runs on one output,
enormous sweeps, sweep files that must fail before anything is on disk,
damaged journals and hostile atlases. Every case asserts the exit code, one
error line naming the file / field / option, no traceback, and what is (or is
not) left on disk; every interrupted run then resumes to an atlas identical
(every dataset equal) to an uninterrupted one."""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import rtobjax
from rtobjax.cli.main import main
from rtobjax.errors import InputError
from rtobjax.sweeping import atlas as atlas_mod
from rtobjax.sweeping import store
from rtobjax.sweeping.store import merge_parts, run_sweep, scratch_dir

# 2 x 40 x 64 = 5120 points, 80 chunks, metrics of the routh group: a 107 kB
# journal and a ~164 kB atlas
SMALL = """
[sweep]
name = "adv"
metrics = ["routh"]
chunk_size = 64
[params]
J = [0.00072, 0.0072]
g_d = { geomspace = [10, 10000, 40] }
g_r = { geomspace = [10, 10000, 64] }
"""

# 2 x 160 x 256 = 81920 points, 640 chunks: a 1.6 MB journal, a ~1.3 MB atlas
MEDIUM = """
[sweep]
name = "adv-medium"
metrics = ["routh"]
chunk_size = 128
[params]
J = [0.00072, 0.0072]
g_d = { geomspace = [10, 10000, 160] }
g_r = { geomspace = [10, 10000, 256] }
"""

ROOT = os.geteuid() == 0 if hasattr(os, "geteuid") else False

# runs the CLI in a child with a file-size limit (the CLI ignores SIGXFSZ, so
# writes fail with EFBIG) and, optionally, the free-space check switched off
# (--no-space-check on sweep and merge)
CHILD = textwrap.dedent(
    """
    import resource, sys
    limit, check = int(sys.argv[1]), sys.argv[2] == "1"
    if limit > 0:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    args = sys.argv[3:]
    if not check and args and args[0] in ("sweep", "merge"):
        args = args + ["--no-space-check"]
    from rtobjax.cli.main import main
    main(args)
    """
)

# runs the API in a child (a multi-process share), printing an InputError as the CLI does
CHILD_API = textwrap.dedent(
    """
    import json, sys
    from rtobjax.errors import InputError
    from rtobjax.sweeping.store import run_sweep
    kw = json.loads(sys.argv[3])
    kw["share"] = tuple(kw["share"]) if kw.get("share") else None
    try:
        run_sweep(sys.argv[1], sys.argv[2], check_space=False, **kw)
    except InputError as e:
        print(f"rtobjax: error: {e}", file=sys.stderr)
        sys.exit(2)
    """
)


def run_cli(*args):
    """Run the CLI in-process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main([str(a) for a in args])
        except SystemExit as e:
            code = e.code or 0
    return code, out.getvalue(), err.getvalue()


def child(*args, limit=0, check=True, env=None):
    """Run the CLI in a child process: (exit code, stdout, stderr)."""
    r = subprocess.run(
        [sys.executable, "-c", CHILD, str(limit), "1" if check else "0", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    return r.returncode, r.stdout, r.stderr


def error_line(err: str, *names) -> str:
    """The one error line of ``err`` (warnings, each one line, may precede it):
    no traceback, every line ``rtobjax: ...``, and it names ``names``."""
    assert "Traceback" not in err and "Exception ignored" not in err, err
    lines = err.strip().splitlines()
    assert lines and all(ln.startswith("rtobjax: ") for ln in lines), err
    errors = [ln for ln in lines if ln.startswith("rtobjax: error: ")]
    assert len(errors) == 1 and errors[0] == lines[-1], err
    for n in names:
        assert str(n) in errors[0], (n, errors[0])
    return errors[0]


def only_error(err: str, *names) -> str:
    """Exactly one line on stderr, the error."""
    line = error_line(err, *names)
    assert len(err.strip().splitlines()) == 1, err
    return line


def same_datasets(a, b):
    """Every dataset of the two HDF5 files (groups included) is equal."""
    with h5py.File(a) as f, h5py.File(b) as g:
        names_f, names_g = [], []
        f.visititems(lambda n, o: names_f.append(n) if isinstance(o, h5py.Dataset) else None)
        g.visititems(lambda n, o: names_g.append(n) if isinstance(o, h5py.Dataset) else None)
        assert sorted(names_f) == sorted(names_g)
        for n in names_f:
            np.testing.assert_array_equal(f[n][()], g[n][()], err_msg=n)
        assert f.attrs["sweep_sha256"] == g.attrs["sweep_sha256"]


def litter(folder: Path, keep=()) -> list[str]:
    """What is in ``folder`` besides ``keep`` (hidden files included)."""
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


@pytest.fixture(scope="module")
def refs(tmp_path_factory):
    """Uninterrupted atlases of SMALL and MEDIUM, and their sweep files."""
    d = tmp_path_factory.mktemp("refs")
    out = {}
    for name, text in (("small", SMALL), ("medium", MEDIUM)):
        sw = d / f"{name}.toml"
        sw.write_text(text)
        out[name] = sw
    run_sweep(out["small"], d / "small.h5")
    out["small_h5"] = d / "small.h5"
    return out


def medium_ref(refs):
    p = refs["medium"].with_suffix(".h5")
    if not p.exists():
        run_sweep(refs["medium"], p)
    return p


@pytest.fixture
def sweep_file(tmp_path, refs):
    p = tmp_path / "s.toml"
    p.write_text(SMALL)
    return p


# -- 1. a disk that fills -------------------------------------------------------------

# journal files: f1.raw and routh_c1.raw are 40960 bytes, the atlas ~164 kB
RLIMITS = [
    (20_000, "journal"),  # below one journal file: refused when the journal is created
    (60_000, "atlas"),  # the journal fits, the streamed atlas does not
    (150_000, "atlas"),  # the atlas nearly fits
]


@pytest.mark.parametrize("limit,where", RLIMITS)
def test_file_size_limit_then_resume_is_identical(tmp_path, refs, sweep_file, limit, where):
    out = tmp_path / "a.h5"
    code, _, err = child("sweep", sweep_file, "-o", out, "--quiet", limit=limit, check=False)
    line = error_line(err, "no space left", "File too large")
    assert code == 2
    part = tmp_path / "a.h5.part"
    if where == "journal":
        assert "a.h5.part/" in line and ".raw" in line
        assert litter(tmp_path) == ["s.toml"]  # nothing left: no journal to resume
    else:
        # the journal is complete (allocated up front), the atlas could not be written
        assert litter(tmp_path) == ["a.h5.part", "s.toml"]
        st = store.journal_status(part, verify=True)
        assert st["done"] == st["total"] == 80 and st["damaged"] == 0
        code, text, _ = run_cli("info", out)
        assert code == 0 and "80/80 chunks done" in text
    code, _, err = run_cli("sweep", sweep_file, "-o", out, "--quiet", "--resume")
    assert code == 0, err
    same_datasets(out, refs["small_h5"])
    assert litter(tmp_path) == ["a.h5", "s.toml"]


def test_file_size_limit_refused_up_front(tmp_path, sweep_file):
    out = tmp_path / "a.h5"
    code, _, err = child("sweep", sweep_file, "-o", out, "--quiet", limit=100_000)
    only_error(err, "--output", out, "file-size limit", "--no-space-check")
    assert code == 2 and litter(tmp_path) == ["s.toml"]


def test_short_writes_are_completed(tmp_path, sweep_file, refs, monkeypatch):
    """os.pwrite may write fewer bytes than asked: the journal loops until all are written."""
    real = os.pwrite

    def short(fd, data, offset):
        mv = memoryview(data).cast("B")
        return real(fd, mv[: max(1, len(mv) // 3)], offset)

    monkeypatch.setattr(os, "pwrite", short)
    out = tmp_path / "a.h5"
    run_sweep(sweep_file, out, chunks=list(range(80)), finalize=False)
    monkeypatch.setattr(os, "pwrite", real)
    st = store.journal_status(scratch_dir(out), verify=True)
    assert st["done"] == 80 and st["damaged"] == 0
    run_sweep(sweep_file, out, resume=True)
    same_datasets(out, refs["small_h5"])


@pytest.mark.parametrize("fail", ["pwrite", "pwrite0", "fdatasync"])
def test_write_failure_marks_nothing_done(tmp_path, sweep_file, refs, monkeypatch, fail):
    """A write that fails (ENOSPC from pwrite, a pwrite of 0 bytes, or a
    deferred error reported by fdatasync, as on NFS) is one InputError naming
    the journal file; no chunk whose data was not fully written is done, and
    every done chunk verifies, so --resume completes the atlas."""
    out = tmp_path / "a.h5"
    part = scratch_dir(out)
    real_pwrite, real_sync = os.pwrite, os.fdatasync
    calls = {"n": 0}

    def pwrite(fd, data, offset):
        calls["n"] += 1
        if calls["n"] > 40 and os.readlink(f"/proc/self/fd/{fd}").endswith("f1.raw"):
            if fail == "pwrite0":
                return 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_pwrite(fd, data, offset)

    def fdatasync(fd):
        calls["n"] += 1
        if calls["n"] > 12 and os.readlink(f"/proc/self/fd/{fd}").endswith(".raw"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_sync(fd)

    monkeypatch.setattr(store, "SYNC_SECONDS", 0.0)  # a sync after every chunk
    if fail == "fdatasync":
        monkeypatch.setattr(os, "fdatasync", fdatasync)
    else:
        monkeypatch.setattr(os, "pwrite", pwrite)
    with pytest.raises(InputError, match="no space left") as e:
        run_sweep(sweep_file, out)
    assert ".raw" in str(e.value) and len(str(e.value).splitlines()) == 1
    monkeypatch.setattr(os, "pwrite", real_pwrite)
    monkeypatch.setattr(os, "fdatasync", real_sync)
    st = store.journal_status(part, verify=True)
    assert st["damaged"] == 0 and 0 < st["done"] < 80  # what is done is verified, the rest is not done
    assert not out.exists()
    run_sweep(sweep_file, out, resume=True)
    same_datasets(out, refs["small_h5"])


def _mount(path: Path, size: str):
    path.mkdir(exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {r.stderr.decode().strip()}")


@contextlib.contextmanager
def tmpfs(path: Path, size: str):
    if not ROOT:
        pytest.skip("mounting a small tmpfs needs root (the RLIMIT_FSIZE cases run anyway)")
    _mount(path, size)
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _tmpfs_case(tmp_path, refs, size, text_key, ref_path):
    mnt = tmp_path / "mnt"
    with tmpfs(mnt, size):
        sw = mnt / "s.toml"
        shutil.copy(refs[text_key], sw)
        out = mnt / "a.h5"
        code, _, err = child("sweep", sw, "-o", out, "--quiet", check=False)
        if code == 0:  # it fitted: it must be right
            same_datasets(out, ref_path)
            return "fitted"
        assert code == 2
        error_line(err, "no space left", str(mnt))
        left = litter(mnt)
        assert left in (["s.toml"], ["a.h5.part", "s.toml"]), left
        if left == ["a.h5.part", "s.toml"]:
            st = store.journal_status(mnt / "a.h5.part", verify=True)
            assert st["damaged"] == 0
        subprocess.run(["mount", "-o", "remount,size=64m", str(mnt)], check=True)
        code, _, err = run_cli("sweep", sw, "-o", out, "--quiet", "--resume")
        assert code == 0, err
        same_datasets(out, ref_path)
        assert litter(mnt) == ["a.h5", "s.toml"]
        return "resumed"


def test_tmpfs_full_then_resume(tmp_path, refs):
    assert _tmpfs_case(tmp_path, refs, "2m", "medium", medium_ref(refs)) == "resumed"


@pytest.mark.slow
@pytest.mark.parametrize("size", ["700k", "1m", "1500k", "2500k", "3m"])
def test_tmpfs_full_at_several_sizes_then_resume(tmp_path, refs, size):
    _tmpfs_case(tmp_path, refs, size, "medium", medium_ref(refs))


def test_read_only_output_folder(tmp_path, sweep_file):
    mnt = tmp_path / "mnt"
    with tmpfs(mnt, "1m"):
        subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
        code, _, err = run_cli("sweep", sweep_file, "-o", mnt / "a.h5", "--quiet")
        only_error(err, "--output", "a.h5", "Read-only file system")  # checked before the journal
        assert code == 2 and litter(mnt) == []


def test_tmpfs_too_small_is_refused_up_front(tmp_path, refs):
    mnt = tmp_path / "mnt"
    with tmpfs(mnt, "700k"):
        sw = mnt / "s.toml"
        shutil.copy(refs["medium"], sw)
        code, _, err = run_cli("sweep", sw, "-o", mnt / "a.h5", "--quiet")
        only_error(err, "--output", "not enough free space", str(mnt), "--no-space-check")
        assert code == 2 and litter(mnt) == ["s.toml"]


def test_tmpfs_full_in_a_multi_process_share(tmp_path, refs):
    """A part's journal is sparse (not allocated up front): the disk fills
    while chunks are written; the part resumes, the merge equals one run."""
    mnt = tmp_path / "mnt"
    with tmpfs(mnt, "1200k"):
        sw = mnt / "s.toml"
        shutil.copy(refs["medium"], sw)
        out = mnt / "a.h5"
        filler = mnt / "filler"
        filler.write_bytes(b"\0" * 600_000)
        r = subprocess.run(
            [sys.executable, "-c", CHILD_API, str(sw), str(out), json.dumps({"share": [0, 2]})],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 2
        error_line(r.stderr, "no space left", "a.h5.p0of2.part/")
        p0 = scratch_dir(out, (0, 2))
        st = store.journal_status(p0, verify=True)
        assert st["damaged"] == 0 and st["done"] < st["total"]
        filler.unlink()
        subprocess.run(["mount", "-o", "remount,size=64m", str(mnt)], check=True)
        run_sweep(sw, out, share=(0, 2), resume=True)
        run_sweep(sw, out, share=(1, 2))
        merge_parts([p0, scratch_dir(out, (1, 2))], out)
        same_datasets(out, medium_ref(refs))
        assert litter(mnt) == ["a.h5", "s.toml"]


# -- checksums ----------------------------------------------------------------------


def _interrupted(sweep_file, out, chunks=range(0, 80, 2)):
    run_sweep(sweep_file, out, chunks=list(chunks), finalize=False)
    return scratch_dir(out)


def _flip(f: Path, at: int):
    b = bytearray(f.read_bytes())
    b[at] ^= 0xFF
    f.write_bytes(bytes(b))


def test_damaged_chunk_is_not_counted_and_is_recomputed(tmp_path, sweep_file, refs):
    out = tmp_path / "a.h5"
    part = _interrupted(sweep_file, out)
    _flip(part / "f1.raw", 8 * 64 * 2 + 5)  # inside chunk 2 (done)
    (part / "done.u8").write_bytes(b"\x01" * 80)  # every chunk claims done: 40 hold only zeros
    code, text, _ = run_cli("info", out)
    assert code == 0 and "39/80 chunks done" in text
    assert store.journal_status(part, verify=True)["damaged"] == 41
    code, _, err = run_cli("sweep", sweep_file, "-o", out, "--quiet", "--resume")
    assert code == 0 and "41 journaled chunk(s) failed their checksum" in err and str(part) in err
    same_datasets(out, refs["small_h5"])


def test_merge_refuses_a_part_with_a_damaged_chunk(tmp_path, sweep_file, refs):
    out = tmp_path / "m.h5"
    for i in range(2):
        run_sweep(sweep_file, out, share=(i, 2))
    parts = [scratch_dir(out, (i, 2)) for i in range(2)]
    _flip(parts[1] / "stable.raw", 64 * 3 + 1)  # chunk 3, process 1's
    code, _, err = run_cli("merge", *parts, "-o", out)
    only_error(err, parts[1], "chunk 3", "checksum", "nothing merged")
    assert code == 2 and not out.exists() and all(p.exists() for p in parts)
    run_sweep(sweep_file, out, share=(1, 2), resume=True)  # recomputes chunk 3
    assert run_cli("merge", *parts, "-o", out)[0] == 0
    same_datasets(out, refs["small_h5"])


# -- 2. two runs on one output ---------------------------------------------------------

HOLDER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from rtobjax.sweeping.store import _lock_journal
    fd, _ = _lock_journal(Path(sys.argv[1]), Path(sys.argv[2]))
    print("locked", flush=True)
    time.sleep(600)
    """
)


def test_second_run_on_a_live_output_is_refused(tmp_path, sweep_file, refs):
    """A process holds the journal (as a running sweep does): every second run
    is refused; once it is killed (-9) the lock is gone and --resume works."""
    out = tmp_path / "a.h5"
    part = _interrupted(sweep_file, out)
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(part), str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = sorted(p.name for p in part.iterdir())
        for flags in ([], ["--force"], ["--resume"]):
            code, _, err = run_cli("sweep", sweep_file, "-o", out, "--quiet", *flags)
            line = only_error(err, "--output", out, "another rtobjax run", f"pid {holder.pid}")
            assert code == 2, (flags, line)
            assert sorted(p.name for p in part.iterdir()) == before and not out.exists()
        code, _, err = run_cli("merge", part, "-o", tmp_path / "m.h5")
        assert code == 2 and not (tmp_path / "m.h5").exists()
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    code, _, err = run_cli("sweep", sweep_file, "-o", out, "--quiet", "--resume")
    assert code == 0, err
    same_datasets(out, refs["small_h5"])
    assert litter(tmp_path) == ["a.h5", "s.toml"]


@pytest.mark.slow
def test_two_live_sweeps_one_wins(tmp_path, refs):
    """Two real sweeps started at once on one output (--force): one is refused
    with one line, the other writes an atlas equal to an uninterrupted one."""
    sw = tmp_path / "m.toml"
    shutil.copy(refs["medium"], sw)
    out = tmp_path / "a.h5"
    cmd = [sys.executable, "-m", "rtobjax", "sweep", str(sw), "-o", str(out), "--quiet", "--force"]
    procs = [subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    res = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(c for c, _ in res)
    assert codes == [0, 2], res
    err = next(e for c, e in res if c == 2)
    only_error(err, "another rtobjax run")
    same_datasets(out, medium_ref(refs))
    assert litter(tmp_path) == ["a.h5", "m.toml"]


def test_lock_is_released_when_the_run_fails(tmp_path, sweep_file):
    out = tmp_path / "a.h5"
    _interrupted(sweep_file, out)

    class Stop(Exception):
        pass

    def stop(done, total):
        raise Stop

    with pytest.raises(Stop):
        run_sweep(sweep_file, out, resume=True, progress=stop)
    code, _, err = run_cli("sweep", sweep_file, "-o", out, "--quiet", "--resume")
    assert code == 0, err


# -- 4. enormous sweeps ------------------------------------------------------------------

HUGE = [
    # (params, field, words)
    ("g_d = { geomspace = [1, 3000, 1000000000000] }", "params.g_d.geomspace", "largest axis"),
    ("g_d = { linspace = [1, 3000, 3000000000] }", "params.g_d.linspace", "int32"),
    (
        "J = { geomspace = [0.001, 0.01, 2000000] }\nK_p = { geomspace = [1, 10, 2000000] }\n"
        "g_d = { geomspace = [1, 10, 2000000] }\ng_r = { geomspace = [1, 10, 2000000] }",
        "params",
        "index range",
    ),
]


@pytest.mark.parametrize("params,field,words", HUGE)
def test_enormous_sweep_refused_at_parse_time(tmp_path, params, field, words):
    sw = tmp_path / "h.toml"
    sw.write_text(f'[sweep]\nmetrics = ["routh"]\n[params]\n{params}\n')
    code, _, err = run_cli("sweep", sw, "-o", tmp_path / "a.h5", "--quiet")
    only_error(err, sw, field, words)
    assert code == 2 and litter(tmp_path) == ["h.toml"]


@pytest.mark.parametrize(
    "params",
    [
        # 1e12 points: a 20 TB journal
        "J = { geomspace = [0.001, 0.01, 1000] }\ng_d = { geomspace = [1, 3000, 1000] }\n"
        "g_r = { geomspace = [1, 3000, 1000000] }",
        # 1e15 points
        "J = { geomspace = [0.001, 0.01, 100000] }\ng_d = { geomspace = [1, 3000, 100000] }\n"
        "g_r = { geomspace = [1, 3000, 100000] }",
    ],
)
def test_sweep_larger_than_the_disk_refused_up_front(tmp_path, params):
    sw = tmp_path / "h.toml"
    sw.write_text(f'[sweep]\nmetrics = ["routh"]\n[params]\n{params}\n')
    t0 = time.perf_counter()
    code, _, err = run_cli("sweep", sw, "-o", tmp_path / "a.h5", "--quiet")
    only_error(err, "--output", "not enough free space", "--no-space-check")
    assert code == 2 and litter(tmp_path) == ["h.toml"]
    assert time.perf_counter() - t0 < 30


def test_estimate_is_close_to_the_atlas(refs):
    spec = rtobjax.load_sweep(refs["small"])
    est = store.estimate_bytes(spec)
    assert est["journal"] >= spec.size * 20
    assert 0.5 < os.path.getsize(refs["small_h5"]) / est["atlas"] < 1.5


# -- 5. sweep files: checked before anything is on disk ---------------------------------

P = "[params]\ng_d = [10, 100]\n"
PT = "[params]\ng_d = [10, 100]\nT_s = 1e-3\n"
TIME = '[sweep]\nmetrics = ["time"]\n' + P + "[options.time]\n"
BAD_FILES = [
    ('[sweep]\nname = "a\\u0000b"\n' + P, "sweep.name", "control characters"),
    ('[sweep]\nname = "a\\u001b]0;pwned\\u0007"\n' + P, "sweep.name", "control characters"),
    ('[sweep]\nname = "tab\\there"\n' + P, "sweep.name", "control characters"),
    ('[sweep]\ndescription = "nul\\u0000"\n' + P, "sweep.description", "control characters"),
    ('[sweep]\ndescription = "bell\\u0007"\n' + P, "sweep.description", "control characters"),
    ('[sweep]\nmetrics = ["time", "time_digital"]\n' + PT, "sweep.metrics", "'time' and 'time_digital'"),
    (TIME + "t_end = -1\n", "options.time.t_end", "> 0"),
    (TIME + "t_end = nan\n", "options.time.t_end", "finite"),
    (TIME + "n_steps = 3\n", "options.time.n_steps", ">= 10"),
    (TIME + "amplitude = inf\n", "options.time.amplitude", "finite"),
    (TIME + "i_max = -1\n", "options.time.i_max", "> 0"),
    (TIME + "contact = 1\n", "options.time.contact", "true or false"),
    (TIME + 'shape = "saw"\n', "options.time.shape", "saw"),
    (TIME + "t0 = nan\n", "options.time.t0", "finite"),
    ('[sweep]\nmetrics = ["time"]\n' + P + '[options.digital]\nmethod = "zoh"\n', "options.digital", "not compute"),
    ('[sweep]\nmetrics = ["digital"]\n' + PT + "[options.digital]\nmethod = 3\n", "options.digital.method", "string"),
    ('[sweep]\nmetrics = ["digital"]\n' + PT + "[options.digital]\nfoo = 1\n", "options.digital.foo", "unknown"),
    ('[sweep]\nmetrics = ["time_digital"]\n[params]\ng_d = [10, 100]\nT_s = 0.5\n', "params.T_s", "too large"),
    (P + "[trajectories]\npoints = [{ g_d = 10 }]\nn_steps = 5\n", "trajectories.n_steps", ">= 10"),
    (P + "[trajectories]\npoints = [{ g_d = 10 }]\nn_steps = 1000000000\n", "trajectories.n_steps", "GB"),
    (P + "[trajectories]\npoints = [{ g_d = 1e6 }]\n", "trajectories.points[0].g_d", "outside"),
    (P + "[trajectories]\npoints = [{ g_d = 10 }]\nt_end = 0\n", "trajectories.t_end", "> 0"),
]


@pytest.mark.parametrize("text,field,words", BAD_FILES)
def test_bad_sweep_file_leaves_nothing(tmp_path, text, field, words):
    sw = tmp_path / "bad.toml"
    sw.write_text(text)
    code, _, err = run_cli("sweep", sw, "-o", tmp_path / "out.h5", "--quiet")
    only_error(err, sw, field, words)
    assert code == 2 and litter(tmp_path) == ["bad.toml"]


# -- 7. damaged journals -------------------------------------------------------------------


def _meta_edit(**kw):
    def edit(p):
        m = json.loads((p / "meta.json").read_text())
        m.update(kw)
        (p / "meta.json").write_text(json.dumps(m))

    return edit


def _meta_drop(key):
    def edit(p):
        m = json.loads((p / "meta.json").read_text())
        del m[key]
        (p / "meta.json").write_text(json.dumps(m))

    return edit


DAMAGE = [
    ("truncated raw", lambda p: os.truncate(p / "f1.raw", 1000), "f1.raw", "1000 bytes"),
    ("empty raw", lambda p: os.truncate(p / "stable.raw", 0), "stable.raw", "0 bytes"),
    ("missing raw", lambda p: (p / "valid.raw").unlink(), "valid.raw", "missing"),
    ("empty done", lambda p: os.truncate(p / "done.u8", 0), "done.u8", "0 bytes"),
    ("long done", lambda p: (p / "done.u8").write_bytes(b"\1" * 81), "done.u8", "81 bytes"),
    ("missing crc", lambda p: (p / "crc.u32").unlink(), "crc.u32", "missing"),
    ("bad tag", _meta_edit(tag="x/y"), "meta.json", "tag"),
    ("tag out of range", _meta_edit(tag="3/2"), "meta.json", "tag"),
    ("tag not a string", _meta_edit(tag=7), "meta.json", "tag"),
    ("meta not JSON", lambda p: (p / "meta.json").write_text("{oops"), "meta.json", "not valid JSON"),
    ("meta a list", lambda p: (p / "meta.json").write_text("[1, 2]"), "meta.json", "JSON object"),
    ("meta binary", lambda p: (p / "meta.json").write_bytes(b"\xff\xfe\x00"), "meta.json", "JSON"),
    ("meta empty", lambda p: (p / "meta.json").write_text(""), "meta.json", "not valid JSON"),
    ("no meta", lambda p: (p / "meta.json").unlink(), "a.h5.part", "incomplete journal"),
    ("old format", _meta_edit(version=1), "meta.json", "older rtobjax"),
    ("future format", _meta_edit(version=99), "meta.json", "format"),
    ("no sweep text", _meta_drop("sweep_text"), "meta.json", "sweep_text"),
    ("shape strings", _meta_edit(shape=["2", "40", "64"]), "meta.json", "shape"),
    ("shape negative", _meta_edit(shape=[-2, 40, 64]), "meta.json", "shape"),
    ("chunk_shape bad", _meta_edit(chunk_shape=[2, 3, 64]), "meta.json", "chunk_shape"),
    ("metrics a list", _meta_edit(metrics=["f1"]), "meta.json", "metrics"),
    ("metric path", _meta_edit(metrics={"../x": "<f8"}), "meta.json", "metric"),
    ("metric dtype", _meta_edit(metrics={"f1": "<U8"}), "meta.json", "dtype"),
    ("sha mismatch", _meta_edit(sweep_sha256="0" * 64), "meta.json", "sweep_sha256"),
]


@pytest.fixture(scope="module")
def base_journal(tmp_path_factory, refs):
    d = tmp_path_factory.mktemp("journal")
    sw = d / "s.toml"
    sw.write_text(SMALL)
    _interrupted(sw, d / "a.h5")
    return d / "a.h5.part"


@pytest.mark.parametrize("name,damage,where,words", DAMAGE, ids=[d[0] for d in DAMAGE])
def test_damaged_journal_one_line_in_resume_and_info(tmp_path, sweep_file, base_journal, name, damage, where, words):
    out = tmp_path / "a.h5"
    part = tmp_path / "a.h5.part"
    shutil.copytree(base_journal, part)
    damage(part)

    def files():
        return {p.name: p.read_bytes() for p in part.iterdir() if p.name != "lock"}

    before = files()
    for cmd in (("sweep", sweep_file, "-o", out, "--quiet", "--resume"), ("info", out)):
        code, stdout, err = run_cli(*cmd)
        assert code == 2, (cmd, stdout, err)
        only_error(err, where, words)
        assert not out.exists()
        assert files() == before  # the journal is left as it was
    code, _, err = run_cli("sweep", sweep_file, "-o", out, "--quiet")
    assert code == 2 and "--resume or --force" in only_error(err, "--output")
    if name in ("truncated raw", "bad tag", "meta not JSON"):  # --force starts over
        code, _, err = run_cli("sweep", sweep_file, "-o", out, "--quiet", "--force")
        assert code == 0, err
        assert litter(tmp_path) == ["a.h5", "s.toml"]


MERGE_DAMAGE = DAMAGE


@pytest.fixture(scope="module")
def base_parts(tmp_path_factory, refs):
    d = tmp_path_factory.mktemp("parts")
    sw = d / "s.toml"
    sw.write_text(SMALL)
    for i in range(2):
        run_sweep(sw, d / "a.h5", share=(i, 2))
    return [scratch_dir(d / "a.h5", (i, 2)) for i in range(2)]


@pytest.mark.parametrize("name,damage,where,words", MERGE_DAMAGE, ids=[d[0] for d in MERGE_DAMAGE])
def test_damaged_part_one_line_in_merge(tmp_path, base_parts, name, damage, where, words):
    parts = []
    for p in base_parts:
        q = tmp_path / p.name
        shutil.copytree(p, q)
        parts.append(q)
    damage(parts[1])
    out = tmp_path / "a.h5"
    code, _, err = run_cli("merge", *parts, "-o", out)
    assert code == 2, err
    words = "tag" if name == "bad tag" else words
    only_error(err, parts[1].name, words if where != "a.h5.part" else "")
    assert not out.exists() and all(p.exists() for p in parts)


# -- 7. hostile atlases ----------------------------------------------------------------------


def _set_attr(name, value):
    def edit(f):
        f.attrs[name] = value

    return edit


def _replace(name, data, **kw):
    def edit(f):
        attrs = dict(f[name].attrs) if name in f else {}
        if name in f:
            del f[name]
        d = f.create_dataset(name, data=data, **kw)
        for k, v in attrs.items():
            if k not in ("DIMENSION_LIST", "REFERENCE_LIST", "CLASS", "NAME"):
                d.attrs[k] = v

    return edit


def _bomb(f):
    """Axes of 2e5 values and a 2e5 x 2e5 metric that is never written."""
    for k in list(f):
        del f[k]
    f.attrs["dims"] = json.dumps(["a", "b"])
    f.attrs["fixed_params"] = "{}"
    f["a"] = np.arange(1, 200_001, dtype=float)
    f["b"] = np.arange(1, 200_001, dtype=float)
    f.create_dataset("stable", shape=(200_000, 200_000), dtype="u1", chunks=(1000, 1000), compression="gzip")


def _unwritten_chunk(f):
    d = f["f1"]
    shape, chunks = d.shape, d.chunks
    attrs = dict(d.attrs)
    del f["f1"]
    g = f.create_dataset("f1", shape=shape, dtype="f8", chunks=chunks, compression="gzip")
    g[0:1] = 1.0  # only the first chunks
    for k, v in attrs.items():
        if k not in ("DIMENSION_LIST",):
            g.attrs[k] = v


ATLAS_DAMAGE = [
    ("axis 2-D", _replace("g_d", np.ones((40, 2))), "axis 'g_d'", "1-D"),
    ("axis empty", _replace("g_d", np.zeros(0)), "axis 'g_d'", "non-empty"),
    ("axis strings", _replace("g_d", np.array([b"a"] * 40)), "axis 'g_d'", "numbers"),
    ("axis nan", _replace("g_d", np.full(40, np.nan)), "axis 'g_d'", "finite"),
    ("axis decreasing", _replace("g_d", np.arange(40, 0, -1.0)), "axis 'g_d'", "increasing"),
    ("axis a group", lambda f: (f.__delitem__("g_r"), f.create_group("g_r")), "axis 'g_r'", "not a dataset"),
    ("axis missing", lambda f: f.__delitem__("g_r"), "'g_r'", "missing"),
    ("dims not JSON", _set_attr("dims", "[oops"), "'dims'", "JSON"),
    ("dims a dict", _set_attr("dims", '{"a": 1}'), "'dims'", "list"),
    ("dims ints", _set_attr("dims", "[1, 2]"), "'dims'", "names"),
    ("dims empty", _set_attr("dims", "[]"), "'dims'", "non-empty"),
    ("dims twice", _set_attr("dims", '["J", "J", "g_d"]'), "'dims'", "distinct"),
    ("dims an int", _set_attr("dims", 3), "'dims'", "JSON"),
    ("fixed nested", _set_attr("fixed_params", '{"K_p": {"a": 1}}'), "fixed_params['K_p']", "number"),
    ("fixed string", _set_attr("fixed_params", '{"K_p": "400"}'), "fixed_params['K_p']", "number"),
    ("fixed bool", _set_attr("fixed_params", '{"K_p": true}'), "fixed_params['K_p']", "number"),
    ("fixed nan", _set_attr("fixed_params", '{"K_p": NaN}'), "fixed_params['K_p']", "finite"),
    ("fixed a list", _set_attr("fixed_params", "[400]"), "'fixed_params'", "object"),
    ("fixed not JSON", _set_attr("fixed_params", "{"), "'fixed_params'", "JSON"),
    ("units a list", _set_attr("units", "[1]"), "'units'", "object"),
    ("units numbers", _set_attr("units", '{"J": 1}'), "'units'", "strings"),
    ("groups a dict", _set_attr("metric_groups", "{}"), "'metric_groups'", "list"),
    ("format string", _set_attr("rtobjax_atlas", "one"), "'rtobjax_atlas'", "integer"),
    ("format newer", _set_attr("rtobjax_atlas", 99), "format 99", "newer"),
    ("format zero", _set_attr("rtobjax_atlas", 0), "'rtobjax_atlas'", "version"),
    ("name an int", _set_attr("sweep_name", 5), "'sweep_name'", "string"),
    ("loop an array", _set_attr("loop", np.arange(3)), "'loop'", "string"),
    ("metric shape", _replace("f1", np.zeros((2, 40))), "metric 'f1'", "shape"),
    ("metric strings", _replace("f1", np.full((2, 40, 64), b"x")), "metric 'f1'", "dtype"),
    ("metric compound", _replace("f1", np.zeros((2, 40, 64), dtype=[("a", "f8")])), "metric 'f1'", "dtype"),
    ("metric kind", lambda f: f["stable"].attrs.__setitem__("rtobjax_kind", "colour"), "'stable'", "rtobjax_kind"),
    ("metric unwritten", _unwritten_chunk, "metric 'f1'", "incomplete"),
    ("bomb", _bomb, "'stable'", "incomplete"),
]


@pytest.mark.parametrize("name,damage,where,words", ATLAS_DAMAGE, ids=[d[0] for d in ATLAS_DAMAGE])
def test_hostile_atlas_one_line(tmp_path, refs, name, damage, where, words):
    p = tmp_path / "x.h5"
    shutil.copy(refs["small_h5"], p)
    with h5py.File(p, "r+") as f:
        damage(f)
    with pytest.raises(InputError) as e:
        rtobjax.open_atlas(p)
    msg = str(e.value)
    assert str(p) in msg and where in msg and words in msg and len(msg.splitlines()) == 1, msg
    code, stdout, err = run_cli("info", p)
    only_error(err, p, where)
    assert code == 2 and not stdout


def _patch_filter(src: Path, dst: Path):
    """An atlas whose f1 is compressed with a filter this HDF5 does not have
    (lzf written, then its id patched to 32099)."""
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        d = f["f1"]
        data, attrs = d[()], {k: v for k, v in d.attrs.items() if k != "DIMENSION_LIST"}
        del f["f1"]
        g = f.create_dataset("f1", data=data, chunks=d.chunks, compression="lzf")
        for k, v in attrs.items():
            g.attrs[k] = v
    b = bytearray(dst.read_bytes())
    i = b.find(b"lzf\x00")
    assert i > 0 and b[i - 8 : i - 6] == (32000).to_bytes(2, "little")
    b[i - 8 : i - 6] = (32099).to_bytes(2, "little")
    dst.write_bytes(bytes(b))


def _corrupt_chunks(src: Path, dst: Path):
    """An atlas whose compressed metric chunks are overwritten with garbage."""
    shutil.copy(src, dst)
    offs = []
    with h5py.File(dst) as f:
        for k in ("f1", "stable", "stable_paper", "valid", "marginal", "routh_c1"):
            d = f[k]
            info = [d.id.get_chunk_info(i) for i in range(d.id.get_num_chunks())]
            offs += [(c.byte_offset, c.size) for c in info]
    b = bytearray(dst.read_bytes())
    for o, n in offs:
        b[o : o + n] = b"\x55" * n
    dst.write_bytes(bytes(b))


def test_unknown_filter_and_corrupt_chunks(tmp_path, refs):
    p = tmp_path / "filter.h5"
    _patch_filter(refs["small_h5"], p)
    with pytest.raises(InputError, match="filter 32099"):
        rtobjax.open_atlas(p)
    code, _, err = run_cli("info", p)
    assert code == 2
    only_error(err, p, "'f1'", "filter 32099")
    q = tmp_path / "chunks.h5"
    _corrupt_chunks(refs["small_h5"], q)
    with rtobjax.open_atlas(q) as a:  # opens: the damage is in the data
        with pytest.raises(InputError, match="cannot read 'f1'"):
            a["f1"]
        with pytest.raises(InputError, match="cannot read 'f1'"):
            a.dataset("f1")[0, :, :]
        assert a.dataset("f1").shape == (2, 40, 64)
    code, _, err = run_cli("info", q)
    assert code == 2
    only_error(err, q, "cannot read")
    for bad, what in ((q, "cannot read"), (p, "filter 32099")):
        png = tmp_path / "x.png"
        code, _, err = run_cli("plot", bad, "-m", "f1", "-o", png)
        assert code == 2 and not png.exists()
        only_error(err, bad, what)


@pytest.mark.parametrize(
    "content,words",
    [
        (b"", "not a readable HDF5 file"),
        (b"\x89HDF\r\n\x1a\n" + b"\0" * 100, "not a readable HDF5 file"),
        (os.urandom(4096), "not a readable HDF5 file"),
        ("half", "not a readable HDF5 file"),
    ],
    ids=["empty", "signature only", "random", "truncated"],
)
def test_not_an_atlas(tmp_path, refs, content, words):
    p = tmp_path / "x.h5"
    if content == "half":
        b = refs["small_h5"].read_bytes()
        p.write_bytes(b[: len(b) // 2])
    else:
        p.write_bytes(content)
    code, stdout, err = run_cli("info", p)
    only_error(err, p)
    assert code == 2 and not stdout
    code, _, err = run_cli("info", tmp_path)  # a folder
    assert code == 2
    only_error(err, tmp_path)


def test_metric_larger_than_memory_is_not_read(refs, monkeypatch):
    monkeypatch.setattr(atlas_mod, "_memory_limit", lambda: 1000)
    with rtobjax.open_atlas(refs["small_h5"]) as a:
        with pytest.raises(InputError, match="more than the memory available.*Atlas.dataset"):
            a["f1"]
        assert a.dataset("f1")[0, 0, :4].shape == (4,)  # slices still read


# -- 10. litter of killed runs ---------------------------------------------------------------


def test_stale_temporary_atlas_of_a_dead_process_is_removed(tmp_path, sweep_file, refs):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    out = tmp_path / "a.h5"
    stale = tmp_path / f".a.h5.{pid}.tmp"
    stale.write_bytes(b"half an atlas")
    trash = tmp_path / f".a.h5.part.{pid}.trash"
    trash.mkdir()
    live = tmp_path / f".a.h5.{os.getpid()}.tmp"  # a live process' (this one): kept
    live.write_bytes(b"x")
    other = tmp_path / f".b.h5.{pid}.tmp"  # another output's: not ours to remove
    other.write_bytes(b"x")
    code, _, err = run_cli("sweep", sweep_file, "-o", out, "--quiet")
    assert code == 0, err
    assert litter(tmp_path) == sorted([live.name, other.name, "a.h5", "s.toml"])
    same_datasets(out, refs["small_h5"])


@pytest.mark.slow
def test_kill_during_final_rebuild_leaves_no_litter(tmp_path, refs):
    """kill -9 at many moments of a --resume (its final rebuild included),
    then --resume again: identical atlas, nothing else left."""
    sw = tmp_path / "m.toml"
    shutil.copy(refs["medium"], sw)
    out = tmp_path / "a.h5"
    ref = medium_ref(refs)
    for delay in (0.5, 1.5, 2.5, 3.5, 5.0):
        _interrupted(sw, out, chunks=range(0, 640, 2))
        p = subprocess.Popen(
            [sys.executable, "-m", "rtobjax", "sweep", str(sw), "-o", str(out), "--quiet", "--resume"],
            stderr=subprocess.DEVNULL,
        )
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        code, _, err = run_cli("sweep", sw, "-o", out, "--quiet", "--resume")
        if code == 2 and "already exists" in err:  # it had finished before the kill
            pass
        else:
            assert code == 0, err
        same_datasets(out, ref)
        assert litter(tmp_path) == ["a.h5", "m.toml"]
        out.unlink()


# -- 3. a dead process in a multi-process sweep ------------------------------------------


@pytest.mark.parametrize(
    "coordinator",
    [
        "not a host",
        "node01",
        "node01:",
        ":12345",
        "node01:0",
        "node01:70000",
        "node01:port",
        "no de:1",
        "[::1",
        "a/b:1",
    ],
)
def test_bad_coordinator_is_one_line(tmp_path, sweep_file, coordinator):
    out = tmp_path / "a.h5"
    code, _, err = run_cli("sweep", sweep_file, "-o", out, "--coordinator", coordinator, "--num-processes", 2,
                           "--process-id", 0, "--quiet")  # fmt: skip
    only_error(err, "--coordinator", "HOST:PORT", "1..65535")
    assert code == 2 and litter(tmp_path) == ["s.toml"]


@pytest.mark.parametrize(
    "args,words",
    [
        (["--num-processes", 0], "--num-processes"),
        (["--num-processes", 2, "--process-id", 2], "--process-id"),
        (["--process-id", -1], "--process-id"),
        (["--coordinator", "127.0.0.1:1", "--init-timeout", 0], "--init-timeout"),
        (["--coordinator", "127.0.0.1:1", "--init-timeout", "nan"], "--init-timeout"),
    ],
)
def test_bad_distributed_options_are_one_line(tmp_path, sweep_file, args, words):
    code, _, err = run_cli("sweep", sweep_file, "-o", tmp_path / "a.h5", "--quiet", *args)
    only_error(err, words)
    assert code == 2 and litter(tmp_path) == ["s.toml"]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("pid", [0, 1])
def test_lone_restarted_process_fails_fast(tmp_path, sweep_file, pid):
    """A process started alone (as a restart after another process died: the
    others have aborted, JAX cannot take it back) waits --init-timeout, then
    says in one line to restart every process with --resume; nothing on disk."""
    out = tmp_path / "a.h5"
    t0 = time.perf_counter()
    code, _, err = child("sweep", sweep_file, "-o", out, "--quiet", "--coordinator", f"127.0.0.1:{_free_port()}",
                         "--num-processes", 2, "--process-id", pid, "--init-timeout", 2)  # fmt: skip
    assert time.perf_counter() - t0 < 30
    only_error(err, "--init-timeout", f"process {pid}", "restart every process with --resume")
    assert code == 2 and litter(tmp_path) == ["s.toml"]


# -- 6. unwritable outputs: one line, checked before the work ----------------------------


@pytest.fixture
def no_simulation(monkeypatch):
    """simulate must refuse before it simulates: simulating fails the test."""
    import rtobjax.cli.simulate as sim_cli

    def boom(*a, **k):
        raise AssertionError("simulated before checking the outputs")

    monkeypatch.setattr(sim_cli, "_simulate_batch", boom)


def _output_cases(refs, sweep_file, base: Path, slash: bool = False, ok: Path | None = None):
    """(command line, option) writing ``base`` + the format's suffix (+ "/") with every command."""

    def o(ext):
        return f"{base}{ext}" + ("/" if slash else "")

    return [
        (("sweep", sweep_file, "-o", o(".h5"), "--quiet"), "--output"),
        (("simulate", "--quiet", "-o", o(".nc")), "--output"),
        (("simulate", "--quiet", "-o", ok or base.parent / "ok.nc", "--plot", o(".png")), "--plot"),
        (("plot", refs["small_h5"], "-o", o(".png")), "--output"),
        (("guidelines", refs["small_h5"], "-o", o(".md")), "--output"),
        (("guidelines", refs["small_h5"], "--json", o(".json")), "--json"),
        (("merge", scratch_dir(refs["small_h5"]), "-o", o(".h5")), "--output"),
    ]


N_OUTPUT_CASES = 7


@pytest.mark.parametrize("i", range(N_OUTPUT_CASES))
def test_output_ending_in_slash_is_refused(tmp_path, refs, sweep_file, no_simulation, i):
    """``-o newdir/``: one line, no file or folder named newdir."""
    args, opt = _output_cases(refs, sweep_file, tmp_path / "newdir", slash=True)[i]
    code, _, err = run_cli(*args)
    only_error(err, opt, "newdir", "/")
    assert code == 2 and litter(tmp_path) == ["s.toml"]


@pytest.mark.parametrize("i", range(N_OUTPUT_CASES))
def test_output_onto_a_folder_is_refused(tmp_path, refs, sweep_file, no_simulation, i):
    args, opt = _output_cases(refs, sweep_file, tmp_path / "d")[i]
    target = Path(str(args[args.index("-o" if opt == "--output" else opt) + 1]))
    target.mkdir()
    code, _, err = run_cli(*args)
    only_error(err, opt, target, "is a folder")
    assert code == 2 and litter(tmp_path) == sorted(["s.toml", target.name]) and litter(target) == []


@contextlib.contextmanager
def read_only_folder(tmp_path):
    """A read-only folder: a tmpfs remounted read-only as root (chmod does not
    stop root), else a folder without write permission."""
    mnt = tmp_path / "ro"
    if ROOT:
        with tmpfs(mnt, "1m"):
            subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
            yield mnt, "Read-only file system"
    else:
        mnt.mkdir()
        mnt.chmod(0o555)
        try:
            yield mnt, "Permission denied"
        finally:
            mnt.chmod(0o755)


@pytest.mark.parametrize("i", range(N_OUTPUT_CASES))
@pytest.mark.parametrize("deeper", [False, True], ids=["in", "below"])
def test_output_into_a_read_only_folder_is_refused(tmp_path, refs, sweep_file, no_simulation, i, deeper):
    """Into a read-only folder, or a folder to create below one: one line naming the option, nothing written."""
    with read_only_folder(tmp_path) as (ro, why):
        target = ro / "sub" / "x" if deeper else ro / "x"
        args, opt = _output_cases(refs, sweep_file, target, ok=tmp_path / "ok.nc")[i]
        code, _, err = run_cli(*args)
        only_error(err, opt, ro, why)
        assert code == 2 and litter(ro) == []


def test_paper_output_folder_checked(tmp_path):
    (tmp_path / "f").write_text("x")
    code, _, err = run_cli("paper", "-o", tmp_path / "f", "--quiet")
    only_error(err, "--output", "is a file")
    assert code == 2
    with read_only_folder(tmp_path) as (ro, why):
        code, _, err = run_cli("paper", "-o", ro / "p", "--quiet")
        only_error(err, "--output", why)
        assert code == 2 and litter(ro) == []


# -- 9. terminal escapes from atlases ---------------------------------------------------

HOSTILE = "x\x1b]0;pwned\x07y"


@pytest.fixture(scope="module")
def hostile_atlas(tmp_path_factory, refs):
    p = tmp_path_factory.mktemp("hostile") / "h.h5"
    shutil.copy(refs["small_h5"], p)
    with h5py.File(p, "r+") as f:
        f.attrs["sweep_name"] = HOSTILE
        for k in ("created", "rtobjax_version", "loop_description"):
            f.attrs[k] = f"{k}\n  \x1b[2J{HOSTILE}\x9b31m"
    return p


def _clean(text):
    assert "\x1b" not in text and "\x07" not in text and "\x9b" not in text, repr(text)


def test_info_escapes_strings_from_the_atlas(hostile_atlas):
    code, out, err = run_cli("info", hostile_atlas)
    assert code == 0, err
    _clean(out + err)
    assert "x\\x1b]0;pwned\\x07y" in out  # shown, escaped


def test_guidelines_escape_strings_from_the_atlas(tmp_path, hostile_atlas):
    code, out, err = run_cli("guidelines", hostile_atlas)  # a routh-group atlas (issue 19, item 8)
    assert code == 0, err
    _clean(out + err)
    assert "x\\x1b]0;pwned\\x07y" in out
    md, js = tmp_path / "g.md", tmp_path / "g.json"
    code, out, err = run_cli("guidelines", hostile_atlas, "-o", md, "--json", js)
    assert code == 0, err
    _clean(md.read_text() + out + err)
    assert HOSTILE in json.loads(js.read_text())["atlases"][0]["sweep_name"]  # JSON keeps it, escaped by JSON
    _clean(js.read_text())


def test_error_lines_are_escaped(tmp_path):
    code, _, err = run_cli("info", tmp_path / "a\x1b]0;pwned\x07.h5")
    assert code == 2
    _clean(err)
    only_error(err, "\\x1b]0;pwned\\x07")


def test_safe():
    from rtobjax.cli.common import safe

    assert safe("a\x1bb\n\tc\u200bd\x7f") == "a\\x1bb\n\tc\\u200bd\\x7f"
    assert safe(safe(HOSTILE)) == safe(HOSTILE) and safe("plain ü") == "plain ü"
    assert safe("a\nb", keep="") == "a\\nb"


# -- 10. options and sweep files: the rest ------------------------------------------------


@pytest.mark.parametrize(
    "opt,value",
    [
        ("--tau-c", "nan"),
        ("--tau-c", "-1"),
        ("--i-max", "nan"),
        ("--theta-c", "nan"),
        ("--B-env", "-1"),
        ("--duration", "-1"),
        ("--n-steps", "1000000000000"),
        ("--T-s", "1e-12"),
    ],
)
def test_simulate_bad_option_refused_before_simulating(tmp_path, no_simulation, opt, value):
    out = tmp_path / "t.nc"
    t0 = time.perf_counter()
    code, _, err = run_cli("simulate", "--quiet", "-o", out, opt, value)
    only_error(err, opt)
    assert code == 2 and litter(tmp_path) == [] and time.perf_counter() - t0 < 10


@pytest.mark.parametrize("opt", ["--min-bandwidth", "--max-cutoff", "--kp-factor"])
@pytest.mark.parametrize("value", ["nan", "-1", "inf"])
def test_guidelines_bad_number_refused(tmp_path, refs, opt, value):
    md = tmp_path / "g.md"
    code, out, err = run_cli("guidelines", refs["small_h5"], opt, value, "-o", md)
    only_error(err, opt, "finite")
    assert code == 2 and not out and litter(tmp_path) == []


def test_fifo_as_sweep_file_does_not_hang(tmp_path):
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)

    def hung(*a):
        raise AssertionError("blocked reading a FIFO")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)
    try:
        for args in (("sweep", fifo, "-o", tmp_path / "a.h5"), ("simulate", fifo, "-o", tmp_path / "t.nc")):
            code, _, err = run_cli(*args, "--quiet")
            only_error(err, fifo, "not a regular file", "FIFO")
            assert code == 2 and litter(tmp_path) == ["s.toml"]
        code, _, err = run_cli("sweep", tmp_path, "-o", tmp_path / "a.h5")
        only_error(err, tmp_path, "not a regular file", "folder")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


BAD_TIME_OPTIONS = [
    (TIME + "tau_c = -1\n", "options.time.tau_c", ">= 0"),
    (TIME + "tau_c = nan\n", "options.time.tau_c", "finite"),
    (TIME + "i_max = nan\n", "options.time.i_max", "finite"),
    (TIME + "i_max = 0.5\ntheta_c = nan\n", "options.time.theta_c", "finite"),
    (TIME + "theta_c = nan\n", "options.time.theta_c", "finite"),  # contact off: still a typo
    (TIME + "B_env = -1\n", "options.time.B_env", ">= 0"),
    (TIME + "duration = -1\n", "options.time.duration", ">= 0"),
    (TIME + 'tau_c = "1"\n', "options.time.tau_c", "number"),
]


@pytest.mark.parametrize("text,field,words", BAD_TIME_OPTIONS)
def test_bad_time_option_refused_at_parse_time(tmp_path, text, field, words):
    test_bad_sweep_file_leaves_nothing(tmp_path, text, field, words)


def test_eta_formats_days(monkeypatch):
    from rtobjax.sweeping import engine

    assert engine.format_eta(3 * 86400 + 4 * 3600 + 5 * 60 + 6) == "3d 04:05:06"
    assert engine.format_eta(3599.6) == "01:00:00" and engine.format_eta(86399) == "23:59:59"
    clock = [0.0]
    monkeypatch.setattr(engine.time, "perf_counter", lambda: clock[0])
    buf = io.StringIO()
    p = engine.Progress(10**7, "big", stream=buf, compiling=None)
    clock[0] = 10.0
    p(1, 10**7)  # one point in 10 s: 10^7 points take 1157 days
    assert "ETA 1157d 09:46:30" in buf.getvalue().splitlines()[-1], buf.getvalue()
