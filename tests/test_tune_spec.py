"""Tune files are fully checked when parsed: every bad input is one line that
names the file and the key, exit status 2, and no output file (no compile
needed: these tests run in milliseconds)."""

import math

import pytest
from helpers import one_line_error, run_cli

import rtobjax as r
from rtobjax.tuning import load_tune, parse_tune

GOOD = """
[tune]
maximize = "force_bandwidth"
constraints = ["stable", "gain_margin >= 6", "sensitivity_peak <= 2"]
[fixed]
J = 0.0072
[design]
g_d = { min = 10, max = 1e4 }
K_p = { min = 1, max = 100, scale = "linear" }
[[cases]]
preset = "soft"
[[cases]]
name = "stiff"
K_env = 1000.0
"""


def test_good_file_parses_to_its_parts():
    s = parse_tune(GOOD)
    assert [v.name for v in s.variables] == ["g_d", "K_p"]
    assert s.variables[0].scale == "log" and s.variables[1].scale == "linear"
    assert [str(c) for c in s.constraints] == ["stable", "gain_margin >= 6", "sensitivity_peak <= 2"]
    assert [n for n, _ in s.cases] == ["soft", "stiff"]
    assert s.cases[0][1] == r.PRESETS["soft"] and s.cases[1][1] == {"K_env": 1000.0}
    assert s.fixed["J"] == 0.0072 and "g_d" not in s.fixed and "K_p" not in s.fixed
    assert s.groups == ["frequency"]  # stable comes with it
    v = s.variables[0]
    assert math.isclose(v.to_value(v.to_unit(300.0)), 300.0)


@pytest.mark.parametrize(
    "edit, key",
    [
        (('maximize = "force_bandwidth"', 'maximize = "no_such"'), "tune.maximize"),
        (('maximize = "force_bandwidth"', 'maximize = "stable"'), "tune.maximize"),
        (('maximize = "force_bandwidth"', 'maximize = "stable_probability"'), "tune.maximize"),
        (('maximize = "force_bandwidth"', 'maximize = "force_bandwidth"\nminimize = "force_peak"'), "tune"),
        (('"gain_margin >= 6"', '"gain_margin >> 6"'), "tune.constraints[1]"),
        (('"gain_margin >= 6"', '"gain_margin >= six"'), "tune.constraints[1]"),
        (('"gain_margin >= 6"', '"valid_no >= 6"'), "tune.constraints[1]"),
        (('"stable"', '"gain_margin"'), "tune.constraints[0]"),
        (("g_d = { min = 10, max = 1e4 }", "g_x = { min = 10, max = 1e4 }"), "design.g_x"),
        (("g_d = { min = 10, max = 1e4 }", "g_d = { min = 1e4, max = 10 }"), "design.g_d"),
        (("g_d = { min = 10, max = 1e4 }", "g_d = { min = 10, max = 1e4, scale = 'cubic' }"), "design.g_d.scale"),
        (("g_d = { min = 10, max = 1e4 }", "g_d = { min = 0, max = 1e4 }"), "design.g_d.min"),
        (("g_d = { min = 10, max = 1e4 }", "g_d = [10, 1e4]"), "design.g_d"),
        (("K_env = 1000.0", "K_env = 1000.0\ng_d = 5.0"), "cases[1].g_d"),
        (("K_env = 1000.0", "K_env = -1.0"), "cases[1].K_env"),
        (('preset = "soft"', 'preset = "mushy"'), "cases[0].preset"),
        (("J = 0.0072", "J = 0.0072\nfoo = 1"), "fixed.foo"),
        (("[fixed]", "starts = 0\n[fixed]"), "tune.starts"),
        (("[fixed]", "[options.time]\nt_end = 1\n[fixed]"), "options.time"),
        (("[fixed]", "[plot]\nresolution = 3\n[fixed]"), "plot.resolution"),
        (("[fixed]", "[bogus]\n[fixed]"), "bogus"),
    ],
)
def test_bad_input_one_line_naming_the_key(tmp_path, edit, key):
    text = GOOD.replace(*edit)
    assert text != GOOD
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "result.json"
    code, _o, err = run_cli("tune", str(path), "-o", str(out), "--plot", str(tmp_path / "p.png"))
    one_line_error(code, err, str(path), key)
    assert not out.exists() and not (tmp_path / "p.png").exists()
    assert list(tmp_path.iterdir()) == [path]


def test_missing_file_and_cli_options(tmp_path):
    code, _o, err = run_cli("tune", str(tmp_path / "none.toml"))
    one_line_error(code, err, "none.toml", "no such tune file")
    path = tmp_path / "t.toml"
    path.write_text(GOOD)
    code, _o, err = run_cli("tune", str(path), "--starts", "0")
    one_line_error(code, err, "--starts")
    code, _o, err = run_cli("tune", str(path), "-o", str(tmp_path))
    one_line_error(code, err, "--output", "folder")


def test_shipped_tune_files_parse():
    from pathlib import Path

    files = sorted((Path(__file__).parent.parent / "tunes").glob("*.toml"))
    assert len(files) >= 3
    for f in files:
        s = load_tune(f)
        assert s.variables and s.constraints
