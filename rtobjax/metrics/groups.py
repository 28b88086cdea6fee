"""Metric groups: what a sweep can compute at each point.

A group is a pure per-point function ``fn(loop, params, extra) -> dict[str,
scalar]`` plus its :class:`~rtobjax.metrics.registry.Metric` entries; the
sweep engine vmaps and jits it over chunks. ``extra`` carries sweepable
values that are not fields of the loop (``T_s``) and the group's options
from the sweep file. ``check`` validates those options (and the extra
values) when the sweep file is parsed, before anything is written, raising
:class:`~rtobjax.errors.InputError` with the option as its field.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rtobjax.metrics.registry import Metric

__all__ = ["MetricGroup"]


def _no_check(options, values, loop):
    return None


@dataclass(frozen=True)
class MetricGroup:
    name: str
    metrics: tuple[Metric, ...]
    #: per-point function (loop, params, extra dict) -> dict of scalars
    fn: Callable
    #: names of sweepable non-field values this group reads from ``extra``
    extra_params: tuple[str, ...] = ()
    #: default options (sweep-file table ``[options.<group>]`` overrides)
    options: dict = field(default_factory=dict)
    #: ``check(options, values, loop)``: raise InputError (field = option name,
    #: or ``params.<name>``) for bad options; ``values`` maps each extra
    #: parameter to its (concrete) values
    check: Callable = _no_check
    description: str = ""
    #: the loops this group can evaluate (empty: every loop)
    loops: tuple[str, ...] = ()
    #: whether the sweep engine runs it on a CPU in cache-sized blocks
    #: (numerics.batch.blocked): right for kernels that pass large
    #: intermediates through memory (the stability report), wrong for cheap
    #: elementwise ones, where the block loop only adds overhead (the Routh
    #: verdicts: 30 M points/s blocked, 52 M flat, BENCHMARKS.md)
    blocked: bool = True
    #: whether it needs the sweep's ``[uncertainty]`` table (``extra["uncertainty"]``)
    uncertain: bool = False
    #: ``dynamic(spec) -> {name: kind}``: outputs that depend on the sweep
    #: (``worst_<field>`` of the uncertain fields); their facts come from
    #: :meth:`rtobjax.metrics.registry.Registry.resolve`
    dynamic: Callable | None = None
    #: ``batch(loop, params, extra)``: the group over a batch of points (fields
    #: of shape (N,)), used by the engine instead of ``vmap(fn)`` where the
    #: per-point work has early exits that ``vmap`` would run to the end
    batch: Callable | None = None

    def supports(self, loop) -> bool:
        return not self.loops or loop.name in self.loops

    def outputs(self, loop, spec=None) -> dict[str, str]:
        """Metric name -> kind (``bool``/``float``) for ``loop`` (and, given the
        sweep ``spec``, its dynamic outputs)."""
        out = {m.name: m.kind for m in self.metrics if m.applies_to(loop.name)}
        if spec is not None and self.dynamic is not None:
            out.update(self.dynamic(spec))
        return out

    def dtype(self, key: str, float_dtype) -> np.dtype:
        kind = next((m.kind for m in self.metrics if m.name == key), "float")
        return np.dtype(np.uint8) if kind == "bool" else np.dtype(float_dtype)
