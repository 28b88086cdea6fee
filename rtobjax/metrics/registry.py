"""One registry of metrics: the single source of each metric's kind, unit,
long name, sign convention and group.

The atlas writer (``units``, ``long_name`` attributes), the plots (labels,
diverging colour maps) and the guidelines read a metric's facts only from
here. A metric group declares its :class:`Metric` entries next to its code;
:mod:`rtobjax.metrics` collects them explicitly (no registration as an
import side effect).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass

__all__ = ["Metric", "Registry"]

KINDS = ("bool", "float")


@dataclass(frozen=True)
class Metric:
    """A metric: ``kind`` ``"bool"`` or ``"float"``; ``unit`` UDUNITS (``"1"``
    for dimensionless, ``""`` for booleans); ``sign``: ``+1`` when positive
    values are bad (``spectral_abscissa``), ``-1`` when negative values are bad
    (``f1``, ``damping_ratio``), ``0`` when the sign carries no verdict;
    ``group``: the metric group that computes it; ``loops``: the loops that
    have it (empty: every loop)."""

    name: str
    kind: str
    unit: str
    long_name: str
    group: str
    sign: int = 0
    loops: tuple[str, ...] = ()

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"metric {self.name}: kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind == "bool" and self.unit:
            raise ValueError(f"metric {self.name}: a boolean has no unit")
        if self.sign not in (-1, 0, 1):
            raise ValueError(f"metric {self.name}: sign must be -1, 0 or +1")

    def applies_to(self, loop_name: str) -> bool:
        return not self.loops or loop_name in self.loops


class Registry(Mapping[str, Metric]):
    """An immutable ``name -> Metric`` mapping; a name may be defined once,
    except that several groups may compute the same metric with the same facts
    (``time`` and ``time_digital``).

    ``templates``: ``{prefix: fn(loop, field) -> Metric}`` for metrics named
    after a loop field (``worst_K_env``), whose facts derive from the field's:
    :meth:`resolve` with the loop finds them."""

    def __init__(self, metrics: Iterable[Metric], templates: Mapping | None = None):
        self._templates = dict(templates or {})
        table: dict[str, Metric] = {}
        for m in metrics:
            old = table.get(m.name)
            if old is not None and (old.kind, old.unit, old.long_name, old.sign) != (
                m.kind,
                m.unit,
                m.long_name,
                m.sign,
            ):
                raise ValueError(f"metric {m.name} is defined twice with different facts")
            table.setdefault(m.name, m)
        self._table = table

    def __getitem__(self, name: str) -> Metric:
        return self._table[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._table)

    def __len__(self) -> int:
        return len(self._table)

    def resolve(self, name: str, loop=None) -> Metric | None:
        """The metric ``name``: a registered one, else (given ``loop``) one of a
        template whose prefix is followed by a field of ``loop``; None otherwise."""
        m = self._table.get(name)
        if m is None and loop is not None:
            for prefix, fn in self._templates.items():
                rest = name[len(prefix) :]
                if name.startswith(prefix) and rest in loop.field_names:
                    return fn(loop, rest)
        return m

    def unit(self, name: str, default: str = "", loop=None) -> str:
        m = self.resolve(name, loop)
        return m.unit if m is not None else default

    def long_name(self, name: str, loop=None) -> str:
        m = self.resolve(name, loop)
        return m.long_name if m is not None else name.replace("_", " ")

    def signed(self) -> dict[str, int]:
        """Metrics whose sign is a verdict -> the bad sign (plots' diverging maps)."""
        return {k: m.sign for k, m in self._table.items() if m.sign}
