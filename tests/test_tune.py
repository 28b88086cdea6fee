"""``rtobjax tune`` against the dense-grid search of the same problem.

The reference is the sweep engine (``rtobjax.sweep``) on a 400 x 400 grid of
the design plane, every case, with feasibility and the worst case taken from
the atlas metrics: the tuned design must meet every constraint in every case,
equal or beat the grid's best point and land within 1 % of a 41 x 41 grid
refinement (+-2 %) around its own optimum. The problem: the paper's robot
(J = 0.0072 kg m^2, K_p = 30) over g_d x g_r in [10, 1e4] rad/s, the soft and
the hard environment, maximise the worst-case force bandwidth with GM >= 6 dB,
PM >= 45 deg and a force peak <= 3 dB.
"""

import json
import math

import numpy as np
import pytest
from helpers import run_cli

import rtobjax as r
from rtobjax.tuning import load_tune
from rtobjax.tuning.grid import grid_search

PROBLEM = """
[tune]
name = "small"
maximize = "force_bandwidth"
constraints = ["gain_margin >= 6", "phase_margin >= 45", "force_peak <= 3"]
starts = 128
seed = 1
[fixed]
J = 0.0072
K_p = 30
[design]
g_d = { min = 10, max = 1e4 }
g_r = { min = 10, max = 1e4 }
[[cases]]
preset = "soft"
[[cases]]
preset = "hard"
[plot]
resolution = 41
"""

#: the tuned objective may trail a grid point by rounding only (relative)
RTOL_BEAT = 1e-9
#: and must land within 1 % of the refined grid around it (the issue's bound)
RTOL_REFINE = 0.01


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune")
    path = d / "small.toml"
    path.write_text(PROBLEM)
    code, out, err = run_cli("tune", str(path), "-o", str(d / "r.json"), "--plot", str(d / "r.png"))
    assert code == 0, err
    assert "wrote" in err and (d / "r.png").stat().st_size > 10_000
    return load_tune(path), json.loads((d / "r.json").read_text()), out


@pytest.mark.heavy
def test_tuned_design_meets_every_constraint_in_every_case(tuned):
    spec, res, out = tuned
    assert res["feasible"] is True and "best feasible design" in out
    loop = r.get_loop("rigid")
    worst = math.inf
    for case in ("soft", "hard"):
        p = loop.params(case, J=0.0072, K_p=30.0, **res["design"])
        m = {k: float(v) for k, v in r.frequency(p, loop).items()}
        assert m["stable"] and m["gain_margin"] >= 6 and m["phase_margin"] >= 45 and m["force_peak"] <= 3, (case, m)
        assert m["force_bandwidth"] == pytest.approx(res["cases"][case]["force_bandwidth"], rel=1e-12)
        worst = min(worst, m["force_bandwidth"])
    assert res["objective"]["worst_case"] == pytest.approx(worst, rel=1e-12)
    assert res["converged"] >= 1 and 1 <= res["distinct_optima"] <= res["converged"]


# the sweep engine's grids: ~70 s of compiles; the tuned design's constraints are checked above (heavy tier, CI)
@pytest.mark.slow
def test_equals_or_beats_the_dense_grid_and_its_refinement(tuned):
    spec, res, _ = tuned
    got = res["objective"]["worst_case"]
    grid = grid_search(spec, 400)
    assert grid.best is not None and grid.feasible.any() and not grid.feasible.all()
    assert got >= grid.best_objective * (1 - RTOL_BEAT), (got, grid.best_objective, grid.best)
    around = {k: (v / 1.02, v * 1.02) for k, v in res["design"].items()}
    fine = grid_search(spec, 41, ranges=around)
    assert fine.best is not None
    assert abs(got - fine.best_objective) <= RTOL_REFINE * fine.best_objective
    assert got >= fine.best_objective * (1 - RTOL_REFINE)


# the sweep engine's grids: ~70 s of compiles; the tuned design's constraints are checked above (heavy tier, CI)
@pytest.mark.slow
def test_the_figure_map_equals_the_sweep_engine_grid(tuned):
    """The figure's design map (the tuner's own exact evaluation) against the
    sweep engine on the same 41 x 41 grid: the same worst-case objective to
    rounding, and the same feasible set (a point may flip only where a
    constraint holds with equality to ~1e-9)."""
    from types import SimpleNamespace

    from rtobjax.tuning.views import design_map

    spec, res, _ = tuned
    got = design_map(SimpleNamespace(spec=spec, design=res["design"], starts=spec.starts), 41)
    ref = grid_search(spec, 41)
    for k in ref.axes:
        np.testing.assert_array_equal(got.axes[k], ref.axes[k])
    fin = np.isfinite(ref.objective)
    np.testing.assert_array_equal(np.isfinite(got.objective), fin)
    np.testing.assert_allclose(got.objective[fin], ref.objective[fin], rtol=1e-9)
    flips = np.count_nonzero(got.feasible != ref.feasible)
    assert flips <= 2, flips
    assert ref.feasible.any() and not ref.feasible.all()
    assert got.best == ref.best or flips


@pytest.mark.heavy
def test_pareto_front_is_non_dominated(tuned):
    _spec, res, _ = tuned
    front = res["pareto"]
    assert front and front[-1]["objective"] == pytest.approx(res["objective"]["worst_case"], rel=1e-9)
    obj = np.array([p["objective"] for p in front])
    sl = np.array([p["tightest_slack"] for p in front])
    assert np.all(np.diff(obj) > 0) and np.all(np.diff(sl) < 0)  # a trade-off: more of one, less of the other


INFEASIBLE = """
[tune]
minimize = "spectral_abscissa"
constraints = ["stable", "damping_ratio >= 1.5"]
starts = 32
iterations = 14
[fixed]
preset = "hard"
J = 0.0072
K_p = 30
[design]
g_d = { min = 10, max = 1e4 }
g_r = { min = 10, max = 1e4 }
"""


def test_no_feasible_design_is_reported_not_an_error(tmp_path):
    # the smallest damping ratio of a set of poles is at most 1: no design has 1.5
    path = tmp_path / "inf.toml"
    path.write_text(INFEASIBLE)
    code, out, err = run_cli("tune", str(path), "-o", str(tmp_path / "r.json"))
    assert code == 0, err
    assert "no feasible design" in out
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["feasible"] is False and res["feasible_starts"] == 0
    assert set(res["design"]) == {"g_d", "g_r"} and res["violation"] > 0
    assert res["cases"]["nominal"]["damping_ratio"] < 1.5
