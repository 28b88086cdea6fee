"""Step-response metrics of ``tau_ext_hat``, computed on line (inside the
simulation's ``lax.scan``) so that memory stays bounded when only metrics are
kept: ``O(points)``, not ``O(points x steps)``.

Semantics follow python-control's ``step_info`` (control 0.10,
``control/timeresp.py``) where they overlap, with ``yfinal`` = the final
value of the command (:attr:`rtobjax.simulate.Command.final`; for the linear
loop this is python-control's own choice, ``dcgain * amplitude``, because the
DC gain of ``tau_ext_hat / tau_cmd`` is exactly 1 whenever ``K_env > 0``):

=====================  =====================================================  =====
``overshoot``          ``100 (|max(sgn y)| - |yf|) / |yf|`` if > 0 else 0      %
``undershoot``         ``-100 min(sgn y) / |yf|`` if that min < 0 else 0       %
``rise_time``          first time ``sgn (y - 0.9 yf) >= 0`` minus first time
                       ``sgn (y - 0.1 yf) >= 0`` (NaN if never reached)        s
``settling_time``      ``t[k + 1]`` for the last ``k`` with
                       ``|y / yf - 1| >= 0.02`` (``t[0]`` if none; NaN if the
                       last sample is outside the band)                        s
``peak_force``         ``max |y|`` (step_info ``Peak``)                         N m
``peak_time``          first time of ``peak_force`` (step_info ``PeakTime``)    s
``steady_state_error`` ``tau_cmd(t_end) - y(t_end)``                            N m
``iae``                ``int_0^t_end |tau_cmd - y| dt`` (trapezoidal rule)     N m s
``peak_current``       ``max |i|``                                              A
``diverged``           see below                                               bool
``step_unstable``      the integrator's step is outside its stability region   bool
=====================  =====================================================  =====

(``sgn = sign(yf)``, ``y = tau_ext_hat``.) ``step_info`` raises where the 10 %
or 90 % level is never reached; here ``rise_time`` is NaN instead. For a sine
command ``yf`` is NaN and so are the metrics that need it.

``diverged`` is true when the response blows up: some sample is not finite or
``|y| > diverge_limit * scale`` (``scale = |offset| + |amplitude|`` of the
command), or it grows: the largest ``|tau_cmd - y|`` over the last quarter of
the horizon exceeds ``growth_ratio`` times that over the third quarter and
2 % of ``scale``. A diverged point has every float metric NaN; points are
independent lanes of a vmap, so it poisons nothing else in its batch.

``step_unstable`` comes from the simulator, not from the samples: the
nonlinear RK4 loop (:mod:`rtobjax.simulation.nonlinear`) sets it where its
step is outside RK4's stability region, so that the samples are numerical
garbage. Such a point has every float metric NaN and ``diverged`` False (the
blow-up is not the loop's). The exact discretisations (linear, digital) have
no step to fail: :func:`finalize` without the flag returns no such key, and
:func:`rtobjax.time_metrics` and the ``time`` group report False there.

Derivatives. Every function here is pure jnp, so ``jax.grad`` and
``jax.jacfwd`` of a metric with respect to the loop's parameters go
through the simulation that produced the samples. ``overshoot``,
``undershoot``, ``peak_force`` and ``peak_current`` (maxima of samples),
``iae`` (a sum of ``|e|``) and ``steady_state_error`` are differentiable
wherever the maximising sample is unique and no sample has ``e = 0``
exactly, i.e. almost everywhere; their derivative is that of the sampled
definition. ``rise_time``, ``settling_time`` and ``peak_time`` are sample
times (python-control's ``step_info`` semantics, kept for comparability):
piecewise constant in the parameters, with jumps of one sample spacing, so
their derivative is 0 almost everywhere and ``jax.grad`` returns exactly 0
(:data:`PIECEWISE_CONSTANT`). Interpolating the crossing would give a
non-zero derivative but change the metric's value and its agreement with
``step_info``; a design optimisation should use ``iae`` or ``overshoot``
instead.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["METRICS", "PIECEWISE_CONSTANT", "MetricOptions", "StepAcc", "init", "update", "finalize", "step_info"]

#: output name -> kind (for the ``time`` metric group)
METRICS: dict[str, str] = {
    "overshoot": "float",
    "undershoot": "float",
    "rise_time": "float",
    "settling_time": "float",
    "peak_force": "float",
    "peak_time": "float",
    "steady_state_error": "float",
    "iae": "float",
    "peak_current": "float",
    "diverged": "bool",
    "step_unstable": "bool",
}

#: float metrics that are sample times: piecewise constant in the parameters,
#: derivative 0 almost everywhere (module docstring)
PIECEWISE_CONSTANT = ("rise_time", "settling_time", "peak_time")


class MetricOptions(NamedTuple):
    """Static settings of the metrics (hashable)."""

    yfinal: float = 1.0  # value the step settles to [N m] (NaN: no step metrics)
    scale: float = 1.0  # command size for the divergence test [N m]
    n_steps: int = 2000  # index of the last sample
    settle: float = 0.02  # settling band (python-control SettlingTimeThreshold)
    rise_lo: float = 0.1  # RiseTimeLimits
    rise_hi: float = 0.9
    diverge_limit: float = 1e6
    growth_ratio: float = 1.5


class StepAcc(NamedTuple):
    t_lo: jnp.ndarray  # first time sgn*y >= rise_lo*|yf| (inf: not yet)
    t_hi: jnp.ndarray
    settle_idx: jnp.ndarray  # 1 + last index outside the settling band
    y_max: jnp.ndarray  # max sgn*y
    y_min: jnp.ndarray  # min sgn*y
    peak: jnp.ndarray  # max |y| (NaN-propagating)
    peak_t: jnp.ndarray
    sum_ae: jnp.ndarray  # sum of |e| over all samples
    ae_first: jnp.ndarray
    ae_last: jnp.ndarray
    e_last: jnp.ndarray
    w3: jnp.ndarray  # max |e| over the third quarter of the horizon
    w4: jnp.ndarray  # ... and over the last quarter
    peak_i: jnp.ndarray


def init() -> StepAcc:
    """Empty accumulator for one point."""
    z = jnp.zeros((), jnp.float64)
    inf = jnp.full((), jnp.inf)
    return StepAcc(
        t_lo=inf,
        t_hi=inf,
        settle_idx=jnp.zeros((), jnp.int32),
        y_max=-inf,
        y_min=inf,
        peak=z,
        peak_t=z,
        sum_ae=z,
        ae_first=z,
        ae_last=z,
        e_last=z,
        w3=z,
        w4=z,
        peak_i=z,
    )


def update(acc: StepAcc, k, t, y, r, i, o: MetricOptions) -> StepAcc:
    """Fold sample ``k`` (scalar index; time ``t`` [s], output ``y``, command
    ``r``, current ``i``) into ``acc``. Kept to ~25 array operations: this is
    the inner loop of every time-domain sweep."""
    yf = o.yfinal
    ayf = abs(yf)
    sgn = 1.0 if yf >= 0 else -1.0  # NaN yf: metrics come out NaN in finalize
    sy = sgn * y
    e = r - y
    ae = jnp.abs(e)
    # sgn*(y - L*yf) >= 0  <=>  sgn*y >= L*|yf|
    t_lo = jnp.minimum(acc.t_lo, jnp.where(sy >= o.rise_lo * ayf, t, jnp.inf))
    t_hi = jnp.minimum(acc.t_hi, jnp.where(sy >= o.rise_hi * ayf, t, jnp.inf))
    # |y/yf - 1| >= band  <=>  |y - yf| >= band*|yf|
    outside = jnp.abs(y - yf) >= o.settle * ayf
    settle_idx = jnp.where(outside, jnp.asarray(k + 1, jnp.int32), acc.settle_idx)
    ay = jnp.abs(y)
    n = o.n_steps
    in3 = (2 * k >= n) & (4 * k < 3 * n)
    in4 = 4 * k >= 3 * n
    return StepAcc(
        t_lo=t_lo,
        t_hi=t_hi,
        settle_idx=settle_idx,
        y_max=jnp.maximum(acc.y_max, sy),
        y_min=jnp.minimum(acc.y_min, sy),
        peak=jnp.maximum(acc.peak, ay),
        peak_t=jnp.where(ay > acc.peak, t, acc.peak_t),
        sum_ae=acc.sum_ae + ae,
        ae_first=jnp.where(k == 0, ae, acc.ae_first),
        ae_last=ae,
        e_last=e,
        w3=jnp.where(in3, jnp.maximum(acc.w3, ae), acc.w3),
        w4=jnp.where(in4, jnp.maximum(acc.w4, ae), acc.w4),
        peak_i=jnp.maximum(acc.peak_i, jnp.abs(i)),
    )


def finalize(acc: StepAcc, o: MetricOptions, dt, step_unstable=None) -> dict:
    """Metrics dict of one point; ``dt`` [s] is the (uniform) sample spacing,
    sample ``k`` being at ``k dt``. ``step_unstable`` (bool scalar, from a
    simulator with a step; module docstring): where true, every float metric
    is NaN and ``diverged`` False; given, it is returned as a metric too."""
    yf = o.yfinal
    ayf = abs(yf)
    dy = jnp.abs(acc.y_max) - ayf
    overshoot = jnp.where(dy > 0, jnp.abs(100.0 * dy / yf), 0.0)
    undershoot = jnp.where(acc.y_min < 0, -100.0 * acc.y_min / ayf, 0.0)
    settling = jnp.where(acc.settle_idx <= o.n_steps, acc.settle_idx * dt, jnp.nan)
    iae = dt * (acc.sum_ae - 0.5 * (acc.ae_first + acc.ae_last))
    growth = (acc.w4 > o.growth_ratio * acc.w3) & (acc.w4 > o.settle * o.scale)
    blown = ~jnp.isfinite(acc.peak) | (acc.peak > o.diverge_limit * o.scale) | ~jnp.isfinite(iae)
    diverged = blown | growth
    nan_out = diverged
    if step_unstable is not None:
        step_unstable = jnp.asarray(step_unstable, bool)
        nan_out = diverged | step_unstable
        diverged = diverged & ~step_unstable
    rise = acc.t_hi - acc.t_lo
    out = {
        "overshoot": overshoot,
        "undershoot": undershoot,
        "rise_time": jnp.where(jnp.isfinite(rise), rise, jnp.nan),
        "settling_time": settling,
        "peak_force": acc.peak,
        "peak_time": acc.peak_t,
        "steady_state_error": acc.e_last,
        "iae": iae,
        "peak_current": acc.peak_i,
    }
    nan_yf = yf != yf
    step_only = ("overshoot", "undershoot", "rise_time", "settling_time")
    out = {
        k: jnp.where(nan_out | (nan_yf and k in step_only), jnp.nan, jnp.asarray(v, jnp.float64))
        for k, v in out.items()
    }
    out["diverged"] = diverged
    if step_unstable is not None:
        out["step_unstable"] = step_unstable
    return out


def step_info(t, y, yfinal, r=None, i=None, **options) -> dict:
    """Metrics of one sampled response (offline; ``t``, ``y``: ``(n,)``, uniform
    ``t`` starting at 0). ``r``: the command samples (default ``yfinal``
    everywhere), ``i``: current samples (default 0). Same code as on line."""
    t = jnp.asarray(t, jnp.float64)
    y = jnp.asarray(y, jnp.float64)
    r = jnp.full_like(y, yfinal) if r is None else jnp.asarray(r, jnp.float64)
    i = jnp.zeros_like(y) if i is None else jnp.asarray(i, jnp.float64)
    scale = options.pop("scale", abs(yfinal) if yfinal == yfinal else 1.0)
    o = MetricOptions(yfinal=float(yfinal), scale=float(scale), n_steps=len(t) - 1, **options)

    def body(acc, kk):
        return update(acc, kk, t[kk], y[kk], r[kk], i[kk], o), None

    acc, _ = jax.lax.scan(body, init(), jnp.arange(len(t)))
    return finalize(acc, o, t[1] - t[0])
