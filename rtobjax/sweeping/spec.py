"""Sweep files: TOML that names the parameters to sweep and what to compute.

```toml
[sweep]
name = "paper-soft"                 # optional, default: the file's stem
description = "Fig. 4 of the paper"  # optional
loop = "rigid"                      # the loop (rtobjax loops), default "rigid"
metrics = ["stability"]             # metric groups (rtobjax.metrics), default ["stability"]
chunk_size = 262144                 # points per kernel call (upper bound), default 2**18
dtype = "float64"                   # storage dtype of float metrics: float64 | float32
compute_dtype = "float64"           # arithmetic: float64 | float32 (GPUs; validated, see engine)
compression = "all"                 # gzip 1 + shuffle on: all | bools (float metrics raw) | none

[params]
preset = "soft"                      # optional: fills K_env and B (Table II)
J = [0.00072, 0.0072]                # a list: an axis
K_p = 400                            # a number: fixed
g_d = { geomspace = [1, 3000, 121] } # or { linspace = [start, stop, n] }
g_r = { geomspace = [1, 3000, 121] }

[options.time]                       # options of a metric group (see its docs)
t_end = 0.5

[trajectories]                       # optional: store a few points' step responses
points = [{ J = 0.0072, K_p = 400, g_d = 300, g_r = 300 }]   # nearest grid points
decimate = 10                        # keep every 10th sample
t_end = 1.0                          # horizon [s] and grid of the (continuous, linear) loop
n_steps = 2000
```

Axes become the atlas's dimensions in the order the file lists them. Unlisted
fields take Table I's values (``J_n`` follows ``J`` and ``K_tn`` follows
``K_t`` point by point unless given). Every problem is reported as one
:class:`~rtobjax.errors.InputError` line ``FILE: FIELD: what is wrong``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import stat
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from rtobjax.errors import InputError
from rtobjax.loops import LOOPS, Loop, get_loop
from rtobjax.loops.base import BOUNDS
from rtobjax.metrics import EXTRA_PARAMS, GROUPS, get_group
from rtobjax.sweeping.uncertainty import Uncertainty, parse_uncertainty

__all__ = ["SweepSpec", "load_sweep", "parse_sweep", "DEFAULT_CHUNK"]

DEFAULT_CHUNK = 1 << 18
_DTYPES = ("float64", "float32")
#: ``[sweep] compression``: which metric datasets get gzip 1 + shuffle. Float
#: metrics compress to only ~70-78 % at ~50-70 MB/s per core (gzip is the
#: bottleneck of a stability sweep), booleans to ~1 % at 300-800 MB/s, so
#: "bools" trades file size for write speed (BENCHMARKS.md).
COMPRESSIONS = ("all", "bools", "none")


@dataclass
class SweepSpec:
    """A validated sweep.

    ``axes``: ordered ``{name: 1-D float64 array}`` (the atlas dimensions);
    ``fixed``: ``{name: float}`` for every Params field and extra parameter not
    swept (``J_n``/``K_tn`` absent when they follow ``J``/``K_t``);
    ``groups``: metric-group names; ``options``: ``{group: {option: value}}``
    merged over the groups' defaults.
    """

    name: str
    axes: dict[str, np.ndarray]
    fixed: dict[str, float]
    groups: list[str]
    chunk_size: int = DEFAULT_CHUNK
    dtype: str = "float64"
    compute_dtype: str = "float64"
    float32_tolerance: float = 1e-3
    #: which metric datasets get gzip 1 + shuffle: all | bools | none
    compression: str = "all"
    #: set by the engine for float32 sweeps: the float64 validation's result
    float32_check: dict | None = None
    #: ``[trajectories]``: grid indices of points whose step responses are stored
    trajectories: dict | None = None
    options: dict[str, dict] = field(default_factory=dict)
    preset: str | None = None
    description: str = ""
    text: str = ""
    source: str = "<string>"
    #: the loop every point is evaluated on
    loop: Loop = LOOPS["rigid"]
    #: ``[uncertainty]``: the uncertain fields and their samples (robust group)
    uncertainty: Uncertainty | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.axes.values())

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def outputs(self) -> dict[str, np.dtype]:
        """Metric name -> storage dtype, over all groups (first group wins)."""
        out: dict[str, np.dtype] = {}
        for g in self.groups:
            grp = get_group(g)
            for k in grp.outputs(self.loop, self):
                out.setdefault(k, grp.dtype(k, self.dtype))
        return out


#: the longest axis: the kernel indexes an axis with int32
MAX_AXIS = 2**31 - 1
#: the most points of a sweep: every metric file's byte offsets must fit int64
MAX_POINTS = 2**60
#: memory the ``[trajectories]`` simulation may take (it runs at the end of the sweep)
MAX_TRAJECTORY_BYTES = 4 << 30


def _memory_bytes() -> int:
    """Physical memory of this machine (bytes)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return 1 << 40


