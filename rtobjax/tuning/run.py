"""``rtobjax.tune``: solve a tune problem and report the best design.

The result is a :class:`TuneResult`: the best feasible design (worst-case
objective over the cases, every constraint met in every case by the exact
metrics), every metric of it per case, how many starts converged and to how
many distinct optima, and the Pareto front of the objective against the
tightest constraint over the converged starts. When no start is feasible it
holds the least-violating design and ``feasible`` is False.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rtobjax.metrics import METRICS
from rtobjax.tuning.optimize import SAME_OPTIMUM, optimize
from rtobjax.tuning.problem import Problem
from rtobjax.tuning.spec import TuneSpec, load_tune, parse_tune

__all__ = ["TuneResult", "tune", "pareto_front", "distinct"]


@dataclass
class TuneResult:
    """What :func:`tune` found. ``design``: ``{variable: value}`` (field
    units); ``cases``: ``{case: {metric: value}}`` at the design (exact);
    ``objective``: the worst case over the cases of the objective metric
    (its unit); ``pareto``: ``[{"objective", "tightest_slack", "design"}]``,
    the converged starts that no other beats in both the worst-case
    objective and the least normalised constraint slack."""

    spec: TuneSpec
    feasible: bool
    message: str
    design: dict[str, float]
    objective: float
    cases: dict[str, dict[str, float]]
    violation: float
    starts: int
    feasible_starts: int
    initially_feasible: int
    converged: int
    distinct_optima: int
    iterations: int
    seconds: float
    pareto: list[dict] = field(default_factory=list)
    #: per start: final unit coordinates (N, d), worst-case objective (N,), feasible (N,)
    U: np.ndarray | None = None
    worst: np.ndarray | None = None
    feasible_mask: np.ndarray | None = None

    def to_dict(self) -> dict:
        s = self.spec
        unit = METRICS.unit(s.objective)

        def clean(x):
            x = float(x)
            return x if math.isfinite(x) else ("inf" if x == math.inf else "-inf" if x == -math.inf else "nan")

        return {
            "tune": s.name,
            "source": s.source,
            "sha256": s.sha256,
            "loop": s.loop.name,
            "feasible": self.feasible,
            "message": self.message,
            "objective": {"metric": s.objective, "sense": s.sense, "unit": unit, "worst_case": clean(self.objective)},
            "constraints": [str(c) for c in s.constraints],
            "design": {k: clean(v) for k, v in self.design.items()},
            "units": {v.name: s.loop.field(v.name).unit for v in s.variables},
            "bounds": {v.name: [v.lo, v.hi, v.scale] for v in s.variables},
            "cases": {c: {k: clean(v) for k, v in m.items()} for c, m in self.cases.items()},
            "case_values": {n: dict(vals) for n, vals in s.cases},
            "violation": clean(self.violation),
            "starts": self.starts,
            "initially_feasible": self.initially_feasible,
            "feasible_starts": self.feasible_starts,
            "converged": self.converged,
            "distinct_optima": self.distinct_optima,
            "iterations": self.iterations,
            "seconds": round(self.seconds, 3),
            "pareto": [
                {
                    "objective": clean(p["objective"]),
                    "tightest_slack": clean(p["tightest_slack"]),
                    "design": {k: clean(v) for k, v in p["design"].items()},
                }
                for p in self.pareto
            ],  # fmt: skip
        }


def pareto_front(obj: np.ndarray, slack: np.ndarray, sense: str) -> np.ndarray:
    """Indices of the points not dominated in (objective by ``sense``, slack:
    larger is better), sorted by objective, best last."""
    o = obj if sense == "maximize" else -obj
    order = np.lexsort((-slack, -o))  # best objective first, ties by slack
    keep, best_slack = [], -np.inf
    for i in order:
        if slack[i] > best_slack:
            keep.append(i)
            best_slack = slack[i]
    return np.array(keep[::-1], dtype=int)


def distinct(U: np.ndarray, tol: float = SAME_OPTIMUM) -> list[int]:
    """Representatives of the clusters the rows of ``U`` form (greedy, in row
    order: sort the rows best first to keep each cluster's best); two rows are
    one optimum when they differ by less than ``tol`` (inf-norm)."""
    reps: list[int] = []
    for i, u in enumerate(U):
        if not any(np.max(np.abs(u - U[j])) < tol for j in reps):
            reps.append(i)
    return reps


def tune(
    spec: TuneSpec | str | Path, *, starts: int | None = None, seed: int | None = None, progress=None
) -> TuneResult:
    """Solve the tune problem ``spec`` (a :class:`TuneSpec`, a tune file's
    path or its TOML text); ``starts`` and ``seed`` override the file's."""
    if isinstance(spec, Path) or (isinstance(spec, str) and "\n" not in spec and spec.endswith(".toml")):
        spec = load_tune(spec)
    elif isinstance(spec, str):
        spec = parse_tune(spec)
    n = spec.starts if starts is None else int(starts)
    rng = np.random.default_rng(spec.seed if seed is None else seed)
    problem = Problem.of(spec)
    U0 = rng.random((n, problem.d))
    out = optimize(problem, U0, spec.iterations, spec.tolerance, progress=progress)
    m, F = out["metrics"], out["feasible"]
    sign = 1.0 if spec.sense == "maximize" else -1.0
    objc = m[spec.objective]  # (N, C)
    worst_obj = np.min(sign * objc, axis=1) * sign  # worst case in the metric's own unit
    conv = out["converged"]
    if F.any():
        idx = np.nonzero(conv if conv.any() else F)[0]
        i = idx[np.argmax(sign * worst_obj[idx])]
        msg = f"best feasible design of {int(F.sum())} feasible starts (of {n})"
    else:
        i = int(np.argmin(out["violation"]))
        msg = (f"no feasible design: no start meets every constraint in every case; "
               f"the least-violating design is reported (violation {out['violation'][i]:.3g})")  # fmt: skip
    design = {v.name: float(v.to_value(out["U"][i, j])) for j, v in enumerate(spec.variables)}
    names = problem.case_names
    cases = {c: {k: float(m[k][i, j]) for k in m if k != "natural_frequency"} for j, c in enumerate(names)}
    ci = np.nonzero(conv)[0]
    ci = ci[np.argsort(-sign * worst_obj[ci], kind="stable")]  # best first
    ci = ci[distinct(out["U"][ci])] if ci.size else ci  # one start per optimum
    tight = out["tightest"]
    front = []
    if ci.size:
        for j in ci[pareto_front(worst_obj[ci], tight[ci], spec.sense)]:
            front.append({
                "objective": float(worst_obj[j]),
                "tightest_slack": float(tight[j]),
                "design": {v.name: float(v.to_value(out["U"][j, k])) for k, v in enumerate(spec.variables)},
            })  # fmt: skip
    return TuneResult(
        spec=spec,
        feasible=bool(F.any()),
        message=msg,
        design=design,
        objective=float(worst_obj[i]),
        cases=cases,
        violation=float(out["violation"][i]),
        starts=n,
        feasible_starts=int(F.sum()),
        initially_feasible=out["initial_feasible"],
        converged=int(conv.sum()),
        distinct_optima=int(ci.size),
        iterations=out["iterations"],
        seconds=out["seconds"],
        pareto=front,
        U=out["U"],
        worst=worst_obj,
        feasible_mask=F,
    )
