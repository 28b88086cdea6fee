"""The netCDF-4 file of ``rtobjax simulate -o x.h5`` read by real clients:
xarray with both engines (h5netcdf, netcdf4), netCDF4-python and h5py's
dimension scales; values and dimensions as asked, units and long names from
the registries, the CF root attributes."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from rtobjax.cli.main import main
from rtobjax.errors import InputError
from rtobjax.loops import get_loop
from rtobjax.loops.rigid.params import Params
from rtobjax.simulation.files import TRAJECTORY_VARIABLES, write_trajectories
from rtobjax.simulation.nonlinear import Nonlinear
from rtobjax.simulation.simulate import Command, simulate

xr = pytest.importorskip("xarray")
ENGINES = ("h5netcdf", "netcdf4")


def _points(**kw):
    p = Params.preset("hard", **kw)
    n = max(np.size(v) for v in p)
    return Params(*(np.broadcast_to(np.asarray(v, float), (n,)) for v in p)), n


@pytest.fixture(scope="module")
def two_points(tmp_path_factory):
    """The writer on two K_p values (a function of result objects, no CLI)."""
    p, n = _points(K_p=np.array([400.0, 1000.0]))
    cmd = Command("ramp", amplitude=2.0, duration=0.02)
    tr = simulate(p, cmd, t_end=0.1, n_steps=200)
    path = tmp_path_factory.mktemp("sim") / "two.h5"
    write_trajectories(path, tr, p, command=cmd)
    return path, tr, p


@pytest.mark.parametrize("engine", ENGINES)
def test_xarray_reads_values_dims_units(two_points, engine):
    path, tr, p = two_points
    with xr.open_dataset(path, engine=engine) as ds:
        assert dict(ds.sizes) == {"point": 2, "time": 201}
        np.testing.assert_array_equal(ds.K_p.values, [400, 1000])
        np.testing.assert_array_equal(ds.point.values, [0, 1])
        np.testing.assert_allclose(ds.time.values, np.asarray(tr.t), rtol=0, atol=0)
        assert ds.time.dtype == np.float64 and ds.time.attrs["units"] == "s" and ds.time.attrs["long_name"]
        loop = get_loop("rigid")
        for f in loop.fields:  # every parameter: a (point,) coordinate with the registry's unit and meaning
            v = ds.coords[f.name]
            assert v.dims == ("point",)
            assert v.attrs["units"] == f.unit and v.attrs["long_name"] == f.meaning
            np.testing.assert_array_equal(v.values, getattr(p, f.name))
        for k, (unit, long_name) in TRAJECTORY_VARIABLES.items():
            v = ds[k]
            assert v.dims == ("point", "time"), k
            assert v.attrs["units"] == unit and v.attrs["long_name"] == long_name
            np.testing.assert_array_equal(v.values, np.asarray(getattr(tr, k)))
        # labelled selection works as a scientist expects
        np.testing.assert_array_equal(
            ds.tau_ext_hat.swap_dims(point="K_p").sel(K_p=1000).values, np.asarray(tr.tau_ext_hat)[1]
        )
        a = ds.attrs
        assert a["Conventions"] == "CF-1.11"
        for k in ("title", "history", "source", "references", "comment"):
            assert isinstance(a[k], str) and a[k], k
        assert a["command_shape"] == "ramp" and a["command_amplitude"] == 2.0 and a["command_duration"] == 0.02
        assert "rtobjax" in a["source"] and "continuous linear" in a["source"]
        assert "T_s" not in ds.variables  # no digital setting for a continuous run


def test_netcdf4_python_and_dimension_scales(two_points):
    netCDF4 = pytest.importorskip("netCDF4")
    path, tr, _ = two_points
    with netCDF4.Dataset(path) as nc:
        assert set(nc.dimensions) == {"point", "time"}
        assert nc.variables["tau_ext_hat"].dimensions == ("point", "time")
        assert nc.variables["K_p"].dimensions == ("point",)
        assert nc.variables["tau_ext_hat"].units == "N m"
        assert nc.variables["omega"].units == "rad s-1"
        assert nc.Conventions == "CF-1.11"
    with h5py.File(path) as f:
        assert f["time"].attrs["CLASS"] == b"DIMENSION_SCALE" and f["point"].attrs["CLASS"] == b"DIMENSION_SCALE"
        assert f["tau_ext_hat"].dims[0][0].name == "/point" and f["tau_ext_hat"].dims[1][0].name == "/time"
        assert not [k for k in f if k.startswith("phony")]


def test_units_parse_as_udunits(two_points):
    cf_units = pytest.importorskip("cf_units")
    path, _, _ = two_points
    with h5py.File(path) as f:
        for d in f.values():
            u = d.attrs["units"]
            cf_units.Unit(u.decode() if isinstance(u, bytes) else u)  # raises on a non-UDUNITS unit


@pytest.mark.parametrize("engine", ENGINES)
def test_cli_digital_settings_as_scalar_coordinates(tmp_path, capsys, engine):
    out = tmp_path / "new" / "d.nc"  # .nc accepted; the missing folder is made
    argv = ["simulate", "--preset", "medium", "--set", "K_p=100,400", "--set", "T_s=1e-4", "--i-max", "5"]
    main([*argv, "--t-end", "0.05", "-o", str(out)])
    err = capsys.readouterr().err
    assert f"wrote {out}" in err and "compiling the kernel" in err
    ref = simulate(
        _points(K_env=100.0, K_p=np.array([100.0, 400.0]))[0],
        t_end=0.05,
        T_s=1e-4,
        nonlinear=Nonlinear(i_max=5.0),
    )
    with xr.open_dataset(out, engine=engine) as ds:
        assert float(ds.T_s) == 1e-4 and ds.T_s.attrs["units"] == "s" and "T_s" in ds.coords
        assert float(ds.i_max) == 5.0 and ds.i_max.attrs["units"] == "A"
        np.testing.assert_array_equal(ds.K_p.values, [100, 400])
        np.testing.assert_allclose(ds.tau_ext_hat.values, np.asarray(ref.tau_ext_hat), rtol=1e-12)
        assert "--set T_s=1e-4" in ds.attrs["history"] and "tustin" in ds.attrs["source"]


def test_writer_bad_name_and_no_litter(tmp_path):
    p, _ = _points()
    tr = simulate(p, t_end=0.05, n_steps=50)
    with pytest.raises(InputError, match="--output .*expected a .nc, .h5, .hdf5 or .csv"):
        write_trajectories(tmp_path / "x.txt", tr, p)
    assert list(tmp_path.iterdir()) == []
    write_trajectories(tmp_path / "x.csv", tr, p)
    assert [q.name for q in tmp_path.iterdir()] == ["x.csv"]


def test_compliance_checker_cf_1_11(two_points, tmp_path):
    """IOOS compliance-checker (CF-1.11): nothing but its name heuristic for a
    dimension called ``time`` (it asks for ``standard_name = "time"``, which
    CF-1.11 reserves for instants, units "s since DATE"; ours is the elapsed
    time of the simulation in s, so it has no standard_name)."""
    import json
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    exe = shutil.which("compliance-checker") or str(Path(sys.executable).with_name("compliance-checker"))
    if not Path(exe).exists():
        pytest.skip("compliance-checker is not installed")
    path, _, _ = two_points
    nc = tmp_path / "two.nc"
    shutil.copy(path, nc)
    rep = tmp_path / "cc.json"
    subprocess.run(
        [exe, "--test=cf:1.11", "--format=json", "-o", str(rep), str(nc)], capture_output=True, text=True, timeout=300
    )
    res = next(iter(json.loads(rep.read_text()).values()))
    msgs = [m for p in ("high_priorities", "medium_priorities", "low_priorities") for c in res[p] for m in c["msgs"]]
    assert msgs and all(m == "Coordinate variable 'time' should have standard_name='time', found: 'None'" for m in msgs)