def _control_char(text: str, allow: str = "") -> str | None:
    """The first control character of ``text`` not in ``allow`` (C0, DEL, C1), or None."""
    return next((c for c in text if (ord(c) < 32 or 127 <= ord(c) < 160) and c not in allow), None)


def read_input_file(path: str | Path, what: str = "sweep file") -> str:
    """The text of the input file ``path`` (a sweep or tune file, ``what``
    names it in errors): :class:`InputError` when it is missing, not a
    regular file (a FIFO or a device would block or never end) or unreadable."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read {what}: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = {stat.S_IFDIR: "a folder", stat.S_IFIFO: "a FIFO", stat.S_IFCHR: "a device", stat.S_IFBLK: "a device",
                stat.S_IFSOCK: "a socket"}.get(stat.S_IFMT(st.st_mode), "special")  # fmt: skip
        raise InputError(f"{path}: not a regular file ({kind}); expected a {what} (.toml)")
    try:
        return path.read_text()
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read {what}: {e}") from None


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file."""
    path = Path(path)
    return parse_sweep(read_input_file(path), source=str(path), default_name=path.stem)


def _num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def check_options(grp, user: Mapping, err) -> dict:
    """The table ``[options.<group>]`` of ``grp`` checked against the group's
    defaults (known names, the default's type); ``err(field, what)`` raises."""
    g = grp.name
    for k, v in user.items():
        if k not in grp.options:
            err(f"options.{g}.{k}", f"unknown option (expected one of {', '.join(grp.options) or 'none'})")
        d = grp.options[k]
        if _num(d) and not _num(v):
            err(f"options.{g}.{k}", f"must be a number, got {v!r}")
        if isinstance(d, str) and not isinstance(v, str):
            err(f"options.{g}.{k}", f"must be a string, got {v!r}")
        if isinstance(d, bool) and not isinstance(v, bool):
            err(f"options.{g}.{k}", f"must be true or false, got {v!r}")
    return dict(user)


def _toml_value(v, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        x = float(v)
        return "nan" if x != x else ("inf" if x == math.inf else "-inf" if x == -math.inf else repr(x))
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x, where) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x, f'{where}.{k}')}" for k, x in v.items()) + " }"
    raise InputError(f"{type(v).__name__} value is not expressible in a sweep file", field=where, source="<dict>")


def _toml_key(k) -> str:
    k = str(k)
    return k if k.replace("_", "a").replace("-", "a").isalnum() and k.isascii() else json.dumps(k)


def sweep_toml(doc: Mapping) -> str:
    """The TOML text of a sweep given as a dict of its tables (``{"sweep":
    {...}, "params": {...}, "options": {"time": {...}}, ...}``): what the atlas
    stores as ``sweep_text`` and a resumed run re-parses."""
    lines = []
    for top, table in doc.items():
        if not isinstance(table, Mapping):
            raise InputError("must be a table (a dict)", field=str(top), source="<dict>")
        nested = top == "options"
        lines.append(f"[{_toml_key(top)}]")
        for k, v in table.items():
            if nested and isinstance(v, Mapping):
                continue
            lines.append(f"{_toml_key(k)} = {_toml_value(v, f'{top}.{k}')}")
        if nested:
            for k, v in table.items():
                if isinstance(v, Mapping):
                    lines.append(f"[{_toml_key(top)}.{_toml_key(k)}]")
                    lines += [f"{_toml_key(a)} = {_toml_value(x, f'{top}.{k}.{a}')}" for a, x in v.items()]
    return "\n".join(lines) + "\n"


