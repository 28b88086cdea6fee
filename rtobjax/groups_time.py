"""The ``time`` (step-response metrics) and ``digital`` (sampled-data
stability) metric groups.

``time``: per point, simulates the loop for the command of its options and
returns :data:`rtobjax.step_metrics.METRICS` (accumulated on line, nothing per
time step is kept). The model is chosen statically from the options: the
nonlinear RK4 loop when any of ``i_max > 0``, ``contact = true`` (at
``theta_c``) or ``tau_c > 0`` is set, else the exact linear loop.

``time_digital``: the same metrics (same names: a sweep asks for one of
``time`` / ``time_digital``, not both) for the sampled-data loop of
:mod:`rtobjax.digital`; needs the parameter ``T_s`` (swept or fixed in
``[params]``); ``n_steps`` is then the largest number of samples, and points
with ``t_end / T_s > n_steps`` (or fewer than 10 samples) get NaN metrics.
Only ``i_max`` of the nonlinear options applies. Options (sweep file
``[options.time]`` / ``[options.time_digital]``):

==================  ==========  ===============================================
``shape``           "step"      command shape: step | ramp | sine
``amplitude``       1.0         N m
``t0``              0.0         command start [s]
``duration``        0.05        ramp length [s]
``frequency``       10.0        sine frequency [Hz]
``offset``          0.0         N m
``t_end``           1.0         horizon [s]
``n_steps``         2000        grid steps (continuous); maximum samples (digital)
``method``          "tustin"    observer discretisation: backward_euler|tustin|zoh
``i_max``           0.0         current limit [A]; 0: none
``contact``         false       unilateral contact at ``theta_c``
``theta_c``         0.0         contact position [rad]
``B_env``           0.0         environment's share of B [N m s/rad]
``tau_c``           0.0         Coulomb friction [N m]; 0: none
``omega_s``         0.01        Coulomb smoothing speed [rad/s]
``substeps``        4           RK4 steps per grid step
``diverge_limit``   1e6         blow-up threshold, in units of the command size
``growth_ratio``    1.5         growth test (see rtobjax.step_metrics)
==================  ==========  ===============================================

``digital``: :func:`rtobjax.digital.digital_point` per point (extra param
``T_s`` required; option ``method``): ``spectral_radius``, ``digital_stable``,
``digital_abscissa`` [1/s], ``digital_marginal``.

Bad options raise :class:`~rtobjax.errors.InputError` naming
``options.time.<option>`` when the group is traced.
"""

from __future__ import annotations

from .digital import DIGITAL_METRICS, METHODS, check_method, digital_metrics_swept, digital_point
from .errors import InputError
from .groups import EXTRA_PARAMS, MetricGroup, register
from .nonlinear import Nonlinear
from .simulate import Command, check_grid, linear_metrics_point, metric_options
from .step_metrics import METRICS

__all__ = ["TIME_OPTIONS", "DIGITAL_OPTIONS", "time_settings"]

EXTRA_PARAMS.setdefault("T_s", ("s", None))

TIME_OPTIONS = {
    "shape": "step",
    "amplitude": 1.0,
    "t0": 0.0,
    "duration": 0.05,
    "frequency": 10.0,
    "offset": 0.0,
    "t_end": 1.0,
    "n_steps": 2000,
    "method": "tustin",
    "i_max": 0.0,
    "contact": False,
    "theta_c": 0.0,
    "B_env": 0.0,
    "tau_c": 0.0,
    "omega_s": 0.01,
    "substeps": 4,
    "diverge_limit": 1e6,
    "growth_ratio": 1.5,
}

DIGITAL_OPTIONS = {"method": "tustin"}


def _opt(name, fn):
    try:
        return fn()
    except InputError as e:
        raise InputError(f"options.time.{name}: {str(e).split(': ', 1)[-1]}") from None


