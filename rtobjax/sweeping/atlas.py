"""The HDF5 stability atlas: format, writer and reader.

Layout (format version 1; see the README's "Atlas format"):

- one 1-D float64 dataset at the root per swept parameter, named by it, made
  an HDF5 dimension scale (``units`` attribute);
- one dataset per metric (the names of ``rtobjax.analyze``'s keys and of the
  other metric groups), shaped by the swept axes in the sweep file's order,
  the scales attached; booleans as uint8 (0/1) with ``rtobjax_kind = "bool"``,
  floats float64 (or float32 when the sweep asks); chunked exactly like the
  engine's tiles, gzip + shuffle;
- root attributes: ``rtobjax_atlas = 1``, ``rtobjax_version``, ``created``
  (UTC, ISO 8601), ``sweep_name``, ``sweep_text``, ``sweep_sha256``,
  ``sweep_source``, ``metric_groups`` and ``dims`` (JSON lists),
  ``fixed_params`` and ``units`` (JSON objects), and each fixed parameter as
  an attribute of its own name.

``xarray.open_dataset(path, engine="h5netcdf")`` opens it with named
coordinates (tested).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from datetime import datetime, timezone

import h5py
import numpy as np

from rtobjax.errors import InputError

__all__ = ["Atlas", "open_atlas", "FORMAT_VERSION", "COMPRESSION"]

FORMAT_VERSION = 1
#: HDF5 filters for metric datasets. gzip (deflate) keeps the file readable by
#: every netCDF-4 tool; level 1 because higher levels cost several times the
#: CPU for a few per cent of size on these data (see BENCHMARKS.md).
COMPRESSION = {"compression": "gzip", "compression_opts": 1, "shuffle": True}


#: The study every atlas builds on (CF ``references``).
PAPER = (
    "Wijewardhana & Abeykoon, Study of Stability Variations in Reaction Torque Observer based "
    "Force Controllers (the paper in shared/paper)"
)


def bool_attrs(meaning: str = "") -> dict:
    """CF flag attributes of a 0/1 uint8 variable; ``dtype = "bool"`` is the
    marker xarray's CF decoding turns back into ``bool`` (so ``~ds.stable``
    is a logical not, not 254)."""
    return {
        "flag_values": np.array([0, 1], dtype=np.uint8),
        "flag_meanings": "false true",
        "dtype": "bool",
        **({"comment": meaning} if meaning else {}),
    }


def create(path: str, spec, layout, kinds: Mapping[str, str]) -> h5py.File:
    """Create an empty atlas for ``spec`` at ``path`` (overwrites), returning
    the open file; the caller fills the metric datasets tile by tile.

    CF-1.11: every variable has ``long_name`` and UDUNITS ``units`` (none on
    flags), booleans are CF flags (:func:`bool_attrs`), the fixed parameters
    are scalar coordinate variables named in each metric's ``coordinates``,
    and the root has ``Conventions``, ``title``, ``history``, ``source`` and
    ``references``."""
    from rtobjax import __version__
    from rtobjax.metrics import METRICS as REGISTRY

    loop = spec.loop
    units = param_units(loop)
    meanings = param_meanings(loop)
    fixed = dict(spec.fixed)
    created = datetime.now(timezone.utc).isoformat(timespec="seconds")
    f = h5py.File(path, "w", track_order=True)
    a = f.attrs
    a["Conventions"] = "CF-1.11"
    a["title"] = f"rtobjax stability atlas: {spec.description or spec.name} (loop {loop.name})"
    a["history"] = f"{created} rtobjax {__version__}: rtobjax sweep {os.path.basename(spec.source)}"
    a["source"] = f"rtobjax {__version__}, loop {loop.name}, metric groups {', '.join(spec.groups)}"
    a["references"] = PAPER + (f"; {loop.references}" if loop.references else "")
    a["comment"] = "Root attributes are documented in the rtobjax README, section 'Atlas format'."
    for name, values in spec.axes.items():
        d = f.create_dataset(name, data=np.asarray(values, dtype=np.float64))
        d.make_scale(name)
        d.attrs["units"] = units.get(name, "1")
        d.attrs["long_name"] = meanings.get(name, name)
    for name, value in fixed.items():
        d = f.create_dataset(name, data=np.float64(value))
        d.attrs["units"] = units.get(name, "1")
        d.attrs["long_name"] = meanings.get(name, name)
    coords = " ".join(fixed)
    for key, dtype in spec.outputs().items():
        mode = getattr(spec, "compression", "all")
        filters = COMPRESSION if mode == "all" or (mode == "bools" and kinds[key] == "bool") else {}
        d = f.create_dataset(key, shape=spec.shape, dtype=dtype, chunks=layout.chunk_shape, **filters)
        for i, name in enumerate(spec.axes):
            d.dims[i].attach_scale(f[name])
        d.attrs["long_name"] = REGISTRY.long_name(key)
        if kinds[key] == "bool":
            for k, v in bool_attrs().items():
                d.attrs[k] = v
        else:
            d.attrs["units"] = REGISTRY.unit(key) or "1"
        if coords:
            d.attrs["coordinates"] = coords
        d.attrs["rtobjax_kind"] = kinds[key]
    a["rtobjax_atlas"] = FORMAT_VERSION
    a["rtobjax_version"] = __version__
    a["created"] = created
    a["sweep_name"] = spec.name
    a["sweep_description"] = spec.description
    a["sweep_text"] = spec.text
    a["sweep_sha256"] = spec.sha256
    a["sweep_source"] = os.path.basename(spec.source)
    a["metric_groups"] = json.dumps(spec.groups)
    a["dims"] = json.dumps(list(spec.axes))
    a["preset"] = spec.preset or ""
    a["fixed_params"] = json.dumps(fixed)
    a["units"] = json.dumps({k: units.get(k, "1") for k in list(spec.axes) + list(fixed)})
    a["loop"] = loop.name
    a["loop_description"] = loop.describe()
    a["loop_fields"] = json.dumps({x.name: x.unit for x in loop.fields})
    a["loop_sha256"] = loop.sha256
    if loop.source:
        a["loop_source"] = loop.source
    for k, v in fixed.items():
        a[k] = v
    a["chunk_shape"] = json.dumps(list(layout.chunk_shape))
    a["compute_dtype"] = spec.compute_dtype
    a["compression"] = getattr(spec, "compression", "all")
    chk = getattr(spec, "float32_check", None)
    if chk is not None:
        a["float32_check_points"] = chk["points"]
        a["float32_check_disagree"] = json.dumps(chk["disagree"])
    return f


def param_units(loop) -> dict[str, str]:
    """UDUNITS unit of every parameter a sweep of ``loop`` can name."""
    from rtobjax.metrics import EXTRA_PARAMS

    return {**{k: v[0] for k, v in EXTRA_PARAMS.items()}, **loop.units}


def param_meanings(loop) -> dict[str, str]:
    """Long name of every parameter a sweep of ``loop`` can name."""
    from rtobjax.metrics import EXTRA_MEANINGS

    return EXTRA_MEANINGS | {f.name: f.meaning for f in loop.fields}


class Atlas:
    """Read access to an atlas file.

    ``axes``: ordered ``{name: 1-D array}``; ``metrics``: metric names;
    ``fixed``: ``{name: value}``; ``atlas[name]`` reads a metric as a numpy
    array (booleans as bool). Use as a context manager or call ``close()``.
    """

    def __init__(self, path: str):
        self.path = str(path)
        try:
            self.file = h5py.File(self.path, "r")
        except FileNotFoundError:
            raise InputError(f"{path}: no such atlas file") from None
        except OSError as e:
            raise InputError(f"{path}: not a readable HDF5 file ({_short(e)})") from None
        try:
            self._load()
        except InputError:
            self.file.close()
            raise
        except Exception as e:  # noqa: BLE001 - any corruption is the file's problem
            self.file.close()
            raise InputError(f"{path}: damaged atlas ({_short(e)})") from None

    def _load(self):
        a = self.file.attrs
        if "rtobjax_atlas" not in a:
            raise InputError(f"{self.path}: not an rtobjax atlas (no 'rtobjax_atlas' attribute)")
        if int(a["rtobjax_atlas"]) > FORMAT_VERSION:
            raise InputError(f"{self.path}: atlas format {int(a['rtobjax_atlas'])} is newer than this rtobjax")
        dims = json.loads(a["dims"])
        self.axes = {}
        for d in dims:
            if d not in self.file:
                raise InputError(f"{self.path}: axis dataset {d!r} is missing")
            self.axes[d] = self.file[d][()]
        self.fixed = json.loads(a["fixed_params"])
        self.metrics = [
            k
            for k in self.file
            if k not in self.axes and k not in self.fixed and isinstance(self.file[k], h5py.Dataset)
        ]
        shape = tuple(len(v) for v in self.axes.values())
        for k in self.metrics:
            if self.file[k].shape != shape:
                raise InputError(f"{self.path}: metric {k!r} has shape {self.file[k].shape}, axes say {shape}")
        self.units = json.loads(a["units"])
        self.groups = json.loads(a["metric_groups"])
        self.loop = str(a.get("loop", "rigid"))
        self.attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in a.items()}

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.axes.values())

    @property
    def dims(self) -> list[str]:
        return list(self.axes)

    def kind(self, metric: str) -> str:
        return str(self.file[metric].attrs.get("rtobjax_kind", "float"))

    def dataset(self, metric: str) -> h5py.Dataset:
        self._check_metric(metric)
        return self.file[metric]

    def _check_metric(self, metric: str):
        if metric not in self.metrics:
            raise InputError(f"{self.path}: no metric {metric!r} (has {', '.join(self.metrics)})")

    def __getitem__(self, metric: str) -> np.ndarray:
        d = self.dataset(metric)
        try:
            v = d[()]
        except OSError as e:
            raise InputError(f"{self.path}: cannot read {metric!r} ({_short(e)})") from None
        return v.astype(bool) if self.kind(metric) == "bool" else v

    def value(self, name: str, index: tuple[int, ...] | None = None) -> float:
        """A parameter's value: fixed, or the axis value at ``index``."""
        if name in self.axes:
            if index is None:
                raise KeyError(name)
            return float(self.axes[name][index[self.dims.index(name)]])
        return float(self.fixed[name])

    def nearest(self, name: str, value: float) -> int:
        """Index of the axis value nearest ``value`` (InputError when ``name`` is
        not an axis or ``value`` lies outside the axis' range)."""
        if name not in self.axes:
            raise InputError(f"{self.path}: {name!r} is not an axis (axes: {', '.join(self.axes)})")
        ax = self.axes[name]
        lo, hi = float(ax.min()), float(ax.max())
        span = max(hi - lo, abs(hi), 1e-300)
        if not (lo - 1e-9 * span <= value <= hi + 1e-9 * span):
            raise InputError(f"{self.path}: {name}={value:g} is outside the axis range [{lo:g}, {hi:g}]")
        return int(np.argmin(np.abs(ax - value)))

    def close(self):
        self.file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def to_xarray(self):
        """The whole atlas as an ``xarray.Dataset`` (read into memory; booleans
        as bool), labelled as :class:`rtobjax.sweeping.labelled.SweepResult`
        labels an in-memory sweep. For lazy reads use
        ``xarray.open_dataset(path, engine="h5netcdf")``."""
        from rtobjax.loops import get_loop
        from rtobjax.sweeping.labelled import to_dataset

        loop = get_loop(self.loop) if "loop_source" not in self.attrs else None
        if loop is None:
            from rtobjax.sweeping.spec import parse_sweep

            loop = parse_sweep(self.attrs["sweep_text"], source=self.path).loop
        keep = ("Conventions", "title", "history", "source", "references", "sweep_name", "loop", "sweep_text")
        attrs = {k: self.attrs[k] for k in keep if k in self.attrs}
        return to_dataset(self.axes, self.fixed, {k: self[k] for k in self.metrics}, loop, attrs)

    def __repr__(self):
        from rtobjax.sweeping.labelled import _summary

        return f"<Atlas {os.path.basename(self.path)}: {_summary(self.axes, self.metrics, self.loop)}>"

    def _repr_html_(self):
        from rtobjax.sweeping.labelled import _html

        return _html(f"Atlas {os.path.basename(self.path)}", self.axes, self.fixed, self.metrics, self.loop)


def open_atlas(path: str) -> Atlas:
    """Open an atlas for reading (``InputError`` naming the file if it is not one)."""
    return Atlas(path)


def _short(e: Exception) -> str:
    return " ".join(str(e).split())[:160]
