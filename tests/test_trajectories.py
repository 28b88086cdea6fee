"""Selected points' step responses stored in the atlas ([trajectories]),
checked against scipy.signal.lsim on the state matrix."""

import h5py
import numpy as np
import pytest
import scipy.signal as ss

import rtobjax
from rtobjax.errors import InputError

SWEEP = """
[sweep]
metrics = ["routh"]
[params]
preset = "hard"
J = [0.00072, 0.0072]
K_p = 400
g_d = { geomspace = [10, 10000, 7] }
g_r = { geomspace = [10, 10000, 7] }
[trajectories]
points = [{ J = 0.00072, g_d = 300, g_r = 300 }, { J = 0.0072, g_d = 100, g_r = 1000 }]
decimate = 5
t_end = 0.2
n_steps = 2000
"""


def test_stored_trajectories_match_lsim(tmp_path):
    out = tmp_path / "a.h5"
    rtobjax.run_sweep(rtobjax.parse_sweep(SWEEP), out)
    with h5py.File(out) as f:
        g = f["trajectories"]
        t = g["time"][()]
        y = g["tau_ext_hat"][()]
        gd, gr, J = g["g_d"][()], g["g_r"][()], g["J"][()]
        assert y.shape == (2, 401) and len(t) == 401
    grid = np.geomspace(10, 10000, 7)
    # nearest grid points of the requested values
    np.testing.assert_array_equal(gd, [grid[np.argmin(abs(grid - 300))], grid[np.argmin(abs(grid - 100))]])
    np.testing.assert_array_equal(gr, [grid[np.argmin(abs(grid - 300))], grid[np.argmin(abs(grid - 1000))]])
    for k in range(2):
        p = rtobjax.Params.preset("hard", J=J[k], K_p=400.0, g_d=gd[k], g_r=gr[k])
        A, b, c, d = (np.asarray(v) for v in rtobjax.state_space(p))
        tt = np.linspace(0, 0.2, 2001)
        _, yr, _ = ss.lsim((A, b[:, None], c[None, :], np.zeros((1, 1))), np.ones_like(tt), tt)
        np.testing.assert_allclose(y[k], yr[::5], rtol=1e-8, atol=1e-10 * np.abs(yr).max())
    # the atlas still opens as a plain Dataset; the group is beside it
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert "stable" in ds


@pytest.mark.parametrize(
    "bad,field",
    [
        ("points = [{ J = 0.00072, g_d = 300 }]", "trajectories.points[0]"),
        ("points = [{ J = 0.00072, g_d = 300, g_r = 300, K_p = 400 }]", "trajectories.points[0].K_p"),
        ("points = [{ J = 1.0, g_d = 300, g_r = 300 }]", "trajectories.points[0].J"),
        ("points = []", "trajectories.points"),
        ("points = [{ J = 0.00072, g_d = 300, g_r = 300 }]\ndecimate = 0", "trajectories.decimate"),
    ],
)
def test_bad_trajectories_table(bad, field):
    text = SWEEP.split("[trajectories]")[0] + "[trajectories]\n" + bad + "\n"
    with pytest.raises(InputError, match=field.replace("[", r"\[").replace("]", r"\]")):
        rtobjax.parse_sweep(text, source="t.toml")
