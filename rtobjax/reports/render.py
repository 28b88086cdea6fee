"""Figures rendered in worker processes while the caller goes on computing.

Drawing and encoding a multi-panel PNG is single-threaded Python
(matplotlib's layout, ticks and Agg): the paper job's 22 stability and
performance figures take about 2 s each on one core (BENCHMARKS.md). A
:class:`Renderer` hands each figure to a pool of ``spawn`` processes (not
``fork``: the caller has JAX's threads running) and the caller keeps its own
core for the next stage (the paper job's time-domain simulations).

A job is a picklable ``(function, args, stem)``: ``function(*args)`` returns a
:class:`matplotlib.figure.Figure`, written to ``stem.png`` (and ``stem.pdf``
with ``pdf``) by :func:`rtobjax.reports.plots.save`. Functions must be
importable at module level (the workers import them by name). With one
worker, or one job, the figures are drawn in the calling process, in order,
when :meth:`Renderer.wait` is called: the same code, so the same files.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

__all__ = ["Renderer", "default_workers", "render_one"]

Job = tuple[Callable, tuple, Path]


def default_workers() -> int:
    """Worker processes: one per core this process may use
    (:func:`rtobjax.simulation.simulate.default_workers`), at most 4 (each
    worker first imports rtobjax and matplotlib: seconds and ~200 MB,
    BENCHMARKS.md)."""
    from rtobjax.simulation.simulate import default_workers as cores

    return min(cores(), 4)


def render_one(fn: Callable, args: tuple, stem: Path, pdf: bool = False) -> str:
    """Draw ``fn(*args)`` and write ``stem.png`` (and ``stem.pdf``), each
    whole or not at all (:func:`rtobjax.atomic.atomic_output`: an
    interrupted job leaves no truncated figure); returns the PNG's file name."""
    from rtobjax.atomic import atomic_output
    from rtobjax.reports.plots import save

    stem = Path(stem)
    fig = fn(*args)
    if pdf:
        with atomic_output(str(stem) + ".png") as tmp:
            fig.savefig(tmp, dpi=fig.dpi)
        with atomic_output(str(stem) + ".pdf") as tmp:
            save(fig, tmp)
    else:
        with atomic_output(str(stem) + ".png") as tmp:
            save(fig, tmp)
    return stem.name + ".png"


class Renderer:
    """Start ``jobs`` now (in ``workers`` processes, default
    :func:`default_workers`); :meth:`wait` collects them. Use as a context
    manager: leaving it early (an error in the caller's own stage) cancels the
    jobs not yet started and stops the workers."""

    def __init__(self, jobs: Sequence[Job], pdf: bool = False, workers: int | None = None):
        self.jobs = list(jobs)
        self.pdf = pdf
        workers = default_workers() if workers is None else workers
        self._pool = None
        self._futs = []
        if workers > 1 and len(self.jobs) > 1:
            try:
                self._pool = ProcessPoolExecutor(
                    min(workers, len(self.jobs)), mp_context=multiprocessing.get_context("spawn")
                )
                self._futs = [self._pool.submit(render_one, fn, args, stem, pdf) for fn, args, stem in self.jobs]
            except (OSError, ImportError, NotImplementedError):  # no process pool here (no sem_open, ...)
                self.close()

    def wait(self, progress: Callable[[int, int], None] | None = None) -> list[str]:
        """Every job's PNG name, in job order; ``progress(done, total)`` after
        each. A job's exception is raised here (the others still finish); the
        jobs of a worker that died are drawn in this process."""
        n = len(self.jobs)
        if self._pool is None:
            names = []
            for fn, args, stem in self.jobs:
                names.append(render_one(fn, args, stem, self.pdf))
                if progress:
                    progress(len(names), n)
            return names
        for done, _f in enumerate(as_completed(self._futs), 1):
            if progress:
                progress(done, n)
        names = []
        for f, (fn, args, stem) in zip(self._futs, self.jobs, strict=True):
            try:
                names.append(f.result())
            except BrokenProcessPool:  # a worker died (killed, out of memory): draw it here
                names.append(render_one(fn, args, stem, self.pdf))
        return names

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
