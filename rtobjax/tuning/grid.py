"""The dense-grid search of a tune problem, by the sweep engine: the
reference :func:`rtobjax.tune` must equal or beat (and the figure's map,
:func:`rtobjax.tuning.views.design_map`, is compared with), and the baseline
of ``rtobjax bench tune``.

Each case is one in-memory sweep (:func:`rtobjax.sweep`) over the design
variables (``geomspace`` on a log scale, ``linspace`` on a linear one), with
the case's values fixed; a grid point is feasible when every case meets every
constraint exactly (:meth:`Problem.exact_feasible`), and its value is the
worst case of the objective over the cases.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from rtobjax.tuning.problem import Problem
from rtobjax.tuning.spec import TuneSpec

__all__ = ["GridResult", "axis_values", "grid_result", "grid_search"]


class GridResult(NamedTuple):
    """``axes``: ``{variable: (n_i,)}``; ``objective`` (n_1, ..., n_d) worst
    case over the cases (the metric's unit), ``feasible`` (same shape);
    ``best``: ``{variable: value}`` of the best feasible point or None;
    ``best_objective`` (NaN without one); ``seconds``: wall time of the sweeps."""

    axes: dict[str, np.ndarray]
    objective: np.ndarray
    feasible: np.ndarray
    best: dict[str, float] | None
    best_objective: float
    seconds: float


def grid_search(
    spec: TuneSpec,
    n: int | dict[str, int] = 400,
    ranges: dict[str, tuple[float, float]] | None = None,
    at: dict[str, float] | None = None,
) -> GridResult:
    """Evaluate the tune problem on a grid of ``n`` values per design variable
    (an int, or per variable) over its bounds, or over ``ranges`` (``{variable:
    (lo, hi)}``, clipped to the bounds: a refinement around a design). The
    variables in ``at`` are held at its values instead (a plane of the
    design space through a point)."""
    from rtobjax.sweeping.store import sweep

    t0 = time.perf_counter()
    problem = Problem(spec)
    counts = {v.name: (n.get(v.name, 1) if isinstance(n, dict) else n) for v in spec.variables}
    params: dict = {}
    axes = {}
    at = at or {}
    for v in spec.variables:
        if v.name in at:
            params[v.name] = float(at[v.name])
            continue
        lo, hi = v.lo, v.hi
        if ranges and v.name in ranges:
            lo, hi = max(lo, ranges[v.name][0]), min(hi, ranges[v.name][1])
        kind = "geomspace" if v.scale == "log" else "linspace"
        params[v.name] = {kind: [float(lo), float(hi), int(counts[v.name])]}
        axes[v.name] = axis_values(v, lo, hi, counts[v.name])
    per_case = []
    for name, _vals in spec.cases:
        ci = problem.case_names.index(name)
        fixed = {k: float(col[ci]) for k, col in problem.case_table.items() if np.isfinite(col[ci])}
        doc = {
            "sweep": {"name": f"{spec.name}-{name}", "loop": spec.loop_ref, "metrics": list(spec.groups)},
            "params": {**fixed, **params},
        }
        opts = {g: spec.options[g] for g in spec.groups if spec.options.get(g)}
        if opts:
            doc["options"] = opts
        per_case.append(_sweep_dict(doc, sweep, spec.source))
    shape = tuple(len(a) for a in axes.values())
    m = {}
    for key in set(spec.metrics) | {"valid", "spectral_abscissa", "natural_frequency"}:
        cols = [r[key] if key in r else np.full(shape, np.nan if key != "valid" else 1.0) for r in per_case]
        m[key] = np.stack(cols, axis=-1)
    return grid_result(problem, axes, m, t0)


def grid_result(problem: Problem, axes: dict[str, np.ndarray], m: dict, t0: float) -> GridResult:
    """The :class:`GridResult` of the metrics ``m`` (``{metric: (n_1, ...,
    n_d, C)}``, every case) on the grid ``axes``; ``t0``: when the work began
    (``time.perf_counter``)."""
    spec = problem.spec
    shape = tuple(len(a) for a in axes.values())
    feas = np.all(np.asarray(problem.exact_feasible(m)), axis=-1)
    sign = 1.0 if spec.sense == "maximize" else -1.0
    worst = sign * np.min(sign * m[spec.objective], axis=-1)
    best, best_obj = None, float("nan")
    if feas.any():
        score = np.where(feas, sign * worst, -np.inf)
        idx = np.unravel_index(int(np.argmax(score)), shape)
        best = {k: float(a[i]) for (k, a), i in zip(axes.items(), idx, strict=True)}
        best_obj = float(worst[idx])
    return GridResult(axes, worst, feas, best, best_obj, time.perf_counter() - t0)


def axis_values(v, lo: float, hi: float, n: int) -> np.ndarray:
    """``n`` grid values of design variable ``v`` on [lo, hi]: geometric on a
    log scale, linear otherwise (as the sweeps' ``geomspace`` / ``linspace``)."""
    return (np.geomspace if v.scale == "log" else np.linspace)(lo, hi, n)


def _sweep_dict(doc: dict, sweep, source: str) -> dict[str, np.ndarray]:
    from rtobjax.sweeping.spec import parse_sweep

    # the tune file's path as the source: a loop file is found relative to it
    res = sweep(parse_sweep(doc, source=source))
    return {k: np.asarray(res[k]) for k in res}
