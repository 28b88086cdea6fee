"""The ``robust`` metric group: probability of stability, worst case and
certified robust margin of each design point under the sweep's
``[uncertainty]`` table (:mod:`rtobjax.analysis.robust`,
:mod:`rtobjax.sweeping.uncertainty`). Any loop; float64 arithmetic only (the
certificate's rounding tolerances are float64's).

Besides the metrics below, the group writes ``worst_<field>`` for each
uncertain field: the field's value at the worst-case member (the field's
unit; :func:`worst_metric`)."""

from __future__ import annotations

from rtobjax.errors import InputError
from rtobjax.metrics.groups import MetricGroup
from rtobjax.metrics.registry import Metric
from rtobjax.metrics.stability import METRICS as _STABILITY

__all__ = ["ROBUST", "METRICS", "worst_metric", "WORST_PREFIX"]

_G = "robust"
_FLAGS = tuple(m for m in _STABILITY if m.name in ("stable", "valid"))
WORST_PREFIX = "worst_"

METRICS: tuple[Metric, ...] = (
    Metric("stable_probability", "float", "1", "fraction of the uncertainty samples that are stable", _G),
    Metric("stable_probability_lower", "float", "1", "lower end of the 95 % Wilson interval of stable_probability", _G),
    Metric("stable_probability_upper", "float", "1", "upper end of the 95 % Wilson interval of stable_probability", _G),
    Metric("worst_spectral_abscissa", "float", "s-1", "largest pole real part over the uncertain parameters", _G, +1),
    Metric("robust_margin", "float", "1", "certified robust margin: box factor proven stable (lower bound)", _G),
    Metric("robust_margin_upper", "float", "1", "upper bound of the robust margin: an unstable member found", _G),
) + _FLAGS


def worst_metric(loop, name: str) -> Metric:
    """The ``worst_<name>`` metric of loop field ``name`` (its unit and meaning)."""
    f = loop.field(name)
    return Metric(f"{WORST_PREFIX}{name}", "float", f.unit, f"{f.meaning} at the worst-case member", _G)


def _split(extra):
    """``(uncertainty, options)`` from the engine's ``extra``."""
    return extra["uncertainty"], {k: v for k, v in extra.items() if k != "uncertainty"}


def _robust(loop, p, extra):
    from rtobjax.analysis.robust import robust_point

    unc, opts = _split(extra)
    return robust_point(p, loop, unc, opts, mult=unc.mult)


def _robust_batch(loop, P, extra):
    from rtobjax.analysis.robust import robust_batch

    unc, opts = _split(extra)
    return robust_batch(P, loop, unc, opts, mult=unc.mult)


def _dynamic(spec) -> dict[str, str]:
    unc = spec.uncertainty
    return {f"{WORST_PREFIX}{f}": "float" for f in (unc.fields if unc is not None else ())}


def _num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _check(options, values, loop):
    o = options
    if not (isinstance(o["margin"], bool)):
        raise InputError(f"must be true or false, got {o['margin']!r}", field="options.robust.margin")
    if not (o["max_margin"] > 0):
        raise InputError(f"must be > 0, got {o['max_margin']!r}", field="options.robust.max_margin")
    ranges = (("subdivisions", 1, 8), ("margin_iterations", 1, 60), ("refinements", 0, 4096),
              ("worst_starts", 1, 64), ("ascent_steps", 0, 1000))  # fmt: skip
    if not (_num(o["gap"]) and 0 < o["gap"] < 1):
        raise InputError(f"must be a number in (0, 1), got {o['gap']!r}", field="options.robust.gap")
    for k, lo, hi in ranges:
        v = o[k]
        if not isinstance(v, int) or isinstance(v, bool) or not (lo <= v <= hi):
            raise InputError(f"must be an integer in [{lo}, {hi}], got {v!r}", field=f"options.robust.{k}")
    if loop.n_states < 2:
        raise InputError("the robust group needs a loop of order >= 2", field="options.robust")


def _defaults():
    from rtobjax.analysis.robust import DEFAULT_OPTIONS

    return dict(DEFAULT_OPTIONS)


ROBUST = MetricGroup(
    _G,
    METRICS,
    _robust,
    options=_defaults(),
    check=_check,
    description="probability of stability (Wilson 95 %), worst case and certified robust margin under [uncertainty]",
    blocked=False,
    uncertain=True,
    dynamic=_dynamic,
    batch=_robust_batch,
)
