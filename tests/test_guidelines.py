"""rtobjax.reports.guidelines and `rtobjax guidelines`.

Synthetic atlases (written here with h5py in the atlas format) have a known
structure: stable only where g_d < g_r / 4 (and, in a second environment,
also g_r > 100). On a small real sweep, every claim's verdict is recomputed
here from numpy eigenvalues of ``rtobjax.state_space`` and the paper's eq. (3)
written out, not from the module's own code.
"""

from __future__ import annotations

import json
import math

import h5py
import jax
import numpy as np
import pytest

import rtobjax
from rtobjax.cli.main import main
from rtobjax.reports import guidelines as G

GRID = np.geomspace(10.0, 1e4, 31)  # 0.1-decade steps; 10^1.5 and 10^3.5 are on it
K_P = 100.0


def write_atlas(path, axes: dict, metrics: dict, fixed: dict, kinds: dict | None = None, name="synthetic"):
    """Mirror of the atlas format (rtobjax/atlas.py): root axes, metric datasets
    in axis order, bools as uint8 with rtobjax_kind='bool', JSON root attrs."""
    kinds = kinds or {}
    with h5py.File(path, "w", track_order=True) as f:
        for k, v in axes.items():
            d = f.create_dataset(k, data=np.asarray(v, float))
            d.make_scale(k)
        for k, v in metrics.items():
            v = np.asarray(v)
            kind = kinds.get(k, "bool" if v.dtype == bool else "float")
            d = f.create_dataset(k, data=v.astype(np.uint8) if kind == "bool" else v.astype(float))
            d.attrs["rtobjax_kind"] = kind
        a = f.attrs
        a["rtobjax_atlas"] = 1
        a["rtobjax_version"] = rtobjax.__version__
        a["sweep_name"] = name
        a["preset"] = ""
        a["dims"] = json.dumps(list(axes))
        a["fixed_params"] = json.dumps(fixed)
        a["units"] = json.dumps({})
        a["metric_groups"] = json.dumps(["stability"])
    return str(path)


def synthetic_planes(g_d, g_r, k_env):
    """(g_d, g_r)-oriented planes of the synthetic truth."""
    gd, gr = np.meshgrid(g_d, g_r, indexing="ij")
    stable = gd < gr / 4
    if k_env > 100:
        stable &= gr > 100
    dist = (np.log10(gd) - 1.5) ** 2 + (np.log10(gr) - 3.5) ** 2
    sa = np.where(stable, -100.0 / (1.0 + dist) + (5.0 if k_env > 100 else 0.0), 1.0 + dist)
    mk = np.where(gr < 1000, 1000.0, 150.0)
    paper = stable | (gd < gr)  # f1 > 0 on a wider set: counterexamples where g_r/4 <= g_d < g_r
    return stable, sa, mk, paper


@pytest.fixture
def synth(tmp_path):
    """Atlas with axes (K_env[2], g_r, g_d): g_r before g_d to test the orientation."""
    envs = [10.0, 1000.0]
    planes = [synthetic_planes(GRID, GRID, k) for k in envs]
    metrics = {}
    for i, key in enumerate(["stable", "spectral_abscissa", "max_stable_K_p", "stable_paper"]):
        metrics[key] = np.stack([np.swapaxes(p[i], 0, 1) for p in planes])
    metrics["marginal"] = np.zeros_like(metrics["stable"])
    metrics["valid"] = np.ones_like(metrics["stable"])
    path = write_atlas(
        tmp_path / "synth.h5",
        {"K_env": envs, "g_r": GRID, "g_d": GRID},
        metrics,
        {"J": 0.00072, "K_t": 0.135, "B": 0.01, "B_n": 0.0, "K_p": K_P},
    )
    return path, envs, planes


