"""What the tune figure shows, computed from a :class:`TuneResult`: the map
of the worst-case objective over the plane of the first two design variables
through the best design (the others held at it), and the best design's step
responses per case. Plotting (:mod:`rtobjax.reports.tune_figures`) only
consumes these."""

from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.tuning.grid import GridResult, axis_values, grid_result
from rtobjax.tuning.optimize import exact_metrics
from rtobjax.tuning.problem import Problem
from rtobjax.tuning.run import TuneResult

__all__ = ["design_map", "step_responses", "DEFAULT_RESOLUTION"]

DEFAULT_RESOLUTION = 121


def design_map(result: TuneResult, resolution: int | None = None) -> GridResult:
    """The objective's worst case and the feasible set on a ``resolution``
    grid of the first (two) design variables, the others at the best design.

    Evaluated by the run's own exact evaluation (:func:`exact_metrics`: the
    kernel that checked the tuned design, so the map and the result come from
    the same numbers and nothing is compiled again; the sweep engine's
    :func:`~rtobjax.tuning.grid.grid_search` is the independent reference the
    tests compare the tuner with)."""
    t0 = time.perf_counter()
    spec = result.spec
    n = resolution or spec.plot.get("resolution", DEFAULT_RESOLUTION)
    shown = spec.variables[:2]
    axes = {v.name: axis_values(v, v.lo, v.hi, n) for v in shown}
    shape = tuple(len(a) for a in axes.values())
    grids = dict(zip(axes, np.meshgrid(*axes.values(), indexing="ij"), strict=True))
    size = int(np.prod(shape))
    cols = [grids[v.name].ravel() if v.name in grids else np.full(size, result.design[v.name]) for v in spec.variables]
    U = np.stack([v.to_unit(c) for v, c in zip(spec.variables, cols, strict=True)], axis=-1)
    problem = Problem.of(spec)
    m = {k: v.reshape(shape + v.shape[1:]) for k, v in exact_metrics(problem, U, result.starts).items()}
    return grid_result(problem, axes, m, t0)


def step_responses(result: TuneResult, t_end: float | None = None, n_steps: int | None = None) -> dict:
    """``{"t": (n+1,) [s], case: {"tau_env": (n+1,), "tau_ext_hat": (n+1,)}}``
    [N m] for a unit step command at the best design. ``t_end`` defaults to
    the tune file's ``[plot] t_end``, else 25 / (the least force bandwidth over
    the cases) when the cases have one, else 1 s."""
    from rtobjax.simulation.base import Command, Grid
    from rtobjax.simulation.loop_time import simulate_point

    spec = result.spec
    if t_end is None:
        t_end = spec.plot.get("t_end")
    if t_end is None:
        bws = [c.get("force_bandwidth", math.nan) for c in result.cases.values()]
        bws = [b for b in bws if math.isfinite(b) and b > 0]
        t_end = 25.0 / min(bws) if bws else 1.0
    n_steps = n_steps or spec.plot.get("n_steps", 2000)
    problem = Problem.of(spec)
    u = jnp.asarray([v.to_unit(result.design[v.name]) for v in spec.variables])
    grid = Grid(float(t_end), int(n_steps))
    table = {k: jnp.asarray(v) for k, v in problem.case_table.items()}
    sims = jax.jit(jax.vmap(lambda c: simulate_point(spec.loop, problem.params(u, c), Command(), grid)))(table)
    out = {"t": np.asarray(sims["t"][0])}
    for i, name in enumerate(problem.case_names):
        out[name] = {s: np.asarray(sims[s][i]) for s in ("tau_env", "tau_ext_hat") if s in sims}
    return out
