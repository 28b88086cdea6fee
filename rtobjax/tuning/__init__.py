"""Design by gradient: :func:`tune` finds the best design variables (any loop
fields) for a list of cases, the worst case over them, under constraints on
any metrics (:mod:`rtobjax.tuning.spec` for the file, :mod:`.problem` for the
merit, :mod:`.optimize` for the method, :mod:`.run` for the result)."""

from rtobjax.tuning.run import TuneResult, tune
from rtobjax.tuning.spec import Constraint, TuneSpec, Variable, load_tune, parse_tune

__all__ = ["Constraint", "TuneResult", "TuneSpec", "Variable", "load_tune", "parse_tune", "tune"]
