"""``rtobjax simulate``: trajectories of one point or a handful, to a
netCDF-4 file (``.nc``/``.h5``, CF-1.11: :mod:`rtobjax.simulation.files`) or
CSV, and with ``--plot`` a PNG in the style of the paper's Fig. 8
(tau_ext_hat of each point against time, the command dashed; the current
below).

Points: ``--preset`` and ``--set NAME=VALUE`` (repeatable); a comma list
``--set K_p=0.1,400,1000`` makes one point per value (several lists must have
the same length or length 1). Or a sweep file (its fixed values and axes; at
most :data:`MAX_POINTS` points), which ``--set`` then overrides. The sample
period ``T_s`` (the digital controller) is spelled as in a sweep file:
``--set T_s=1e-4`` (or ``--T-s 1e-4``; one value).
"""

from __future__ import annotations

import os
import shlex
import tempfile

import click
import numpy as np

from rtobjax.cli.common import AliasOption, Status, check_writable, make_parent, output_option, wrote
from rtobjax.cli.main import cli
from rtobjax.errors import InputError
from rtobjax.loops.rigid.params import FIELDS, PRESETS, Params, validate
from rtobjax.simulation.base import SHAPES
from rtobjax.simulation.digital import METHODS
from rtobjax.simulation.files import file_format

MAX_POINTS = 16

#: parameters ``--set`` takes besides the loop's fields (one value each)
EXTRA = ("T_s",)


def _floats(k, v) -> np.ndarray:
    try:
        return np.array([float(x) for x in v.split(",")])
    except ValueError:
        raise InputError(f"--set {k}: not a number or comma list of numbers: {v!r}") from None


def _points(sweep, preset, sets) -> tuple[dict[str, np.ndarray], int, float | None]:
    """``({field: values}, number of points, T_s or None)`` from the sweep
    file, ``--preset`` and ``--set``."""
    vals: dict[str, np.ndarray] = {}
    if sweep:
        from rtobjax.sweeping.spec import load_sweep

        spec = load_sweep(sweep)
        if spec.size > MAX_POINTS:
            raise InputError(f"{sweep}: {spec.size} points; simulate takes at most {MAX_POINTS} (fix axes with --set)")
        grids = np.meshgrid(*spec.axes.values(), indexing="ij")
        for k, g in zip(spec.axes, grids):
            vals[k] = g.ravel()
        for k, v in spec.fixed.items():
            vals[k] = np.array([v])
    if preset:
        for k, v in PRESETS[preset].items():
            vals[k] = np.array([v])
    for s in sets:
        if "=" not in s:
            raise InputError(f"--set: expected NAME=VALUE, got {s!r}")
        k, v = s.split("=", 1)
        k = k.strip()
        if k not in FIELDS and k not in EXTRA:
            raise InputError(f"--set {k}: unknown parameter (expected one of {', '.join((*FIELDS, *EXTRA))})")
        vals[k] = _floats(k, v)
    T_s = None
    if "T_s" in vals:
        ts = np.unique(vals.pop("T_s"))
        if len(ts) != 1:
            got = ", ".join(f"{v:g}" for v in ts)
            raise InputError(f"T_s: simulate takes one sample period, got {got} (choose one with --set T_s=VALUE)")
        T_s = float(ts[0])
    vals = {k: v for k, v in vals.items() if k in FIELDS}
    lens = {len(v) for v in vals.values()} - {1}
    if len(lens) > 1:
        raise InputError(f"--set: value lists have different lengths {sorted(lens)}")
    n = lens.pop() if lens else 1
    if n > MAX_POINTS:
        raise InputError(f"--set: {n} points; simulate takes at most {MAX_POINTS}")
    return vals, n, T_s


def _label(vals, n, j):
    varying = [k for k, v in vals.items() if len(v) > 1]
    if not varying:
        return None
    return ", ".join(f"{k}={vals[k][j]:g}" for k in varying)


