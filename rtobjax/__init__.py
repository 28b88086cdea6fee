"""rtobjax: stability atlases of observer-based force controllers, in JAX.

Layers (one concept per module): :mod:`rtobjax.numerics` (model-independent
polynomial, root and matrix-exponential kernels), :mod:`rtobjax.loops`
(the :class:`Loop` seam and the built-in loops), :mod:`rtobjax.analysis`
(stability of any loop), :mod:`rtobjax.simulation` (time domain, sampled
data, nonlinear), :mod:`rtobjax.metrics` (metric groups and the one metric
registry), :mod:`rtobjax.sweeping` (sweep files, engine, journal, atlas),
:mod:`rtobjax.reports` (plots, the paper study, guidelines) and
:mod:`rtobjax.cli`.

Importing rtobjax turns on JAX's 64-bit mode (``jax_enable_x64``): stability
verdicts near the boundary need float64, and it is the default everywhere.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from rtobjax.analysis import analyze, analyze_point, frequency, poles, routh_point, zeros  # noqa: E402
from rtobjax.errors import InputError  # noqa: E402
from rtobjax.interop import ControlSystems, to_control  # noqa: E402
from rtobjax.loops import LOOPS, RIGID, Field, Loop, closed_loop, get_loop  # noqa: E402
from rtobjax.loops.rigid.model import CharPoly, char_poly, char_poly_kp, numerator, state_space  # noqa: E402
from rtobjax.loops.rigid.params import FIELDS, PRESETS, UNITS, Params, validate  # noqa: E402
from rtobjax.loops.rigid.stability import (  # noqa: E402
    MARGINAL_RTOL,
    METRICS,
    first_unstable_K_p,
    max_stable_K_p,
    minimum_phase,
    routh,
    routh_stable,
)
from rtobjax.metrics import GROUPS, Metric  # noqa: E402
from rtobjax.metrics import METRICS as METRIC_REGISTRY  # noqa: E402
from rtobjax.simulation.nonlinear import Nonlinear  # noqa: E402
from rtobjax.simulation.simulate import Command, simulate, time_metrics  # noqa: E402
from rtobjax.sweeping.atlas import Atlas, open_atlas  # noqa: E402
from rtobjax.sweeping.engine import evaluate  # noqa: E402
from rtobjax.sweeping.labelled import SweepResult  # noqa: E402
from rtobjax.sweeping.spec import SweepSpec, load_sweep, parse_sweep  # noqa: E402
from rtobjax.sweeping.store import run_sweep, sweep  # noqa: E402
from rtobjax.tuning import TuneResult, TuneSpec, load_tune, parse_tune, tune  # noqa: E402

__all__ = [
    "Atlas",
    "CharPoly",
    "Command",
    "ControlSystems",
    "FIELDS",
    "Field",
    "GROUPS",
    "InputError",
    "LOOPS",
    "Loop",
    "MARGINAL_RTOL",
    "METRICS",
    "METRIC_REGISTRY",
    "Metric",
    "Nonlinear",
    "PRESETS",
    "Params",
    "RIGID",
    "SweepResult",
    "SweepSpec",
    "TuneResult",
    "TuneSpec",
    "UNITS",
    "analyze",
    "analyze_point",
    "char_poly",
    "char_poly_kp",
    "closed_loop",
    "evaluate",
    "first_unstable_K_p",
    "frequency",
    "get_loop",
    "load_sweep",
    "load_tune",
    "max_stable_K_p",
    "minimum_phase",
    "numerator",
    "open_atlas",
    "parse_sweep",
    "parse_tune",
    "poles",
    "routh",
    "routh_point",
    "routh_stable",
    "run_sweep",
    "simulate",
    "state_space",
    "sweep",
    "time_metrics",
    "to_control",
    "tune",
    "validate",
    "zeros",
    "__version__",
]
