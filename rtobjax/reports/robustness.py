"""Design guidelines under uncertain parameters, from atlases with the
``robust`` group (:mod:`rtobjax.metrics.robust`).

Per g_d x g_r plane (a slice of the other axes):

- the **robust region by probability**: points whose ``stable_probability``
  is at least ``min_probability`` (default 0.99); the best point by
  probability maximises the Wilson interval's lower end
  (``stable_probability_lower``: the design whose stability is best
  *established* by the samples), ties broken by the larger certified
  ``robust_margin`` and then the more negative ``worst_spectral_abscissa``;
- the **robust region by certified margin**: points whose ``robust_margin``
  (the certificate's lower bound) is at least ``min_margin`` (default 1: the
  whole uncertainty box is proven stable); the best point by margin
  maximises ``robust_margin``, ties (points certified up to the searched
  cap) broken by the more negative ``worst_spectral_abscissa``.

Both regions are split by the bands of rho = g_d/g_r of
:mod:`rtobjax.reports.guidelines`.
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["UncertainSlice", "uncertain_slices", "available", "METRICS", "DEFAULTS"]

METRICS = (
    "stable_probability",
    "stable_probability_lower",
    "stable_probability_upper",
    "worst_spectral_abscissa",
    "robust_margin",
    "robust_margin_upper",
)
DEFAULTS = {"min_probability": 0.99, "min_margin": 1.0}


def available(metrics) -> bool:
    return all(m in metrics for m in METRICS)


@dataclass
class UncertainSlice:
    """One plane: its fixed values, the ``[uncertainty]`` table of the sweep,
    the two regions (fraction of the valid plane, per band) and their best
    points (dicts of g_d, g_r and the robust metrics there; None if empty)."""

    atlas: str
    params: dict[str, float]
    uncertainty: dict[str, Any]
    n_points: int
    probability_fraction: float
    probability_bands: list[dict[str, Any]]
    best_by_probability: dict[str, Any] | None
    margin_fraction: float
    margin_bands: list[dict[str, Any]]
    best_by_margin: dict[str, Any] | None
    margin_gap_median: float | None
    margin_gap_max: float | None

    def to_dict(self) -> dict:
        return asdict(self)


def _uncertainty_table(atlas) -> dict:
    try:
        return dict(tomllib.loads(atlas.attrs.get("sweep_text", "")).get("uncertainty", {}))
    except tomllib.TOMLDecodeError:  # pragma: no cover - the atlas was written from a parsed sweep
        return {}


def _point(pl, i, j, g_d, g_r):
    out = {"g_d": float(g_d[i]), "g_r": float(g_r[j])}
    for m in METRICS:
        out[m] = float(pl[m][i, j])
    out.update({k: float(pl[k][i, j]) for k in pl if k.startswith("worst_") and k not in out})
    return out


def _best(pl, mask, keys, g_d, g_r):
    """The point of ``mask`` maximising ``keys`` lexicographically (each a
    2-D array, larger is better)."""
    if not mask.any():
        return None
    cand = np.argwhere(mask)
    order = np.lexsort(tuple(-np.nan_to_num(k[mask], nan=-np.inf) for k in reversed(keys)))
    i, j = cand[order[0]]
    return _point(pl, i, j, g_d, g_r)


def uncertain_slices(atlas, min_probability: float = 0.99, min_margin: float = 1.0) -> list[UncertainSlice]:
    """An :class:`UncertainSlice` per g_d x g_r plane of ``atlas`` (empty when
    the atlas lacks the robust group)."""
    from rtobjax.reports.guidelines import _band_masks, _planes, _ratio_grid

    have = set(atlas.metrics)
    if not available(have):
        return []
    worst = [m for m in have if m.startswith("worst_") and m != "worst_spectral_abscissa"]
    want = list(METRICS) + sorted(worst) + [m for m in ("valid",) if m in have]
    g_d = np.asarray(atlas.axes["g_d"], dtype=np.float64)
    g_r = np.asarray(atlas.axes["g_r"], dtype=np.float64)
    bands = _band_masks(_ratio_grid(g_d, g_r))
    table = _uncertainty_table(atlas)
    out = []
    for idx, pl in _planes(atlas, want):
        params = {k: float(v) for k, v in atlas.fixed.items()}
        for d, i in idx.items():
            params[d] = float(atlas.axes[d][i])
        valid = pl.get("valid", np.ones(pl["stable_probability"].shape, bool)) & np.isfinite(pl["stable_probability"])
        n = int(valid.sum())
        by_p = valid & (pl["stable_probability"] >= min_probability)
        by_m = valid & (pl["robust_margin"] >= min_margin)

        def band_rows(mask, valid=valid):
            rows = []
            for name, lo, hi, bm in bands:
                nb = int((bm & valid).sum())
                rows.append({"name": name, "lo": lo, "hi": hi, "n_points": nb,
                             "fraction": float((mask & bm).sum() / nb) if nb else None})  # fmt: skip
            return rows

        neg_sa = -pl["worst_spectral_abscissa"]
        lo, up = pl["robust_margin"], pl["robust_margin_upper"]
        fin = valid & np.isfinite(up) & (up > 0)
        gaps = (up[fin] - lo[fin]) / up[fin]
        out.append(
            UncertainSlice(
                atlas=atlas.path,
                params=params,
                uncertainty=table,
                n_points=n,
                probability_fraction=float(by_p.sum() / max(n, 1)),
                probability_bands=band_rows(by_p),
                best_by_probability=_best(pl, by_p, [pl["stable_probability_lower"], lo, neg_sa], g_d, g_r),
                margin_fraction=float(by_m.sum() / max(n, 1)),
                margin_bands=band_rows(by_m),
                best_by_margin=_best(pl, by_m, [lo, neg_sa], g_d, g_r),
                margin_gap_median=float(np.median(gaps)) if gaps.size else None,
                margin_gap_max=float(gaps.max()) if gaps.size else None,
            )
        )
    return out
