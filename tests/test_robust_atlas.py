"""A robust sweep end to end: the CLI writes an atlas whose datasets carry
the registry's units (``worst_<field>`` the field's), readable by xarray,
and ``rtobjax guidelines`` reads its regions under uncertainty; numbers are
checked against numpy on the atlas's own datasets and samples."""

import json

import h5py
import numpy as np
import pytest
from helpers import run_cli
from test_robust import rigid_A

from rtobjax.sweeping.spec import load_sweep

SWEEP = """
[sweep]
name = "robust-small"
metrics = ["robust"]
[params]
K_env = 100
B = 0.01
K_p = 400
g_d = { geomspace = [30, 3000, 5] }
g_r = { geomspace = [10, 1000, 4] }
[uncertainty]
samples = 300
K_env = { loguniform = [10, 1000] }
B = { uniform = [0.005, 0.05] }
J = { relative = 0.2 }
"""


@pytest.fixture(scope="module")
def atlas(tmp_path_factory):
    d = tmp_path_factory.mktemp("robust")
    f = d / "robust.toml"
    f.write_text(SWEEP)
    out = d / "robust.h5"
    code, _, err = run_cli("sweep", str(f), "-o", str(out), "--quiet")
    assert code == 0, err
    return f, out


def test_atlas_datasets_units_and_values(atlas):
    f, out = atlas
    spec = load_sweep(f)
    with h5py.File(out) as h:
        assert h["worst_K_env"].attrs["units"] == "N m rad-1"
        assert h["worst_J"].attrs["units"] == "kg m2"
        assert h["robust_margin"].attrs["units"] == "1"
        assert h["worst_spectral_abscissa"].attrs["units"] == "s-1"
        P = h["stable_probability"][()]
        lo, hi = h["stable_probability_lower"][()], h["stable_probability_upper"][()]
        g_d, g_r = h["g_d"][()], h["g_r"][()]
        assert P.shape == (5, 4) and np.all((lo <= P) & (P <= hi))
    q = spec.uncertainty.samples
    for i in range(5):
        for j in range(4):
            sa = np.linalg.eigvals(rigid_A(q[:, 2], q[:, 1], q[:, 0], 400.0, g_d[i], g_r[j])).real.max(-1)
            near = np.abs(sa) < 1e-9 * np.abs(sa).max()
            assert abs(P[i, j] - np.mean(sa < 0)) <= np.mean(near) + 1e-12


def test_xarray_reads_the_atlas(atlas):
    xr = pytest.importorskip("xarray")
    _, out = atlas
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert ds["worst_B"].attrs["units"] == "N m s rad-1"
        assert ds["stable_probability"].dims == ("g_d", "g_r")
        assert float(ds["stable_probability"].max()) <= 1.0


def test_guidelines_regions_under_uncertainty(atlas, tmp_path):
    _, out = atlas
    js, png = tmp_path / "g.json", tmp_path / "robust.png"
    code, _, err = run_cli("guidelines", str(out), "-o", str(tmp_path / "g.md"), "--json", str(js),
                           "--robust-plot", str(png), "--min-probability", "0.95")  # fmt: skip
    assert code == 0, err
    assert png.stat().st_size > 10_000
    (u,) = json.loads(js.read_text())["uncertain"]
    with h5py.File(out) as h:
        P, M = h["stable_probability"][()], h["robust_margin"][()]
        PL, W = h["stable_probability_lower"][()], h["worst_spectral_abscissa"][()]
        g_d, g_r = h["g_d"][()], h["g_r"][()]
    assert u["probability_fraction"] == pytest.approx(np.mean(P >= 0.95))
    assert u["margin_fraction"] == pytest.approx(np.mean(M >= 1.0))
    if (M >= 1).any():
        # best by margin: the largest certified margin, ties by the most negative worst case
        cand = np.argwhere(M == M[M >= 1].max())
        i, j = min(cand, key=lambda ij: W[tuple(ij)])
        assert (u["best_by_margin"]["g_d"], u["best_by_margin"]["g_r"]) == (g_d[i], g_r[j])
    if (P >= 0.95).any():
        assert u["best_by_probability"]["stable_probability_lower"] == pytest.approx(PL[P >= 0.95].max())
    assert "Robust regions under uncertain parameters" in (tmp_path / "g.md").read_text()
