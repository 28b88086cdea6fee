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
import math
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
        d.attrs["long_name"] = REGISTRY.long_name(key, loop)
        if kinds[key] == "bool":
            for k, v in bool_attrs().items():
                d.attrs[k] = v
        else:
            d.attrs["units"] = REGISTRY.unit(key, loop=loop) or "1"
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

    Opening validates what the rest of rtobjax relies on, so a damaged or
    hostile file is one :class:`InputError` line naming it: the format
    attributes and their types, the axes (1-D, non-empty, finite, strictly
    increasing numbers), ``fixed_params`` (a JSON object of numbers), every
    metric's shape, dtype, filters and written chunks; reading a metric
    larger than the memory available is refused before anything is allocated.
    """

    def __init__(self, path: str):
        self.path = str(path)
        try:
            self.file = h5py.File(self.path, "r")
        except FileNotFoundError:
            raise InputError(f"{path}: no such atlas file") from None
        except IsADirectoryError:
            raise InputError(f"{path}: is a folder, not an atlas file") from None
        except OSError as e:
            raise InputError(f"{path}: not a readable HDF5 file ({_short(e)})") from None
        except Exception as e:  # noqa: BLE001 - h5py's other errors on a file that is not HDF5
            raise InputError(f"{path}: not a readable HDF5 file ({_short(e)})") from None
        try:
            self._load()
        except InputError:
            self.file.close()
            raise
        except Exception as e:  # noqa: BLE001 - any corruption is the file's problem
            self.file.close()
            raise InputError(f"{path}: damaged atlas ({_short(e)})") from None

    def _bad(self, what: str) -> InputError:
        return InputError(f"{self.path}: damaged atlas: {what}")

    def _json_attr(self, name: str, kind: type, default=None):
        a = self.file.attrs
        if name not in a:
            if default is not None:
                return default
            raise self._bad(f"attribute {name!r} is missing")
        v = _text(a[name])
        if v is None:
            raise self._bad(f"attribute {name!r} must be a JSON string")
        try:
            out = json.loads(v)
        except ValueError:
            raise self._bad(f"attribute {name!r} is not valid JSON") from None
        if not isinstance(out, kind):
            raise self._bad(f"attribute {name!r} must be a JSON {'object' if kind is dict else 'list'}")
        return out

    def _load(self):
        a = self.file.attrs
        if "rtobjax_atlas" not in a:
            raise InputError(f"{self.path}: not an rtobjax atlas (no 'rtobjax_atlas' attribute)")
        ver = a["rtobjax_atlas"]
        if np.ndim(ver) != 0 or not isinstance(ver.item() if hasattr(ver, "item") else ver, (int, np.integer)):
            raise self._bad(f"attribute 'rtobjax_atlas' must be an integer, got {_short(repr(ver))}")
        ver = int(ver)
        if ver > FORMAT_VERSION:
            raise InputError(f"{self.path}: atlas format {ver} is newer than this rtobjax")
        if ver < 1:
            raise self._bad(f"attribute 'rtobjax_atlas' = {ver} is not a format version")
        dims = self._json_attr("dims", list)
        if not dims or not all(isinstance(d, str) and d for d in dims) or len(set(dims)) != len(dims):
            raise self._bad("attribute 'dims' must be a non-empty list of distinct names")
        limit = _memory_limit()
        self.axes = {}
        for d in dims:
            if d not in self.file:
                raise InputError(f"{self.path}: axis dataset {d!r} is missing")
            ds = self.file[d]
            if not isinstance(ds, h5py.Dataset):
                raise self._bad(f"axis {d!r} is not a dataset")
            if len(ds.shape) != 1 or ds.shape[0] == 0:
                raise self._bad(f"axis {d!r} must be 1-D and non-empty, has shape {ds.shape}")
            if ds.dtype.kind not in "uif":
                raise self._bad(f"axis {d!r} must be numbers, has dtype {ds.dtype}")
            if ds.shape[0] * 8 > limit:
                raise self._bad(f"axis {d!r} has {ds.shape[0]:,} values, more than the memory available")
            self._check_filters(d, ds)
            v = self._read(d, ds).astype(np.float64)
            if not np.all(np.isfinite(v)):
                raise self._bad(f"axis {d!r} has values that are not finite")
            if v.size > 1 and np.any(np.diff(v) <= 0):
                raise self._bad(f"axis {d!r} is not strictly increasing")
            self.axes[d] = v
        fixed = self._json_attr("fixed_params", dict)
        for k, v in fixed.items():
            if not _number(v):
                raise self._bad(f"fixed_params[{k!r}] must be a finite number, got {_short(repr(v))}")
            if k in self.axes:
                raise self._bad(f"{k!r} is both an axis and a fixed parameter")
        self.fixed = dict(fixed)
        shape = tuple(len(v) for v in self.axes.values())
        self.metrics = []
        self._kinds = {}
        for k in self.file:
            if k in self.axes or k in self.fixed:
                continue
            ds = self.file[k]
            if not isinstance(ds, h5py.Dataset):
                continue
            if ds.shape != shape:
                raise InputError(f"{self.path}: metric {k!r} has shape {ds.shape}, axes say {shape}")
            if ds.dtype.kind not in "buif":
                raise self._bad(f"metric {k!r} has dtype {ds.dtype}, not numbers")
            kind = _text(ds.attrs.get("rtobjax_kind", "float"))
            if kind not in ("bool", "float"):
                raise self._bad(f"metric {k!r}: attribute 'rtobjax_kind' must be 'bool' or 'float'")
            self._check_filters(k, ds)
            self._check_written(k, ds)
            self.metrics.append(k)
            self._kinds[k] = kind
        if not self.metrics:
            raise self._bad("no metric datasets")
        units = self._json_attr("units", dict, default={})
        if not all(isinstance(v, str) for v in units.values()):
            raise self._bad("attribute 'units' must map names to strings")
        self.units = units
        groups = self._json_attr("metric_groups", list, default=[])
        if not all(isinstance(g, str) for g in groups):
            raise self._bad("attribute 'metric_groups' must be a list of names")
        self.groups = groups
        loop = _text(a.get("loop", "rigid"))
        if loop is None:
            raise self._bad("attribute 'loop' must be a string")
        self.loop = loop
        attrs = {}
        for k in a:
            v = a[k]
            t = _text(v)
            if k in _STRING_ATTRS and t is None:
                raise self._bad(f"attribute {k!r} must be a string")
            attrs[k] = t if t is not None else v
        self.attrs = attrs

    def _read(self, name: str, ds, sel=()):
        try:
            return ds[sel]
        except Exception as e:  # noqa: BLE001 - h5py raises OSError, KeyError, ValueError, ... on damage
            raise InputError(f"{self.path}: cannot read {name!r} ({_short(e)})") from None

    def _check_filters(self, name: str, ds) -> None:
        """Every filter of ``ds`` must be available (else every read fails)."""
        plist = ds.id.get_create_plist()
        for i in range(plist.get_nfilters()):
            code = plist.get_filter(i)[0]
            if not h5py.h5z.filter_avail(code):
                raise InputError(
                    f"{self.path}: {name!r} is compressed with HDF5 filter {code}, which is not available here"
                )

    def _check_written(self, name: str, ds) -> None:
        """A metric whose chunks were not all written reads as fill values: refuse it."""
        if ds.chunks is None or ds.size == 0:
            return
        want = math.prod(-(-s // c) for s, c in zip(ds.shape, ds.chunks))
        try:
            have = ds.id.get_num_chunks()
        except Exception:  # noqa: BLE001 - an old HDF5 without the call
            return
        if have < want:
            raise self._bad(f"metric {name!r} is incomplete ({have} of {want} chunks written)")

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.axes.values())

    @property
    def dims(self) -> list[str]:
        return list(self.axes)

    def kind(self, metric: str) -> str:
        self._check_metric(metric)
        return self._kinds[metric]

    def dataset(self, metric: str) -> _Dataset:
        """The metric's dataset, for reads of slices (``ds[i, :, j]``); a read
        error is an InputError naming the file and the metric."""
        self._check_metric(metric)
        return _Dataset(self.file[metric], self, metric)

    def _check_metric(self, metric: str):
        if metric not in self.metrics:
            raise InputError(f"{self.path}: no metric {metric!r} (has {', '.join(self.metrics)})")

    def __getitem__(self, metric: str) -> np.ndarray:
        self._check_metric(metric)
        d = self.file[metric]
        need = d.size * d.dtype.itemsize * (2 if self.kind(metric) == "bool" else 1)
        limit = _memory_limit()
        if need > limit:
            raise InputError(
                f"{self.path}: metric {metric!r} is {need / 1e9:.3g} GB, more than the memory available "
                f"({limit / 1e9:.3g} GB); read it in slices with Atlas.dataset({metric!r})[...]"
            )
        v = self._read(metric, d)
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
        from rtobjax.sweeping.labelled import summary_line

        return f"<Atlas {os.path.basename(self.path)}: {summary_line(self.axes, self.metrics, self.loop)}>"

    def _repr_html_(self):
        from rtobjax.sweeping.labelled import summary_html

        return summary_html(f"Atlas {os.path.basename(self.path)}", self.axes, self.fixed, self.metrics, self.loop)


def open_atlas(path: str) -> Atlas:
    """Open an atlas for reading (``InputError`` naming the file if it is not one)."""
    return Atlas(path)


def _short(e) -> str:
    return " ".join(str(e).split())[:160]


#: root attributes that must be strings when present
_STRING_ATTRS = (
    "sweep_name",
    "sweep_description",
    "sweep_text",
    "sweep_sha256",
    "sweep_source",
    "created",
    "rtobjax_version",
    "loop",
    "loop_description",
    "loop_sha256",
    "loop_source",
    "preset",
    "compute_dtype",
    "compression",
)


def _text(v) -> str | None:
    """An HDF5 string attribute as ``str`` (None when it is not a string)."""
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.bytes_):
        return bytes(v).decode("utf-8", "replace")
    if isinstance(v, str):
        return str(v)
    if isinstance(v, np.ndarray) and v.shape == () and v.dtype.kind in "OSU":
        return _text(v.item())
    return None


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _memory_limit() -> int:
    """Bytes a single read may allocate: half the memory available."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024 // 2
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return 1 << 34


class _Dataset:
    """A metric's h5py dataset whose reads give InputError on damage (other
    attributes: those of the h5py dataset)."""

    def __init__(self, ds, atlas: Atlas, name: str):
        self._ds, self._atlas, self._name = ds, atlas, name

    def __getitem__(self, sel):
        return self._atlas._read(self._name, self._ds, sel)

    def __getattr__(self, name):
        return getattr(self._ds, name)

    def __len__(self):
        return len(self._ds)

    def __array__(self, dtype=None, copy=None):
        v = self[()]
        return v if dtype is None else v.astype(dtype)
