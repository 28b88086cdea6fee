"""Metric groups: what a sweep can compute at each point.

A group is a pure per-point function ``fn(params: Params, extra: dict) ->
dict[str, scalar]`` plus the dtype of each output; the sweep engine vmaps and
jits it over chunks. ``extra`` carries sweepable values that are not fields of
:class:`~rtobjax.Params` (e.g. ``T_s``) and the group's options from the sweep
file. Groups register themselves here; the engine, the atlas writer and the
CLI only look them up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["MetricGroup", "GROUPS", "register", "get_group", "EXTRA_PARAMS"]


@dataclass(frozen=True)
class MetricGroup:
    name: str
    #: output name -> numpy dtype ("bool" or "float")
    outputs: dict[str, str]
    #: per-point function (Params, extra dict) -> dict of scalars
    fn: Callable
    #: names of sweepable non-Params values this group reads from ``extra``
    extra_params: tuple[str, ...] = ()
    #: default options (sweep-file table ``[options.<group>]`` overrides)
    options: dict = field(default_factory=dict)
    description: str = ""
    #: output name -> unit string (stored as the dataset's ``units`` attribute)
    units: dict = field(default_factory=dict)

    def dtype(self, key: str, float_dtype) -> np.dtype:
        return np.dtype(np.uint8) if self.outputs[key] == "bool" else np.dtype(float_dtype)


GROUPS: dict[str, MetricGroup] = {}

#: sweepable parameter names beyond Params fields -> (unit, default or None)
EXTRA_PARAMS: dict[str, tuple[str, float | None]] = {}


def register(group: MetricGroup) -> MetricGroup:
    GROUPS[group.name] = group
    return group


def get_group(name: str) -> MetricGroup:
    _load_builtin()
    return GROUPS[name]


def _load_builtin():
    from . import (
        groups_stability,  # noqa: F401
        groups_time,  # noqa: F401
    )
