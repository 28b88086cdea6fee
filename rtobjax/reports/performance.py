"""Performance guidelines of one g_d x g_r plane from the ``frequency`` group:
the design with the largest force bandwidth subject to margins, and the
Pareto front of force bandwidth against gain margin.

Requirements (defaults, the usual robustness rules of thumb): gain margin
>= 6 dB, phase margin >= 45 deg, sensitivity peak Ms <= 2, on stable,
non-marginal points. A NaN metric (unstable point) never meets one; an
infinite gain margin (no gain destabilises) meets any.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "METRICS",
    "DEFAULTS",
    "available",
    "requirement_text",
    "meets_requirements",
    "plane_performance",
    "pareto_front",
]

#: the frequency metrics these guidelines read
METRICS = ("force_bandwidth", "gain_margin", "phase_margin", "sensitivity_peak", "delay_margin")
DEFAULTS = {"min_gain_margin": 6.0, "min_phase_margin": 45.0, "max_sensitivity_peak": 2.0}


def available(metrics) -> bool:
    return all(m in metrics for m in METRICS)


def requirement_text(limits: dict[str, float]) -> str:
    return (
        f"stable, not marginal, gain margin >= {limits['min_gain_margin']:g} dB, "
        f"phase margin >= {limits['min_phase_margin']:g} deg, Ms <= {limits['max_sensitivity_peak']:g}"
    )


def meets_requirements(planes: dict[str, np.ndarray], good: np.ndarray, limits: dict[str, float]) -> np.ndarray:
    """Where the points of ``good`` (stable, not marginal) meet ``limits``
    (gain and phase margin at least, Ms at most) with a finite force
    bandwidth; ``planes`` maps the metric names to arrays of one shape."""
    with np.errstate(invalid="ignore"):
        return (
            good
            & (planes["gain_margin"] >= limits["min_gain_margin"])
            & (planes["phase_margin"] >= limits["min_phase_margin"])
            & (planes["sensitivity_peak"] <= limits["max_sensitivity_peak"])
            & np.isfinite(planes["force_bandwidth"])
        )


def pareto_front(bw: np.ndarray, gm: np.ndarray, ok: np.ndarray) -> list[tuple[int, int]]:
    """Indices (i, j) of the points of ``ok`` not dominated in (force
    bandwidth, gain margin), both to be maximised, by descending bandwidth:
    a point is kept when its gain margin exceeds every point's of larger
    bandwidth (ties in bandwidth: the larger margin)."""
    ii, jj = np.nonzero(ok & np.isfinite(bw) & ~np.isnan(gm))
    order = np.lexsort((-gm[ii, jj], -bw[ii, jj]))
    out, top = [], -np.inf
    for k in order:
        g = gm[ii[k], jj[k]]
        if g > top:
            out.append((int(ii[k]), int(jj[k])))
            top = g
    return out


def plane_performance(planes: dict[str, np.ndarray], good: np.ndarray, g_d, g_r, limits) -> dict[str, Any]:
    """``{requirement, n_candidates, best, pareto}`` for one plane: ``planes``
    maps :data:`METRICS` to (n_g_d, n_g_r) arrays, ``good`` the stable,
    non-marginal points. ``best``: the point of largest force bandwidth among
    those meeting ``limits`` (ties: larger gain margin), or None; ``pareto``:
    :func:`pareto_front` over ``good``. Points are dicts of g_d, g_r [rad/s],
    ratio g_d/g_r and the metrics."""
    bw, gm = planes["force_bandwidth"], planes["gain_margin"]
    meets = meets_requirements(planes, good, limits)

    def point(i, j):
        p = {"g_d": float(g_d[i]), "g_r": float(g_r[j]), "ratio": float(g_d[i] / g_r[j])}
        p.update({k: float(planes[k][i, j]) for k in METRICS})
        return p

    best = None
    if meets.any():
        ii, jj = np.nonzero(meets)
        k = np.lexsort((-gm[ii, jj], -bw[ii, jj]))[0]
        best = point(int(ii[k]), int(jj[k]))
    return {
        "requirement": requirement_text(limits),
        "n_candidates": int(meets.sum()),
        "best": best,
        "pareto": [point(i, j) for i, j in pareto_front(bw, gm, good)],
    }