def plot_trajectories(path, traj, vals, n, title=""):
    """Fig. 8-style PNG: tau_ext_hat per point (command dashed), current below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(traj.t)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    for j in range(n):
        lab = _label(vals, n, j) or "tau_ext_hat"
        a1.plot(t, np.asarray(traj.tau_ext_hat)[j], lw=1.3, label=lab)
        a2.plot(t, np.asarray(traj.i)[j], lw=1.0)
    a1.plot(t, np.asarray(traj.tau_cmd)[0], "k--", lw=1.0, label="tau_cmd")
    y = np.asarray(traj.tau_ext_hat)
    fin = y[np.isfinite(y)]
    ref = np.max(np.abs(np.asarray(traj.tau_cmd))) or 1.0
    if fin.size and np.max(np.abs(fin)) > 5 * ref:  # diverging curves: keep the stable ones readable
        a1.set_ylim(-3 * ref, 3 * ref)
    a1.set_ylabel("reaction torque estimate [N m]")
    a1.grid(alpha=0.3)
    a1.legend(fontsize=8, loc="best")
    a1.set_title(title or "Force response (tau_ext_hat)", fontsize=10)
    a2.set_ylabel("current [A]")
    a2.set_xlabel("time [s]")
    a2.grid(alpha=0.3)
    fig.tight_layout()
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".rtobjax-plot-", suffix=".png", dir=d)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=120)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)


def _history(ctx) -> str:
    import datetime

    from rtobjax import __version__

    argv = (ctx.find_root().obj or {}).get("argv")
    cmd = "rtobjax " + shlex.join(argv) if argv else "rtobjax simulate"
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    return f"{now}: {cmd} (rtobjax {__version__})"


#: library field -> the option that sets it
_OPTS = {
    "T_s": "--T-s",
    "t_end": "--t-end",
    "n_steps": "--n-steps",
    "method": "--method",
    "i_max": "--i-max",
    "theta_c": "--theta-c",
    "B_env": "--B-env",
    "tau_c": "--tau-c",
    "substeps": "--substeps",
    "max_substeps": "--max-substeps",
    "decimate": "--decimate",
    "frequency": "--frequency-hz",
    "shape": "--shape",
    "amplitude": "--amplitude",
    "t0": "--t0",
    "duration": "--duration",
    "offset": "--offset",
}


def _renamed(e: InputError, T_s_opt: str = "--T-s") -> InputError:
    opt = T_s_opt if e.field == "T_s" else _OPTS.get(e.field)
    return e.renamed(opt) if opt else e


def _check_memory(n_steps: int, n: int, opt: str) -> None:
    """Refuse, before anything is allocated, a run whose samples (float64, the
    loop's signals and the solver's work arrays: ~32 per point and step, as
    for a sweep's ``[trajectories]``) would not fit in half this machine's memory."""
    from rtobjax.sweeping.spec import _memory_bytes

    need, limit = 8 * 32 * n * (n_steps + 1), _memory_bytes() // 2
    if need > limit:
        raise InputError(
            f"{opt}: {n_steps + 1:,} samples x {n} point(s) would need about {need / 1e9:.3g} GB, more than "
            f"half this machine's memory ({limit / 1e9:.3g} GB); take fewer steps, a larger T_s or a shorter --t-end"
        )


def _simulate_batch(run, params: Params, n: int, quiet: bool, samples: int, **kw):
    """Simulate the ``n`` points in one batch (one XLA call, so no count in
    between) with a status line while it compiles and runs."""
    st = Status("simulate", enabled=not quiet)
    st(f"compiling the kernel and simulating {n} point(s) x {samples} samples...")
    tr = run(params, **kw)
    np.asarray(tr.tau_ext_hat)  # wait for the result
    st.done(f"{n} point(s)")
    return tr


def _warn_step_unstable(traj, nl, n: int) -> None:
    """One stderr line when the nonlinear loop's RK4 step is outside its
    stability region at some points (their blow-up is numerical)."""
    bad = np.asarray(traj.step_unstable if traj.step_unstable is not None else False, bool).reshape(-1)
    if nl is None or not bad.any():
        return
    click.echo(
        f"warning: {int(bad.sum())} of {n} point(s) need a smaller RK4 step than {traj.rk4_substeps} substeps per grid "
        f"step (--max-substeps {nl.cap}): their trajectories blow up numerically, not physically (flagged "
        "step_unstable in the output); raise --max-substeps or --n-steps",
        err=True,
    )


@cli.command()
@click.argument("sweep", required=False, type=click.Path(dir_okay=False))
@click.option("--preset", type=click.Choice(list(PRESETS)), help="Table II environment.")
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="NAME=VALUE[,VALUE...]",
    help="Set a parameter (repeatable); a loop field or T_s, as in a sweep file.",
)
@click.option("--shape", type=click.Choice(SHAPES), default="step", show_default=True, help="Command shape.")
@click.option("--amplitude", default=1.0, show_default=True, type=float, help="Command amplitude [N m].")
@click.option("--t0", default=0.0, show_default=True, type=float, help="Command start [s].")
@click.option("--duration", default=0.05, show_default=True, type=float, help="Ramp length [s].")
@click.option(
    "--frequency-hz",
    "--frequency",
    "frequency",
    cls=AliasOption,
    hidden_aliases=("--frequency",),
    default=10.0,
    show_default=True,
    type=float,
    help="Sine frequency [Hz] (2 pi times this in rad/s).",
)
@click.option("--offset", default=0.0, show_default=True, type=float, help="Command offset [N m].")
@click.option("--t-end", default=1.0, show_default=True, type=float, help="Horizon [s].")
@click.option("--n-steps", default=2000, show_default=True, type=int, help="Grid steps (continuous loop).")
@click.option(
    "--T-s",
    "--T_s",
    "T_s",
    cls=AliasOption,
    hidden_aliases=("--T_s",),
    type=float,
    help="T_s [s]: sample period; simulate the digital controller (same as --set T_s=...).",
)
@click.option(
    "--method",
    type=click.Choice(METHODS),
    default="tustin",
    show_default=True,
    help="Observer discretisation (with T_s).",
)
@click.option("--i-max", type=float, help="Current limit [A].")
@click.option("--theta-c", type=float, help="Unilateral contact at this angle [rad].")
@click.option("--B-env", "B_env", default=0.0, type=float, help="Environment's share of B [N m s/rad].")
@click.option("--tau-c", default=0.0, type=float, help="Coulomb friction [N m].")
@click.option("--substeps", default=4, show_default=True, type=int, help="RK4 steps per grid step (nonlinear).")
@click.option(
    "--max-substeps",
    default=64,
    show_default=True,
    type=int,
    help="Most RK4 steps per grid step when the loop's fastest mode needs more than --substeps (nonlinear).",
)
@click.option("--decimate", default=1, show_default=True, type=int, help="Keep every N-th sample.")
@output_option("Trajectories: netCDF-4 (.nc, .h5, .hdf5) or .csv.", "FILE", aliases=("--out",))
@click.option("--plot", "plot", metavar="FILE.png", help="Fig. 8-style PNG.")
@click.option("--quiet", is_flag=True, help="No progress lines.")
@click.pass_context
def simulate(ctx, sweep, preset, sets, shape, amplitude, t0, duration, frequency, offset, t_end, n_steps, T_s,
             method, i_max, theta_c, B_env, tau_c, substeps, max_substeps, decimate, output, plot, quiet):  # fmt: skip
    """Simulate one point or a handful (SWEEP file or --preset/--set)."""
    from rtobjax.simulation.files import write_trajectories
    from rtobjax.simulation.nonlinear import Nonlinear
    from rtobjax.simulation.simulate import Command, check_model
    from rtobjax.simulation.simulate import simulate as run

    if not output and not plot:
        raise InputError("simulate: give -o/--output FILE and/or --plot FILE.png")
    if output:
        file_format(output)
    if plot and not plot.lower().endswith(".png"):
        raise InputError(f"--plot {plot}: expected a .png file name")
    for opt, path in (("--output", output), ("--plot", plot)):
        if path:
            check_writable(path, opt)  # before simulating
    vals, n, T_s_set = _points(sweep, preset, sets)
    T_s_opt = "--T-s"
    if T_s_set is not None:
        if T_s is not None and T_s != T_s_set:
            raise InputError(f"--T-s {T_s:g} and T_s = {T_s_set:g} (--set or the sweep file): choose one")
        T_s, T_s_opt = T_s_set, "--set T_s"
    params = Params(**{k: np.broadcast_to(v, (n,)).astype(float) for k, v in vals.items()})
    if "J_n" not in vals and "J" in vals:
        params = params._replace(J_n=params.J)
    if "K_tn" not in vals and "K_t" in vals:
        params = params._replace(K_tn=params.K_t)
    params = Params(*(np.broadcast_to(np.asarray(v, float), (n,)) for v in params))
    try:
        validate(params)
    except ValueError as e:
        raise InputError(f"--set: {e}") from None
    if i_max is not None and not i_max > 0:
        raise InputError(f"--i-max: must be > 0 [A], got {i_max:g}")
    if not (B_env >= 0 and np.isfinite(B_env)):  # also when no nonlinear effect is on
        raise InputError(f"--B-env: must be a finite number >= 0 [N m s/rad], got {B_env:g}")
    try:
        cmd = Command(shape, amplitude, t0, duration, frequency, offset)
        nl = None
        if i_max is not None or theta_c is not None or tau_c != 0:
            nl = Nonlinear(
                i_max=i_max, theta_c=theta_c, B_env=B_env, tau_c=tau_c, substeps=substeps, max_substeps=max_substeps
            )
        grid = check_model(t_end, n_steps, T_s, method, nl)
        if isinstance(decimate, bool) or decimate < 1:
            raise InputError(f"must be an integer >= 1, got {decimate!r}", field="decimate")
    except InputError as e:
        raise _renamed(e, T_s_opt) from None
    samples = len(range(0, grid.n_steps + 1, decimate))
    _check_memory(grid.n_steps, n, T_s_opt if T_s is not None else "--n-steps")
    kw = {"t_end": t_end, "n_steps": n_steps, "T_s": T_s, "method": method, "nonlinear": nl, "decimate": decimate}
    try:
        traj = _simulate_batch(run, params, n, quiet, samples, command=cmd, **kw)
    except InputError as e:
        raise _renamed(e, T_s_opt) from None
    _warn_step_unstable(traj, nl, n)
    if output:
        write_trajectories(
            make_parent(output),
            traj,
            params,
            command=cmd,
            T_s=T_s,
            method=method,
            nonlinear=nl,
            history=_history(ctx),
        )
        wrote(output, f"{n} point(s) x {len(traj.t)} samples")
    if plot:
        kind = f"digital, T_s={T_s:g} s" if T_s else ("nonlinear" if nl else "continuous")
        plot_trajectories(make_parent(plot, "--plot"), traj, vals, n, title=f"Force response ({kind})")
        wrote(plot)
