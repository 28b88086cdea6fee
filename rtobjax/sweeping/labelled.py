"""Labelled sweep results for notebooks: :class:`SweepResult` (a sweep held in
memory) and the one ``xarray.Dataset`` builder that it and
:meth:`rtobjax.Atlas.to_xarray` share.

The Dataset carries what the atlas file carries, read from the same sources
(the loop's fields, the metric registry): one coordinate per swept axis and
one scalar coordinate per fixed parameter, each with ``units`` and
``long_name``; one data variable per metric with ``units`` and
``long_name`` (booleans as ``bool``); the sweep's name, loop and text as
attributes. xarray is an optional dependency (``pip install xarray``), needed
only here.
"""

from __future__ import annotations

import html
from collections.abc import Mapping

import numpy as np

__all__ = ["SweepResult", "to_dataset", "summary_line", "summary_html"]


def _xarray():
    try:
        import xarray
    except ImportError:
        raise ImportError("to_xarray() needs xarray: pip install xarray") from None
    return xarray


def to_dataset(axes, fixed, data, loop, attrs=None):
    """``xarray.Dataset`` of a sweep: ``axes`` ``{name: (n_i,)}`` in order,
    ``fixed`` ``{name: value}``, ``data`` ``{metric: array of the axes' shape}``,
    ``loop`` the :class:`~rtobjax.loops.Loop` (units and meanings)."""
    xr = _xarray()
    from rtobjax.metrics import METRICS as REGISTRY
    from rtobjax.sweeping.atlas import param_meanings, param_units

    units, meanings = param_units(loop), param_meanings(loop)

    def pattrs(k):
        return {"units": units.get(k, "1"), "long_name": meanings.get(k, k)}

    coords = {k: (k, np.asarray(v), pattrs(k)) for k, v in axes.items()}
    coords.update({k: ((), np.float64(v), pattrs(k)) for k, v in fixed.items()})
    dims = list(axes)
    variables = {}
    for k, v in data.items():
        v = np.asarray(v)
        m = REGISTRY.resolve(k, loop)
        a = {"long_name": m.long_name if m is not None else k}
        if v.dtype != bool and m is not None:
            a["units"] = m.unit or "1"
        variables[k] = (dims, v, a)
    return xr.Dataset(variables, coords=coords, attrs=dict(attrs or {}))


class SweepResult(Mapping):
    """A sweep evaluated in memory (:func:`rtobjax.sweep` without a path).

    A read-only mapping ``{metric: numpy array of spec.shape}`` (booleans as
    bool), plus ``axes`` (ordered ``{name: (n_i,)}``), ``fixed``, ``loop``,
    ``spec`` and :meth:`to_xarray`."""

    def __init__(self, spec, data: dict[str, np.ndarray]):
        self.spec = spec
        self._data = dict(data)

    @property
    def axes(self) -> dict[str, np.ndarray]:
        return dict(self.spec.axes)

    @property
    def fixed(self) -> dict[str, float]:
        return dict(self.spec.fixed)

    @property
    def loop(self):
        return self.spec.loop

    @property
    def shape(self) -> tuple[int, ...]:
        return self.spec.shape

    def __getitem__(self, key):
        return self._data[key]

    def __iter__(self):
        return iter(self._data)

    def __len__(self):
        return len(self._data)

    def to_xarray(self):
        """The results as an ``xarray.Dataset`` (see the module docstring)."""
        s = self.spec
        attrs = {"sweep_name": s.name, "loop": s.loop.name, "metric_groups": ", ".join(s.groups), "sweep_text": s.text}
        return to_dataset(s.axes, s.fixed, self._data, s.loop, attrs)

    def __repr__(self):
        return f"<SweepResult {self.spec.name}: {summary_line(self.spec.axes, list(self._data), self.spec.loop.name)}>"

    def _repr_html_(self):
        s = self.spec
        return summary_html(f"SweepResult {s.name}", s.axes, s.fixed, list(self._data), s.loop.name)


def summary_line(axes, metrics, loop) -> str:
    shape = " x ".join(str(len(v)) for v in axes.values()) or "1"
    return f"loop {loop}, {shape} ({', '.join(axes)}), {len(metrics)} metrics"


def summary_html(title, axes, fixed, metrics, loop) -> str:
    from rtobjax.metrics import METRICS as REGISTRY

    e = html.escape
    rows = "".join(
        f"<tr><td>{e(k)}</td><td>{len(v)}</td><td>{np.min(v):.4g} .. {np.max(v):.4g}</td></tr>" for k, v in axes.items()
    )
    fx = ", ".join(f"{e(k)} = {v:g}" for k, v in fixed.items())
    ms = ", ".join(f"{e(m)} [{e(REGISTRY.unit(m))}]" if m in REGISTRY and REGISTRY.unit(m) else e(m) for m in metrics)
    return (
        f"<b>{e(title)}</b> (loop {e(loop)})<table><tr><th>axis</th><th>points</th><th>range</th></tr>{rows}</table>"
        f"<p>fixed: {fx or '-'}</p><p>metrics: {ms}</p>"
    )
