"""One CLI convention across the sub-commands: ``-o/--output`` everywhere (the
old spellings still work, hidden), "wrote PATH" on stderr for every file,
enumerations listed by ``--help``, ``plot --where`` on the grid (or
``--nearest``), and progress lines that say what they count."""

from __future__ import annotations

import io

import numpy as np
import pytest
from helpers import one_line_error, run_cli

import rtobjax
from rtobjax.reports import plots
from rtobjax.sweeping.engine import Progress, Status

SWEEP = """
[sweep]
name = "conventions"
metrics = ["stability"]
[params]
preset = "soft"
J = [0.00072, 0.0072]
K_p = [400, 1000]
g_d = { geomspace = [10, 10000, 7] }
g_r = { geomspace = [10, 10000, 6] }
"""


@pytest.fixture(scope="module")
def atlas_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("atlas") / "small.h5"
    rtobjax.run_sweep(rtobjax.parse_sweep(SWEEP), p, force=True)
    return p


# ------------------------------------------------------------------ --help


@pytest.mark.parametrize(
    "cmd, listed",
    [
        ("simulate", ["[soft|medium|hard|hardest]", "[step|ramp|sine]", "[backward_euler|tustin|zoh]"]),
        ("simulate", ["--frequency-hz", "[Hz]", "T_s [s]", "--set T_s"]),
        ("bench", ["core, sweep, gpu, sim, loops"]),
    ],
)
def test_help_lists_choices(cmd, listed):
    code, out, _ = run_cli(cmd, "--help")
    assert code == 0
    text = " ".join(out.split())
    for s in listed:
        assert s in text, (s, out)


@pytest.mark.parametrize(
    "cmd, hidden", [("simulate", "--out"), ("paper", "--out"), ("bench", "--out"), ("guidelines", "--md")]
)
def test_output_option_everywhere_old_spelling_hidden(cmd, hidden):
    code, out, _ = run_cli(cmd, "--help")
    assert code == 0 and "-o, --output" in out
    assert f"{hidden} " not in out and f"{hidden}," not in out
    if cmd == "simulate":
        assert "--frequency " not in out and "--T_s" not in out


def test_bad_choice_is_one_line_naming_the_option(tmp_path):
    code, _, err = run_cli("simulate", "--method", "euler", "--T-s", "1e-3", "-o", str(tmp_path / "x.h5"))
    one_line_error(code, err, "--method", "tustin")
    code, _, err = run_cli("bench", "nope")
    one_line_error(code, err, "'nope' is not one of", "core")
    assert list(tmp_path.iterdir()) == []


# -------------------------------------------------------- simulate aliases


@pytest.mark.heavy
def test_simulate_aliases_and_wrote_on_stderr(tmp_path):
    base = ["simulate", "--preset", "soft", "--t-end", "0.05", "--n-steps", "50", "--quiet"]
    files = {}
    for opt in ("-o", "--output", "--out"):
        f = tmp_path / f"{opt.strip('-')}.csv"
        code, out, err = run_cli(*base, opt, str(f))
        assert code == 0 and out == "" and err.strip() == f"wrote {f} (1 point(s) x 51 samples)"
        files[opt] = f.read_text()
    assert len(set(files.values())) == 1
    # the sample period spelled as in TOML, or by its option (old and new spellings)
    texts = []
    for how in (["--set", "T_s=1e-3"], ["--T-s", "1e-3"], ["--T_s", "1e-3"]):
        f = tmp_path / "d.csv"
        code, _, err = run_cli(*base, *how, "-o", str(f))
        assert code == 0, err
        texts.append(f.read_text())
    assert len(set(texts)) == 1 and texts[0] != files["-o"]
    # --frequency (old) = --frequency-hz
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    run_cli(*base, "--shape", "sine", "--frequency", "20", "-o", str(a))
    run_cli(*base, "--shape", "sine", "--frequency-hz", "20", "-o", str(b))
    assert a.read_text() == b.read_text()


def test_simulate_status_line_while_compiling(tmp_path):
    f = tmp_path / "s.h5"
    code, _, err = run_cli("simulate", "--preset", "soft", "--t-end", "0.05", "-o", str(f))
    lines = err.strip().splitlines()
    assert code == 0 and lines[0].startswith("simulate: compiling the kernel and simulating 1 point(s) x")
    assert "done in" in lines[1] and lines[-1] == f"wrote {f} (1 point(s) x 2001 samples)"
    assert "%" not in err and "ETA" not in err


# -------------------------------------------------------------- plot --where


