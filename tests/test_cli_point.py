"""``rtobjax point``: one design point's metrics and figure, and its errors."""

import json

import numpy as np
import pytest
from helpers import one_line_error, run_cli

import rtobjax

SWEEP = """
[sweep]
name = "point-test"
metrics = ["stability", "frequency"]
[params]
preset = "soft"
J = 0.00072
K_p = [100, 400]
g_d = { geomspace = [100, 1000, 3] }
g_r = { geomspace = [100, 1000, 3] }
"""


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("point")
    sweep = d / "s.toml"
    sweep.write_text(SWEEP)
    atlas = d / "s.h5"
    rtobjax.run_sweep(rtobjax.load_sweep(sweep), atlas)
    return d, sweep, atlas


def _null_to_nan(v):
    return np.nan if v is None else (np.inf if v == "inf" else v)


@pytest.mark.heavy
def test_json_and_figure_from_an_atlas_match_the_atlas(files):
    d, sweep, atlas = files
    g = float(np.geomspace(100, 1000, 3)[1])
    code, _, err = run_cli(
        "point",
        str(atlas),
        "--where",
        "K_p=400",
        "--where",
        f"g_d={g!r}",
        "--where",
        "g_r=1000",
        "-o",
        str(d / "p.png"),
        "--json",
        str(d / "p.json"),
    )
    assert code == 0, err
    assert (d / "p.png").stat().st_size > 10_000
    doc = json.loads((d / "p.json").read_text())
    assert doc["params"]["K_p"] == 400 and doc["params"]["g_r"] == 1000 and doc["loop"] == "rigid"
    with rtobjax.open_atlas(str(atlas)) as a:
        idx = (a.nearest("K_p", 400), a.nearest("g_d", g), a.nearest("g_r", 1000))
        for group in ("stability", "frequency"):
            for k, v in doc["metrics"][group].items():
                want = np.asarray(a.dataset(k)[idx])
                got = _null_to_nan(v)
                if want.dtype.kind in "bu":
                    assert bool(got) == bool(want), k
                else:
                    # where a peak is reached is ill-conditioned (f' = 0 there: a
                    # rounding-level change of f moves x by ~sqrt of it), and the
                    # point command and the sweep engine compile different batch
                    # programs: 3e-9 apart seen; every other value agrees to 1e-12
                    rtol = 1e-7 if k.endswith("peak_frequency") else 1e-12
                    np.testing.assert_allclose(got, want, rtol=rtol, err_msg=k)
    assert set(doc["metrics"]["time"]) >= {"overshoot", "settling_time", "iae"}


@pytest.mark.heavy
@pytest.mark.parametrize(
    "args, needles",
    [
        (
            ["--where", "K_p=400", "--where", "g_d=100", "--where", "g_r=101"],
            ["g_r=101", "not a grid value", "316.228"],
        ),
        (["--where", "K_p=400", "--where", "g_d=100"], ["axis g_r needs --where g_r=VALUE", "100, 316.228, 1000"]),
        (
            ["--where", "K_p=400", "--where", "g_d=100", "--where", "g_r=100", "--where", "K_s=3"],
            ["'K_s' is not an axis"],
        ),
        (["--where", "K_p=4x"], ["is not a number"]),
    ],
)
def test_bad_where_is_one_line_and_writes_nothing(files, args, needles):
    d, sweep, atlas = files
    out = d / "bad.png"
    code, _, err = run_cli("point", str(sweep), *args, "-o", str(out))
    one_line_error(code, err, *needles)
    assert not out.exists()


@pytest.mark.heavy
def test_no_output_and_missing_file(files):
    d, sweep, atlas = files
    one_line_error(*run_cli("point", str(sweep), "--where", "K_p=400")[::2], "-o POINT.png and/or --json")
    one_line_error(*run_cli("point", str(d / "nope.toml"), "--json", str(d / "x.json"))[::2], "no such file")
    assert not (d / "x.json").exists()


@pytest.mark.heavy
def test_guidelines_report_performance_on_a_frequency_atlas(files):
    """`rtobjax guidelines` on this atlas (stability + frequency): per slice the
    largest force bandwidth meeting the margins, against the atlas' own arrays."""
    d, sweep, atlas = files
    md, js = d / "g.md", d / "g.json"
    code, _, err = run_cli("guidelines", str(atlas), "-o", str(md), "--json", str(js), "--min-phase-margin", "40")
    assert code == 0, err
    doc = json.loads(js.read_text())
    assert doc["options"]["margins"]["min_phase_margin"] == 40
    assert "Performance (frequency group)" in md.read_text()
    with rtobjax.open_atlas(str(atlas)) as a:
        k = {
            m: np.asarray(a.dataset(m)[:])
            for m in ("stable", "marginal", "gain_margin", "phase_margin", "sensitivity_peak", "force_bandwidth")
        }
        for s in doc["slices"]:
            i = s["index"]["K_p"]
            ok = (
                k["stable"][i].astype(bool)
                & ~k["marginal"][i].astype(bool)
                & (k["gain_margin"][i] >= 6)
                & (k["phase_margin"][i] >= 40)
                & (k["sensitivity_peak"][i] <= 2)
            )
            perf = s["performance"]
            assert perf["n_candidates"] == int(ok.sum())
            if ok.any():
                assert perf["best"]["force_bandwidth"] == float(k["force_bandwidth"][i][ok].max())
            else:
                assert perf["best"] is None
