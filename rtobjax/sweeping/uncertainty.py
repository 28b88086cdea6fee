"""The ``[uncertainty]`` table of a sweep file: which loop fields are not
known exactly, how they are distributed, and the box the certified margin
is measured in.

```toml
[uncertainty]
samples = 10000                        # Monte Carlo samples per design point (>= 1)
seed = 0                               # the samples are drawn once, from this seed
K_env = { loguniform = [10, 1000] }    # log-uniform on [a, b]
B = { uniform = [0.005, 0.05] }        # uniform on [a, b]
J = { relative = 0.2 }                 # uniform on design value x [1 - 0.2, 1 + 0.2]
K_t = { normal = [0.135, 0.005] }      # normal [mean, sd], truncated to the field's bound
```

Every design point sees the same samples (common random numbers: maps
over the design plane are smooth, and two points differ by the design, not
by the draw). An uncertain field is never an axis; its **design value** (the
nominal model, the centre of the margin's box) is the field's value in the
sweep (``[params]``, the preset or the loop's default) and must lie inside
its range. Fields that follow it (``J_n`` follows ``J``) keep the design
value: the controller knows the nominal model, the plant is the sample.

**Ranges** (the unit box of ``robust_margin`` and the worst-case search):
``[a, b]`` for ``uniform``/``loguniform``; ``design x [1 - r, 1 + r]`` for
``relative``; ``mean +- 3 sd`` within the field's bound for ``normal``. The
box scaled by ``k`` around the design value ``v`` has the ends ``v + k (a -
v)`` and ``v + k (b - v)``, in ``log`` for ``loguniform`` (ratios), and
``k`` is capped where a linear end would leave the field's bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from rtobjax.loops.base import BOUNDS

__all__ = ["Uncertainty", "parse_uncertainty", "KINDS", "NORMAL_SIGMAS"]

KINDS = ("uniform", "loguniform", "normal", "relative")
#: half-width of a normal field's range, in standard deviations
NORMAL_SIGMAS = 3.0
#: the most samples per design point (the kernel holds them all at once)
MAX_SAMPLES = 1_000_000


@dataclass(frozen=True, eq=False)
class Uncertainty:
    """A validated ``[uncertainty]`` table.

    ``fields``: the uncertain loop fields, in file order (m of them);
    ``kinds``: their distributions; ``nominal``, ``lo``, ``hi``: (m,) design
    values and range ends (loop units); ``log``: (m,) bool, ``loguniform``
    fields, whose box scales in ratios; ``samples``: (n, m) float64 draws;
    ``k_cap``: the largest box factor that keeps every linear end inside its
    field's bound (inf if none limits it); ``table``: the table as given."""

    fields: tuple[str, ...]
    kinds: tuple[str, ...]
    nominal: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    log: np.ndarray
    samples: np.ndarray
    seed: int
    k_cap: float
    table: dict
    #: per field, the power that makes the characteristic polynomial affine in
    #: it (:func:`rtobjax.analysis.robust.affine_multipliers`); set by the parser
    mult: tuple[int, ...] = ()

    @property
    def n(self) -> int:
        return self.samples.shape[0]

    # The box geometry, written once in jnp: traceable (k, u and q may be traced
    # values of the robust group's kernel) and usable on numpy input.

    def box(self, k):
        """``(lo, hi)`` (m,) of the box scaled by ``k`` around the design value."""
        v, lo, hi, lg = self._consts()
        safe = lambda x: jnp.log(jnp.where(lg, x, 1.0))  # noqa: E731
        lo_k = jnp.where(lg, v * jnp.exp(k * (safe(lo) - safe(v))), v + k * (lo - v))
        hi_k = jnp.where(lg, v * jnp.exp(k * (safe(hi) - safe(v))), v + k * (hi - v))
        return lo_k, hi_k

    def coords(self, q):
        """Signed normalised box coordinates of members ``q`` (..., m): ``|u|`` is
        the box factor that reaches ``q`` in each field, the sign its side."""
        v, lo, hi, lg = self._consts()
        up = q >= v
        end = jnp.where(up, hi, lo)
        den = jnp.where(end != v, end - v, 1.0)
        lin = (q - v) / den
        lden = jnp.where(lg & (end != v), jnp.log(jnp.where(lg, end, 2.0) / v), 1.0)
        lgu = jnp.log(jnp.where(lg, jnp.maximum(q, 1e-300) / v, 2.0)) / lden
        a = jnp.where(lg, lgu, lin)
        return jnp.where(up, a, -a)

    def to_q(self, u):
        """Members from signed normalised box coordinates ``u`` (..., m) (the
        inverse of :meth:`coords`)."""
        v, lo, hi, lg = self._consts()
        end = jnp.where(u >= 0, hi, lo)
        a = jnp.abs(u)
        lin = v + a * (end - v)
        lgq = v * jnp.exp(a * (jnp.log(jnp.where(lg, end, 1.0)) - jnp.log(jnp.where(lg, v, 1.0))))
        return jnp.where(lg, lgq, lin)

    def norm(self, q):
        """Box factor of members ``q`` (..., m): the least ``k`` whose box holds them."""
        return jnp.max(jnp.abs(self.coords(q)), axis=-1)

    def _consts(self):
        return (jnp.asarray(x) for x in (self.nominal, self.lo, self.hi, self.log))


