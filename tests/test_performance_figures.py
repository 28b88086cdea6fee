"""The paper's performance panels (rtobjax.reports.performance_figures) and
the bandwidth claim of the guidelines, against brute force over the atlas's
own datasets, and ``rtobjax guidelines --pareto-plot``."""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np
import pytest
from helpers import one_line_error, run_cli

import rtobjax
from rtobjax.reports import performance_figures as pf
from rtobjax.reports.guidelines import guidelines

SWEEP = """
[sweep]
name = "perf-test"
metrics = ["stability", "frequency"]
[params]
preset = "hard"
J = [0.00072, 0.0072]
K_p = [0.1, 400]
g_d = { geomspace = [30, 3000, 7] }
g_r = { geomspace = [30, 3000, 7] }
"""
LIM = {"min_gain_margin": 6.0, "min_phase_margin": 45.0, "max_sensitivity_peak": 2.0}


@pytest.fixture(scope="module")
def atlas(tmp_path_factory):
    d = tmp_path_factory.mktemp("perf")
    (d / "s.toml").write_text(SWEEP)
    rtobjax.run_sweep(rtobjax.load_sweep(d / "s.toml"), d / "s.h5")
    return d / "s.h5"


def _brute(a, j, k):
    """Every definition of panel_performance, by loops over the grid."""
    g_d, g_r = a.axes["g_d"], a.axes["g_r"]
    m = {n: a[n][j, k] for n in ("force_bandwidth", "gain_margin", "phase_margin", "sensitivity_peak")}
    good = a["stable"][j, k] & ~a["marginal"][j, k]
    pts = [
        (i, q)
        for i in range(len(g_d))
        for q in range(len(g_r))
        if good[i, q] and np.isfinite(m["force_bandwidth"][i, q])
    ]
    bw, gm, pm, ms = (m[n] for n in ("force_bandwidth", "gain_margin", "phase_margin", "sensitivity_peak"))
    meets = [p for p in pts if gm[p] >= 6 and pm[p] >= 45 and ms[p] <= 2]
    best = max(meets, key=lambda p: (bw[p], gm[p])) if meets else None
    i0 = min(range(len(g_d)), key=lambda i: abs(np.log(g_d[i] / 300)))
    n0 = (i0, i0)
    dominated = good[n0] and any(
        bw[p] >= bw[n0] and gm[p] >= gm[n0] and (bw[p] > bw[n0] or gm[p] > gm[n0]) for p in pts
    )
    nw = [p for p in pts if gm[p] >= gm[n0] and pm[p] >= pm[n0] and ms[p] <= ms[n0]] if good[n0] else []
    return best, n0, bool(good[n0]), dominated, (max(bw[p] for p in nw) if nw else None), bw


@pytest.mark.heavy
def test_panels_against_brute_force(atlas):
    with rtobjax.open_atlas(atlas) as a:
        panels = pf.panel_performance(a, LIM)
        assert len(panels) == 4
        for pp in panels:
            j = list(a.axes["J"]).index(pp["J"])
            k = list(a.axes["K_p"]).index(pp["K_p"])
            best, n0, stable, dominated, nw, bw = _brute(a, j, k)
            if best is None:
                assert pp["best"] is None
            else:
                assert (pp["best"]["g_d"], pp["best"]["g_r"]) == (a.axes["g_d"][best[0]], a.axes["g_r"][best[1]])
            assert pp["nominal"]["g_d"] == a.axes["g_d"][n0[0]] and pp["nominal"]["stable"] == stable
            assert pp["nominal"]["dominated"] == dominated
            if nw is None:
                assert pp["best_no_worse"] is None
            else:
                assert pp["best_no_worse"]["force_bandwidth"] == nw
            if stable:
                assert pp["nominal"]["force_bandwidth"] == bw[n0]
        # both verdicts occur in this small study: stable and unstable nominal panels
        assert {pp["nominal"]["stable"] for pp in panels} == {True, False}
        for fig, name in (
            (pf.bandwidth_figure(a, panels, LIM, title="t"), "bw.png"),
            (pf.margin_figure(a, panels, LIM, title="t"), "gm.png"),
            (pf.pareto_figure([("t", pf.paper_fronts(panels))]), "pareto.png"),
        ):
            fig.savefig(atlas.parent / name)
            img = mpimg.imread(str(atlas.parent / name))
            assert img.shape[0] > 300 and img.std() > 0.01


@pytest.mark.heavy
def test_bandwidth_claim_counts_from_the_datasets(atlas):
    with rtobjax.open_atlas(atlas) as a:
        c = next(c for c in guidelines([a]).claims if c.id == "bandwidth_below_gr")
        bw = a["force_bandwidth"]
        ok = a["stable"] & ~a["marginal"] & np.isfinite(bw)
        below = ok & (bw <= a.axes["g_r"][None, None, None, :])
        ratio = np.where(ok, bw / a.axes["g_r"][None, None, None, :], 0)
    assert c.evidence["points"] == int(ok.sum()) and c.evidence["below_g_r"] == int(below.sum())
    assert c.evidence["max_ratio"] == pytest.approx(ratio.max(), rel=1e-12)
    share = below.sum() / ok.sum()
    want = "supported" if share == 1 else "partly supported" if share >= 0.5 else "contradicted"
    assert c.verdict == want


@pytest.mark.heavy
def test_guidelines_pareto_plot(atlas, tmp_path):
    out = tmp_path / "p.png"
    code, _, err = run_cli("guidelines", str(atlas), "-o", str(tmp_path / "g.md"), "--pareto-plot", str(out))
    assert code == 0, err
    assert mpimg.imread(str(out)).std() > 0.01


def test_guidelines_pareto_plot_needs_the_frequency_group(tmp_path):
    d = tmp_path
    (d / "s.toml").write_text(SWEEP.replace('"stability", "frequency"', '"stability"'))
    rtobjax.run_sweep(rtobjax.load_sweep(d / "s.toml"), d / "s.h5")
    code, _, err = run_cli("guidelines", str(d / "s.h5"), "-o", str(d / "g.md"), "--pareto-plot", str(d / "p.png"))
    one_line_error(code, err, "--pareto-plot", "frequency group")
    assert not (d / "p.png").exists() and not (d / "g.md").exists()