def test_synthetic_rule_best_point_and_robust_region(synth):
    path, envs, planes = synth
    with rtobjax.open_atlas(path) as a:
        g = G.guidelines([a])
    assert len(g.slices) == 2
    ratio = GRID[:, None] / GRID[None, :]
    for s, k_env, (stable, sa, mk, paper) in zip(g.slices, envs, planes, strict=True):
        assert s.params["K_env"] == k_env
        assert s.stable_fraction == stable.sum() / stable.size
        # the rule: every stable point has rho < 1/4, every rho < 1/4 point with the env's g_r cut is stable
        assert s.stable_ratio_range[1] < 0.25
        assert s.unstable_ratio_range[1] == ratio.max()
        bands = {b["name"]: b for b in s.bands}
        low = ratio < 1 / 3
        assert bands["g_d << g_r"]["stable_fraction"] == (stable & low).sum() / low.sum()
        assert bands["g_d ~ g_r"]["stable_fraction"] == 0.0
        assert bands["g_d >> g_r"]["stable_fraction"] == 0.0
        # best margin: the unique minimum of the synthetic spectral abscissa
        assert (s.best_margin["g_d"], s.best_margin["g_r"]) == pytest.approx((10**1.5, 10**3.5), rel=1e-12)
        assert s.best_margin["spectral_abscissa"] == pytest.approx(-100.0 + (5.0 if k_env > 100 else 0.0))
        # recommended: requirement max_stable_K_p >= 2 K_p leaves only g_r < 1000
        meets = stable & (mk >= 2 * K_P)
        i, j = np.unravel_index(np.argmin(np.where(meets, sa, np.inf)), sa.shape)
        assert (s.recommended["g_d"], s.recommended["g_r"]) == (GRID[i], GRID[j])
        assert s.recommended["g_r"] < 1000
        assert s.n_candidates == meets.sum()
        # best max_stable_K_p: 1000 at all stable g_r < 1000, tie broken by the margin
        assert s.best_K_p["max_stable_K_p"] == 1000.0
        assert s.best_K_p["n_ties"] == meets.sum()
        assert s.paper_false_stable == (paper & ~stable).sum()
    (r,) = g.robust
    expect = planes[0][0] & planes[1][0]
    np.testing.assert_array_equal(r.region, expect)
    assert r.stable_count == expect.sum()
    assert [c["K_env"] for c in r.cases] == envs
    assert (r.best["g_d"], r.best["g_r"]) == pytest.approx((10**1.5, 10**3.5), rel=1e-12)
    assert r.best["spectral_abscissa"] == pytest.approx(-95.0)  # worst case: the stiff environment
    assert r.g_r_range[0] > 100
    claims = {c.id: c for c in g.claims}
    assert claims["equal_cutoffs"].verdict == G.SUPPORTED
    assert claims["equal_cutoffs"].evidence["unstable"] == 2 * len(GRID)
    assert claims["f1_sufficient"].verdict == G.CONTRADICTED
    assert claims["f1_sufficient"].evidence["counterexamples"] == sum(int((p[3] & ~p[0]).sum()) for p in planes)
    assert claims["kp_shrinks"].verdict == G.NOT_TESTABLE
    assert claims["inertia_less_stable"].verdict == G.NOT_TESTABLE
    assert claims["soft_gd_below_gr"].verdict == G.SUPPORTED
    assert claims["stiff_gd_near_gr"].verdict == G.CONTRADICTED
    d = json.loads(g.to_json())
    assert d["schema"] == "rtobjax-guidelines/1"
    assert d["robust"][0]["stable_count"] == int(expect.sum())


