"""The ``stability`` metric group (:func:`rtobjax.analyze`) and its light
``routh`` subset (Routh-Hurwitz verdicts only, no roots, for the largest
sweeps). Both run on any loop: a loop's fast path (``rigid``'s closed-form
quartic) where it has one, else the generic degree-n numerics
(:mod:`rtobjax.analysis`)."""

from __future__ import annotations

from rtobjax.metrics.groups import MetricGroup
from rtobjax.metrics.registry import Metric

__all__ = ["STABILITY", "ROUTH", "METRICS"]

_RIGID = ("rigid",)

METRICS: tuple[Metric, ...] = (
    Metric("f1", "float", "N m s rad-1", "paper eq. (3) Routh s^2 element (eq. 3 scaling)", "stability", -1, _RIGID),
    Metric("stable_paper", "bool", "", "stable by the paper's criterion f1 > 0", "stability", 0, _RIGID),
    Metric("routh_c1", "float", "N m rad-1", "Routh s^1 element (eq. 4 scaling)", "stability", -1, _RIGID),
    Metric("stable", "bool", "", "stable by full Routh-Hurwitz", "stability"),
    Metric("spectral_abscissa", "float", "s-1", "largest real part of the closed-loop poles", "stability", +1),
    Metric("damping_ratio", "float", "1", "smallest damping ratio of the closed-loop poles", "stability", -1),
    Metric("natural_frequency", "float", "rad s-1", "modulus of the pole with the largest real part", "stability"),
    Metric("marginal", "bool", "", "verdict within rounding tolerance of the boundary", "stability"),
    Metric(
        "max_stable_K_p", "float", "kg-1 m-2", "supremum of the stable K_p with the other parameters fixed", "stability"
    ),
    Metric(
        "first_unstable_K_p",
        "float",
        "kg-1 m-2",
        "least K_p at which the loop is unstable, the other parameters fixed",
        "stability",
    ),
    Metric("minimum_phase", "bool", "", "zeros of tau_ext_hat/tau_cmd in the open left half plane", "stability"),
    Metric("valid", "bool", "", "parameters valid at this point", "stability"),
)

_ROUTH_KEYS = ("f1", "stable_paper", "routh_c1", "stable", "marginal", "valid")


def _stability(loop, p, extra):
    from rtobjax.analysis import analyze_point

    return analyze_point(p, loop)


def _routh(loop, p, extra):
    from rtobjax.analysis import routh_point

    return routh_point(p, loop)


STABILITY = MetricGroup(
    "stability",
    METRICS,
    _stability,
    description="rtobjax.analyze: Routh-Hurwitz, poles, damping, max stable K_p, minimum phase",
)
ROUTH = MetricGroup(
    "routh",
    tuple(m for m in METRICS if m.name in _ROUTH_KEYS),
    _routh,
    description="Routh-Hurwitz verdicts only (no roots): the fast path for the largest sweeps",
    blocked=False,
)
