"""The ``time`` (step-response metrics) and ``digital`` (sampled-data
stability) metric groups.

``time``: per point, simulates the loop for the command of its options and
returns :data:`rtobjax.step_metrics.METRICS` (accumulated on line, nothing per
time step is kept). The model is chosen statically from the options: the
nonlinear RK4 loop when any of ``i_max > 0``, ``contact = true`` (at
``theta_c``) or ``tau_c > 0`` is set, else the exact linear loop.
``step_unstable``: the nonlinear loop's RK4 step (``dt / substeps``) is
outside RK4's stability region for the point's fastest decaying mode
(:mod:`rtobjax.simulation.nonlinear`): the point has NaN float metrics and
``diverged`` False, since the blow-up is numerical; raise ``substeps``. A
sweep runs the option's fixed ``substeps`` (the parameters are traced);
:func:`rtobjax.time_metrics` instead raises them per point as needed.
Always False for the exact (linear, digital) models.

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
``substeps``        4           RK4 steps per grid step (fixed in a sweep)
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

import math

import numpy as np

from rtobjax.errors import InputError
from rtobjax.metrics.groups import MetricGroup
from rtobjax.metrics.registry import Metric
from rtobjax.simulation import loop_time
from rtobjax.simulation.digital import check_method, digital_metrics_swept, digital_point
from rtobjax.simulation.nonlinear import Nonlinear
from rtobjax.simulation.simulate import Command, check_grid, exact, linear_metrics_point, metric_options

__all__ = ["TIME", "TIME_DIGITAL", "DIGITAL", "TIME_OPTIONS", "DIGITAL_OPTIONS", "time_settings"]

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
        raise e.within("options.time") from None


def time_settings(options: dict):
    """Validated ``(Command, Grid, Nonlinear | None, metric kwargs)`` from the
    ``time`` group's options (merged over :data:`TIME_OPTIONS`)."""
    o = dict(TIME_OPTIONS)
    o.update({k: v for k, v in (options or {}).items() if k in TIME_OPTIONS})
    if o["shape"] not in ("step", "ramp", "sine"):
        raise InputError(
            f"unknown command shape {o['shape']!r} (expected step, ramp or sine)", field="options.time.shape"
        )
    cmd = None
    try:
        cmd = Command(o["shape"], o["amplitude"], o["t0"], o["duration"], o["frequency"], o["offset"])
    except InputError as e:
        raise e.within("options.time") from None
    n = o["n_steps"]
    if isinstance(n, float) and n.is_integer():
        n = int(n)
    grid = None
    try:
        grid = check_grid(o["t_end"], n)
    except InputError as e:
        raise e.within("options.time") from None
    # checked whether or not the nonlinear loop is on (a nan or a negative value is a typo, not "off")
    rules = {
        "i_max": (0, "a finite number > 0 [A] (0: no limit)"),
        "tau_c": (0, "a finite number >= 0 [N m] (0: none)"),
        "B_env": (0, "a finite number >= 0 [N m s/rad]"),
        "theta_c": (None, "a finite number [rad]"),
    }
    for key, (lo, rule) in rules.items():
        v = o[key]
        if (
            isinstance(v, bool)
            or not isinstance(v, (int, float))
            or not math.isfinite(v)
            or (lo is not None and v < lo)
        ):
            raise InputError(f"must be {rule}, got {v!r}", field=f"options.time.{key}")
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
            raise e.within("options.time") from None
    _opt("method", lambda: check_method(o["method"]))
    if not o["diverge_limit"] > 0:
        raise InputError(f"must be > 0, got {o['diverge_limit']!r}", field="options.time.diverge_limit")
    if not o["growth_ratio"] >= 1:
        raise InputError(f"must be >= 1, got {o['growth_ratio']!r}", field="options.time.growth_ratio")
    mkw = {"diverge_limit": float(o["diverge_limit"]), "growth_ratio": float(o["growth_ratio"])}
    return cmd, grid, nl, mkw, o


def _check_time(options, values, loop):
    """Parse-time check of ``[options.time]`` / ``[options.time_digital]`` and
    of the sample periods against the horizon."""
    _, grid, nl, _, _ = time_settings(options)
    T_s = values.get("T_s")
    if loop.name != "rigid" and nl is not None:
        raise InputError(
            f"the nonlinear options (i_max, contact, tau_c) exist for loop 'rigid' only, not {loop.name!r}",
            field="options.time",
        )
    if T_s is not None:
        from rtobjax.simulation.digital import check_T_s

        if nl is not None and not nl.only_saturation:
            raise InputError(
                "the digital loop (T_s) supports only the nonlinear option i_max", field="options.time.contact"
            )
        for v in np.unique(np.asarray(T_s, float)):
            try:
                check_T_s(float(v), grid.t_end)
            except InputError as e:
                raise e.renamed("params.T_s") from None


