"""Notebook use: sweeps from a dict, labelled results in memory
(``SweepResult.to_xarray``) and from a file (``Atlas.to_xarray``), short reprs."""

import numpy as np
import pytest

import rtobjax
from rtobjax.errors import InputError

G = np.geomspace(10, 1e4, 6)
DOC = {
    "sweep": {"name": "nb", "metrics": ["routh"]},
    "params": {"preset": "hard", "J": [0.00072, 0.0072], "K_p": 400, "g_d": G, "g_r": {"geomspace": [10, 1e4, 5]}},
}


def test_sweep_from_dict_labelled_and_right():
    xr = pytest.importorskip("xarray")
    res = rtobjax.sweep(DOC)
    assert isinstance(res, rtobjax.SweepResult) and res.shape == (2, 6, 5)
    assert repr(res).startswith("<SweepResult nb: loop rigid, 2 x 6 x 5 (J, g_d, g_r)")
    ds = res.to_xarray()
    assert isinstance(ds, xr.Dataset) and ds.stable.dims == ("J", "g_d", "g_r")
    np.testing.assert_allclose(ds.g_d.values, G, rtol=0)
    assert ds.J.attrs["units"] == "kg m2" and float(ds.K_env) == 1000.0 and ds.K_env.attrs["units"] == "N m rad-1"
    assert ds.stable.dtype == bool and ds.routh_c1.attrs["long_name"]
    # every point against the closed-form analysis of the same parameters
    J, gd, gr = np.meshgrid(ds.J.values, ds.g_d.values, ds.g_r.values, indexing="ij")
    ref = rtobjax.analyze(rtobjax.Params.preset("hard", J=J, K_p=400.0, g_d=gd, g_r=gr))
    np.testing.assert_array_equal(ds.stable.values, np.asarray(ref["stable"]))
    np.testing.assert_array_equal(res["stable"], np.asarray(ref["stable"]))


def test_dict_sweep_is_checked_like_a_file():
    bad = {"sweep": {"metrics": ["routh"]}, "params": {"preset": "hard", "g_d": [10, 100], "g_x": 3}}
    with pytest.raises(InputError, match=r"<dict>.*params\.g_x"):
        rtobjax.sweep(bad)
    with pytest.raises(InputError, match=r"params\.g_d"):
        rtobjax.parse_sweep({"params": {"g_d": [10, object()]}})


def test_atlas_to_xarray_matches_h5netcdf(tmp_path):
    xr = pytest.importorskip("xarray")
    out = tmp_path / "a.h5"
    rtobjax.sweep(DOC, out)
    with rtobjax.open_atlas(out) as a:
        assert repr(a) == "<Atlas a.h5: loop rigid, 2 x 6 x 5 (J, g_d, g_r), 6 metrics>"
        assert "<table>" in a._repr_html_()
        mem = a.to_xarray()
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        for k in ("stable", "f1", "marginal"):
            np.testing.assert_array_equal(mem[k].values, ds[k].values)
        assert mem.stable.dtype == ds.stable.dtype == bool
        assert float(mem.K_env) == float(ds.K_env) == 1000.0