def time_settings(options: dict):
    """Validated ``(Command, Grid, Nonlinear | None, metric kwargs)`` from the
    ``time`` group's options (merged over :data:`TIME_OPTIONS`)."""
    o = dict(TIME_OPTIONS)
    o.update({k: v for k, v in (options or {}).items() if k in TIME_OPTIONS})
    if o["shape"] not in ("step", "ramp", "sine"):
        raise InputError(f"options.time.shape: unknown command shape {o['shape']!r} (expected step, ramp or sine)")
    cmd = None
    try:
        cmd = Command(o["shape"], o["amplitude"], o["t0"], o["duration"], o["frequency"], o["offset"])
    except InputError as e:
        name = str(e).split(":")[0].replace("command ", "")
        raise InputError(f"options.time.{name}: {str(e).split(': ', 1)[-1]}") from None
    n = o["n_steps"]
    if isinstance(n, float) and n.is_integer():
        n = int(n)
    grid = None
    try:
        grid = check_grid(o["t_end"], n)
    except InputError as e:
        name = str(e).split(":")[0]
        raise InputError(f"options.time.{name}: {str(e).split(': ', 1)[-1]}") from None
    if o["i_max"] < 0:
        raise InputError(f"options.time.i_max: must be > 0 [A] (0: no limit), got {o['i_max']:g}")
    sub = o["substeps"]
    if isinstance(sub, float) and sub.is_integer():
        sub = int(sub)
    nl_on = o["i_max"] > 0 or o["contact"] or o["tau_c"] > 0
    nl = None
    if nl_on:
        kw = dict(
            i_max=o["i_max"] if o["i_max"] > 0 else None,
            theta_c=o["theta_c"] if o["contact"] else None,
            B_env=o["B_env"],
            tau_c=o["tau_c"],
            omega_s=o["omega_s"],
            substeps=sub,
        )
        try:
            nl = Nonlinear(**kw)
        except InputError as e:
            name = str(e).split(":")[0]
            raise InputError(f"options.time.{name}: {str(e).split(': ', 1)[-1]}") from None
    _opt("method", lambda: check_method(o["method"]))
    if not o["diverge_limit"] > 0:
        raise InputError(f"options.time.diverge_limit: must be > 0, got {o['diverge_limit']!r}")
    if not o["growth_ratio"] >= 1:
        raise InputError(f"options.time.growth_ratio: must be >= 1, got {o['growth_ratio']!r}")
    mkw = {"diverge_limit": float(o["diverge_limit"]), "growth_ratio": float(o["growth_ratio"])}
    return cmd, grid, nl, mkw, o


def _time(p, extra):
    cmd, grid, nl, mkw, o = time_settings(extra)
    T_s = extra.get("T_s")
    if isinstance(T_s, (int, float)):
        from .digital import check_T_s

        _opt("T_s", lambda: check_T_s(T_s, grid.t_end))
    if T_s is not None:
        if nl is not None and not nl.only_saturation:
            raise InputError("options.time.contact: the digital loop (T_s) supports only the nonlinear option i_max")
        i_max = None if nl is None else nl.i_max
        return digital_metrics_swept(p, cmd, T_s, grid.t_end, grid.n_steps, o["method"], i_max, **mkw)
    if nl is not None:
        from .nonlinear import nonlinear_metrics_point

        return nonlinear_metrics_point(p, cmd, grid, nl, metric_options(cmd, grid.n_steps, **mkw))
    return linear_metrics_point(p, cmd, grid, metric_options(cmd, grid.n_steps, **mkw))


def _time_digital(p, extra):
    if extra.get("T_s") is None:
        raise InputError("params.T_s: required by metric group 'time_digital'")
    return _time(p, extra)


def _digital(p, extra):
    method = extra.get("method", "tustin")
    if method not in METHODS:
        raise InputError(f"options.digital.method: unknown {method!r} (expected one of {', '.join(METHODS)})")
    if extra.get("T_s") is None:
        raise InputError("params.T_s: required by metric group 'digital'")
    return digital_point(p, extra["T_s"], method)


register(
    MetricGroup(
        "time",
        dict(METRICS),
        _time,
        extra_params=(),
        options=dict(TIME_OPTIONS),
        description="step response of tau_ext_hat: overshoot, rise/settling time, IAE, divergence "
        "(continuous, digital with T_s, or nonlinear)",
    )
)
register(
    MetricGroup(
        "time_digital",
        dict(METRICS),
        _time_digital,
        extra_params=("T_s",),
        options=dict(TIME_OPTIONS),
        description="the time group's step metrics for the sampled-data loop (sample period T_s)",
    )
)
register(
    MetricGroup(
        "digital",
        dict(DIGITAL_METRICS),
        _digital,
        extra_params=("T_s",),
        options=dict(DIGITAL_OPTIONS),
        description="sampled-data loop (sample period T_s): spectral radius of the transition matrix",
    )
)