def _num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def parse_uncertainty(table, loop, axes, values, err) -> Uncertainty:
    """Check the ``[uncertainty]`` ``table`` of a sweep on ``loop`` with the
    sweep's ``axes`` and fixed ``values`` (every field's design value, followers
    absent when they follow); ``err(field, what)`` raises the one-line error."""
    if not isinstance(table, dict):
        err("uncertainty", "must be a table")
    n = table.get("samples")
    if n is None:
        err("uncertainty.samples", "missing: the number of Monte Carlo samples per design point")
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        err("uncertainty.samples", f"must be an integer >= 1, got {n!r}")
    if n > MAX_SAMPLES:
        err("uncertainty.samples", f"at most {MAX_SAMPLES}, got {n}")
    seed = table.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        err("uncertainty.seed", f"must be an integer >= 0, got {seed!r}")
    rng = np.random.default_rng(seed)
    fields, kinds, nom, lo, hi, log, cols = [], [], [], [], [], [], []
    k_cap = math.inf
    for key, spec in table.items():
        if key in ("samples", "seed"):
            continue
        f = f"uncertainty.{key}"
        if key not in loop.field_names:
            err(f, f"not a field of loop {loop.name} (fields: {', '.join(loop.field_names)})")
        if key in axes:
            err(f, "is a swept axis in [params]; an uncertain field cannot also be a design axis")
        fld = loop.field(key)
        if fld.follows is not None and key not in values:
            err(f, f"follows {fld.follows} and is not given in [params]: give its design value there")
        if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in KINDS:
            err(f, "must be one of { uniform = [a, b] }, { loguniform = [a, b] }, { normal = [mean, sd] }, "
                "{ relative = r }")  # fmt: skip
        kind, arg = next(iter(spec.items()))
        fk = f"{f}.{kind}"
        v = float(values[key])
        ok = BOUNDS[fld.bound]
        bound_txt = "> 0" if fld.bound == "positive" else ">= 0"
        if kind in ("uniform", "loguniform", "normal"):
            if not isinstance(arg, list) or len(arg) != 2 or not all(_num(x) for x in arg):
                err(fk, f"must be a list of two numbers, got {arg!r}")
            a, b = float(arg[0]), float(arg[1])
            if not (math.isfinite(a) and math.isfinite(b)):
                err(fk, "values must be finite")
        if kind in ("uniform", "loguniform"):
            if not a < b:
                err(fk, f"must be [a, b] with a < b, got [{a:g}, {b:g}]")
            if kind == "loguniform" and a <= 0:
                err(fk, f"a log-uniform range needs a > 0, got {a:g}")
            if not ok(np.array(a)):
                err(fk, f"range [{a:g}, {b:g}] leaves the field's bound ({key} {bound_txt})")
            r_lo, r_hi = a, b
            draw = np.exp(rng.uniform(np.log(a), np.log(b), n)) if kind == "loguniform" else rng.uniform(a, b, n)
        elif kind == "relative":
            if not _num(arg) or not (0 < arg < math.inf):
                err(fk, f"must be a number > 0, got {arg!r}")
            r = float(arg)
            if v == 0:
                err(fk, f"the design value of {key} is 0: a relative range around it is empty")
            r_lo, r_hi = v * (1 - r), v * (1 + r)
            if not ok(np.array(r_lo)):
                err(fk, f"{r:g} takes {key} to {r_lo:g}, outside its bound ({key} {bound_txt}); use r < 1")
            draw = v * (1 + r * rng.uniform(-1, 1, n))
        else:  # normal, truncated to the field's bound
            mean, sd = a, b
            if not sd > 0:
                err(fk, f"sd must be > 0, got {sd:g}")
            if not ok(np.array(mean)):
                err(fk, f"mean {mean:g} is outside the field's bound ({key} {bound_txt})")
            r_lo, r_hi = mean - NORMAL_SIGMAS * sd, mean + NORMAL_SIGMAS * sd
            if not ok(np.array(r_lo)):
                r_lo = 0.0 if fld.bound == "nonnegative" else mean * 1e-3
            draw = np.empty(0)
            while draw.size < n:  # rejection: the mean is inside the bound, so >= half the draws are kept
                x = rng.normal(mean, sd, 2 * n)
                draw = np.concatenate([draw, x[ok(x)]])
            draw = draw[:n]
        if not (r_lo <= v <= r_hi):
            err(fk, f"the design value {key} = {v:g} ([params], preset or default) is outside the range "
                f"[{r_lo:g}, {r_hi:g}]; set params.{key} inside it")  # fmt: skip
        if kind != "loguniform" and r_lo < v:  # linear lower end v + k (r_lo - v) must stay in the bound
            edge = v / (v - r_lo)  # where that end reaches 0
            k_cap = min(k_cap, edge * (1 - 1e-9) if fld.bound == "positive" else edge)
        fields.append(key)
        kinds.append(kind)
        nom.append(v)
        lo.append(r_lo)
        hi.append(r_hi)
        log.append(kind == "loguniform")
        cols.append(draw)
    if not fields:
        err("uncertainty", "names no uncertain field (give e.g. K_env = { loguniform = [10, 1000] })")
    return Uncertainty(
        fields=tuple(fields),
        kinds=tuple(kinds),
        nominal=np.array(nom),
        lo=np.array(lo),
        hi=np.array(hi),
        log=np.array(log),
        samples=np.stack(cols, axis=1),
        seed=seed,
        k_cap=k_cap,
        table=dict(table),
    )
