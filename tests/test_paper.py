"""`rtobjax paper` on a reduced grid: atlases, figures, REPORT.md whose numbers
come from the atlases."""

from __future__ import annotations

import json
import re

import matplotlib.image as mpimg
import numpy as np
import pytest

import rtobjax
from rtobjax.errors import InputError
from rtobjax.reports import paper


def test_paper_sweep_grid_resize():
    full = paper.paper_sweep("paper_fig6_hard.toml")
    small = paper.paper_sweep("paper_fig6_hard.toml", grid=9)
    assert full.shape == (2, 3, 151, 151)
    assert small.shape == (2, 3, 9, 9)
    np.testing.assert_allclose(small.axes["g_d"][[0, -1]], [10.0, 1e4])
    assert small.fixed == full.fixed


@pytest.mark.parametrize("bad", [3, 0, 10**6, 2.5])
def test_bad_grid(bad):
    with pytest.raises(InputError, match="--grid"):
        paper._grid(bad)


def test_bad_grid_env(monkeypatch):
    monkeypatch.setenv("RTOBJAX_PAPER_GRID", "many")
    with pytest.raises(InputError, match="RTOBJAX_PAPER_GRID"):
        paper._grid(None)
    monkeypatch.setenv("RTOBJAX_PAPER_GRID", "11")
    assert paper._grid(None) == 11


@pytest.mark.slow
def test_paper_job_reduced(tmp_path):
    """The job in-process, one figure, with PDFs. Off by default: the README's
    `rtobjax paper` command runs the whole job (``--grid 5``) in
    tests/test_readme.py, and :func:`check_paper_report` checks its report
    there the same way (a second run of the job cost ~50 s of the suite)."""
    rep = paper.run_paper(tmp_path / "out", grid=9, progress=False, only=("fig4_soft",), pdf=True)
    check_paper_report(rep, grid=9, pdf=True)


def check_paper_report(rep, grid: int, pdf: bool = False):
    """``rep`` (REPORT.md of ``rtobjax paper --grid grid``): its images exist
    (with PDF twins when ``pdf``), and its numbers are the atlases'."""
    out = rep.parent
    text = rep.read_text()
    # every image the report shows exists, is a non-blank PNG (and has a PDF twin)
    imgs = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", text)
    for want in (
        "fig4_soft_paper.png",
        "fig4_soft_truth.png",
        "fig4_soft_maps.png",
        "fig8a.png",
        "fig8b.png",
        "fig8c.png",
        "fig9.png",
        "summary_fractions.png",
        "fig4_soft_bandwidth.png",
        "fig4_soft_margins.png",
        "pareto.png",
    ):
        assert want in imgs
    for name in imgs:
        img = mpimg.imread(str(out / name))
        assert img.shape[0] > 300 and img.std() > 0.01
        if pdf:
            assert (out / name).with_suffix(".pdf").stat().st_size > 1000
    assert f"reduced grid ({grid} per axis)" in text
    # the numbers in the report are the atlas's
    with rtobjax.open_atlas(out / "atlases" / "fig4_soft.h5") as a:
        assert a.shape == (2, 3, grid, grid)
        f1, st = a["f1"], a["stable"]
        false = np.mean((f1 > 0) & ~st, axis=(2, 3))
    for i, row in enumerate(f"| ({c}) |" for c in "abcdef"):
        line = next(ln for ln in text.splitlines() if ln.startswith(row))
        assert f"{100 * false.ravel()[i]:.1f} %" in line
    # bandwidth and margins: the nominal's numbers in the report are the atlas's at (300, 300)'s grid point
    with rtobjax.open_atlas(out / "atlases" / "fig4_soft.h5") as a:
        i = int(np.argmin(np.abs(np.log(a.axes["g_d"] / 300))))
        bw, gm = a["force_bandwidth"][:, :, i, i], a["gain_margin"][:, :, i, i]
        stable_nom = a["stable"][:, :, i, i]
    sec = text[text.index("## Bandwidth and margins") : text.index("## Figs. 8 and 9")]
    for k, row in enumerate(f"| ({c}) |" for c in "abcdef"):
        line = next(ln for ln in sec.splitlines() if ln.startswith(row))
        if stable_nom.ravel()[k]:
            assert f"| {bw.ravel()[k]:.3g}, {gm.ravel()[k]:.3g}," in line
        else:
            assert "| unstable |" in line
    # the summary counts the nominal's stable panels over every figure the job ran
    n_stable = 0
    for path in sorted((out / "atlases").glob("*.h5")):
        with rtobjax.open_atlas(path) as a:
            i = int(np.argmin(np.abs(np.log(a.axes["g_d"] / 300))))
            n_stable += int(a["stable"][:, :, i, i].sum())
    assert f"is stable in {n_stable} and" in sec
    # Figs. 8/9: each run's verdict from its poles in the report
    assert "K_p = 3000: unstable although f1 > 0" in text
    assert "Fig. 9" in text and "g_d = g_r = 300 (nominal): unstable" in text
    # the guidelines: GUIDELINES.md and guidelines.json beside the report, whose section is the same Markdown
    assert "write_guidelines`) failed" not in text
    gmd = (out / "GUIDELINES.md").read_text()
    assert gmd.startswith("## Design guidelines") and gmd.rstrip() in text
    assert json.loads((out / "guidelines.json").read_text())["schema"] == "rtobjax-guidelines/1"
    assert text.index("## Figs. 8 and 9") < text.index("## Design guidelines") < text.index("## Files")


def test_paper_unknown_only(tmp_path):
    with pytest.raises(InputError, match="unknown figure"):
        paper.run_paper(tmp_path, grid=5, progress=False, only=("fig99",))