def test_plot_where_off_grid_is_an_error_listing_the_grid(atlas_path, tmp_path):
    out = tmp_path / "p.png"
    code, _, err = run_cli("plot", str(atlas_path), "--where", "J=0.007", "--where", "K_p=400", "-o", str(out))
    line = one_line_error(code, err, "--where J=0.007", "not a grid value", "0.00072, 0.0072", "--nearest")
    assert "(0.0072)" in line  # the nearest, named
    code, _, err = run_cli("plot", str(atlas_path), "--where", "K_p=500", "-o", str(out))
    one_line_error(code, err, "K_p=500", "400, 1000")
    # outside the range: the range and the grid
    code, _, err = run_cli("plot", str(atlas_path), "--where", "J=1", "--nearest", "-o", str(out))
    one_line_error(code, err, "J=1 is outside the axis range", "0.00072, 0.0072")
    # a plotted axis cannot be fixed, on the grid or off it
    code, _, err = run_cli("plot", str(atlas_path), "--where", "g_d=123", "-o", str(out))
    one_line_error(code, err, "g_d is a plotted axis")
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_plot_nearest_says_which_value_and_grid_values_pass(atlas_path, tmp_path):
    out = tmp_path / "sub" / "p.png"  # the missing folder is made
    code, _, err = run_cli(
        "plot", str(atlas_path), "--where", "J=0.007", "--where", "K_p=400", "--nearest", "-o", str(out)
    )
    assert code == 0, err
    lines = err.strip().splitlines()
    assert lines == ["--where J=0.007: not a grid value; using the nearest, 0.0072", f"wrote {out}"]
    assert out.stat().st_size > 1000
    # grid values as printed (6 significant digits) are grid values: no message
    g = np.geomspace(10, 10000, 7)
    code, _, err = run_cli(
        "plot", str(atlas_path), "--x", "g_r", "--y", "K_p", "--where", f"g_d={g[3]:.6g}", "-o", str(out)
    )
    assert code == 0 and err.strip() == f"wrote {out}", err


def test_grid_text_and_match():
    ax = np.geomspace(10, 10000, 151)
    assert plots.grid_match(ax, float(f"{ax[40]:.6g}")) == 40
    assert plots.grid_match(ax, 300.0) is None
    assert plots.grid_match(np.array([0.0, 1.0]), 0.0) == 0
    t = plots.grid_text(ax, 300.0)
    assert t.startswith("10, 10.4713, 10.9648 ... ") and t.endswith("(151 values)")
    i = int(np.searchsorted(ax, 300.0))
    assert f"{ax[i - 1]:.6g}, {ax[i]:.6g}" in t


# ----------------------------------------------------- guidelines, bench, paper


def test_guidelines_output_md_alias_json_and_wrote(atlas_path, tmp_path):
    md1, md2, js = tmp_path / "a" / "g.md", tmp_path / "g2.md", tmp_path / "g.json"
    code, out, err = run_cli("guidelines", str(atlas_path), "-o", str(md1), "--json", str(js))
    assert code == 0 and out == "", err
    assert err.strip().splitlines() == [f"wrote {js}", f"wrote {md1}"]
    code, _, err = run_cli("guidelines", str(atlas_path), "--md", str(md2))
    assert code == 0 and err.strip() == f"wrote {md2}"
    assert md1.read_text() == md2.read_text() and js.read_text().startswith("{")
    code, _, err = run_cli("guidelines", str(atlas_path), "-o", str(tmp_path))
    one_line_error(code, err, "--output", "is a folder")


def test_bench_output_alias_and_wrote(tmp_path, monkeypatch):
    import rtobjax.bench as B

    monkeypatch.setattr(B, "machine", lambda: "test machine")
    monkeypatch.setattr(B, "run", lambda name, quick=False: f"## {name} (quick={quick})\n")
    for opt in ("-o", "--out"):
        f = tmp_path / opt.strip("-") / "b.md"
        code, out, err = run_cli("bench", "core", "sim", "--quick", opt, str(f))
        assert code == 0 and err.strip() == f"wrote {f}", err
        assert "## core (quick=True)" in out and "## sim" in out
        assert f.read_text().startswith("machine: test machine")


def test_paper_output_alias_and_wrote(tmp_path, monkeypatch):
    import rtobjax.reports.paper as P

    seen = []

    def fake(out, pdf=False, grid=None, progress=True):
        seen.append((str(out), grid, progress))
        (tmp_path / "x").mkdir(exist_ok=True)
        return tmp_path / "x" / "REPORT.md"

    monkeypatch.setattr(P, "run_paper", fake)
    for opt in ("-o", "--output", "--out"):
        code, _, err = run_cli("paper", opt, str(tmp_path / "x"), "--grid", "11", "--quiet")
        assert code == 0 and err.startswith(f"wrote {tmp_path / 'x'} (REPORT.md"), err
    assert seen == [(str(tmp_path / "x"), 11, False)] * 3
    f = tmp_path / "file"
    f.write_text("")
    code, _, err = run_cli("paper", "-o", str(f))
    one_line_error(code, err, "--output", "is a file")


# ------------------------------------------------------------------ progress


def test_progress_compiling_status_then_counts():
    s = io.StringIO()
    p = Progress(100, "sweep x", stream=s)
    p(0, 100)  # the engine's first call, before any chunk: no 0 % line
    p(10, 100)
    p(100, 100)
    lines = s.getvalue().splitlines()
    assert lines[0] == "sweep x: compiling the kernel..."
    assert "10/100 points" in lines[1] and "compiled and ran the first part in" in lines[1]
    assert "100/100 points in" in lines[2] and "ETA" not in lines[2]
    assert not any(" 0.0%" in ln for ln in lines)


def test_progress_units_and_status():
    s = io.StringIO()
    p = Progress(13, "figures", stream=s, unit="figures", compiling=None)
    for i in range(1, 14):
        p(i, 13)
    assert "13/13 figures" in s.getvalue().splitlines()[-1] and "pts" not in s.getvalue()
    s = io.StringIO()
    st = Status("time domain", stream=s)
    st("compiling the kernel and simulating 13 step responses x 4001 samples...")
    st.done("13 runs")
    lines = s.getvalue().splitlines()
    assert lines[0].startswith("time domain: compiling the kernel") and lines[1].startswith(
        "time domain: 13 runs, done in"
    )
