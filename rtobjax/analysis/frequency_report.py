"""Frequency-domain report of any loop at one point: force bandwidth, peak
gains, margins of the force loop broken at its gain, delay margin and
sensitivity peak (the ``frequency`` metric group).

Transfer functions, from the loop's closed state space ``(A, b, C, d)``
(:func:`rtobjax.loops.base.state_space`) and characteristic polynomial
``c`` (the loop's closed form where it has one):

- ``T = tau_env / tau_cmd`` (the force the environment receives) and ``T_hat
  = tau_ext_hat / tau_cmd`` (what the RTOB reports): ``N / (c / c_0)`` with
  ``N`` from :func:`~rtobjax.analysis.generic.output_numerators` (the loop's
  closed form, or the state space's); their force
  bandwidth is the -3 dB frequency of Katsura, Matsumoto and Ohnishi (IEEE
  TIE 2006), the least ``w`` with ``|T(jw)|`` 3 dB below ``|T(0)|``;
- the loop broken at the gain ``K`` (``K_p``): with ``c(K) = P + K Q``
  (:func:`rtobjax.analysis.generic.gain_polys`), ``1 + L = c / P``, so ``L(s) =
  K Q(s) / P(s)``, the return ratio of the scalar force error that ``K``
  multiplies (matrix determinant lemma: ``dA/dK`` has rank one). Its gain
  margin is therefore exactly the factor to the next gain at which a pole
  reaches the imaginary axis, ``K * GM = first_unstable_K_p`` where the loop
  is stable at every gain below ``K``.

Method and tolerances: :mod:`rtobjax.numerics.frequency`. Every measure is
NaN at an invalid or unstable point (the margins of an unstable loop, its
bandwidth and its sensitivity peak do not describe a usable design);
``stable`` and ``valid`` say which.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rtobjax.analysis.generic import char_poly, gain_polys_raw, output_numerators, pattern_holds, structural_zeros
from rtobjax.loops.base import Loop
from rtobjax.numerics.frequency import measures
from rtobjax.numerics.fusion import fused
from rtobjax.numerics.polynomial import routh

__all__ = ["frequency_point", "KEYS"]

#: the group's outputs, in order
KEYS = (
    "force_bandwidth",
    "force_peak",
    "force_peak_frequency",
    "estimate_bandwidth",
    "estimate_peak",
    "estimate_peak_frequency",
    "gain_margin",
    "phase_crossover_frequency",
    "phase_margin",
    "gain_crossover_frequency",
    "delay_margin",
    "sensitivity_peak",
    "sensitivity_peak_frequency",
    "stable",
    "valid",
)


def _db(ratio):
    return 20.0 * jnp.log10(ratio)


def frequency_point(p, loop: Loop, closed_form: bool = True) -> dict[str, jnp.ndarray]:
    """The ``frequency`` report of one point (scalar fields) of ``loop``:
    bandwidths and peak frequencies [rad/s], peaks and gain margin [dB],
    phase margin [deg], delay margin [s], sensitivity peak (ratio), and the
    ``stable`` / ``valid`` flags. See the module docstring."""
    valid = loop.valid(p)
    q = jax.tree.map(lambda v: jnp.where(valid, v, 1.0), p)
    # the determinants expand the state space over its static pattern
    valid = valid & pattern_holds(loop, q, closed_form, rows=(0, 1))
    k = getattr(q, loop.gain)
    P0, Q = gain_polys_raw(loop, q, closed_form)
    c = char_poly(loop, q, closed_form) if closed_form and loop.char_poly is not None else P0 + k * Q
    stable = routh(c).stable & valid
    # a structural zero of P (its constant term: an integrator at K = 0) stays 0
    P = structural_zeros(P0, Q, k)
    den = c / c[0]
    nums = output_numerators(loop, q, c, (0, 1), closed_form)
    # every condition's polynomial and every later evaluation reads these:
    # formed once, not once per consuming fusion (rtobjax.numerics.fusion)
    nums, den, P, Q = fused((tuple(nums), den, P, Q))
    (hat, env), m = measures(nums, den, P, Q, k)
    vals = {
        "force_bandwidth": env.bandwidth,
        "force_peak": _db(env.peak),
        "force_peak_frequency": env.peak_frequency,
        "estimate_bandwidth": hat.bandwidth,
        "estimate_peak": _db(hat.peak),
        "estimate_peak_frequency": hat.peak_frequency,
        "gain_margin": _db(m.gain_margin),
        "phase_crossover_frequency": m.phase_crossover_frequency,
        "phase_margin": m.phase_margin,
        "gain_crossover_frequency": m.gain_crossover_frequency,
        "delay_margin": m.delay_margin,
        "sensitivity_peak": m.sensitivity_peak,
        "sensitivity_peak_frequency": m.sensitivity_peak_frequency,
    }
    out = {key: jnp.where(stable, v, jnp.nan) for key, v in vals.items()}
    out["stable"] = stable
    out["valid"] = valid
    return out