def test_robust_across_two_atlases_and_cli_outputs(tmp_path):
    fixed = {"J": 0.00072, "K_t": 0.135, "B_n": 0.0, "K_p": K_P}
    paths, planes = [], []
    for k_env in (10.0, 1000.0):
        st, sa, mk, paper = synthetic_planes(GRID, GRID, k_env)
        planes.append(st)
        m = {"stable": st, "spectral_abscissa": sa, "max_stable_K_p": mk, "stable_paper": paper}
        paths.append(
            write_atlas(
                tmp_path / f"e{k_env:g}.h5",
                {"g_d": GRID, "g_r": GRID},
                m,
                {**fixed, "K_env": k_env, "B": 0.01},
            )
        )
    md, js = tmp_path / "g.md", tmp_path / "g.json"
    main(["guidelines", *paths, "--md", str(md), "--json", str(js)])
    d = json.loads(js.read_text())
    (r,) = d["robust"]
    assert r["stable_count"] == int((planes[0] & planes[1]).sum())
    assert len(r["cases"]) == 2
    text = md.read_text()
    assert "Robust regions" in text and "**supported**" in text
    assert G.guidelines_markdown(paths) == text


def test_cli_prints_markdown_to_stdout(synth, capsys):
    main(["guidelines", synth[0]])
    out = capsys.readouterr().out
    assert out.startswith("## Design guidelines") and "Verdicts on the paper's claims" in out


# ----------------------------------------------------------------------------- paper-like atlas


SMALL = """
[sweep]
name = "small-{preset}"
metrics = ["stability"]
[params]
preset = "{preset}"
J = [0.00072, 0.0072]
K_p = [0.1, 400, 1000]
g_d = {{ geomspace = [10, 10000, 13] }}
g_r = {{ geomspace = [10, 10000, 13] }}
"""


@pytest.fixture(scope="module")
def small_atlases(tmp_path_factory):
    d = tmp_path_factory.mktemp("small")
    out = []
    for preset in ("soft", "hard"):
        spec = rtobjax.parse_sweep(SMALL.format(preset=preset))
        out.append(str(rtobjax.run_sweep(spec, d / f"{preset}.h5", force=True)))
    return out


def _independent(path):
    """Per slice (J index, K_p index): stable, spectral abscissa and f1 > 0
    planes from numpy eigenvalues and the paper's eq. (3)."""
    with h5py.File(path, "r") as f:
        J, K_p, g_d, g_r = (f[k][()] for k in ("J", "K_p", "g_d", "g_r"))
        fixed = json.loads(f.attrs["fixed_params"])
    K_env, B = fixed["K_env"], fixed["B"]
    out = {}
    for a, j in enumerate(J):
        for b, kp in enumerate(K_p):
            gd, gr = np.meshgrid(g_d, g_r, indexing="ij")
            p = rtobjax.Params(J=j, K_env=K_env, B=B, K_p=kp, g_d=gd.ravel(), g_r=gr.ravel())
            p = rtobjax.Params(*(np.broadcast_to(np.asarray(v, float), gd.size) for v in p))
            A = np.asarray(jax.vmap(lambda q: rtobjax.state_space(q)[0])(p))
            ev = np.linalg.eigvals(A)
            sa = ev.real.max(axis=1).reshape(gd.shape)
            f1 = (
                (B + gd * j) * (B * gr + gr * (gd + gr) * j + K_env) + gr * j * (B * B + B * gr * j - j * K_env) * kp
            ) / (B + gd * j + gr * j)
            out[(a, b)] = dict(J=j, K_p=kp, K_env=K_env, stable=sa < 0, sa=sa, paper=f1 > 0, g_d=g_d, g_r=g_r)
    return out


def _mono(pairs):
    shrink = sum(b < a for a, b in pairs)
    grow = sum(b > a for a, b in pairs)
    if not pairs:
        return G.NOT_TESTABLE
    if shrink == 0:
        return G.CONTRADICTED
    return G.SUPPORTED if grow == 0 else G.PARTLY


