"""``rtobjax bench tune``: wall time of ``rtobjax.tune`` on each shipped tune
file (``tunes/*.toml``, compilation included, as a user runs it) against the
dense-grid search of the same problem in the same run: the sweep engine on a
400 x 400 grid of the plane of the first two design variables, every case,
the other variables held at the tuned design (a 3-variable problem's full
400^3 grid would take hours), and a refinement around the tuned design.
The objectives are reported side by side: the tuned one must equal or beat
the grid's and lie within 1 % of the refinement's."""

from __future__ import annotations

import time
from pathlib import Path

from rtobjax.bench import machine

TUNES = Path(__file__).resolve().parents[2] / "tunes"


def run(quick: bool = False) -> str:
    from rtobjax.tuning import load_tune, tune
    from rtobjax.tuning.grid import grid_search

    files = sorted(TUNES.glob("*.toml"))
    n_grid = 100 if quick else 400
    rows = []
    # --quick: the rigid example only (the generic loops' kernels take minutes to compile)
    for f in [TUNES / "paper_robust.toml"] if quick else files:
        spec = load_tune(f)
        t0 = time.perf_counter()
        res = tune(spec, starts=64 if quick else None)
        t_tune = time.perf_counter() - t0
        shown = [v.name for v in spec.variables[:2]]
        at = {k: v for k, v in res.design.items() if k not in shown}
        g = grid_search(spec, {k: n_grid for k in shown}, at=at)
        # the refinement: 21 points per variable over +-2 % around the tuned design, every variable
        fine = grid_search(spec, 21, ranges={k: (v / 1.02, v * 1.02) for k, v in res.design.items()})
        rows.append((f.name, spec.loop.name, len(spec.variables), len(spec.cases), res.starts, t_tune, res.objective,
                     g.seconds, g.best_objective, fine.best_objective))  # fmt: skip
    out = [
        "## tune: multi-start gradient design vs the dense grid" + (" (--quick: not representative)" if quick else ""),
        "",
        f"machine: {machine()}; command: `rtobjax bench tune`; wall times include compilation",
        f"(grid: {n_grid} x {n_grid} over the first two design variables, the others at the tuned design).",
        "",
        "Refinement: 21 points per design variable over +-2 % around the tuned design (all variables).",
        "",
        "| tune file | loop | variables | cases | starts | tune [s] | tuned objective | grid [s] | grid's best "
        "| refinement's best |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, loop, d, c, n, tt, ob, tg, gb, fb in rows:
        out.append(f"| {name} | {loop} | {d} | {c} | {n} | {tt:.1f} | {ob:.7g} | {tg:.1f} | {gb:.7g} | {fb:.7g} |")
    return "\n".join(out) + "\n"
