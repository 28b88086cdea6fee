"""Trajectories of :func:`rtobjax.simulate.simulate` to a file: netCDF-4 (an
HDF5 file that netCDF-4 and CF readers understand) or CSV.

netCDF-4 layout (``.nc``, ``.h5``, ``.hdf5``), CF-1.11:

- dimensions ``point`` (the simulated points) and ``time`` (the samples),
  stored as HDF5 dimension scales with coordinate variables ``point``
  (index) and ``time`` [s];
- one ``(point, time)`` variable per trajectory (:data:`TRAJECTORY_VARIABLES`:
  ``tau_cmd``, ``theta``, ``omega``, ``i``, ``tau_ext_hat``, ``tau_env``);
- every parameter of the loop as a ``(point,)`` auxiliary coordinate
  (``units`` and ``long_name`` from the loop's field registry), listed in the
  trajectories' ``coordinates`` attribute, so that xarray gives
  ``ds.K_p.values == [...]``;
- the model settings that apply (``T_s`` of the digital controller, the
  nonlinear options) as scalar coordinates with units;
- root attributes ``Conventions``, ``title``, ``history``, ``source``,
  ``references``, ``comment`` and the command's settings (``command_*``, SI
  units: N m, s, Hz).

``xarray.open_dataset(path, engine="h5netcdf")`` and ``engine="netcdf4"``
read it the same way.
"""

from __future__ import annotations

import datetime
from pathlib import Path

import numpy as np

from rtobjax.atomic import atomic_output
from rtobjax.errors import InputError

__all__ = ["TRAJECTORY_VARIABLES", "FORMATS", "file_format", "write_trajectories"]

#: ``name -> (UDUNITS unit, long_name)`` of each trajectory
TRAJECTORY_VARIABLES: dict[str, tuple[str, str]] = {
    "tau_cmd": ("N m", "force command tau_cmd"),
    "theta": ("rad", "motor angle theta"),
    "omega": ("rad s-1", "motor speed omega"),
    "i": ("A", "motor current i (the current reference: ideal current loop)"),
    "tau_ext_hat": ("N m", "reaction torque estimate tau_ext_hat (the RTOB output, the controlled force)"),
    "tau_env": ("N m", "torque the environment exerts, tau_env = K_env theta + B omega"),
}

#: file name endings and their format
FORMATS = {".nc": "netcdf", ".h5": "netcdf", ".hdf5": "netcdf", ".csv": "csv"}

#: scalar model settings: ``name -> (unit, long_name)``
_SETTINGS = {
    "T_s": ("s", "sample period of the digital controller"),
    "i_max": ("A", "current limit"),
    "theta_c": ("rad", "angle of the unilateral contact"),
    "B_env": ("N m s rad-1", "environment's share of the viscous coefficient B"),
    "tau_c": ("N m", "Coulomb friction torque"),
}


def file_format(path, opt: str = "--output") -> str:
    """``"netcdf"`` or ``"csv"`` from the file name; InputError naming ``opt`` otherwise."""
    ext = Path(path).suffix.lower()
    if ext not in FORMATS:
        raise InputError(f"{opt} {path}: expected a .nc, .h5, .hdf5 or .csv file name")
    return FORMATS[ext]


def _attr(v):
    # fixed-length ASCII strings: netCDF text attributes (NC_CHAR) for every reader
    if isinstance(v, str):
        return np.bytes_(v.encode("utf-8"))
    return v


def _model_text(T_s, method, nonlinear, substeps) -> str:
    if T_s is not None:
        return f"sampled-data controller, T_s = {T_s:g} s, observer discretisation {method} (rtobjax.digital)"
    if nonlinear is not None and nonlinear.active:
        return f"nonlinear loop, RK4 with {substeps} substeps per grid step (rtobjax.nonlinear)"
    return "continuous linear loop, exact first-order-hold discretisation (rtobjax.simulate)"


def _command_text(cmd) -> str:
    if cmd.shape == "step":
        s = f"step of {cmd.amplitude:g} N m at t0 = {cmd.t0:g} s"
    elif cmd.shape == "ramp":
        s = f"ramp to {cmd.amplitude:g} N m over {cmd.duration:g} s from t0 = {cmd.t0:g} s"
    else:
        s = f"sine of amplitude {cmd.amplitude:g} N m and frequency {cmd.frequency:g} Hz from t0 = {cmd.t0:g} s"
    return s + (f", offset {cmd.offset:g} N m" if cmd.offset else "")


def _settings(T_s, nonlinear) -> dict[str, float]:
    out = {}
    if T_s is not None:
        out["T_s"] = float(T_s)
    if nonlinear is not None:
        for k in ("i_max", "theta_c"):
            if getattr(nonlinear, k) is not None:
                out[k] = float(getattr(nonlinear, k))
        for k in ("B_env", "tau_c"):
            if getattr(nonlinear, k):
                out[k] = float(getattr(nonlinear, k))
    return out