def parse_sweep(text: str | Mapping, source: str = "<string>", default_name: str = "sweep") -> SweepSpec:
    """Validate a sweep: the TOML ``text`` of a sweep file, or a dict of its
    tables (turned into TOML by :func:`sweep_toml`, so it is checked, stored
    and resumed exactly as a file is). ``source`` names it in errors."""
    if isinstance(text, Mapping):
        source = "<dict>" if source == "<string>" else source
        text = sweep_toml(text)

    def err(fieldname: str, what: str):
        raise InputError(what, field=fieldname, source=source)

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{source}: malformed TOML: {e}") from None
    for key in doc:
        if key not in ("sweep", "params", "options", "trajectories", "uncertainty"):
            err(key, "unknown table (expected [sweep], [params], [options.<group>], [trajectories], [uncertainty])")
    sw = doc.get("sweep", {})
    if not isinstance(sw, dict):
        err("sweep", "must be a table")
    allowed = {
        "loop",
        "name",
        "description",
        "metrics",
        "chunk_size",
        "dtype",
        "compute_dtype",
        "float32_tolerance",
        "compression",
    }
    for key in sw:
        if key not in allowed:
            err(f"sweep.{key}", f"unknown field (expected one of {', '.join(sorted(allowed))})")
    name = sw.get("name", default_name)
    if not isinstance(name, str) or not name:
        err("sweep.name", "must be a non-empty string")
    bad = _control_char(name)
    if bad:  # printed by info and progress lines, stored as an HDF5 string (no NUL)
        err("sweep.name", f"must not contain control characters, got {bad!r} at position {name.index(bad)}")
    desc = sw.get("description", "")
    if not isinstance(desc, str):
        err("sweep.description", "must be a string")
    bad = _control_char(desc, allow="\t\n")
    if bad:
        err("sweep.description", f"must not contain control characters but tab and newline, got {bad!r}")
    metrics = sw.get("metrics", ["stability"])
    if isinstance(metrics, str):
        metrics = [metrics]
    if not isinstance(metrics, list) or not metrics or not all(isinstance(m, str) for m in metrics):
        err("sweep.metrics", "must be a non-empty list of metric-group names")
    try:
        base = Path(source).parent if source and not source.startswith("<") else None
        loop = get_loop(sw.get("loop", "rigid"), base=base)
    except InputError as e:
        raise e.within("sweep").in_source(source) from None
    for m in metrics:
        if m not in GROUPS:
            err("sweep.metrics", f"unknown metric group {m!r} (expected one of {', '.join(GROUPS)})")
    if len(set(metrics)) != len(metrics):
        err("sweep.metrics", "lists a group twice")
    for m in metrics:
        if not GROUPS[m].supports(loop):
            err(
                "sweep.metrics",
                f"metric group {m!r} does not support loop {loop.name!r} (it supports {', '.join(GROUPS[m].loops)})",
            )
    if loop.source and "stability" in metrics:  # a user's loop: max_stable_K_p needs c(K) affine in the gain
        from rtobjax.analysis.generic import check_affine

        try:
            check_affine(loop)
        except InputError as e:
            raise e.renamed("sweep.loop").in_source(source) from None
    if "time" in metrics and "time_digital" in metrics:
        err("sweep.metrics", "lists both 'time' and 'time_digital' (they write the same metrics): choose one")
    FIELDS = loop.field_names
    presets = loop.preset_table
    chunk = sw.get("chunk_size", DEFAULT_CHUNK)
    if not _int(chunk) or chunk < 1:
        err("sweep.chunk_size", f"must be an integer >= 1, got {chunk!r}")
    dtype = sw.get("dtype", "float64")
    if dtype not in _DTYPES:
        err("sweep.dtype", f"must be one of {', '.join(_DTYPES)}, got {dtype!r}")
    compute_dtype = sw.get("compute_dtype", "float64")
    if compute_dtype not in _DTYPES:
        err("sweep.compute_dtype", f"must be one of {', '.join(_DTYPES)}, got {compute_dtype!r}")
    tol = sw.get("float32_tolerance", 1e-3)
    if not _num(tol) or not (0 <= tol <= 1):
        err("sweep.float32_tolerance", f"must be a number in [0, 1], got {tol!r}")
    compression = sw.get("compression", "all")
    if compression not in COMPRESSIONS:
        err("sweep.compression", f"must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")

    params = doc.get("params", {})
    if not isinstance(params, dict):
        err("params", "must be a table")
    preset = params.get("preset")
    if preset is not None and (not isinstance(preset, str) or preset not in presets):
        err(
            "params.preset",
            f"unknown preset {preset!r} of loop {loop.name} (expected one of {', '.join(presets) or 'none'})",
        )
    known = set(FIELDS) | set(EXTRA_PARAMS)
    axes: dict[str, np.ndarray] = {}
    given: dict[str, float] = {}
    for key, val in params.items():
        if key == "preset":
            continue
        f = f"params.{key}"
        if key not in known:
            err(f, f"unknown parameter (expected one of {', '.join(sorted(known))})")
        if _num(val):
            arr = np.array([float(val)])
            fixed = True
        elif isinstance(val, list):
            if not val:
                err(f, "empty list")
            if not all(_num(v) for v in val):
                err(f, "list entries must all be numbers")
            arr = np.array(val, dtype=float)
            if np.any(np.diff(arr) <= 0):
                err(f, "list values must be strictly increasing")
            fixed = False
        elif isinstance(val, dict):
            if len(val) != 1 or next(iter(val)) not in ("linspace", "geomspace"):
                err(f, "a table must be { linspace = [start, stop, n] } or { geomspace = [start, stop, n] }")
            kind, spec = next(iter(val.items()))
            if not isinstance(spec, list) or len(spec) != 3 or not all(_num(v) for v in spec[:2]):
                err(f"{f}.{kind}", "must be [start, stop, n] with numbers start, stop")
            start, stop, n = spec
            if not _int(n):
                err(f"{f}.{kind}", f"n must be an integer, got {n!r}")
            if n < 1:
                err(f"{f}.{kind}", f"n must be >= 1, got {n}")
            if n > MAX_AXIS:
                err(f"{f}.{kind}", f"n = {n} values exceed the largest axis, {MAX_AXIS} (the kernel's int32 index)")
            if 3 * 8 * n > _memory_bytes():
                err(
                    f"{f}.{kind}",
                    f"n = {n} values would need {24 * n / 1e9:.3g} GB of memory, more than this machine has",
                )
            if not (math.isfinite(start) and math.isfinite(stop)):
                err(f"{f}.{kind}", "start and stop must be finite")
            if start > stop:
                err(f"{f}.{kind}", f"reversed range: start {start} > stop {stop}")
            if start == stop and n > 1:
                err(f"{f}.{kind}", f"empty range: start == stop == {start} with n = {n}")
            if kind == "geomspace":
                if start <= 0:
                    err(f"{f}.{kind}", f"start must be > 0, got {start}")
                arr = np.geomspace(float(start), float(stop), n)
            else:
                arr = np.linspace(float(start), float(stop), n)
            fixed = False
        else:
            err(f, f"must be a number, a list of numbers or a linspace/geomspace table, got {val!r}")
        if not np.all(np.isfinite(arr)):
            err(f, "values must be finite")
        bound = loop.field(key).bound if key in FIELDS else "positive"
        bad = ~BOUNDS[bound](arr)
        if np.any(bad):
            err(f, f"must be {'> 0' if bound == 'positive' else '>= 0'}, got {arr[bad][0]:g}")
        if fixed:
            given[key] = float(arr[0])
        else:
            axes[key] = arr
    if not axes:
        err("params", "nothing is swept: give at least one parameter a list or a range")
    size = math.prod(len(v) for v in axes.values())
    if size > MAX_POINTS:
        dims = " x ".join(str(len(v)) for v in axes.values())
        err("params", f"{dims} = {size:.3g} points exceed the index range (at most 2**60: byte offsets are int64)")

    # fixed values: Table I defaults, then the preset, then the file
    fixed_vals: dict[str, float] = loop.defaults()
    if preset:
        fixed_vals.update(presets[preset])
    fixed_vals.update(given)
    for k in axes:
        fixed_vals.pop(k, None)

    options: dict[str, dict] = {}
    opt_doc = doc.get("options", {})
    if not isinstance(opt_doc, dict):
        err("options", "must be a table of [options.<group>] tables")
    for g in opt_doc:
        if g not in metrics:
            err(f"options.{g}", f"options for a group the sweep does not compute (metrics = {metrics})")
    for g in metrics:
        grp = GROUPS[g]
        merged = dict(grp.options)
        user = opt_doc.get(g, {})
        if not isinstance(user, dict):
            err(f"options.{g}", "must be a table")
        merged.update(check_options(grp, user, err))
        options[g] = merged
        for x in grp.extra_params:
            if x not in axes and x not in fixed_vals:
                dflt = EXTRA_PARAMS[x][1]
                if dflt is None:
                    err(f"params.{x}", f"required by metric group {g!r}")
                fixed_vals[x] = float(dflt)
        extra_values = {x: axes[x] if x in axes else np.array([fixed_vals[x]]) for x in grp.extra_params}
        try:
            grp.check(merged, extra_values, loop)
        except InputError as e:
            raise (
                e if e.field and e.field.startswith(("options.", "params.")) else e.within(f"options.{g}")
            ).in_source(source) from None
    trajectories = _parse_trajectories(doc.get("trajectories"), axes, err)
    uncertainty = _parse_uncertainty(doc.get("uncertainty"), loop, axes, fixed_vals, metrics, options, compute_dtype,
                                     source, err)  # fmt: skip
    return SweepSpec(
        name=name,
        axes=axes,
        fixed=fixed_vals,
        groups=list(metrics),
        chunk_size=chunk,
        dtype=dtype,
        compute_dtype=compute_dtype,
        float32_tolerance=float(tol),
        compression=compression,
        options=options,
        preset=preset,
        description=desc,
        text=text,
        source=source,
        trajectories=trajectories,
        loop=loop,
        uncertainty=uncertainty,
    )


