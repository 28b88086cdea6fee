"""Tune files: TOML that states a design problem for :func:`rtobjax.tune`.

```toml
[tune]
name = "paper-robust"                 # optional, default: the file's stem
description = "..."                   # optional
loop = "rigid"                        # a built-in loop, "FILE.py:NAME" or an entry point
maximize = "force_bandwidth"          # exactly one of maximize / minimize: a float metric
constraints = ["stable", "gain_margin >= 6", "phase_margin >= 45", "sensitivity_peak <= 2"]
starts = 1024                         # multi-start size (all optimised at once)
seed = 0
iterations = 150                      # most quasi-Newton iterations, all barrier levels together
tolerance = 1e-7                      # a start has converged when its step (unit box) is below this

[fixed]                               # the loop's fixed fields (Table I defaults, a preset, values)
preset = "hard"
J = 0.0072

[design]                              # the design variables and their bounds
g_d = { min = 10, max = 1e4 }         # scale = "log" (default where min > 0) or "linear"
g_r = { min = 10, max = 1e4 }

[[cases]]                             # every constraint must hold in every case (worst case);
name = "soft"                         # the objective is the worst case over them
preset = "soft"
[[cases]]
name = "hard"
K_env = 1000.0

[options.time]                        # options of a metric group, as in sweep files
t_end = 0.5

[plot]                                # optional: the figure of rtobjax tune --plot
t_end = 0.1                           # step-response horizon [s] (default: from the bandwidth)
resolution = 121                      # map grid per design axis
```

A constraint is ``"METRIC >= VALUE"`` or ``"METRIC <= VALUE"`` on a float
metric, or the name of a boolean metric that must be true (``stable``,
``minimum_phase``, ...). Every problem is one
:class:`~rtobjax.errors.InputError` naming the file and the key.
"""

from __future__ import annotations

import hashlib
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from rtobjax.errors import InputError
from rtobjax.loops import Loop, get_loop
from rtobjax.loops.base import BOUNDS
from rtobjax.metrics import EXTRA_PARAMS, GROUPS, METRICS
from rtobjax.sweeping.spec import _int, _num, check_options, read_input_file

__all__ = ["TuneSpec", "Variable", "Constraint", "load_tune", "parse_tune"]

#: default multi-start size and iteration budget
DEFAULT_STARTS = 1024
DEFAULT_ITERATIONS = 150
DEFAULT_TOLERANCE = 1e-7
#: the most starts and cases one tune may ask for (memory of the batched evaluation)
MAX_STARTS = 1 << 16
MAX_CASES = 64

_CONSTRAINT = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(>=|<=)\s*(\S+)\s*$")


@dataclass(frozen=True)
class Variable:
    """A design variable: a loop field searched in ``[lo, hi]`` (its unit), on
    a ``log`` or ``linear`` scale (the optimiser works on the unit interval)."""

    name: str
    lo: float
    hi: float
    scale: str = "log"

    def to_value(self, u):
        """Unit-interval coordinate ``u`` -> field value (numpy or jnp)."""
        if self.scale == "log":
            return self.lo * (self.hi / self.lo) ** u
        return self.lo + (self.hi - self.lo) * u

    def to_unit(self, x):
        import numpy as np

        if self.scale == "log":
            return np.log(x / self.lo) / np.log(self.hi / self.lo)
        return (x - self.lo) / (self.hi - self.lo)


@dataclass(frozen=True)
class Constraint:
    """``metric op value`` (``op`` ``">="`` or ``"<="``), or a boolean metric
    that must hold (``op == "true"``, ``value`` NaN)."""

    metric: str
    op: str
    value: float = math.nan

    def __str__(self) -> str:
        return self.metric if self.op == "true" else f"{self.metric} {self.op} {self.value:g}"


