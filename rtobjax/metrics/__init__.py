"""Metric groups and the metric registry.

:data:`GROUPS` lists every built-in group and :data:`METRICS` every metric
(kind, unit, long name, sign convention, group), collected here explicitly
from the group modules: a new group is one module plus one line below.
"""

from __future__ import annotations

from rtobjax.errors import InputError
from rtobjax.metrics.frequency import FREQUENCY
from rtobjax.metrics.groups import MetricGroup
from rtobjax.metrics.registry import Metric, Registry
from rtobjax.metrics.robust import ROBUST, worst_metric
from rtobjax.metrics.stability import ROUTH, STABILITY
from rtobjax.metrics.time import DIGITAL, TIME, TIME_DIGITAL

__all__ = ["GROUPS", "METRICS", "EXTRA_PARAMS", "EXTRA_MEANINGS", "Metric", "MetricGroup", "Registry", "get_group"]

#: name -> group, in the order ``rtobjax sweep --help`` lists them
GROUPS: dict[str, MetricGroup] = {g.name: g for g in (STABILITY, ROUTH, FREQUENCY, TIME, TIME_DIGITAL, DIGITAL, ROBUST)}

#: every metric of every group
METRICS = Registry((m for g in GROUPS.values() for m in g.metrics), templates={"worst_": worst_metric})

#: sweepable values that are not loop fields -> (UDUNITS unit, default or None: required)
EXTRA_PARAMS: dict[str, tuple[str, float | None]] = {"T_s": ("s", None)}
#: their long names (atlas ``long_name``, plot labels)
EXTRA_MEANINGS: dict[str, str] = {"T_s": "controller sample period"}


def get_group(name: str) -> MetricGroup:
    """The group called ``name``; :class:`InputError` naming the known ones otherwise."""
    try:
        return GROUPS[name]
    except KeyError:
        raise InputError(f"unknown metric group {name!r} (expected one of {', '.join(GROUPS)})") from None
