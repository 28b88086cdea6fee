"""A tune problem as pure functions of the design: the exact metrics of every
case, and the smooth merit the optimiser climbs.

Coordinates: each design variable lives on the unit interval ``u in [0, 1]``
(log or linear, :class:`~rtobjax.tuning.spec.Variable`), so one step length
means the same on every axis. The objective is the worst case over the
cases, written in epigraph form: with ``phi_c`` the (signed, log where the
objective is positive) objective of case ``c``, maximise ``tau`` subject to
``phi_c >= tau`` for every case, which makes the max-min of the robust design
smooth; ``tau`` is solved inside the merit (:func:`epigraph`), so the
optimiser moves the design only.

Normalised slacks, positive where a constraint holds with room:
``(m - v) / max(|v|, 1)`` for ``m >= v``, ``(v - m) / max(|v|, 1)`` for
``m <= v``, and ``-sa / |p|`` for ``stable`` (``sa``: the spectral abscissa,
``|p|``: the modulus of its pole, a dimensionless distance into the left
half plane). A margin reported ``inf`` (no crossover) holds with infinite
room: its barrier term is 0.

- Barrier merit (feasible starts): ``tau + mu (sum_c log(phi_c - tau) +
  sum_{c,k} log s_ck)``, ``-inf`` unless every case meets every constraint
  exactly (:func:`exact_feasible`: the metrics as the atlas reports them,
  NaN fails) with positive slacks. Interior-point (logarithmic barrier) method,
  Nocedal & Wright, *Numerical Optimization*, 2nd ed., sec. 19.6.
- Violation (infeasible starts): ``sum_c sum_k max(0, -s_ck)``, a missing
  metric (NaN: an unstable or invalid point) counting ``1 + max(0, sa/|p|)``
  so that its gradient drives the loop towards stability first.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.metrics import EXTRA_PARAMS, GROUPS
from rtobjax.tuning.spec import TuneSpec

__all__ = ["Problem"]


def _safe_log(x, ok):
    return jnp.log(jnp.where(ok, x, 1.0))


#: ``id(spec) -> (spec, Problem)`` (:meth:`Problem.of`); TuneSpec is a mutable
#: dataclass, not hashable, and its entry holds it, so an id is never reused
_PROBLEMS: dict[int, tuple] = {}


class Problem:
    """The compiled pieces of one :class:`TuneSpec`.

    ``metrics(U)``: ``U`` (N, d) unit coordinates -> ``{metric: (N, C)}`` for
    every metric the problem reads, plus ``spectral_abscissa``,
    ``natural_frequency`` and ``valid``, exact as an atlas stores them.
    """

    @classmethod
    def of(cls, spec: TuneSpec) -> Problem:
        """The one Problem of ``spec`` (the same object each call, so that its
        compiled kernels are reused: ``rtobjax tune --plot`` maps the design
        plane with the run's own exact evaluation)."""
        hit = _PROBLEMS.get(id(spec))
        if hit is None or hit[0] is not spec:
            hit = _PROBLEMS[id(spec)] = (spec, cls(spec))
        return hit[1]

    def __init__(self, spec: TuneSpec):
        self.spec = spec
        self.loop = spec.loop
        self.d = len(spec.variables)
        names = [n for n, _ in spec.cases]
        self.case_names = names
        keys = set(spec.fixed)
        for _, vals in spec.cases:
            keys |= set(vals)
        keys -= {v.name for v in spec.variables}
        #: (C,) per key: every case's value of every non-design field / extra parameter
        self.case_table = {
            k: np.array([vals.get(k, spec.fixed.get(k, np.nan)) for _, vals in spec.cases]) for k in sorted(keys)
        }
        self.C = len(names)
        fl = set(self.loop.field_names)
        self._field_keys = [k for k in self.case_table if k in fl]
        self._extra_keys = [k for k in self.case_table if k in EXTRA_PARAMS]

    # --- one point, one case ------------------------------------------------
    def values(self, u) -> dict:
        """Design values of unit coordinates ``u`` (d,)."""
        return {v.name: v.to_value(u[i]) for i, v in enumerate(self.spec.variables)}

    def params(self, u, case: dict):
        vals = {k: case[k] for k in self._field_keys}
        vals.update(self.values(u))
        return self.loop.params(**vals)

    def point(self, u, case: dict) -> dict:
        """Metrics of one design ``u`` (d,) in one case (dict of scalars)."""
        from rtobjax.analysis import analyze_point

        p = self.params(u, case)
        extra = {k: case[k] for k in self._extra_keys}
        out = {}
        for g in self.spec.groups:
            e = dict(extra)
            e.update(self.spec.options.get(g, {}))
            out.update(GROUPS[g].fn(self.loop, p, e))
        a = analyze_point(p, self.loop)  # dead outputs are pruned by XLA: only the poles stay
        out["spectral_abscissa"] = a["spectral_abscissa"]
        out["natural_frequency"] = a["natural_frequency"]
        out["valid"] = self.loop.valid(p)
        keep = set(self.spec.metrics) | {"spectral_abscissa", "natural_frequency", "valid"}
        return {k: v for k, v in out.items() if k in keep}

    def point_cases(self, u) -> dict:
        """``{metric: (C,)}`` of one design over every case."""
        table = {k: jnp.asarray(v) for k, v in self.case_table.items()}
        return jax.vmap(lambda c: self.point(u, c))(table)

    # --- objective, slacks, feasibility (elementwise over any leading shape) ---
    def phi(self, m, log_obj, scale):
        """Signed objective (larger is better): +-log(obj) where ``log_obj``
        (a traced bool), else +-obj/scale; and where it is defined."""
        obj = m[self.spec.objective]
        sign = 1.0 if self.spec.sense == "maximize" else -1.0
        ok = jnp.isfinite(obj) & ((obj > 0) | ~log_obj)
        v = jnp.where(log_obj, _safe_log(obj, ok), jnp.where(ok, obj, 0.0) / scale)
        return sign * v, ok

    def slacks(self, m):
        """``[(slack, exact_ok, has_slack)]`` per constraint, arrays of the metrics' shape."""
        out = []
        for c in self.spec.constraints:
            if c.op == "true":
                ok = m[c.metric].astype(bool)
                if c.metric == "stable":
                    sa, nat = m["spectral_abscissa"], m["natural_frequency"]
                    fin = jnp.isfinite(sa) & (nat > 0)
                    s = jnp.where(fin, -sa / jnp.where(fin, nat, 1.0), -1.0)
                    out.append((s, ok, fin))
                else:
                    out.append((jnp.zeros_like(ok, dtype=float), ok, jnp.zeros_like(ok)))
                continue
            x = m[c.metric]
            w = max(abs(c.value), 1.0)
            s = (x - c.value) / w if c.op == ">=" else (c.value - x) / w
            ok = (x >= c.value) if c.op == ">=" else (x <= c.value)
            out.append((s, ok, jnp.isfinite(s)))
        return out

    def exact_feasible(self, m):
        """Per case: valid, a finite objective and every constraint as stated."""
        ok = m["valid"].astype(bool) & jnp.isfinite(m[self.spec.objective])
        for _s, c_ok, _h in self.slacks(m):
            ok = ok & c_ok
        return ok

    def violation(self, m):
        """Per case: the violation measure of the module docstring (0 iff feasible)."""
        sa, nat = m["spectral_abscissa"], m["natural_frequency"]
        fin = jnp.isfinite(sa) & (nat > 0)
        r = jnp.where(fin, jnp.maximum(sa, 0.0) / jnp.where(fin, nat, 1.0), 1.0)
        v = jnp.where(jnp.isfinite(m[self.spec.objective]), 0.0, 1.0 + r)
        for (s, ok, _has), c in zip(self.slacks(m), self.spec.constraints, strict=True):
            if c.op == "true":
                v = v + jnp.where(ok, 0.0, 1.0 + (r if c.metric == "stable" else 0.0))
            else:
                miss = jnp.isnan(s)
                v = v + jnp.where(miss, 1.0 + r, jnp.where(ok, 0.0, jnp.maximum(-jnp.where(miss, 0.0, s), 0.0)))
        return jnp.where(m["valid"].astype(bool), v, 1e3)

    def tightest(self, m):
        """Per case: the least normalised slack (inf without float constraints)."""
        t = jnp.full(m["valid"].shape, jnp.inf)
        for s, _ok, has in self.slacks(m):
            t = jnp.minimum(t, jnp.where(has, s, jnp.inf))
        return t

    # --- the merit of one start ---------------------------------------------
    def merit(self, u, mu, barrier, log_obj, scale):
        """``u`` (d,): unit coordinates. Returns ``(merit, (violation,
        feasible, worst phi, tightest slack))``; merit is the barrier merit
        where ``barrier`` else minus the violation."""
        return self.merit_of(self.point_cases(u), mu, barrier, log_obj, scale)

    def merit_of(self, m, mu, barrier, log_obj, scale):
        """:meth:`merit` from the metrics ``m`` (``{metric: (C,)}``, as
        :meth:`point_cases`), for a caller that also keeps them."""
        phi, phi_ok = self.phi(m, log_obj, scale)
        feas = self.exact_feasible(m) & phi_ok
        all_feas = jnp.all(feas)
        tau = jax.lax.stop_gradient(epigraph(jnp.where(phi_ok, phi, 0.0), mu))
        gap = phi - tau  # >= mu by construction
        bar = jnp.sum(_safe_log(gap, gap > 0))
        inside = all_feas
        for s, _ok, has in self.slacks(m):
            pos = jnp.where(has, s > 0, True)
            inside = inside & jnp.all(pos)
            use = has & jnp.isfinite(s) & pos
            bar = bar + jnp.sum(jnp.where(use, _safe_log(s, use), 0.0))
        b_merit = jnp.where(inside, tau + mu * bar, -jnp.inf)
        v = jnp.sum(self.violation(m))
        merit = jnp.where(barrier, b_merit, -v)
        worst = jnp.min(jnp.where(phi_ok, phi, -jnp.inf))
        return merit, (v, all_feas, worst, jnp.min(self.tightest(m)))


#: Newton steps of the epigraph variable (monotone from the left: converges in a few)
EPIGRAPH_STEPS = 40


def epigraph(phi, mu):
    """The maximiser ``tau`` of ``tau + mu sum_c log(phi_c - tau)`` (phi (C,)):
    the root of ``mu sum_c 1/(phi_c - tau) = 1``, which lies in ``[min phi -
    C mu, min phi - mu]``; Newton's method from the left end (the function is
    convex and increasing there, so the iterates rise monotonically to it).
    By the envelope theorem the merit's gradient at ``tau(u)`` needs no
    derivative of ``tau``: the caller stops it."""
    lo = jnp.min(phi) - phi.shape[0] * mu

    def step(tau, _):
        r = 1.0 / (phi - tau)
        g = mu * jnp.sum(r) - 1.0
        dg = mu * jnp.sum(r * r)
        return jnp.minimum(tau - g / dg, jnp.min(phi) - mu), None

    tau, _ = jax.lax.scan(step, lo, None, length=EPIGRAPH_STEPS)
    return tau