@dataclass
class TuneSpec:
    """A validated tune problem (see the module docstring).

    ``fixed``: ``{field or extra parameter: float}`` shared by every case;
    ``cases``: ``[(name, {field: float})]``, each case's values over
    ``fixed`` (one case ``"nominal"`` with no values when the file has none);
    ``groups``: the metric groups the objective and constraints need, with
    their merged ``options``."""

    name: str
    loop: Loop
    variables: tuple[Variable, ...]
    objective: str
    sense: str  # "maximize" | "minimize"
    constraints: tuple[Constraint, ...]
    fixed: dict[str, float]
    cases: list[tuple[str, dict[str, float]]]
    groups: list[str]
    options: dict[str, dict] = field(default_factory=dict)
    starts: int = DEFAULT_STARTS
    seed: int = 0
    iterations: int = DEFAULT_ITERATIONS
    tolerance: float = DEFAULT_TOLERANCE
    plot: dict = field(default_factory=dict)
    description: str = ""
    text: str = ""
    source: str = "<string>"
    #: the loop as the file names it (a built-in name, "FILE.py:NAME", an entry point)
    loop_ref: str = "rigid"

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def metrics(self) -> tuple[str, ...]:
        """Every metric the problem reads, objective first."""
        return tuple(dict.fromkeys([self.objective] + [c.metric for c in self.constraints]))


def load_tune(path: str | Path) -> TuneSpec:
    """Read and validate a tune file."""
    path = Path(path)
    return parse_tune(read_input_file(path, "tune file"), source=str(path), default_name=path.stem)


