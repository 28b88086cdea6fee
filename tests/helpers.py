"""Shared tolerances and reference helpers for the test-suite.

Tolerances (float64, eps = 2.2e-16):

- ``RTOL_COEF = 1e-12``: closed-form polynomial coefficients against a sympy
  evaluation of det(sI - A); both are sums of a few products, so agreement to
  ~1e3 eps is expected.
- ``RTOL_ROOT = 1e-9``: a pole against numpy's ``np.roots`` / ``eigvals``
  (relative to the pole's modulus); LAPACK's own error on companion matrices
  whose roots span 1e-3..1e6 is ~1e-12, so this leaves room for both.
- ``RTOL_TRAJ = 1e-8``: linear trajectories against an expm/lsim reference.
"""

import contextlib
import io

import numpy as np

RTOL_COEF = 1e-12
RTOL_ROOT = 1e-9
RTOL_TRAJ = 1e-8


def log_uniform(rng: np.random.Generator, lo: float, hi: float, n: int) -> np.ndarray:
    """``n`` samples log-uniform on [lo, hi]."""
    return 10.0 ** rng.uniform(np.log10(lo), np.log10(hi), n)


def match_roots(got: np.ndarray, ref: np.ndarray, scale: float | None = None) -> float:
    """Largest distance from each reference root to its nearest computed root
    (order-free comparison), relative to the root's own modulus or, if
    ``scale`` is given, to ``scale`` (a norm-wise measure)."""
    got = np.asarray(got).ravel()
    return max(
        float(np.min(np.abs(got - r)) / (scale if scale is not None else max(abs(r), 1e-300)))
        for r in np.asarray(ref).ravel()
    )


def rel_root_error(got: np.ndarray, ref: np.ndarray) -> float:
    """Largest relative error of ``got`` against ``ref`` after pairing them one
    to one (greedy: each reference root, largest modulus first, takes its
    nearest unused computed root), relative to the reference root's modulus.
    A one-to-one pairing catches a solver that returns a double root for two
    distinct ones, which nearest-neighbour matching would not."""
    got = list(np.asarray(got, complex).ravel())
    ref = np.asarray(ref, complex).ravel()
    worst = 0.0
    for r in ref[np.argsort(-np.abs(ref))]:
        k = int(np.argmin([abs(g - r) for g in got]))
        worst = max(worst, abs(got.pop(k) - r) / max(abs(r), 1e-300))
    return worst


def run_cli(*args):
    """``rtobjax ARGS`` in-process: (exit code, stdout, stderr)."""
    from rtobjax.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rv = main(list(args))
            code = rv if isinstance(rv, int) else 0
        except SystemExit as e:
            code = e.code or 0
    return code, out.getvalue(), err.getvalue()


def one_line_error(code, err, *needles):
    """Assert exit 2 and a single ``rtobjax: error: ...`` line holding every
    needle; returns the line."""
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtobjax: error: "), err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]
