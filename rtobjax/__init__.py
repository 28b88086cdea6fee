"""rtobjax: stability atlases of RTOB/DOB force controllers, in JAX.

Importing rtobjax turns on JAX's 64-bit mode (``jax_enable_x64``): stability
verdicts near the boundary need float64, and it is the default everywhere.
"""

import jax

jax.config.update("jax_enable_x64", True)

from .model import CharPoly, char_poly, char_poly_kp, numerator, state_space  # noqa: E402
from .params import FIELDS, PRESETS, UNITS, Params, validate  # noqa: E402
from .stability import (  # noqa: E402
    MARGINAL_RTOL,
    METRICS,
    analyze,
    analyze_point,
    max_stable_K_p,
    minimum_phase,
    poles,
    routh,
    routh_stable,
)

__version__ = "0.1.0"

from .atlas import Atlas, open_atlas  # noqa: E402
from .engine import evaluate  # noqa: E402
from .errors import InputError  # noqa: E402
from .store import run_sweep, sweep  # noqa: E402
from .sweepspec import SweepSpec, load_sweep, parse_sweep  # noqa: E402

__all__ = [
    "Atlas",
    "CharPoly",
    "InputError",
    "SweepSpec",
    "evaluate",
    "load_sweep",
    "open_atlas",
    "parse_sweep",
    "run_sweep",
    "sweep",
    "FIELDS",
    "MARGINAL_RTOL",
    "METRICS",
    "PRESETS",
    "Params",
    "UNITS",
    "analyze",
    "analyze_point",
    "char_poly",
    "char_poly_kp",
    "max_stable_K_p",
    "minimum_phase",
    "numerator",
    "poles",
    "routh",
    "routh_stable",
    "state_space",
    "validate",
    "__version__",
]
