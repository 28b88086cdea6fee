"""A wheel that runs: built from a copy of the source tree, installed into a
fresh venv that sees neither the source tree nor this environment's editable
install, and ``rtobjax paper --grid 11`` run from another folder.

The fresh venv borrows this environment's dependencies (jax, h5py, ...) with a
``.pth`` line naming its site-packages, so nothing is downloaded. A ``.pth``
line only adds the folder to ``sys.path``; the ``.pth`` files inside it (the
editable install's finder among them) are not run, so ``import rtobjax`` can
only find the wheel's copy, which the test asserts.
"""

from __future__ import annotations

import os
import re
import shutil
import site
import subprocess
import sys
import sysconfig
import time
import zipfile
from pathlib import Path

import pytest

from rtobjax.errors import InputError
from rtobjax.reports import paper

ROOT = Path(__file__).resolve().parents[1]
#: what a build needs from the tree (results/ holds MBs of atlases, .venv the environment)
_IGNORE = shutil.ignore_patterns(
    ".git", ".venv", "results", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", "*.h5", "*.part"
)


def _source_packages() -> set[str]:
    pk = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "rtobjax").rglob("__init__.py")}
    return {p for p in pk if "__pycache__" not in p}


def test_installed_sweeps_are_the_source_sweeps():
    """In this (editable or not) install, the paper's sweep files come from the package data."""
    root = paper._sweeps_dir()
    names = {p.name for p in root.iterdir() if p.name.endswith(".toml")}
    assert names == {p.name for p in (ROOT / "sweeps").glob("*.toml")}
    assert {e[2] for e in paper.ENVIRONMENTS} <= names


def test_missing_sweep_package_is_one_line(monkeypatch, capsys, tmp_path):
    from rtobjax.cli import main

    monkeypatch.setitem(sys.modules, "rtobjax._sweeps", None)  # import fails with ModuleNotFoundError
    with pytest.raises(InputError, match=r"not installed \(no package rtobjax._sweeps\)"):
        paper._sweeps_dir()
    with pytest.raises(SystemExit) as e:
        main(["paper", "--grid", "5", "--out", str(tmp_path / "p"), "--quiet"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("rtobjax: error: the paper's sweep files are not installed") and "\n" not in err


def test_unknown_paper_sweep_file():
    with pytest.raises(InputError, match="nothere.toml: not among the installed sweep files"):
        paper.paper_sweep("nothere.toml")


def _str(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))}: exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return r


# slow: 90-110 s on 2 cores since the paper job draws the frequency group
# (compiles and 9 more figures); tests/test_paper.py and the README's paper
# command run the job on every default run, this adds the non-editable install
@pytest.mark.slow
def test_wheel_runs_the_paper_job(tmp_path):
    t0 = time.perf_counter()
    import setuptools

    major = int(setuptools.__version__.split(".")[0])
    assert major >= 77, f"setuptools {setuptools.__version__}: the build needs >= 77 (pip install -e '.[test]')"
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=_IGNORE)
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", dist, src])
    (whl,) = dist.glob("rtobjax-*.whl")

    # what the wheel holds: every package, the sweep files, the licence
    names = set(zipfile.ZipFile(whl).namelist())
    for pkg in _source_packages():
        assert f"{pkg.replace('.', '/')}/__init__.py" in names, f"{whl.name} lacks the package {pkg}"
    for p in (ROOT / "sweeps").glob("*.toml"):
        assert f"rtobjax/_sweeps/{p.name}" in names, f"{whl.name} lacks the sweep file {p.name}"
    (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
    assert f"{meta.rsplit('/', 1)[0]}/licenses/LICENSE" in names
    text = zipfile.ZipFile(whl).read(meta).decode()
    assert "License-Expression: MIT" in text and "License-File: LICENSE" in text

    # a fresh venv: the wheel installed first, then this environment's packages borrowed through a .pth
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv])
    vpy = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", vpy, "install", "--no-deps", "--no-index", "-q", whl])
    vsite = Path(_run([vpy, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"]).stdout.strip())
    ours = dict.fromkeys([sysconfig.get_path("purelib"), sysconfig.get_path("platlib"), *site.getsitepackages()])
    (vsite / "_borrowed.pth").write_text("\n".join(p for p in ours if Path(p).is_dir()) + "\n")

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "RTOBJAX_PAPER_GRID")}
    env["MPLBACKEND"] = "Agg"
    probe = (
        "import sys, importlib.resources as r, rtobjax;"
        "print(rtobjax.__file__); print(r.files('rtobjax._sweeps'));"
        "print(any('editable' in m for m in sys.modules))"
    )
    where = _run([vpy, "-c", probe], cwd=elsewhere, env=env).stdout.split()
    assert Path(where[0]).is_relative_to(vsite), f"rtobjax imported from {where[0]}, not the wheel in {vsite}"
    assert Path(where[1]) == vsite / "rtobjax" / "_sweeps", where[1]
    assert where[2] == "False", "the editable install's finder was imported"

    # the console script of the wheel, from another folder
    out = tmp_path / "paper"
    t1 = time.perf_counter()
    _run([venv / "bin" / "rtobjax", "paper", "--grid", "11", "--out", out, "--quiet"], cwd=elsewhere, env=env)
    t_paper = time.perf_counter() - t1
    rep = (out / "REPORT.md").read_text()
    assert "reduced grid (11 per axis)" in rep
    for img in re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", rep):
        assert (out / img).stat().st_size > 10_000, img
    assert len(re.findall(r"\.png\)", rep)) >= 17
    for f in ("GUIDELINES.md", "guidelines.json", *(f"atlases/{e[0]}.h5" for e in paper.ENVIRONMENTS)):
        assert (out / f).stat().st_size > 0, f
    assert "## Design guidelines" in rep and "failed" not in rep.split("## Design guidelines", 1)[1][:200]
    # the atlas holds the shipped sweep file (resized to the grid), read from the wheel's package data
    import h5py

    with h5py.File(out / "atlases" / "fig4_soft.h5", "r") as h:
        source, text = (_str(h.attrs[k]) for k in ("sweep_source", "sweep_text"))
    assert Path(source).name == "paper_fig4_soft.toml", source
    assert text == paper.paper_sweep("paper_fig4_soft.toml", grid=11, frequency=True).text
    assert not list(elsewhere.iterdir()), "the job wrote into its working folder"
    print(f"wheel test: {time.perf_counter() - t0:.1f} s, of which rtobjax paper --grid 11: {t_paper:.1f} s")
