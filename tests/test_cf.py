"""Atlases read by clients nobody here wrote: the IOOS compliance-checker
(CF-1.11, 0 errors and 0 warnings on atlases of every metric group and of
every built-in loop), xarray through both engines (root and
``/trajectories``, values compared with what the sweep asked for), ``ncdump``
where installed, and cf-units for every unit string the package writes."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rtobjax
from rtobjax.loops import LOOPS
from rtobjax.loops.base import SIGNAL_UNITS
from rtobjax.metrics import EXTRA_PARAMS, METRICS

HEAD = '[sweep]\nname = "{name}"\nloop = "{loop}"\nmetrics = {metrics}\n[params]\npreset = "hard"\n'
GRID = "g_d = { geomspace = [10, 10000, 4] }\ng_r = { geomspace = [10, 10000, 3] }\n"

#: (loop, metric groups, extra [params] lines): every group and every built-in loop at least once
CASES = {
    "rigid_all": ("rigid", ["stability", "time", "digital"], "J = [0.00072, 0.0072]\nT_s = 0.0001\n"),
    "rigid_routh": ("rigid", ["routh", "frequency", "time_digital"], "K_p = [100, 400]\nT_s = 0.0002\n"),
    "two_inertia": ("two_inertia", ["stability"], "K_s = [100, 1000]\n"),
    "rigid_sensing": ("rigid_sensing", ["routh"], "T_d = [0.0001, 0.001]\n"),
}
TRAJ = "[trajectories]\npoints = [{ J = 0.0072, g_d = 300, g_r = 300 }, { J = 0.00072, g_d = 10, g_r = 10000 }]\n"
TRAJ += "decimate = 4\nt_end = 0.1\nn_steps = 400\n"


def _text(name):
    loop, groups, extra = CASES[name]
    text = HEAD.format(name=name, loop=loop, metrics=json.dumps(groups)) + extra + GRID
    return text + (TRAJ if name == "rigid_all" else "")


@pytest.fixture(scope="module")
def atlases(tmp_path_factory):
    d = tmp_path_factory.mktemp("cf")
    out = {}
    for name in CASES:
        out[name] = d / f"{name}.nc"  # the checker picks its reader by the suffix
        rtobjax.run_sweep(rtobjax.parse_sweep(_text(name), source=f"{name}.toml"), out[name])
    return out


def _cf_failures(path):
    exe = Path(sys.executable).with_name("compliance-checker")
    if not exe.exists():
        pytest.skip("compliance-checker is not installed (pip install -e '.[test]' installs it)")
    r = subprocess.run(
        [str(exe), "--test=cf:1.11", "--format=json", "-o", "-", str(path)], capture_output=True, text=True
    )
    rep = json.loads(r.stdout)["cf:1.11"]
    fails = []
    for item in rep["all_priorities"]:
        scored, possible = item["value"]
        if item["weight"] >= 2 and scored < possible:  # 3: error, 2: warning
            fails.append(f"{item['name']}: {item['msgs']}")
    return fails


@pytest.mark.heavy
@pytest.mark.parametrize("name", list(CASES))
def test_compliance_checker_cf_1_11_clean(atlases, name):
    assert _cf_failures(atlases[name]) == []


@pytest.mark.heavy
@pytest.mark.parametrize("engine", ["h5netcdf", "netcdf4"])
def test_xarray_root_labels_and_values(atlases, engine):
    xr = pytest.importorskip("xarray")
    if engine == "netcdf4":
        pytest.importorskip("netCDF4")
    path = atlases["rigid_all"]
    with xr.open_dataset(path, engine=engine) as ds, rtobjax.open_atlas(path) as a:
        np.testing.assert_array_equal(ds.J.values, [0.00072, 0.0072])
        np.testing.assert_allclose(ds.g_d.values, np.geomspace(10, 10000, 4), rtol=1e-15)
        assert ds.J.attrs["units"] == "kg m2" and ds.J.attrs["long_name"]
        # fixed parameters: scalar coordinates with units (the hard preset: K_env = 1000 N m/rad)
        assert ds.K_env.ndim == 0 and float(ds.K_env) == 1000.0 and ds.K_env.attrs["units"] == "N m rad-1"
        assert float(ds.T_s) == 1e-4 and ds.T_s.attrs["units"] == "s"
        assert "K_env" in ds.stable.coords
        # booleans decode to bool: ~stable is a logical not
        assert ds.stable.dtype == bool
        np.testing.assert_array_equal((~ds.stable).values, ~a["stable"])
        np.testing.assert_array_equal(ds.spectral_abscissa.values, a["spectral_abscissa"])
        assert ds.spectral_abscissa.attrs["units"] == "s-1"
        for v in list(ds.data_vars) + list(ds.coords):
            assert ds[v].attrs.get("long_name"), v
        assert ds.attrs["Conventions"] == "CF-1.11" and ds.attrs["title"] and ds.attrs["history"]


@pytest.mark.heavy
@pytest.mark.parametrize("engine", ["h5netcdf", "netcdf4"])
def test_xarray_trajectories_group(atlases, engine):
    xr = pytest.importorskip("xarray")
    if engine == "netcdf4":
        pytest.importorskip("netCDF4")
    grid = np.geomspace(10, 10000, 4)
    with xr.open_dataset(atlases["rigid_all"], engine=engine, group="trajectories") as g:
        assert g.sizes["point"] == 2 and g.sizes["time"] == 101
        np.testing.assert_allclose(g.time.values, np.linspace(0, 0.1, 401)[::4], rtol=1e-12, atol=1e-15)
        assert g.time.attrs["units"] == "s"
        # one value per point: the nearest grid values of what was asked
        np.testing.assert_array_equal(g.J.values, [0.0072, 0.00072])
        np.testing.assert_array_equal(g.g_d.values, [grid[np.argmin(abs(grid - 300))], 10.0])
        assert g.tau_ext_hat.dims == ("point", "time") and g.tau_ext_hat.attrs["units"] == "N m"
        assert g.omega.attrs["units"] == "rad s-1"
        # the step response, checked against the rigid loop's own simulator at the first point
        p = rtobjax.Params.preset("hard", J=0.0072, K_p=rtobjax.Params().K_p, g_d=float(g.g_d[0]), g_r=float(g.g_r[0]))
        ref = rtobjax.simulate(p, t_end=0.1, n_steps=400)
        np.testing.assert_allclose(g.tau_ext_hat.values[0], np.asarray(ref.tau_ext_hat)[::4], rtol=1e-9, atol=1e-12)


@pytest.mark.heavy
def test_ncdump_reads_the_atlas(atlases):
    exe = shutil.which("ncdump")
    if exe is None:
        pytest.skip("ncdump is not installed on this machine (netCDF-C utilities)")
    r = subprocess.run([exe, "-h", str(atlases["rigid_all"])], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "stable(J, g_d, g_r)" in r.stdout
    assert ':Conventions = "CF-1.11"' in r.stdout


def test_every_unit_is_udunits_and_spelled_one_way():
    cf_units = pytest.importorskip("cf_units")
    units = {}
    for loop in LOOPS.values():
        units.update({f"{loop.name}.{k}": u for k, u in loop.units.items()})
    units.update({f"signal {k}": u for k, u in SIGNAL_UNITS.items()})
    units.update({f"extra {k}": v[0] for k, v in EXTRA_PARAMS.items()})
    units.update({f"metric {k}": METRICS.unit(k) for k in METRICS if METRICS.unit(k)})
    for where, u in units.items():
        cf_units.Unit(u)  # raises on a unit UDUNITS cannot parse
        # one spelling: products by spaces, powers by trailing integers ("kg m2", "rad s-1")
        assert "/" not in u and "^" not in u and "*" not in u, f"{where}: {u!r}"
