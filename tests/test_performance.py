"""Performance guidelines (rtobjax.reports.performance) against brute force
on random planes (`rtobjax guidelines` on an atlas with the frequency group:
tests/test_cli_point.py, which has one)."""

import numpy as np
import pytest

from rtobjax.reports.performance import DEFAULTS, METRICS, pareto_front, plane_performance


def _planes(rng, shape):
    p = {
        "force_bandwidth": rng.uniform(1, 100, shape),
        "gain_margin": rng.uniform(0, 20, shape),
        "phase_margin": rng.uniform(0, 90, shape),
        "sensitivity_peak": rng.uniform(1, 3, shape),
        "delay_margin": rng.uniform(0, 1, shape),
    }
    p["gain_margin"][rng.random(shape) < 0.1] = np.inf
    nan = rng.random(shape) < 0.2  # unstable points
    for k in p:
        p[k][nan] = np.nan
    return p, ~nan


@pytest.mark.parametrize("seed", range(20))
def test_best_and_pareto_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    shape = (7, 9)
    pl, good = _planes(rng, shape)
    g_d, g_r = np.geomspace(10, 1e4, shape[0]), np.geomspace(10, 1e4, shape[1])
    res = plane_performance(pl, good, g_d, g_r, DEFAULTS)
    pts = [(i, j) for i in range(shape[0]) for j in range(shape[1]) if good[i, j]]
    ok = [
        (i, j)
        for i, j in pts
        if pl["gain_margin"][i, j] >= 6 and pl["phase_margin"][i, j] >= 45 and pl["sensitivity_peak"][i, j] <= 2
    ]
    assert res["n_candidates"] == len(ok)
    if ok:
        i, j = max(ok, key=lambda ij: (pl["force_bandwidth"][ij], pl["gain_margin"][ij]))
        assert (res["best"]["g_d"], res["best"]["g_r"]) == (g_d[i], g_r[j])
        assert set(res["best"]) >= set(METRICS)
    else:
        assert res["best"] is None
    # brute-force front: not dominated (>= in both, > in one) by any good point
    bw, gm = pl["force_bandwidth"], pl["gain_margin"]

    def dominated(a):
        return any(bw[b] >= bw[a] and gm[b] >= gm[a] and (bw[b] > bw[a] or gm[b] > gm[a]) for b in pts if b != a)

    want = {a for a in pts if not dominated(a)}
    assert set(pareto_front(bw, gm, good)) == want
