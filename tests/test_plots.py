"""rtobjax.reports.plots and `rtobjax plot`: every plot kind renders (Agg) from a small
atlas made here, to a PNG of the requested pixel size; bad input is one line,
exit 2, and no file."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

import rtobjax
from rtobjax.cli.main import main
from rtobjax.reports import plots

SWEEP = """
[sweep]
name = "plots-test"
metrics = ["stability"]
[params]
preset = "soft"
J = [0.00072, 0.0072]
K_p = [0.1, 400, 1000]
g_d = { geomspace = [10, 10000, 13] }
g_r = { geomspace = [10, 10000, 11] }
"""


@pytest.fixture(scope="module")
def atlas_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("atlas") / "small.h5"
    rtobjax.run_sweep(rtobjax.parse_sweep(SWEEP), p, force=True)
    return p


@pytest.fixture(scope="module")
def atlas(atlas_path):
    with rtobjax.open_atlas(atlas_path) as a:
        yield a


def _png_size(path: Path) -> tuple[int, int]:
    assert path.exists() and path.stat().st_size > 1000
    img = mpimg.imread(str(path))
    assert img.std() > 0.01  # not blank
    return img.shape[1], img.shape[0]


def _run(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    cap = capsys.readouterr()
    return e.value.code, cap.err


def test_slice_orientation_and_nearest(atlas):
    s = plots.slice2d(atlas, "f1", "g_d", "g_r", {"J": 0.007, "K_p": 390})
    assert s.z.shape == (11, 13)  # rows y = g_r, columns x = g_d
    assert s.fixed == {"J": 0.0072, "K_p": 400.0}
    full = atlas["f1"]
    np.testing.assert_array_equal(s.z, full[1, 1].T)
    s2 = plots.slice2d(atlas, "stable", "K_p", "g_d", {"J": 0.00072, "g_r": 300})
    assert s2.z.shape == (13, 3) and s2.z.dtype == bool


def test_verdict_classes():
    f1 = np.array([-1.0, 1.0, 1.0, -1.0])
    st = np.array([False, True, False, False])
    np.testing.assert_array_equal(plots.verdict_classes(f1, st), [0, 1, 2, 0])


@pytest.mark.parametrize(
    "kind, metric, size",
    [
        ("map", "spectral_abscissa", (640, 480)),
        ("map", "stable", (500, 400)),
        ("map", "max_stable_K_p", (700, 500)),  # inf where no K_p destabilises: hatched
        ("surface", "f1", (800, 600)),
        ("facet", "routh_c1", (900, 500)),
        ("facet-surface", "natural_frequency", (900, 700)),
    ],
)
def test_plot_kinds_render_at_requested_size(atlas, tmp_path, kind, metric, size):
    w = {"J": 0.0072, "K_p": 400}
    if kind == "map":
        fig = plots.plot_map(atlas, metric, "g_d", "g_r", w, size_px=size, dpi=100)
    elif kind == "surface":
        fig = plots.plot_map(atlas, metric, "g_d", "g_r", w, surface=True, size_px=size, dpi=100)
    else:
        fig = plots.plot_facets(
            atlas,
            metric,
            "g_d",
            "g_r",
            "K_p",
            {"J": 0.0072},
            surface=kind.endswith("surface"),
            size_px=size,
            dpi=100,
        )
    out = tmp_path / "f.png"
    plots.save(fig, out)
    assert _png_size(out) == size


def test_paper_and_verdict_figures(atlas, tmp_path):
    for name, fig, size in (
        ("paper", plots.paper_figure(atlas, size_px=(1050, 650), dpi=75), (1050, 650)),
        ("maps", plots.verdict_figure(atlas, size_px=(900, 600), dpi=75), (900, 600)),
    ):
        out = tmp_path / f"{name}.png"
        plots.save(fig, out)
        assert _png_size(out) == size


def test_paper_truth_colours(atlas, tmp_path):
    """The truth figure shows the third colour where f1 > 0 but unstable, the
    paper figure does not."""
    red = np.array([0xD7, 0x30, 0x1F]) / 255
    for truth, want in ((False, False), (True, True)):
        out = tmp_path / f"t{truth}.png"
        plots.save(plots.paper_figure(atlas, truth=truth, size_px=(900, 600), dpi=75), out)
        img = mpimg.imread(str(out))[..., :3]
        near = np.all(np.abs(img - red) < 0.12, axis=-1).mean()
        assert (near > 0.005) == want, near


def test_cli_plot_sizes(atlas_path, tmp_path, capsys):
    out = tmp_path / "cli.png"
    code = (
        main(
            [
                "plot",
                str(atlas_path),
                "--metric",
                "spectral_abscissa",
                "--x",
                "g_d",
                "--y",
                "g_r",
                "--where",
                "J=0.0072",
                "--where",
                "K_p=400",
                "-o",
                str(out),
                "--size",
                "640x400",
            ]
        )
        or 0
    )
    assert code == 0 and _png_size(out) == (640, 400)
    out2 = tmp_path / "facet.png"
    main(
        [
            "plot",
            str(atlas_path),
            "--metric",
            "stable",
            "--facet",
            "K_p",
            "--where",
            "J=0.0072",
            "-o",
            str(out2),
            "--width",
            "800",
            "--height",
            "500",
            "--dpi",
            "100",
        ]
    )
    assert _png_size(out2) == (800, 500)
    out3 = tmp_path / "surf.png"
    main(["plot", str(atlas_path), "--metric", "f1", "--surface", "-o", str(out3), "--size", "600x500"])
    assert _png_size(out3) == (600, 500)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--where", "K_env=10"], "'K_env' is not an axis"),
        (["--where", "Jx=1"], "'Jx' is not an axis"),
        (["--where", "J=5"], "J=5 is outside the axis range"),
        (["--where", "K_p=-3"], "K_p=-3 is outside the axis range"),
        (["--metric", "nope"], "no metric 'nope'"),
        (["--where", "J"], "expected NAME=VALUE"),
        (["--where", "J=abc"], "'abc' is not a number"),
        (["--x", "g_d", "--y", "g_d"], "different axes"),
        (["--facet", "zz"], "--facet 'zz' is not an axis"),
        (["--size", "12by3"], "--size"),
        (["--where", "g_d=100"], "g_d is a plotted axis"),
    ],
)
def test_cli_plot_bad_input(atlas_path, tmp_path, capsys, args, needle):
    out = tmp_path / "bad.png"
    code, err = _run(["plot", str(atlas_path), "-o", str(out), *args], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtobjax: error: "), err
    assert needle in lines[0], lines[0]
    assert not out.exists()


def test_cli_plot_bad_input_subprocess(atlas_path, tmp_path):
    """The installed entry point: exit status 2, one line on stderr, no file."""
    exe = Path(sys.executable).with_name("rtobjax")
    out = tmp_path / "bad.png"
    r = subprocess.run(
        [str(exe), "plot", str(atlas_path), "--metric", "f1", "--where", "J=1", "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "J=1 is outside the axis range" in r.stderr
    assert not out.exists()


def test_cli_plot_missing_atlas(tmp_path, capsys):
    out = tmp_path / "x.png"
    code, err = _run(["plot", str(tmp_path / "none.h5"), "-o", str(out)], capsys)
    assert code == 2 and "no such atlas file" in err and not out.exists()


def test_titles_carry_units_and_typeset_any_loop_field():
    from rtobjax.reports.plots import label, value_text

    assert value_text("K_s", 100.0, "N m rad-1") == "$K_{s}$ = 100 N m rad$^{-1}$"
    assert value_text("K_env", 1000.0, "N m rad-1") == "$K_{env}$ = 1000 N m rad$^{-1}$"
    assert value_text("T_d", 0.001, "s") == "$T_{d}$ = 0.001 s"
    assert label("spectral_abscissa", "s-1") == "spectral abscissa [s$^{-1}$]"
    assert label("w_i", "rad s-1") == "$w_{i}$ [rad s$^{-1}$]"


def test_plus_inf_is_hatched_not_grey_like_nan(atlas):
    """+inf (max_stable_K_p where no gain destabilises) is a value, NaN a hole:
    the map hatches the +inf cells and names them in the legend."""
    w = {"J": 0.0072, "K_p": 400}
    fig = plots.plot_map(atlas, "max_stable_K_p", "g_d", "g_r", w, size_px=(700, 500), dpi=100)
    labels = [t.get_text() for a in fig.axes if a.get_legend() for t in a.get_legend().get_texts()]
    z = np.asarray(atlas.dataset("max_stable_K_p")[atlas.nearest("J", 0.0072), atlas.nearest("K_p", 400)])
    assert np.isposinf(z).any()
    assert "+inf (no limit)" in labels
    hatches = [h for a in fig.axes for c in a.collections for h in (getattr(c, "hatches", None) or [c.get_hatch()])]
    assert "//" in hatches


@pytest.mark.parametrize("shade", [False, True])
def test_fast_surface_renders_as_plot_surface(shade):
    # the numpy-built surface against matplotlib's own plot_surface with the
    # same per-face colours: byte-identical PNGs, and the non-finite case
    # (matplotlib drops those vertices) goes through plot_surface itself
    import io

    import matplotlib.colors as mcolors
    from matplotlib.figure import Figure

    from rtobjax.reports.plots import _surface

    rng = np.random.default_rng(5)
    X, Y = np.meshgrid(np.linspace(1, 4, 23), np.linspace(1, 4, 17))
    Z = np.sin(3 * X) * np.cos(2 * Y) + 0.1 * rng.standard_normal(X.shape)
    colors = mcolors.to_rgba_array(rng.choice(["#fde725", "#3b528b", "#d62728"], X.size)).reshape(X.shape + (4,))
    kw = dict(linewidth=0, antialiased=False, shade=shade)
    if shade:
        kw["lightsource"] = mcolors.LightSource(azdeg=300, altdeg=55)

    def png(draw, z):
        fig = Figure(figsize=(4, 3), dpi=80)
        ax = fig.add_subplot(projection="3d", computed_zorder=False)
        draw(ax, z)
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        return buf.getvalue()

    for z in (Z, np.where(X + Y > 7, np.nan, Z)):
        ref = png(lambda ax, z: ax.plot_surface(X, Y, z, facecolors=colors, rstride=1, cstride=1, **dict(kw)), z)
        got = png(lambda ax, z: _surface(ax, X, Y, z, colors, 1, **dict(kw)), z)
        assert got == ref