def write_trajectories(
    path,
    traj,
    params,
    *,
    command=None,
    T_s: float | None = None,
    method: str = "tustin",
    nonlinear=None,
    loop: str = "rigid",
    history: str | None = None,
    opt: str = "--output",
) -> Path:
    """Write ``traj`` (a :class:`rtobjax.simulate.Trajectory` of ``n`` points,
    fields ``(n, n_t)``) and the per-point ``params`` (fields broadcast to
    ``(n,)``) to ``path``: netCDF-4 for ``.nc``/``.h5``/``.hdf5``, CSV for
    ``.csv``. ``command``, ``T_s``, ``method`` and ``nonlinear`` are the
    settings the trajectories were simulated with (recorded in the file,
    with the RK4 substeps the batch ran, ``traj.rk4_substeps``, and for the
    nonlinear loop each point's ``step_unstable`` flag);
    ``history`` is the root attribute's line (default: a timestamp and
    ``rtobjax simulate``). The file appears complete or not at all (written
    beside ``path``, then renamed). Returns ``path``."""
    from rtobjax.simulation.base import Command

    fmt = file_format(path, opt)
    path = Path(path)
    cmd = command if command is not None else Command()
    t = np.asarray(traj.t, dtype=np.float64)
    data = {k: np.atleast_2d(np.asarray(getattr(traj, k), dtype=np.float64)) for k in TRAJECTORY_VARIABLES}
    n = data["tau_cmd"].shape[0]
    pvals = {k: np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)) for k, v in params._asdict().items()}
    nl = nonlinear if nonlinear is not None and nonlinear.active and T_s is None else None
    substeps = None if nl is None else int(traj.rk4_substeps or nl.substeps)
    flags = None
    if nl is not None:
        su = getattr(traj, "step_unstable", None)
        flags = np.broadcast_to(np.asarray(False if su is None else su, dtype=bool).reshape(-1), (n,))
    with atomic_output(path) as tmp:
        if fmt == "csv":
            _write_csv(tmp, t, data, pvals, n, flags)
        else:
            _write_netcdf(tmp, t, data, pvals, n, cmd, T_s, method, nonlinear, loop, history, substeps, flags)
    return path


def _write_csv(tmp, t, data, pvals, n, flags=None):
    extra = {} if flags is None else {"step_unstable": flags.astype(np.float64)}
    cols = ["point", *pvals, *extra, "t", *data]
    rows = []
    for j in range(n):
        cells = [np.full_like(t, j), *(np.full_like(t, v[j]) for v in [*pvals.values(), *extra.values()]), t]
        cells += [d[j] for d in data.values()]
        rows.append(np.column_stack(cells))
    np.savetxt(tmp, np.vstack(rows), delimiter=",", header=",".join(cols), comments="", fmt="%.17g")


def _write_netcdf(tmp, t, data, pvals, n, cmd, T_s, method, nonlinear, loop_name, history, substeps, flags):
    import h5py

    from rtobjax import __version__
    from rtobjax.loops import get_loop

    loop = get_loop(loop_name)
    fields = {f.name: f for f in loop.fields}
    settings = _settings(T_s, nonlinear)
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    root = {
        "Conventions": "CF-1.11",
        "title": f"Force responses of the {loop.name} loop to a {cmd.shape} command ({n} point(s))",
        "history": history or f"{now} rtobjax simulate (rtobjax {__version__})",
        "source": f"rtobjax {__version__}: {_model_text(T_s, method, nonlinear, substeps)}",
        "references": loop.references or "",
        "comment": (
            f"command: {_command_text(cmd)}. Each trajectory is (point, time); the parameters of each point "
            "are its (point,) coordinates; the model settings are scalar coordinates."
        ),
        "loop": loop.name,
        "command_shape": cmd.shape,
        "command_amplitude": float(cmd.amplitude),
        "command_t0": float(cmd.t0),
        "command_duration": float(cmd.duration),
        "command_frequency": float(cmd.frequency),
        "command_offset": float(cmd.offset),
        "command_units": "command_amplitude, command_offset: N m; command_t0, command_duration: s; "
        "command_frequency: Hz",
        "rtobjax_version": __version__,
    }
    if T_s is not None:
        root["observer_discretisation"] = method
    if substeps is not None:
        root["rk4_substeps"] = substeps
    coords = " ".join([*pvals, *settings])
    with h5py.File(tmp, "w", track_order=True) as f:
        for k, v in root.items():
            f.attrs[k] = _attr(v)
        pt = f.create_dataset("point", data=np.arange(n, dtype=np.int32))
        pt.make_scale("point")
        pt.attrs["long_name"] = _attr("index of the simulated point")
        pt.attrs["units"] = _attr("1")
        tm = f.create_dataset("time", data=t)
        tm.make_scale("time")
        tm.attrs["units"] = _attr("s")
        tm.attrs["long_name"] = _attr("time since the start of the simulation")
        for k, v in pvals.items():
            d = f.create_dataset(k, data=np.asarray(v))
            d.dims[0].attach_scale(pt)
            fd = fields.get(k)
            d.attrs["units"] = _attr(fd.unit if fd else "1")
            d.attrs["long_name"] = _attr(fd.meaning if fd else k)
        for k, v in settings.items():
            d = f.create_dataset(k, data=np.float64(v))
            d.attrs["units"] = _attr(_SETTINGS[k][0])
            d.attrs["long_name"] = _attr(_SETTINGS[k][1])
        if flags is not None:
            from rtobjax.sweeping.atlas import bool_attrs

            d = f.create_dataset("step_unstable", data=flags.astype(np.uint8))
            d.dims[0].attach_scale(pt)
            d.attrs["long_name"] = _attr("RK4 step outside its stability region: trajectory not trusted")
            for key, val in bool_attrs("the blow-up of such a point is numerical, not physical").items():
                d.attrs[key] = _attr(val)
        for k, v in data.items():
            d = f.create_dataset(k, data=v, compression="gzip", chunks=(1, len(t)) if len(t) else None)
            d.dims[0].attach_scale(pt)
            d.dims[1].attach_scale(tm)
            unit, long_name = TRAJECTORY_VARIABLES[k]
            d.attrs["units"] = _attr(unit)
            d.attrs["long_name"] = _attr(long_name)
            d.attrs["coordinates"] = _attr(coords)