def _band_verdict(slices, in_env, target):
    names = ["g_d << g_r", "g_d ~ g_r", "g_d >> g_r"]
    rows = []
    for s in slices:
        frac = s["stable"].mean()
        if not in_env(s["K_env"]) or not 0 < frac < 1:
            continue
        rho = s["g_d"][:, None] / s["g_r"][None, :]
        masks = [rho < 1 / 3, (rho >= 1 / 3) & (rho <= 3), rho > 3]
        fr = {n: s["stable"][m].sum() / m.sum() for n, m in zip(names, masks, strict=True)}
        a = all(fr[target] >= v for v in fr.values())
        i, j = np.unravel_index(np.argmin(np.where(s["stable"], s["sa"], np.inf)), rho.shape)
        b = bool(masks[names.index(target)][i, j])
        rows.append((a, b))
    if not rows:
        return G.NOT_TESTABLE
    if all(a and b for a, b in rows):
        return G.SUPPORTED
    if not any(a or b for a, b in rows):
        return G.CONTRADICTED
    return G.PARTLY


def test_claims_match_independent_eigenvalues(small_atlases):
    ind = [_independent(p) for p in small_atlases]
    atl = [rtobjax.open_atlas(p) for p in small_atlases]
    try:
        assert not any(a["marginal"].any() for a in atl)
        g = G.guidelines(atl)
    finally:
        for a in atl:
            a.close()
    # the slices' stable fractions agree with the eigenvalues
    for s in g.slices:
        ref = ind[small_atlases.index(s.atlas)][(s.index["J"], s.index["K_p"])]
        assert s.stable_fraction == ref["stable"].mean()
        assert s.stable_fraction_paper == ref["paper"].mean()
    allsl = [s for d in ind for s in d.values()]
    kp_pairs = [
        (d[(a, b)]["stable"].sum(), d[(a, b + 1)]["stable"].sum()) for d in ind for a in range(2) for b in range(2)
    ]
    j_pairs = [(d[(0, b)]["stable"].sum(), d[(1, b)]["stable"].sum()) for d in ind for b in range(3)]
    diag = [np.diag(s["stable"]) for s in allsl]  # both grids equal, so the diagonal is g_d = g_r
    n_false = sum(int((s["paper"] & ~s["stable"]).sum()) for s in allsl)
    expect = {
        "kp_shrinks": _mono(kp_pairs),
        "inertia_less_stable": _mono(j_pairs),
        "soft_gd_below_gr": _band_verdict(allsl, lambda k: k <= math.sqrt(1000), "g_d << g_r"),
        "stiff_gd_near_gr": _band_verdict(allsl, lambda k: k >= math.sqrt(1e5), "g_d ~ g_r"),
        "equal_cutoffs": G.SUPPORTED if sum(int((~d).sum()) for d in diag) else G.CONTRADICTED,
        "f1_sufficient": G.CONTRADICTED if n_false else G.SUPPORTED,
        # these atlases have no frequency group (tests/test_performance_figures.py judges one that has)
        "bandwidth_below_gr": G.NOT_TESTABLE,
    }
    got = {c.id: c.verdict for c in g.claims}
    assert got == expect
    f1c = next(c for c in g.claims if c.id == "f1_sufficient")
    assert f1c.evidence["counterexamples"] == n_false
    assert f1c.evidence["paper_stable"] == sum(int(s["paper"].sum()) for s in allsl)


# ----------------------------------------------------------------------------- bad input


def _run_bad(capsys, argv, *needles):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for n in needles:
        assert n in err, err
    return err


