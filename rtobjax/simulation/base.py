"""What the simulators share: force commands, time grids, the exact
first-order-hold discretisation, batching of parameters and the step
metrics' options."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from rtobjax.errors import InputError
from rtobjax.numerics.expm import expm_hold
from rtobjax.simulation.step_metrics import MetricOptions

__all__ = [
    "SHAPES",
    "MIN_SAMPLES",
    "Command",
    "command_signal",
    "Grid",
    "check_grid",
    "discretize_foh",
    "broadcast_params",
    "metric_options",
]

#: command shapes understood by :class:`Command`
SHAPES = ("step", "ramp", "sine")

#: smallest number of samples of the horizon (``t_end / dt`` or ``t_end / T_s``)
MIN_SAMPLES = 10


@dataclass(frozen=True)
class Command:
    """Force command ``tau_cmd(t)`` [N m]; hashable, so it is a static argument.

    - ``step``: ``offset + amplitude * (t >= t0)``
    - ``ramp``: ``offset + amplitude * clip((t - t0) / duration, 0, 1)`` (a ramp
      of length ``duration`` [s] to ``amplitude``, then constant)
    - ``sine``: ``offset + amplitude * sin(2 pi frequency (t - t0)) * (t >= t0)``
      (``frequency`` in Hz)

    ``final`` is the value the step metrics settle to (``offset + amplitude``
    for step and ramp; NaN for a sine, whose step metrics are NaN).
    """

    shape: str = "step"
    amplitude: float = 1.0
    t0: float = 0.0
    duration: float = 0.05
    frequency: float = 10.0
    offset: float = 0.0

    def __post_init__(self):
        if self.shape not in SHAPES:
            raise InputError(f"unknown {self.shape!r} (expected one of {', '.join(SHAPES)})", field="shape")
        for name in ("amplitude", "t0", "duration", "frequency", "offset"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(float(v)):
                raise InputError(f"must be a finite number, got {v!r}", field=name)
            object.__setattr__(self, name, float(v))
        if self.t0 < 0:
            raise InputError(f"must be >= 0, got {self.t0:g}", field="t0")
        if self.duration < 0:
            raise InputError(f"must be >= 0 [s], got {self.duration:g}", field="duration")
        if self.shape == "ramp" and self.duration <= 0:
            raise InputError(f"must be > 0 for a ramp, got {self.duration:g}", field="duration")
        if self.shape == "sine" and self.frequency <= 0:
            raise InputError(f"must be > 0 for a sine, got {self.frequency:g}", field="frequency")

    @property
    def final(self) -> float:
        return self.offset + self.amplitude if self.shape in ("step", "ramp") else math.nan


def command_signal(cmd: Command, t):
    """``tau_cmd`` [N m] at times ``t`` [s] (any shape, jnp)."""
    t = jnp.asarray(t)
    on = t >= cmd.t0
    if cmd.shape == "step":
        u = jnp.where(on, cmd.amplitude, 0.0)
    elif cmd.shape == "ramp":
        u = cmd.amplitude * jnp.clip((t - cmd.t0) / cmd.duration, 0.0, 1.0)
    else:
        u = jnp.where(on, cmd.amplitude * jnp.sin(2 * jnp.pi * cmd.frequency * (t - cmd.t0)), 0.0)
    return cmd.offset + u


class Grid(NamedTuple):
    """Uniform time grid ``t_k = k * t_end / n_steps``, ``k = 0..n_steps``."""

    t_end: float = 1.0
    n_steps: int = 2000

    @property
    def dt(self) -> float:
        return self.t_end / self.n_steps

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.n_steps + 1) * self.dt


def check_grid(t_end, n_steps) -> Grid:
    """Validate a horizon and step count (concrete values) -> :class:`Grid`.

    Raises :class:`InputError` naming ``t_end`` or ``n_steps``."""
    if not isinstance(t_end, (int, float, np.floating, np.integer)) or not (math.isfinite(float(t_end)) and t_end > 0):
        raise InputError(f"must be a finite number > 0 [s], got {t_end!r}", field="t_end")
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < MIN_SAMPLES:
        raise InputError(f"must be an integer >= {MIN_SAMPLES}, got {n_steps!r}", field="n_steps")
    return Grid(float(t_end), int(n_steps))


def discretize_foh(A, b, dt):
    """Exact first-order-hold discretisation of ``x' = A x + b u`` over ``dt``.

    ``A``: (n, n), ``b``: (n,) -> ``(Ad (n, n), g0 (n,), g1 (n,))`` with
    ``x_{k+1} = Ad x_k + g0 u_k + g1 u_{k+1}``; from the exponential of the
    augmented matrix above (:func:`rtobjax.expm.expm_hold`)."""
    Ad, W = expm_hold(A, b, dt, q=2)
    g1 = W[:, 1]
    return Ad, W[:, 0] - g1, g1


def broadcast_params(params):
    """Broadcast all fields to one shape and flatten: ``(flat params, shape)`` (any parameter NamedTuple)."""
    shape = np.broadcast_shapes(*(np.shape(v) for v in params))
    flat = type(params)(*(jnp.broadcast_to(jnp.asarray(v, jnp.float64), shape).reshape(-1) for v in params))
    return flat, shape


def metric_options(cmd: Command, n_steps: int, **kw):
    """:class:`rtobjax.step_metrics.MetricOptions` for a command and a grid."""
    scale = abs(cmd.offset) + abs(cmd.amplitude)
    return MetricOptions(yfinal=cmd.final, scale=scale if scale > 0 else 1.0, n_steps=n_steps, **kw)