def _parse_uncertainty(table, loop, axes, fixed, metrics, options, compute_dtype, source, err):
    """``[uncertainty]`` (:mod:`rtobjax.sweeping.uncertainty`): required by, and
    only allowed with, a group that reads it (``robust``)."""
    needs = [g for g in metrics if GROUPS[g].uncertain]
    if table is None:
        if needs:
            err("uncertainty", f"missing: metric group {needs[0]!r} needs an [uncertainty] table")
        return None
    if not needs:
        err("uncertainty", "given, but no metric group of the sweep reads it (add 'robust' to sweep.metrics)")
    if compute_dtype != "float64":
        err("sweep.compute_dtype", f"metric group {needs[0]!r} needs float64 arithmetic (its certificate's "
            "rounding tolerances are float64's)")  # fmt: skip
    unc = parse_uncertainty(table, loop, axes, fixed, err)
    mult: tuple[int, ...] = ()
    if any(options[g].get("margin") for g in needs):
        from dataclasses import replace

        from rtobjax.analysis.robust import affine_multipliers

        rng = np.random.default_rng(0)
        designs = []
        for _ in range(3):
            vals = {k: float(v) for k, v in fixed.items() if k in loop.field_names}
            vals.update({k: float(rng.choice(v)) for k, v in axes.items() if k in loop.field_names})
            designs.append(loop.params(**vals))
        try:
            mult = affine_multipliers(loop, unc, designs)
        except InputError as e:
            raise e.in_source(source) from None
        unc = replace(unc, mult=mult)
    return unc


