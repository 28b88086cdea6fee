"""The float32 compute mode: validated against float64 on a sample, refused
where its verdicts are unreliable."""

import json

import h5py
import numpy as np
import pytest

import rtobjax
from rtobjax.errors import InputError

BASE = """
[sweep]
compute_dtype = "float32"
float32_tolerance = {tol}
metrics = ["routh"]
[params]
preset = "soft"
J = 0.0072
K_p = {kp}
g_d = {gd}
g_r = {gr}
"""


def test_float32_far_from_boundary_is_accepted_and_recorded(tmp_path):
    text = BASE.format(tol=0.05, kp=400, gd="{ geomspace = [10, 10000, 30] }", gr="{ geomspace = [10, 10000, 30] }")
    out = tmp_path / "f32.h5"
    rtobjax.run_sweep(rtobjax.parse_sweep(text), out)
    ref = rtobjax.evaluate(rtobjax.parse_sweep(text.replace('compute_dtype = "float32"', "")))
    with h5py.File(out) as f:
        assert f.attrs["compute_dtype"] == "float32"
        n = int(f.attrs["float32_check_points"])
        dis = json.loads(f.attrs["float32_check_disagree"])
        st = f["stable"][()].astype(bool)
    assert n == 900  # the whole (small) sweep was checked
    # the recorded disagreement is the real one, counted independently here
    assert dis["stable"] == int(np.sum(st != ref["stable"]))
    assert np.mean(st != ref["stable"]) <= 0.05


def test_float32_at_the_boundary_is_refused(tmp_path):
    # K_p within 1e-6 (relative) of the exact stability limit: float32's
    # rounding of the Hurwitz determinant decides the verdict there
    k = float(rtobjax.analyze(rtobjax.Params.preset("soft", J=0.0072, K_p=400.0, g_d=10.0, g_r=10.0))["max_stable_K_p"])
    assert np.isfinite(k) and k > 0
    kp = f"{{ linspace = [{k * (1 - 1e-6)!r}, {k * (1 + 1e-6)!r}, 201] }}"
    text = BASE.format(tol=0.01, kp=kp, gd=10, gr="[10, 11]")
    out = tmp_path / "f32.h5"
    with pytest.raises(InputError, match="compute_dtype: float32 verdicts differ"):
        rtobjax.run_sweep(rtobjax.parse_sweep(text, source="edge.toml"), out)
    assert not out.exists() and not (tmp_path / "f32.h5.part").exists()
    # the in-memory engine applies the same check
    with pytest.raises(InputError, match="compute_dtype: float32 verdicts differ"):
        rtobjax.evaluate(rtobjax.parse_sweep(text, source="edge.toml"))