def parse_tune(text: str, source: str = "<string>", default_name: str = "tune") -> TuneSpec:
    """Validate the TOML ``text`` of a tune file; ``source`` names it in errors."""

    def err(key: str, what: str):
        raise InputError(what, field=key, source=source)

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{source}: malformed TOML: {e}") from None
    tables = ("tune", "fixed", "design", "cases", "options", "plot")
    for key in doc:
        if key not in tables:
            err(key, f"unknown table (expected {', '.join('[' + t + ']' for t in tables)})")
    for key in ("tune", "fixed", "design", "options", "plot"):
        if not isinstance(doc.get(key, {}), dict):
            err(key, "must be a table")
    tu = doc.get("tune", {})
    allowed = {
        "name", "description", "loop", "maximize", "minimize", "constraints", "starts", "seed", "iterations",
        "tolerance",
    }  # fmt: skip
    for key in tu:
        if key not in allowed:
            err(f"tune.{key}", f"unknown field (expected one of {', '.join(sorted(allowed))})")
    name = tu.get("name", default_name)
    if not isinstance(name, str) or not name or not name.isprintable():
        err("tune.name", "must be a non-empty printable string")
    desc = tu.get("description", "")
    if not isinstance(desc, str):
        err("tune.description", "must be a string")
    base = Path(source).parent if source and not source.startswith("<") else None
    try:
        loop = get_loop(tu.get("loop", "rigid"), base=base)
    except InputError as e:
        raise e.within("tune").in_source(source) from None

    def metric_of(key: str, mname, kind: str | None):
        if not isinstance(mname, str) or mname not in METRICS:
            err(key, f"unknown metric {mname!r} (rtobjax sweep --help lists them by group)")
        m = METRICS[mname]
        if not m.applies_to(loop.name) or not GROUPS[m.group].supports(loop):
            err(key, f"metric {mname!r} is not computed for loop {loop.name!r}")
        if kind is not None and m.kind != kind:
            err(key, f"metric {mname!r} is {m.kind}; expected a {kind} metric")
        if GROUPS[m.group].uncertain:
            err(key, f"metric {mname!r} needs a sweep's [uncertainty] table; tune files do not support the "
                f"{m.group!r} group (give the uncertain values as [[cases]])")  # fmt: skip
        return m

    senses = [s for s in ("maximize", "minimize") if s in tu]
    if len(senses) != 1:
        err("tune", 'give exactly one of maximize = "METRIC" or minimize = "METRIC"')
    sense = senses[0]
    objective = tu[sense]
    metric_of(f"tune.{sense}", objective, "float")

    cons_doc = tu.get("constraints", [])
    if not isinstance(cons_doc, list) or not all(isinstance(c, str) for c in cons_doc):
        err("tune.constraints", 'must be a list of strings ("METRIC >= VALUE", "METRIC <= VALUE" or "METRIC")')
    constraints = []
    for j, c in enumerate(cons_doc):
        key = f"tune.constraints[{j}]"
        mt = _CONSTRAINT.match(c)
        if mt:
            mname, op, val = mt.groups()
            metric_of(key, mname, "float")
            try:
                value = float(val)
            except ValueError:
                err(key, f"{val!r} is not a number")
            if not math.isfinite(value):
                err(key, f"the bound must be finite, got {val}")
            constraints.append(Constraint(mname, op, value))
        elif c.strip().isidentifier():
            metric_of(key, c.strip(), "bool")
            constraints.append(Constraint(c.strip(), "true"))
        else:
            err(key, f'{c!r}: expected "METRIC >= VALUE", "METRIC <= VALUE" or a boolean metric\'s name')
    if len({str(c) for c in constraints}) != len(constraints):
        err("tune.constraints", "lists a constraint twice")

    starts = tu.get("starts", DEFAULT_STARTS)
    if not _int(starts) or not (1 <= starts <= MAX_STARTS):
        err("tune.starts", f"must be an integer in [1, {MAX_STARTS}], got {starts!r}")
    seed = tu.get("seed", 0)
    if not _int(seed) or seed < 0:
        err("tune.seed", f"must be an integer >= 0, got {seed!r}")
    iterations = tu.get("iterations", DEFAULT_ITERATIONS)
    if not _int(iterations) or not (1 <= iterations <= 100_000):
        err("tune.iterations", f"must be an integer in [1, 100000], got {iterations!r}")
    tol = tu.get("tolerance", DEFAULT_TOLERANCE)
    if not _num(tol) or not (0 < tol < 1):
        err("tune.tolerance", f"must be a number in (0, 1), got {tol!r}")

    fields = set(loop.field_names)
    known = fields | set(EXTRA_PARAMS)
    presets = loop.preset_table

    def values_of(table: dict, where: str, allow: set[str]) -> dict[str, float]:
        out = {}
        preset = table.get("preset")
        if preset is not None:
            if not isinstance(preset, str) or preset not in presets:
                err(f"{where}.preset", f"unknown preset {preset!r} of loop {loop.name} "
                    f"(expected one of {', '.join(presets) or 'none'})")  # fmt: skip
            out.update(presets[preset])
        for k, v in table.items():
            if k in allow:
                continue
            if k not in known:
                err(f"{where}.{k}", f"unknown parameter (expected one of {', '.join(sorted(known))})")
            if not _num(v) or not math.isfinite(v):
                err(f"{where}.{k}", f"must be a finite number, got {v!r}")
            bound = loop.field(k).bound if k in fields else "positive"
            if not BOUNDS[bound](v):
                err(f"{where}.{k}", f"must be {'> 0' if bound == 'positive' else '>= 0'}, got {v:g}")
            out[k] = float(v)
        return out

    fixed = loop.defaults()
    fixed.update(values_of(doc.get("fixed", {}), "fixed", {"preset"}))

    design = doc.get("design", {})
    if not design:
        err("design", "no design variables: give at least one, e.g. g_d = { min = 10, max = 1e4 }")
    variables = []
    for k, v in design.items():
        key = f"design.{k}"
        if k not in fields:
            err(key, f"not a field of loop {loop.name} (fields: {', '.join(loop.field_names)})")
        if not isinstance(v, dict):
            err(key, 'must be a table { min = LO, max = HI } (scale = "log" | "linear" optional)')
        for a in v:
            if a not in ("min", "max", "scale"):
                err(f"{key}.{a}", "unknown key (expected min, max, scale)")
        lo, hi = v.get("min"), v.get("max")
        for a, x in (("min", lo), ("max", hi)):
            if not _num(x) or not math.isfinite(x):
                err(f"{key}.{a}", f"must be a finite number, got {x!r}")
        if not lo < hi:
            err(key, f"min must be < max, got [{lo:g}, {hi:g}]")
        bound = loop.field(k).bound
        if not (BOUNDS[bound](lo) and BOUNDS[bound](hi)):
            err(f"{key}.min", f"the field must be {'> 0' if bound == 'positive' else '>= 0'}: "
                f"got [{lo:g}, {hi:g}]")  # fmt: skip
        scale = v.get("scale", "log" if lo > 0 else "linear")
        if scale not in ("log", "linear"):
            err(f"{key}.scale", f'must be "log" or "linear", got {scale!r}')
        if scale == "log" and lo <= 0:
            err(f"{key}.scale", f"a log scale needs min > 0, got {lo:g}")
        variables.append(Variable(k, float(lo), float(hi), scale))
        fixed.pop(k, None)
    names = {v.name for v in variables}

    cases_doc = doc.get("cases", [])
    if not isinstance(cases_doc, list) or not all(isinstance(c, dict) for c in cases_doc):
        err("cases", "must be an array of tables ([[cases]])")
    if len(cases_doc) > MAX_CASES:
        err("cases", f"at most {MAX_CASES} cases, got {len(cases_doc)}")
    cases = []
    for j, c in enumerate(cases_doc):
        where = f"cases[{j}]"
        cname = c.get("name", c.get("preset", f"case{j}"))
        if not isinstance(cname, str) or not cname or not cname.isprintable():
            err(f"{where}.name", "must be a non-empty printable string")
        vals = values_of(c, where, {"preset", "name"})
        clash = sorted(set(vals) & names)
        if clash:
            err(f"{where}.{clash[0]}", "is a design variable; a case may not fix it")
        cases.append((cname, vals))
    if not cases:
        cases = [("nominal", {})]
    if len({n for n, _ in cases}) != len(cases):
        err("cases", "two cases have the same name")
    # a following field (J_n follows J) is either given everywhere or follows everywhere
    for f in loop.fields:
        if f.follows is None or f.name in fixed:
            continue
        given = [f.name in vals for _, vals in cases]
        if any(given) and not all(given):
            err("cases", f"{f.name} is given in some cases and not in others: give it in every case or in [fixed]")

    # the metric groups: the objective's and the constraints' (stable/valid
    # from the cheapest group already needed, else the Routh verdicts)
    metrics = [objective] + [c.metric for c in constraints]
    groups = list(dict.fromkeys(METRICS[m].group for m in metrics if m not in ("stable", "valid")))
    if any(m in ("stable", "valid") for m in metrics) and not groups:
        groups = ["routh"]
    if "time" in groups and "time_digital" in groups:
        err("tune", "reads metrics of both 'time' and 'time_digital': choose one")
    opt_doc = doc.get("options", {})
    for g in opt_doc:
        if g not in groups:
            err(f"options.{g}", f"options for a group the problem does not read (it reads {', '.join(groups)})")
    options = {}
    for g in groups:
        grp = GROUPS[g]
        merged = dict(grp.options)
        user = opt_doc.get(g, {})
        if not isinstance(user, dict):
            err(f"options.{g}", "must be a table")
        merged.update(check_options(grp, user, err))
        for x in grp.extra_params:
            if x not in fixed:
                dflt = EXTRA_PARAMS[x][1]
                if dflt is None:
                    err(f"fixed.{x}", f"required by metric group {g!r}")
                fixed[x] = float(dflt)
        try:
            import numpy as np

            grp.check(merged, {x: np.array([fixed[x]]) for x in grp.extra_params}, loop)
        except InputError as e:
            own = e.field and e.field.startswith(("options.", "params."))
            raise (e if own else e.within(f"options.{g}")).in_source(source) from None
        options[g] = merged

    plot = doc.get("plot", {})
    for k, v in plot.items():
        if k == "t_end":
            if not _num(v) or not (0 < v < math.inf):
                err("plot.t_end", f"must be a number > 0, got {v!r}")
        elif k in ("resolution", "n_steps"):
            lo_ = 11 if k == "resolution" else 10
            if not _int(v) or not (lo_ <= v <= 100_000):
                err(f"plot.{k}", f"must be an integer in [{lo_}, 100000], got {v!r}")
        else:
            err(f"plot.{k}", "unknown key (expected t_end, n_steps, resolution)")
    return TuneSpec(
        name=name,
        loop=loop,
        variables=tuple(variables),
        objective=objective,
        sense=sense,
        constraints=tuple(constraints),
        fixed=fixed,
        cases=cases,
        groups=groups,
        options=options,
        starts=starts,
        seed=seed,
        iterations=iterations,
        tolerance=float(tol),
        plot=dict(plot),
        description=desc,
        text=text,
        source=source,
        loop_ref=tu.get("loop", "rigid"),
    )
