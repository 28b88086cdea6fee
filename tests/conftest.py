"""Test configuration: 64-bit floats everywhere, a non-interactive matplotlib,
and one JAX persistent compilation cache for the whole run.

The cache (a fresh temporary folder per run unless ``JAX_COMPILATION_CACHE_DIR``
is set) is shared with the subprocesses the CLI tests start, through the
environment, so a kernel that several tests or child processes compile is
compiled once. It changes what is compiled when, never what is computed: XLA
keys each entry by the program, the compile options and the jax version."""

import os
import tempfile

os.environ.setdefault("MPLBACKEND", "Agg")
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # (a setdefault would create a folder every run)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="rtobjax-test-jax-cache-")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