def _parse_trajectories(tr, axes: dict[str, np.ndarray], err) -> dict | None:
    """``[trajectories]``: points (tables of axis values, nearest grid point),
    decimate, t_end, n_steps -> ``{"index": [[i_axis, ...], ...], ...}``."""
    if tr is None:
        return None
    if not isinstance(tr, dict):
        err("trajectories", "must be a table")
    allowed = {"points", "decimate", "t_end", "n_steps"}
    for k in tr:
        if k not in allowed:
            err(f"trajectories.{k}", f"unknown field (expected one of {', '.join(sorted(allowed))})")
    pts = tr.get("points")
    if not isinstance(pts, list) or not pts or not all(isinstance(q, dict) for q in pts):
        err("trajectories.points", "must be a non-empty list of tables of axis values")
    if len(pts) > 64:
        err("trajectories.points", f"at most 64 points, got {len(pts)}")
    index = []
    for j, q in enumerate(pts):
        f = f"trajectories.points[{j}]"
        for k, v in q.items():
            if k not in axes:
                err(f"{f}.{k}", f"not a swept axis (axes: {', '.join(axes)})")
            if not _num(v):
                err(f"{f}.{k}", f"must be a number, got {v!r}")
            ax = axes[k]
            lo, hi = float(ax.min()), float(ax.max())
            tol = 1e-9 * max(hi - lo, abs(hi), 1e-300)
            if not (lo - tol <= v <= hi + tol):
                err(f"{f}.{k}", f"{v:g} is outside the axis range [{lo:g}, {hi:g}]")
        missing = [k for k in axes if k not in q]
        if missing:
            err(f, f"missing axis value(s) {', '.join(missing)}")
        index.append([int(np.argmin(np.abs(axes[k] - q[k]))) for k in axes])
    dec = tr.get("decimate", 10)
    if not _int(dec) or dec < 1:
        err("trajectories.decimate", f"must be an integer >= 1, got {dec!r}")
    t_end = tr.get("t_end", 1.0)
    if not _num(t_end) or not (t_end > 0) or not math.isfinite(t_end):
        err("trajectories.t_end", f"must be a number > 0, got {t_end!r}")
    n_steps = tr.get("n_steps", 2000)
    if not _int(n_steps) or n_steps < 10:
        err("trajectories.n_steps", f"must be an integer >= 10, got {n_steps!r}")
    # float64 samples of (at most ~32) signals of every point, before decimation
    need = 8 * 32 * len(pts) * (n_steps + 1)
    if need > min(MAX_TRAJECTORY_BYTES, _memory_bytes()):
        err(
            "trajectories.n_steps",
            f"{n_steps} steps x {len(pts)} points would need about {need / 1e9:.3g} GB; "
            f"at most {min(MAX_TRAJECTORY_BYTES, _memory_bytes()) / 1e9:.3g} GB (fewer steps or points)",
        )
    return {"index": index, "decimate": dec, "t_end": float(t_end), "n_steps": n_steps}