def _check_digital(options, values, loop):
    try:
        check_method(options.get("method", "tustin"))
    except InputError as e:
        raise e.within("options.digital") from None


def _time(loop, p, extra):
    cmd, grid, nl, mkw, o = time_settings(extra)
    T_s = extra.get("T_s")
    if loop.name != "rigid":  # any loop: the continuous linear loop through its state space
        return exact(loop_time.linear_metrics_point(loop, p, cmd, grid, metric_options(cmd, grid.n_steps, **mkw)))
    if T_s is not None:
        i_max = None if nl is None else nl.i_max
        return exact(digital_metrics_swept(p, cmd, T_s, grid.t_end, grid.n_steps, o["method"], i_max, **mkw))
    if nl is not None:
        from rtobjax.simulation.nonlinear import nonlinear_metrics_point

        return nonlinear_metrics_point(p, cmd, grid, nl, metric_options(cmd, grid.n_steps, **mkw))
    return exact(linear_metrics_point(p, cmd, grid, metric_options(cmd, grid.n_steps, **mkw)))


def _digital(loop, p, extra):
    if loop.name != "rigid":  # any loop: ZOH plant, discretised controller (rtobjax.simulation.loop_time)
        return loop_time.digital_point(loop, p, extra["T_s"], extra.get("method", "tustin"))
    return digital_point(p, extra["T_s"], extra.get("method", "tustin"))


def _metrics(group: str) -> tuple[Metric, ...]:
    return (
        Metric("overshoot", "float", "percent", "overshoot of tau_ext_hat above its final value", group),
        Metric("undershoot", "float", "percent", "undershoot of tau_ext_hat below zero", group),
        Metric("rise_time", "float", "s", "10-90 % rise time of tau_ext_hat", group),
        Metric("settling_time", "float", "s", "2 % settling time of tau_ext_hat", group),
        Metric("peak_force", "float", "N m", "largest tau_ext_hat", group),
        Metric("peak_time", "float", "s", "time of the largest tau_ext_hat", group),
        Metric("steady_state_error", "float", "N m", "tau_cmd minus tau_ext_hat at the horizon", group),
        Metric("iae", "float", "N m s", "integral of the absolute force error", group),
        Metric("peak_current", "float", "A", "largest absolute current", group),
        Metric("diverged", "bool", "", "step response blew up or kept growing", group),
        Metric(
            "step_unstable",
            "bool",
            "",
            "integrator step outside RK4's stability region: result not trusted",
            group,
        ),
    )


#: the step metrics (same facts in the ``time`` and ``time_digital`` groups)
TIME_METRICS = _metrics("time")

DIGITAL_METRICS: tuple[Metric, ...] = (
    Metric("spectral_radius", "float", "1", "largest modulus of the sampled loop's eigenvalues", "digital", +0),
    Metric("digital_stable", "bool", "", "sampled-data loop stable (spectral radius < 1)", "digital"),
    Metric("digital_abscissa", "float", "s-1", "log(spectral radius) / T_s", "digital", +1),
    Metric("digital_marginal", "bool", "", "spectral radius within 1e-9 of 1", "digital"),
)

# the sampled-data step response exists for the rigid loop only (its digital
# controller feeds the observers the last applied current, rtobjax.simulation.digital)
_RIGID = ("rigid",)

TIME = MetricGroup(
    "time",
    TIME_METRICS,
    _time,
    options=dict(TIME_OPTIONS),
    check=_check_time,
    description="step response of tau_ext_hat: overshoot, rise/settling time, IAE, divergence "
    "(continuous, digital with T_s, or nonlinear)",
)
TIME_DIGITAL = MetricGroup(
    "time_digital",
    _metrics("time_digital"),
    _time,
    extra_params=("T_s",),
    options=dict(TIME_OPTIONS),
    check=_check_time,
    description="the time group's step metrics for the sampled-data loop (sample period T_s)",
    loops=_RIGID,
)
DIGITAL = MetricGroup(
    "digital",
    DIGITAL_METRICS,
    _digital,
    extra_params=("T_s",),
    options=dict(DIGITAL_OPTIONS),
    check=_check_digital,
    description="sampled-data loop (sample period T_s): spectral radius of the transition matrix",
)