def test_bad_inputs(tmp_path, capsys, small_atlases, synth):
    md, js = tmp_path / "o.md", tmp_path / "o.json"
    outs = ["--md", str(md), "--json", str(js)]
    # no g_d / g_r axes
    nog = write_atlas(
        tmp_path / "nog.h5",
        {"K_p": [1.0, 2.0]},
        {"stable": np.array([True, False])},
        {"g_d": 300.0, "g_r": 300.0},
    )
    _run_bad(capsys, ["guidelines", nog, *outs], nog, "g_d and g_r")
    # truncated copy of a real atlas
    raw = open(small_atlases[0], "rb").read()
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(raw[: len(raw) // 2])
    _run_bad(capsys, ["guidelines", str(trunc), *outs], str(trunc))
    # HDF5 but not an rtobjax atlas
    plain = tmp_path / "plain.h5"
    with h5py.File(plain, "w") as f:
        f["x"] = np.arange(3)
    _run_bad(capsys, ["guidelines", str(plain), *outs], str(plain), "not an rtobjax atlas")
    # not HDF5 at all, and a missing file
    txt = tmp_path / "notes.h5"
    txt.write_text("hello\n")
    _run_bad(capsys, ["guidelines", str(txt), *outs], str(txt))
    _run_bad(capsys, ["guidelines", str(tmp_path / "missing.h5"), *outs], "missing.h5")
    # conflicting g grids for one design case
    other = np.geomspace(10.0, 1e4, 21)
    st, sa, mk, paper = synthetic_planes(other, other, 1000.0)
    conf = write_atlas(
        tmp_path / "conf.h5",
        {"g_d": other, "g_r": other},
        {"stable": st, "spectral_abscissa": sa, "max_stable_K_p": mk},
        {"J": 0.00072, "K_t": 0.135, "B": 0.01, "B_n": 0.0, "K_p": K_P, "K_env": 300.0},
    )
    _run_bad(capsys, ["guidelines", synth[0], conf, *outs], conf, "g_d axis", synth[0])
    assert not md.exists() and not js.exists()
    assert list(tmp_path.glob(".o.*")) == []


def test_bandwidth_and_cutoff_requirements(tmp_path):
    st, sa, mk, paper = synthetic_planes(GRID, GRID, 10.0)
    gd, gr = np.meshgrid(GRID, GRID, indexing="ij")
    bw = gd.copy()  # a stand-in "force bandwidth" that grows with g_d
    m = {"stable": st, "spectral_abscissa": sa, "max_stable_K_p": mk, "force_bandwidth": bw}
    fixed = {"J": 0.00072, "K_t": 0.135, "B": 0.01, "B_n": 0.0, "K_p": K_P, "K_env": 10.0}
    path = write_atlas(tmp_path / "bw.h5", {"g_d": GRID, "g_r": GRID}, m, fixed)
    with rtobjax.open_atlas(path) as a:
        (s,) = G.slice_guidelines(a, min_bandwidth=100.0, max_cutoff=1000.0)
    meets = st & (mk >= 2 * K_P) & (bw >= 100.0) & (gd <= 1000.0) & (gr <= 1000.0)
    assert 0 < meets.sum() < (st & (mk >= 2 * K_P)).sum()
    i, j = np.unravel_index(np.argmin(np.where(meets, sa, np.inf)), sa.shape)
    assert (s.recommended["g_d"], s.recommended["g_r"]) == (GRID[i], GRID[j])
    assert s.recommended["bandwidth"] >= 100.0 and "force_bandwidth >= 100" in s.requirement
    assert s.n_candidates == meets.sum()


def test_guidelines_on_a_routh_atlas(tmp_path):
    # a `routh` atlas has verdicts only (no spectral abscissa, no max_stable_K_p):
    # the guidelines still report the stable fractions and say why nothing is ranked
    g = GRID[::3]
    gd, gr = np.meshgrid(g, g, indexing="ij")
    stable = gd < gr / 4
    path = write_atlas(
        tmp_path / "routh.h5",
        {"g_d": g, "g_r": g},
        {"stable": stable, "stable_paper": stable | (gd < gr), "marginal": np.zeros_like(stable)},
        {"K_p": K_P, "K_env": 1000.0, "B": 0.01, "J": 0.00072},
    )
    out = tmp_path / "g.md"
    assert main(["guidelines", path, "--md", str(out)]) in (None, 0)
    text = out.read_text()
    frac = 100 * stable.mean()
    assert f"stable in all 1 cases on {frac:.1f} % of the plane" in text
    assert "no spectral_abscissa in the atlas to rank the designs" in text
