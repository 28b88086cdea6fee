"""The ``frequency`` metric group: how good a stable design is. Force
bandwidth and peak of ``tau_env / tau_cmd`` and of ``tau_ext_hat /
tau_cmd``, gain, phase and delay margins of the force loop broken at the
loop's gain, and the sensitivity peak (:mod:`rtobjax.analysis.frequency_report`;
exact methods, :mod:`rtobjax.numerics.frequency`). Any loop.

Every measure is NaN where the point is invalid or its loop unstable
(``stable`` says which); a margin without a crossover is ``inf`` and its
crossover frequency NaN (as python-control's ``stability_margins``).
"""

from __future__ import annotations

from rtobjax.metrics.groups import MetricGroup
from rtobjax.metrics.registry import Metric
from rtobjax.metrics.stability import METRICS as _STABILITY

__all__ = ["FREQUENCY", "METRICS", "DB"]

#: decibels of an amplitude ratio, 20 log10(ratio), in UDUNITS' spelling
DB = "0.05 lg(re 1)"

_G = "frequency"
_FLAGS = tuple(m for m in _STABILITY if m.name in ("stable", "valid"))

METRICS: tuple[Metric, ...] = (
    Metric("force_bandwidth", "float", "rad s-1", "force bandwidth: -3 dB frequency of tau_env/tau_cmd", _G),
    Metric("force_peak", "float", DB, "peak gain of tau_env/tau_cmd", _G),
    Metric("force_peak_frequency", "float", "rad s-1", "frequency of the peak gain of tau_env/tau_cmd", _G),
    Metric("estimate_bandwidth", "float", "rad s-1", "-3 dB frequency of tau_ext_hat/tau_cmd", _G),
    Metric("estimate_peak", "float", DB, "peak gain of tau_ext_hat/tau_cmd", _G),
    Metric("estimate_peak_frequency", "float", "rad s-1", "frequency of the peak gain of tau_ext_hat/tau_cmd", _G),
    Metric("gain_margin", "float", DB, "gain margin of the force loop broken at the gain (upper)", _G, -1),
    Metric("phase_crossover_frequency", "float", "rad s-1", "frequency where the loop's phase is -180 deg", _G),
    Metric("phase_margin", "float", "degree", "phase margin of the force loop broken at the gain", _G, -1),
    Metric("gain_crossover_frequency", "float", "rad s-1", "frequency where the loop's gain is 1", _G),
    Metric("delay_margin", "float", "s", "least loop delay that puts a pole on the imaginary axis", _G),
    Metric("sensitivity_peak", "float", "1", "sensitivity peak Ms = max |1/(1+L)|", _G),
    Metric("sensitivity_peak_frequency", "float", "rad s-1", "frequency of the sensitivity peak", _G),
) + _FLAGS


def _frequency(loop, p, extra):
    from rtobjax.analysis.frequency_report import frequency_point

    return frequency_point(p, loop)


FREQUENCY = MetricGroup(
    _G,
    METRICS,
    _frequency,
    description="force bandwidth, peak gains, gain/phase/delay margins and sensitivity peak of stable points",
)
