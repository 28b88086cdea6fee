"""Design guidelines from stability atlases, and the paper's claims checked.

Pure functions from open :class:`~rtobjax.atlas.Atlas` objects (they only
read them) to a :class:`Guidelines` dataclass, which renders as Markdown
(:func:`to_markdown`) or as a JSON-ready dict (:meth:`Guidelines.to_dict`).
:func:`guidelines_markdown` also accepts file paths and opens them read-only;
it is what ``rtobjax paper`` appends to REPORT.md. Nothing here writes files.

Vocabulary
----------
*Plane*: the ``g_d x g_r`` grid (every atlas needs both axes). *Slice*: one
point of the atlas's other axes (J, K_p, J_n, ...), i.e. one plane.
*Uncertain* parameters are those a designer does not choose and may not know:
the environment (``K_env``, ``B``) and the nominal-model mismatch (``J_n``,
``K_tn``, ``B_n``). Every other parameter (``J``, ``K_t``, ``K_p``, ``T_s``,
...) is a *design* parameter; slices with equal design values (12 significant
digits) form one *design case*, across atlases too. A point is *stable* by the
atlas's ``stable`` metric (full Routh-Hurwitz) and *paper-stable* by
``stable_paper`` (the paper's f1 > 0); only ``valid`` points are counted.

Bands of the ratio rho = g_d / g_r (:data:`BANDS`)
--------------------------------------------------
``g_d << g_r``: rho < 1/3; ``g_d ~ g_r``: 1/3 <= rho <= 3; ``g_d >> g_r``:
rho > 3. A factor of 3 (about half a decade) is where two first-order
corners stop interacting much: the lag of the slower filter at the faster
corner is atan(3) = 72 deg, within 18 deg of its asymptote. On the paper
sweeps (10..1e4 rad/s, log-spaced) each side band holds ~1/3 of the plane,
so band fractions are well populated. Fractions are per band (stable points
in the band / points in the band), so unequal band areas do not bias them.

Per-slice results (:class:`SliceResult`)
----------------------------------------
Stable fractions (paper and true) of the plane and of each band, the
points the paper calls stable that are not; ``best_margin``: the stable,
non-marginal point with the most negative ``spectral_abscissa``;
``best_K_p``: the stable point with the largest ``max_stable_K_p`` (ties,
e.g. ``inf``, broken by the more negative spectral abscissa; ``n_ties`` and
the ties' ratio range reported); ``recommended``: the point with the most
negative spectral abscissa among the stable, non-marginal points meeting the
requirement ``first_unstable_K_p >= kp_factor * K_p`` (default 2: K_p may
double from the design's value, a 6 dB gain margin, before the first loss of
stability; atlases written before ``first_unstable_K_p`` existed use
``max_stable_K_p``, exact only where the stable K_p set is an interval)
and, when the atlas has a bandwidth metric and ``min_bandwidth`` is given, ``bandwidth >= min_bandwidth``, and, when
``max_cutoff`` is given (a sample-rate limit), ``g_d, g_r <= max_cutoff``.
``stable_ratio_range`` / ``unstable_ratio_range``: the rho spanned by the
stable / unstable points (a ratio rule such as "stable iff rho < 1/4" shows
as disjoint ranges). Points on the grid's edge are flagged (``grid_edge``): the optimum may lie
beyond the swept range.

Robust regions (:class:`RobustResult`)
--------------------------------------
Per design case, the intersection of the stable sets over every uncertain
case (each environment and mismatch value, across all atlases holding that
design case); all must share the g_d and g_r grids (else ``InputError``).
``best``: robust point minimising the worst-case spectral abscissa;
``recommended``: the same among points meeting the requirement in every case.

Claims and verdict rules (:func:`check_claims`)
-----------------------------------------------
Verdicts: ``supported``, ``partly supported``, ``contradicted``,
``not testable with this atlas``. Counts are of grid points, compared exactly.

1. *Stability regions shrink as K_p rises.* Pairs of slices differing only in
   K_p (adjacent K_p axis values, same atlas): the true stable count falls
   (shrink), rises (grow) or is equal. Supported: >= 1 shrink and no grow;
   partly supported: both shrinks and grows; contradicted: no shrink; not
   testable: no atlas sweeps K_p.
2. *A higher inertia is less stable.* The same rule over the J axis.
3. *Soft environment (K_env <= 31.6 N m/rad): choose g_d << g_r.*
   Informative slices: soft ones with 0 < stable fraction < 1. A slice agrees
   on (a) if no other band has a larger stable fraction than ``g_d << g_r``,
   and on (b) if its ``best_margin`` point lies in that band
   (only (a) when the atlas has no spectral abscissa). Supported: every
   informative slice agrees on all; contradicted: none agrees on any;
   partly supported: otherwise; not testable: no informative slice.
4. *Stiff environment (K_env >= 316 N m/rad): keep g_d ~ g_r.* Rule 3 with
   the ``g_d ~ g_r`` band. (31.6 and 316 are the geometric means of the
   paper's 10/100 and 100/1000; its "medium" 100 is in neither class.)
5. *Equal cut-offs are not always stable.* Diagonal points
   (|g_d/g_r - 1| <= 1e-9). Supported: some are unstable and not marginal;
   contradicted: all stable; not testable: no diagonal points.
6. *f1 > 0 implies stability.* Counterexamples: paper-stable, unstable, not
   marginal. Contradicted: >= 1; supported: none among >= 1 paper-stable
   points; not testable: no ``stable_paper`` metric or no paper-stable point.
7. *The force bandwidth is bounded by the RTOB cut-off g_r* (the paper and
   its ref. [12]). Stable, non-marginal points with a finite force bandwidth
   (atlases with the ``frequency`` group). Supported: ``force_bandwidth <=
   g_r`` at every one; partly supported: at >= 50 %; contradicted: at
   fewer; not testable: no frequency group. The evidence gives, per slice,
   the median slopes ``d log(bandwidth) / d log(g_r)`` and ``/ d log(g_d)``
   between grid neighbours: how the bandwidth depends on each cut-off.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rtobjax.errors import InputError, safe
from rtobjax.reports import performance, robustness

__all__ = [
    "BANDS",
    "ENV_PARAMS",
    "MISMATCH_PARAMS",
    "SOFT_MAX_K_ENV",
    "STIFF_MIN_K_ENV",
    "VERDICTS",
    "Guidelines",
    "SliceResult",
    "RobustResult",
    "ClaimResult",
    "slice_guidelines",
    "robust_regions",
    "check_claims",
    "guidelines",
    "to_markdown",
    "guidelines_markdown",
]

#: (name, lower, upper, lower inclusive, upper inclusive) of rho = g_d / g_r.
BANDS: tuple[tuple[str, float, float, bool, bool], ...] = (
    ("g_d << g_r", 0.0, 1.0 / 3.0, False, False),
    ("g_d ~ g_r", 1.0 / 3.0, 3.0, True, True),
    ("g_d >> g_r", 3.0, math.inf, False, False),
)
ENV_PARAMS = ("K_env", "B")
MISMATCH_PARAMS = ("J_n", "K_tn", "B_n")
UNCERTAIN_PARAMS = ENV_PARAMS + MISMATCH_PARAMS
SOFT_MAX_K_ENV = math.sqrt(10.0 * 100.0)
STIFF_MIN_K_ENV = math.sqrt(100.0 * 1000.0)
SUPPORTED, PARTLY, CONTRADICTED, NOT_TESTABLE = (
    "supported",
    "partly supported",
    "contradicted",
    "not testable with this atlas",
)
VERDICTS = (SUPPORTED, PARTLY, CONTRADICTED, NOT_TESTABLE)
DIAG_RTOL = 1e-9
_FREQ = ("g_d", "g_r")


# ----------------------------------------------------------------------------- data


@dataclass
class SliceResult:
    """Guidelines for one g_d x g_r plane. Points are dicts ``{g_d, g_r, ratio,
    spectral_abscissa, max_stable_K_p[, bandwidth]}``; ``None`` where no point
    qualifies or the atlas lacks the metric."""

    atlas: str
    index: dict[str, int]
    params: dict[str, float]
    n_points: int
    stable_fraction: float
    stable_fraction_paper: float | None
    paper_false_stable: int | None
    paper_false_stable_fraction: float | None
    bands: list[dict[str, Any]]
    best_margin: dict[str, Any] | None
    best_K_p: dict[str, Any] | None
    recommended: dict[str, Any] | None
    requirement: str
    n_candidates: int
    inconsistent_max_stable_K_p: int = 0
    #: with the frequency group: best force bandwidth under margins, Pareto front
    #: (rtobjax.reports.performance.plane_performance)
    performance: dict[str, Any] | None = None
    stable_ratio_range: list[float] | None = None
    unstable_ratio_range: list[float] | None = None
    # planes kept for the robust and claim passes (not serialised)
    _stable: np.ndarray = field(default=None, repr=False)
    _paper: np.ndarray | None = field(default=None, repr=False)
    _sa: np.ndarray | None = field(default=None, repr=False)
    _mk: np.ndarray | None = field(default=None, repr=False)
    _meets: np.ndarray | None = field(default=None, repr=False)
    _marginal: np.ndarray | None = field(default=None, repr=False)
    _valid: np.ndarray | None = field(default=None, repr=False)
    _g_d: np.ndarray | None = field(default=None, repr=False)
    _g_r: np.ndarray | None = field(default=None, repr=False)
    _bw: np.ndarray | None = field(default=None, repr=False)

    def design_key(self) -> tuple:
        return tuple(sorted((k, _key(v)) for k, v in self.params.items() if k not in UNCERTAIN_PARAMS))

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if not k.startswith("_")}


@dataclass
class RobustResult:
    """Intersection of the stable sets of one design case over its uncertain cases."""

    design: dict[str, float]
    cases: list[dict[str, Any]]
    n_points: int
    stable_count: int
    stable_fraction: float
    bands: list[dict[str, Any]]
    g_d_range: list[float] | None
    g_r_range: list[float] | None
    best: dict[str, Any] | None
    recommended: dict[str, Any] | None
    requirement: str
    region: np.ndarray = field(default=None, repr=False)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("region")
        return d


@dataclass
class ClaimResult:
    id: str
    claim: str
    verdict: str
    rule: str
    summary: str
    evidence: dict[str, Any]

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Guidelines:
    atlases: list[dict[str, Any]]
    options: dict[str, Any]
    slices: list[SliceResult]
    robust: list[RobustResult]
    claims: list[ClaimResult]
    #: atlases with the robust group: regions under the [uncertainty] table
    #: (rtobjax.reports.robustness)
    uncertain: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return _jsonable(
            {
                "schema": "rtobjax-guidelines/1",
                "atlases": self.atlases,
                "options": self.options,
                "bands": [{"name": n, "lo": lo, "hi": hi} for n, lo, hi, _, _ in BANDS],
                "slices": [s.to_dict() for s in self.slices],
                "robust": [r.to_dict() for r in self.robust],
                "claims": [c.to_dict() for c in self.claims],
                "uncertain": [u.to_dict() for u in self.uncertain],
            }
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, allow_nan=False)


def _jsonable(x):
    """inf -> "inf" strings, NaN -> None, numpy scalars -> Python."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        x = float(x)
        if math.isnan(x):
            return None
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return x
    return x


def _key(v: float) -> float:
    return float(f"{float(v):.12g}")


# ----------------------------------------------------------------------------- reading


def _check_atlas(atlas) -> None:
    missing = [a for a in _FREQ if a not in atlas.axes]
    if missing:
        raise InputError(
            f"{atlas.path}: no {' and '.join(missing)} axis (axes: {', '.join(atlas.axes) or 'none'}); "
            "guidelines need the g_d x g_r plane"
        )
    if "stable" not in atlas.metrics:
        raise InputError(f"{atlas.path}: no 'stable' metric (has {', '.join(atlas.metrics)})")


def _bandwidth_metric(atlas, name: str | None) -> str | None:
    if name is not None:
        if name not in atlas.metrics:
            raise InputError(f"{atlas.path}: no bandwidth metric {name!r} (has {', '.join(atlas.metrics)})")
        return name
    cands = [m for m in atlas.metrics if "bandwidth" in m.lower() and atlas.kind(m) != "bool"]
    return cands[0] if cands else None


def _planes(atlas, metrics: list[str]):
    """Yield ``(index, {metric: 2-D (g_d, g_r) array})`` per slice."""
    dims = atlas.dims
    others = [d for d in dims if d not in _FREQ]
    transpose = dims.index("g_d") > dims.index("g_r")
    sizes = [len(atlas.axes[d]) for d in others]
    for idx in np.ndindex(*sizes) if sizes else [()]:
        sel = []
        it = iter(idx)
        for d in dims:
            sel.append(slice(None) if d in _FREQ else int(next(it)))
        out = {}
        for m in metrics:
            try:
                v = atlas.dataset(m)[tuple(sel)]
            except InputError:
                raise
            except Exception as e:  # noqa: BLE001 - damaged data is the file's problem
                raise InputError(f"{atlas.path}: cannot read {m!r} ({' '.join(str(e).split())[:120]})") from None
            v = np.asarray(v)
            if transpose:
                v = v.T
            out[m] = v.astype(bool) if atlas.kind(m) == "bool" else v.astype(np.float64)
        yield dict(zip(others, idx, strict=True)), out


# ----------------------------------------------------------------------------- per slice


def _range(x):
    return [float(x.min()), float(x.max())] if x.size else None


def _ratio_grid(g_d, g_r):
    return g_d[:, None] / g_r[None, :]


def _band_masks(ratio):
    out = []
    for name, lo, hi, lo_in, hi_in in BANDS:
        m = (ratio >= lo) if lo_in else (ratio > lo)
        m &= (ratio <= hi) if hi_in else (ratio < hi)
        out.append((name, lo, hi, m))
    return out


def _point(i, j, g_d, g_r, sa, mk, bw=None, extra=None):
    p = {"g_d": float(g_d[i]), "g_r": float(g_r[j]), "ratio": float(g_d[i] / g_r[j])}
    edge = [
        f"{ax}={'min' if k == 0 else 'max'}"
        for ax, k, n in (("g_d", i, g_d.size), ("g_r", j, g_r.size))
        if k in (0, n - 1)
    ]
    p["grid_edge"] = edge
    p["spectral_abscissa"] = None if sa is None else float(sa[i, j])
    p["max_stable_K_p"] = None if mk is None else float(mk[i, j])
    if bw is not None:
        p["bandwidth"] = float(bw[i, j])
    if extra:
        p.update(extra)
    return p


def _argbest(mask, primary, secondary=None):
    """(i, j) minimising ``primary`` over ``mask`` (ties -> smaller secondary,
    then first in C order); None if mask is empty."""
    if not mask.any():
        return None
    flat = np.flatnonzero(mask)
    keys = [np.arange(flat.size)]
    if secondary is not None:
        keys.append(secondary.ravel()[flat])
    keys.append(primary.ravel()[flat])
    k = np.lexsort(keys)[0]
    return np.unravel_index(flat[k], mask.shape)


def _gain_metric(have) -> str | None:
    """The metric the ``kp_factor`` requirement reads: ``first_unstable_K_p``
    (the gain at which raising K_p first loses stability), or, in atlases
    without it, ``max_stable_K_p``."""
    for m in ("first_unstable_K_p", "max_stable_K_p"):
        if m in have:
            return m
    return None


def _requirement_text(kp_factor, gain_metric, bw_metric, min_bandwidth, max_cutoff=None):
    parts = ["stable", "not marginal"]
    if max_cutoff is not None:
        parts.append(f"g_d, g_r <= {max_cutoff:g} rad/s")
    if gain_metric and kp_factor is not None:
        parts.append(f"{gain_metric} >= {kp_factor:g} * K_p")
    if bw_metric and min_bandwidth is not None:
        parts.append(f"{bw_metric} >= {min_bandwidth:g}")
    return ", ".join(parts)


def slice_guidelines(
    atlas,
    *,
    kp_factor: float = 2.0,
    min_bandwidth: float | None = None,
    bandwidth_metric: str | None = None,
    max_cutoff: float | None = None,
    margins: dict[str, float] | None = None,
) -> list[SliceResult]:
    """One :class:`SliceResult` per slice of ``atlas`` (in C order of its
    non-frequency axes). Raises ``InputError`` naming the file when it has no
    g_d/g_r axes or no ``stable`` metric."""
    _check_atlas(atlas)
    have = set(atlas.metrics)
    bw_metric = _bandwidth_metric(atlas, bandwidth_metric)
    want = ["stable"] + [
        m
        for m in ("stable_paper", "spectral_abscissa", "max_stable_K_p", "first_unstable_K_p", "marginal", "valid")
        if m in have
    ]
    if bw_metric:
        want.append(bw_metric)
    perf = performance.available(have)
    if perf:
        want += [m for m in performance.METRICS if m not in want]
    limits = {**performance.DEFAULTS, **(margins or {})}
    gain_metric = _gain_metric(have)
    g_d = np.asarray(atlas.axes["g_d"], dtype=np.float64)
    g_r = np.asarray(atlas.axes["g_r"], dtype=np.float64)
    ratio = _ratio_grid(g_d, g_r)
    bands = _band_masks(ratio)
    req = _requirement_text(kp_factor, gain_metric, bw_metric, min_bandwidth, max_cutoff)
    out = []
    for idx, pl in _planes(atlas, want):
        params = {k: float(v) for k, v in atlas.fixed.items()}
        for d, i in idx.items():
            params[d] = float(atlas.axes[d][i])
        valid = pl.get("valid", np.ones_like(pl["stable"]))
        st = pl["stable"] & valid
        sp = pl["stable_paper"] & valid if "stable_paper" in pl else None
        marg = pl["marginal"] & valid if "marginal" in pl else np.zeros_like(st)
        sa = pl.get("spectral_abscissa")
        mk = pl.get("max_stable_K_p")
        bw = pl.get(bw_metric) if bw_metric else None
        n = int(valid.sum())
        nz = max(n, 1)
        band_rows = []
        for name, lo, hi, m in bands:
            mv = m & valid
            nb = int(mv.sum())
            row = {
                "name": name,
                "lo": lo,
                "hi": hi,
                "n_points": nb,
                "stable_fraction": float((st & mv).sum() / nb) if nb else None,
                "stable_fraction_paper": (float((sp & mv).sum() / nb) if nb else None) if sp is not None else None,
                "best_spectral_abscissa": None,
            }
            if sa is not None and (st & mv).any():
                row["best_spectral_abscissa"] = float(np.min(sa[st & mv]))
            band_rows.append(row)
        good = st & ~marg
        best_margin = None
        if sa is not None:
            ij = _argbest(good, sa)
            if ij is not None:
                best_margin = _point(*ij, g_d, g_r, sa, mk, bw)
        best_kp = None
        if mk is not None and st.any():
            ij = _argbest(st, -mk, sa)
            top = mk[ij]
            ties = st & (mk == top)
            rt = ratio[ties]
            best_kp = _point(
                *ij,
                g_d,
                g_r,
                sa,
                mk,
                bw,
                {"n_ties": int(ties.sum()), "ratio_range": [float(rt.min()), float(rt.max())]},
            )
        meets = good.copy()
        if gain_metric is not None and kp_factor is not None:
            meets &= pl[gain_metric] >= kp_factor * params["K_p"]
        if bw is not None and min_bandwidth is not None:
            meets &= bw >= min_bandwidth
        if max_cutoff is not None:
            meets &= (g_d[:, None] <= max_cutoff) & (g_r[None, :] <= max_cutoff)
        rec = None
        if sa is not None:
            ij = _argbest(meets, sa, None if mk is None else -mk)
            if ij is not None:
                rec = _point(*ij, g_d, g_r, sa, mk, bw)
        pfs = int((sp & ~st).sum()) if sp is not None else None
        bad_mk = int((st & (mk < params["K_p"] * (1 - 1e-9))).sum()) if mk is not None else 0
        out.append(
            SliceResult(
                atlas=atlas.path,
                index={k: int(v) for k, v in idx.items()},
                params=params,
                n_points=n,
                stable_fraction=float(st.sum() / nz),
                stable_fraction_paper=float(sp.sum() / nz) if sp is not None else None,
                paper_false_stable=pfs,
                paper_false_stable_fraction=(float(pfs / sp.sum()) if sp.sum() else None) if sp is not None else None,
                bands=band_rows,
                best_margin=best_margin,
                best_K_p=best_kp,
                recommended=rec,
                requirement=req,
                n_candidates=int(meets.sum()),
                inconsistent_max_stable_K_p=bad_mk,
                performance=performance.plane_performance(pl, good, g_d, g_r, limits) if perf else None,
                stable_ratio_range=_range(ratio[st]),
                unstable_ratio_range=_range(ratio[valid & ~st]),
                _stable=st,
                _paper=sp,
                _sa=sa,
                _mk=mk,
                _meets=meets,
                _marginal=marg,
                _valid=valid,
                _g_d=g_d,
                _g_r=g_r,
                _bw=pl["force_bandwidth"] if perf else None,
            )
        )
    return out


# ----------------------------------------------------------------------------- robust


def _uncertain(params):
    return {k: v for k, v in params.items() if k in UNCERTAIN_PARAMS}


def robust_regions(slices: list[SliceResult]) -> list[RobustResult]:
    """Intersect the stable sets over the uncertain cases of each design case
    (the slices of :func:`slice_guidelines` of one or more atlases). Raises
    ``InputError`` naming the file when slices to intersect have different
    g_d or g_r grids."""
    groups: dict[tuple, list[SliceResult]] = {}
    for s in slices:
        groups.setdefault(s.design_key(), []).append(s)
    out = []
    for key, members in groups.items():
        first = members[0]
        for s in members[1:]:
            for ax, a, b in (("g_d", first._g_d, s._g_d), ("g_r", first._g_r, s._g_r)):
                if a.shape != b.shape or not np.allclose(a, b, rtol=1e-9, atol=0):
                    raise InputError(
                        f"{s.atlas}: {ax} axis ({b.size} points, {b.min():g}..{b.max():g}) differs from "
                        f"{first.atlas}'s ({a.size} points, {a.min():g}..{a.max():g}); robust regions "
                        "intersect atlases on one g_d x g_r grid"
                    )
        g_d, g_r = first._g_d, first._g_r
        region = np.logical_and.reduce([s._stable for s in members])
        valid_all = np.logical_and.reduce([s._valid for s in members])
        meets_all = np.logical_and.reduce([s._meets for s in members]) & region
        have_sa = all(s._sa is not None for s in members)
        have_mk = all(s._mk is not None for s in members)
        worst_sa = np.max([s._sa for s in members], axis=0) if have_sa else None
        worst_mk = np.min([s._mk for s in members], axis=0) if have_mk else None
        not_marg = ~np.logical_or.reduce([s._marginal for s in members])
        ratio = _ratio_grid(g_d, g_r)
        band_rows = []
        for name, lo, hi, m in _band_masks(ratio):
            nb = int((m & valid_all).sum())
            band_rows.append(
                {
                    "name": name,
                    "lo": lo,
                    "hi": hi,
                    "n_points": nb,
                    "stable_fraction": float((region & m).sum() / nb) if nb else None,
                }
            )
        best = rec = None
        if worst_sa is not None:
            extra = {}
            ij = _argbest(region & not_marg, worst_sa, None if worst_mk is None else -worst_mk)
            if ij is not None:
                best = _point(*ij, g_d, g_r, worst_sa, worst_mk, None, extra)
            ij = _argbest(meets_all, worst_sa, None if worst_mk is None else -worst_mk)
            if ij is not None:
                rec = _point(*ij, g_d, g_r, worst_sa, worst_mk)
        n = int(valid_all.sum())
        rows, cols = np.nonzero(region)
        out.append(
            RobustResult(
                design=dict(key),
                cases=[{"atlas": s.atlas, **_uncertain(s.params)} for s in members],
                n_points=n,
                stable_count=int(region.sum()),
                stable_fraction=float(region.sum() / max(n, 1)),
                bands=band_rows,
                g_d_range=[float(g_d[rows.min()]), float(g_d[rows.max()])] if rows.size else None,
                g_r_range=[float(g_r[cols.min()]), float(g_r[cols.max()])] if cols.size else None,
                best=best,
                recommended=rec,
                requirement=first.requirement + " (in every case; worst-case values shown)",
                region=region,
            )
        )
        del have_mk
    return out


# ----------------------------------------------------------------------------- claims


def _monotone_claim(slices, axis, cid, text, paper_axis_word):
    """Claims 1 and 2: stable counts along ``axis`` within one atlas."""
    groups: dict[tuple, list[SliceResult]] = {}
    for s in slices:
        if axis not in s.index:
            continue
        k = (s.atlas,) + tuple(sorted((a, i) for a, i in s.index.items() if a != axis))
        groups.setdefault(k, []).append(s)
    rule = (
        f"pairs of slices differing only in {axis} (adjacent axis values): supported if the true "
        "stable count falls in >= 1 pair and rises in none; partly supported if it falls in some "
        "and rises in others; contradicted if it falls in none"
    )
    seqs, n = [], {"shrink": 0, "grow": 0, "equal": 0}
    np_ = {"shrink": 0, "grow": 0, "equal": 0}
    nested = 0
    for ss in groups.values():
        ss = sorted(ss, key=lambda s: s.params[axis])
        if len(ss) < 2:
            continue
        counts = [int(s._stable.sum()) for s in ss]
        pcounts = [int(s._paper.sum()) if s._paper is not None else None for s in ss]
        for a, b, s0, s1 in zip(counts, counts[1:], ss, ss[1:], strict=False):
            n["shrink" if b < a else "grow" if b > a else "equal"] += 1
            nested += int(not (s1._stable & ~s0._stable).any())
        for a, b in zip(pcounts, pcounts[1:], strict=False):
            if a is not None:
                np_["shrink" if b < a else "grow" if b > a else "equal"] += 1
        seqs.append(
            {
                "atlas": ss[0].atlas,
                "fixed": {a: v for a, v in ss[0].params.items() if a != axis and a in ss[0].index},
                "environment": {a: ss[0].params.get(a) for a in ENV_PARAMS},
                axis: [s.params[axis] for s in ss],
                "stable_fraction": [s.stable_fraction for s in ss],
                "stable_fraction_paper": [s.stable_fraction_paper for s in ss],
            }
        )
    pairs = sum(n.values())
    v = _mono_verdict(n) if pairs else NOT_TESTABLE
    vp = _mono_verdict(np_) if sum(np_.values()) else NOT_TESTABLE
    ev = {
        "pairs": pairs,
        **n,
        "nested_pairs": nested,
        "paper_criterion": {**np_, "verdict": vp},
        "sequences": seqs,
    }
    if not pairs:
        summ = f"no atlas sweeps {axis} with two or more values"
    else:
        summ = (
            f"{pairs} pairs of adjacent {paper_axis_word}: the true stable region shrinks in {n['shrink']}, "
            f"grows in {n['grow']}, is unchanged in {n['equal']} (the larger-{axis} region lies inside the "
            f"smaller-{axis} one in {nested}); by f1 > 0: shrinks {np_['shrink']}, grows {np_['grow']}, "
            f"unchanged {np_['equal']}"
        )
    return ClaimResult(cid, text, v, rule, summ, ev)


def _mono_verdict(n):
    if n["shrink"] == 0:
        return CONTRADICTED
    return SUPPORTED if n["grow"] == 0 else PARTLY


def _band_claim(slices, cid, text, target, env_test, env_word):
    rule = (
        f"informative slices: {env_word} environments with 0 < stable fraction < 1; (a) the '{target}' "
        "band's true stable fraction is at least each other band's; (b) the slice's best-margin "
        "point lies in that band; supported if every informative slice meets (a) and (b), contradicted if "
        "none meets either, partly supported otherwise"
    )
    rows, agree_all, agree_none = [], True, True
    for s in slices:
        k_env = s.params.get("K_env")
        if k_env is None or not env_test(k_env) or not (0 < s.stable_fraction < 1):
            continue
        fr = {b["name"]: b["stable_fraction"] for b in s.bands}
        t = fr.get(target)
        others = [v for nm, v in fr.items() if nm != target and v is not None]
        a = t is not None and all(t >= v for v in others)
        b = None
        if s.best_margin is not None:
            b = bool(_in_band(s.best_margin["ratio"], target))
        checks = [a] + ([b] if b is not None else [])
        agree_all &= all(checks)
        agree_none &= not any(checks)
        rows.append(
            {
                "atlas": s.atlas,
                "params": {x: s.params[x] for x in s.index},
                "K_env": k_env,
                "band_stable_fraction": fr,
                "best_margin_ratio": None if s.best_margin is None else s.best_margin["ratio"],
                "a": a,
                "b": b,
            }
        )
    if not rows:
        v = NOT_TESTABLE
        summ = f"no {env_word} slice with a partly stable plane in these atlases"
    else:
        v = SUPPORTED if agree_all else CONTRADICTED if agree_none else PARTLY
        na = sum(r["a"] for r in rows)
        nb = sum(bool(r["b"]) for r in rows)
        nbt = sum(r["b"] is not None for r in rows)
        summ = (
            f"{len(rows)} informative {env_word} slices: '{target}' has the largest stable fraction in {na}, "
            f"holds the best-margin point in {nb} of {nbt}"
        )
    return ClaimResult(cid, text, v, rule, summ, {"slices": rows})


def _in_band(ratio, name):
    for nm, lo, hi, lo_in, hi_in in BANDS:
        if nm == name:
            return (ratio >= lo if lo_in else ratio > lo) and (ratio <= hi if hi_in else ratio < hi)
    raise KeyError(name)


def _equal_claim(slices):
    text = "Equal cut-offs (g_d = g_r) are not always stable."
    rule = (
        "diagonal points |g_d/g_r - 1| <= 1e-9: supported if some are unstable and not marginal, "
        "contradicted if all are stable"
    )
    tot = bad = 0
    rows = []
    for s in slices:
        diag = (np.abs(_ratio_grid(s._g_d, s._g_r) - 1.0) <= DIAG_RTOL) & s._valid
        nd = int(diag.sum())
        if not nd:
            continue
        nb = int((diag & ~s._stable & ~s._marginal).sum())
        tot += nd
        bad += nb
        if nb:
            gs = s._g_d[np.nonzero(diag & ~s._stable & ~s._marginal)[0]]
            rows.append(
                {
                    "atlas": s.atlas,
                    "params": {x: s.params[x] for x in s.index},
                    "diagonal": nd,
                    "unstable": nb,
                    "unstable_g_range": [float(gs.min()), float(gs.max())],
                }
            )
    if not tot:
        return ClaimResult(
            "equal_cutoffs", text, NOT_TESTABLE, rule, "the grids share no g_d = g_r point", {"diagonal": 0}
        )
    v = SUPPORTED if bad else CONTRADICTED
    summ = f"{bad} of {tot} diagonal points ({100 * bad / tot:.1f} %) are unstable, in {len(rows)} slices"
    return ClaimResult(
        "equal_cutoffs",
        text,
        v,
        rule,
        summ,
        {"diagonal": tot, "unstable": bad, "fraction": bad / tot, "slices": rows},
    )


def _f1_claim(slices):
    text = "f1 > 0 (the paper's eq. (3)) implies stability."
    rule = (
        "counterexamples: f1 > 0, unstable, not marginal; contradicted if there is one, supported if "
        "there is none among >= 1 points with f1 > 0"
    )
    ss = [s for s in slices if s._paper is not None]
    if not ss:
        return ClaimResult("f1_sufficient", text, NOT_TESTABLE, rule, "no stable_paper metric", {})
    npts = sum(s.n_points for s in ss)
    nps = sum(int(s._paper.sum()) for s in ss)
    nfalse = sum(int((s._paper & ~s._stable & ~s._marginal).sum()) for s in ss)
    nmarg = sum(int((s._paper & ~s._stable & s._marginal).sum()) for s in ss)
    ntrue_only = sum(int((s._stable & ~s._paper).sum()) for s in ss)
    worst = max(ss, key=lambda s: s.paper_false_stable_fraction or 0.0)
    ev = {
        "points": npts,
        "paper_stable": nps,
        "counterexamples": nfalse,
        "fraction_of_paper_stable": nfalse / nps if nps else None,
        "marginal_excluded": nmarg,
        "stable_but_f1_nonpositive": ntrue_only,
        "worst_slice": {
            "atlas": worst.atlas,
            "params": {x: worst.params[x] for x in worst.index},
            "fraction_of_paper_stable": worst.paper_false_stable_fraction,
        },
    }
    if not nps:
        return ClaimResult("f1_sufficient", text, NOT_TESTABLE, rule, "no point has f1 > 0", ev)
    v = CONTRADICTED if nfalse else SUPPORTED
    summ = (
        f"{nfalse} of the {nps} points with f1 > 0 are unstable ({100 * nfalse / nps:.2f} %; worst slice "
        f"{100 * (worst.paper_false_stable_fraction or 0):.1f} %); {ntrue_only} stable points have f1 <= 0"
    )
    return ClaimResult("f1_sufficient", text, v, rule, summ, ev)


def _median_slope(lb, lg, axis):
    """Median of ``d log(bw) / d log(g)`` between grid neighbours along
    ``axis`` of the plane ``lb`` (log bandwidth, NaN where not defined)."""
    d = np.diff(lb, axis=axis) / np.expand_dims(np.diff(lg), 1 - axis)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else None


def _bandwidth_claim(slices):
    text = "The force bandwidth is bounded by the RTOB cut-off g_r (the paper; Katsura et al., IEEE TIE 2006)."
    rule = (
        "at stable, non-marginal points with a finite force bandwidth: supported if force_bandwidth <= g_r at "
        "every one, partly supported if at >= 50 %, contradicted if at fewer; the evidence adds the largest "
        "force_bandwidth/g_r and, per slice, the median slopes d log(bandwidth) / d log(g_r) and / d log(g_d) "
        "between grid neighbours"
    )
    ss = [s for s in slices if s._bw is not None]
    if not ss:
        return ClaimResult("bandwidth_below_gr", text, NOT_TESTABLE, rule, "no frequency group", {})
    tot = held = 0
    worst = 0.0
    rows = []
    for s in ss:
        ok = s._stable & ~s._marginal & np.isfinite(s._bw)
        ratio = s._bw / s._g_r[None, :]
        n, h = int(ok.sum()), int((ok & (ratio <= 1.0)).sum())
        if not n:
            continue
        tot, held = tot + n, held + h
        top = float(ratio[ok].max())
        worst = max(worst, top)
        lb = np.where(ok, np.log(np.where(ok, s._bw, 1.0)), np.nan)
        rows.append(
            {
                "atlas": s.atlas,
                "params": {x: s.params[x] for x in s.index},
                "points": n,
                "below_g_r": h,
                "max_ratio": top,
                "slope_g_r": _median_slope(lb, np.log(s._g_r), 1),
                "slope_g_d": _median_slope(lb, np.log(s._g_d), 0),
            }
        )
    if not tot:
        return ClaimResult("bandwidth_below_gr", text, NOT_TESTABLE, rule, "no stable point has a bandwidth", {})
    share = held / tot
    v = SUPPORTED if held == tot else PARTLY if share >= 0.5 else CONTRADICTED
    sr = [r["slope_g_r"] for r in rows if r["slope_g_r"] is not None]
    sd = [r["slope_g_d"] for r in rows if r["slope_g_d"] is not None]
    summ = f"force_bandwidth <= g_r at {held} of {tot} stable points ({100 * share:.1f} %), up to {worst:.3g} x g_r"
    if sr and sd:
        summ += (
            f"; median slope per slice d log(bw)/d log(g_r) {min(sr):.2f} .. {max(sr):.2f}, "
            f"d log(bw)/d log(g_d) {min(sd):.2f} .. {max(sd):.2f}"
        )
    return ClaimResult(
        "bandwidth_below_gr",
        text,
        v,
        rule,
        summ,
        {"points": tot, "below_g_r": held, "fraction": share, "max_ratio": worst, "slices": rows},
    )


def check_claims(slices: list[SliceResult]) -> list[ClaimResult]:
    """The paper's six claims, and the bandwidth claim (atlases with the
    frequency group), judged on the slices of one or more atlases
    (rules in the module docstring)."""
    return [
        _monotone_claim(slices, "K_p", "kp_shrinks", "Stability regions shrink as K_p rises.", "K_p values"),
        _monotone_claim(slices, "J", "inertia_less_stable", "A higher inertia J is less stable.", "J values"),
        _band_claim(
            slices,
            "soft_gd_below_gr",
            "For a soft environment, choose g_d << g_r.",
            "g_d << g_r",
            lambda k: k <= SOFT_MAX_K_ENV,
            "soft",
        ),
        _band_claim(
            slices,
            "stiff_gd_near_gr",
            "For a stiff environment, keep g_d ~ g_r.",
            "g_d ~ g_r",
            lambda k: k >= STIFF_MIN_K_ENV,
            "stiff",
        ),
        _equal_claim(slices),
        _f1_claim(slices),
        _bandwidth_claim(slices),
    ]


# ----------------------------------------------------------------------------- top level


def guidelines(
    atlases,
    *,
    kp_factor: float = 2.0,
    min_bandwidth: float | None = None,
    bandwidth_metric: str | None = None,
    max_cutoff: float | None = None,
    margins: dict[str, float] | None = None,
    min_probability: float = robustness.DEFAULTS["min_probability"],
    min_margin: float = robustness.DEFAULTS["min_margin"],
) -> Guidelines:
    """Everything for a list of open atlases: slices, robust regions, claims,
    and the regions under uncertainty of atlases with the robust group
    (``min_probability``, ``min_margin``: :mod:`rtobjax.reports.robustness`).
    ``margins``: overrides of :data:`rtobjax.reports.performance.DEFAULTS`
    for atlases with the frequency group."""
    atlases = list(atlases)
    if not atlases:
        raise InputError("guidelines: no atlas given")
    slices = []
    info = []
    uncertain = []
    for a in atlases:
        ss = slice_guidelines(
            a,
            kp_factor=kp_factor,
            min_bandwidth=min_bandwidth,
            bandwidth_metric=bandwidth_metric,
            max_cutoff=max_cutoff,
            margins=margins,
        )
        slices += ss
        uncertain += robustness.uncertain_slices(a, min_probability, min_margin)
        info.append(
            {
                "path": a.path,
                "sweep_name": a.attrs.get("sweep_name", ""),
                "preset": a.attrs.get("preset", ""),
                "axes": {k: [float(v.min()), float(v.max()), int(v.size)] for k, v in a.axes.items()},
                "fixed": dict(a.fixed),
                "bandwidth_metric": _bandwidth_metric(a, bandwidth_metric),
            }
        )
    return Guidelines(
        atlases=info,
        options={
            "kp_factor": kp_factor,
            "min_bandwidth": min_bandwidth,
            "bandwidth_metric": bandwidth_metric,
            "max_cutoff": max_cutoff,
            "margins": {**performance.DEFAULTS, **(margins or {})},
            "soft_max_K_env": SOFT_MAX_K_ENV,
            "stiff_min_K_env": STIFF_MIN_K_ENV,
            "min_probability": min_probability,
            "min_margin": min_margin,
        },
        slices=slices,
        robust=robust_regions(slices),
        claims=check_claims(slices),
        uncertain=uncertain,
    )


def _g(x, nd=3):
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.{nd}g}"


def _pct(x):
    return "-" if x is None else f"{100 * x:.1f}"


def _pt(p):
    if p is None:
        return "none"
    s = f"({_g(p['g_d'])}, {_g(p['g_r'])}) rho={_g(p['ratio'])}"
    if p.get("spectral_abscissa") is not None:
        s += f" sa={_g(p['spectral_abscissa'])}"
    if p.get("max_stable_K_p") is not None:
        s += f" Kp*={_g(p['max_stable_K_p'])}"
    if p.get("bandwidth") is not None:
        s += f" bw={_g(p['bandwidth'])}"
    if p.get("grid_edge"):
        s += " (edge: " + ", ".join(p["grid_edge"]) + ")"
    return s


def _label(params, names):
    return ", ".join(f"{k}={_g(params[k])}" for k in names) or "(single slice)"


def _unc_text(table) -> str:
    parts = [f"{k} {next(iter(v))} {v[next(iter(v))]}" for k, v in table.items() if isinstance(v, dict)]
    return "; ".join(parts) + f" ({table.get('samples', '?')} samples, seed {table.get('seed', 0)})"


def _upt(p, lead):
    if p is None:
        return "none"
    worst = ", ".join(
        f"{k[6:]}={_g(v)}" for k, v in p.items() if k.startswith("worst_") and k != "worst_spectral_abscissa"
    )
    return (
        f"({_g(p['g_d'])}, {_g(p['g_r'])}): {lead}; P(stable) = {_g(p['stable_probability'], 4)} "
        f"[{_g(p['stable_probability_lower'], 4)}, {_g(p['stable_probability_upper'], 4)}], certified margin "
        f"[{_g(p['robust_margin'], 4)}, {_g(p['robust_margin_upper'], 4)}], worst sa = "
        f"{_g(p['worst_spectral_abscissa'])} 1/s at {worst}"
    )


def _uncertain_markdown(g: Guidelines, h: str) -> list[str]:
    o = g.options
    L = [
        f"{h}# Robust regions under uncertain parameters (robust group)",
        "",
        f"By probability: stable_probability >= {o['min_probability']:g} over the samples (best: the largest "
        "lower end of the 95 % Wilson interval). By certified margin: robust_margin >= "
        f"{o['min_margin']:g}, i.e. every member of the uncertainty box scaled by that factor is proven stable "
        "(best: the largest certified margin, ties by the most negative worst-case spectral abscissa).",
        "",
        "| atlas | slice | uncertainty | P-region % (<< / ~ / >>) | best by probability | margin-region % "
        "(<< / ~ / >>) | best by certified margin | margin gap median / max |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for u in g.uncertain:
        lab = ", ".join(f"{k}={_g(v)}" for k, v in u.params.items() if k not in u.uncertainty) or "-"

        def bands(rows):
            return " / ".join(_pct(b["fraction"]) for b in rows)

        L.append(
            f"| {Path(u.atlas).name} | {lab} | {_unc_text(u.uncertainty)} | {_pct(u.probability_fraction)} "
            f"({bands(u.probability_bands)}) | {_upt(u.best_by_probability, 'best by probability')} | "
            f"{_pct(u.margin_fraction)} ({bands(u.margin_bands)}) | {_upt(u.best_by_margin, 'best by margin')} | "
            f"{_g(u.margin_gap_median)} / {_g(u.margin_gap_max)} |"
        )
    L.append("")
    return L


def to_markdown(g: Guidelines, level: int = 2) -> str:
    """The report for people. ``level``: heading level of its title."""
    h = "#" * level
    L = [f"{h} Design guidelines from the stability atlases", ""]
    L.append(
        "Generated by `rtobjax guidelines`. Stable = full Routh-Hurwitz (`stable`); paper = f1 > 0. "
        "Bands of rho = g_d/g_r: g_d << g_r is rho < 1/3, g_d ~ g_r is 1/3..3, g_d >> g_r is rho > 3. "
        "sa = spectral abscissa [1/s] (more negative = larger margin), Kp* = max_stable_K_p. "
        f"Recommended point: most negative sa among points meeting: {g.slices[0].requirement}. "
        "Points are (g_d, g_r) in rad/s."
    )
    L.append("")
    if not any(a["bandwidth_metric"] for a in g.atlases):
        L += [
            "No atlas has a force-bandwidth metric: the requirement is on the gain limit only and the "
            "margin is the spectral abscissa only.",
            "",
        ]
    L += [f"{h}# Guidelines in brief (robust over every environment / mismatch case given)", ""]
    for r in g.robust:
        lab = _label(r.design, [k for k in r.design if k != "K_t"])
        n = len(r.cases)
        if not r.stable_count:
            L.append(f"- {lab}: no (g_d, g_r) on the grid is stable in all {n} cases; lower K_p.")
            continue
        fr = [b for b in r.bands if b["stable_fraction"] is not None]
        best_fr = max(b["stable_fraction"] for b in fr)
        names = "', '".join(b["name"] for b in fr if b["stable_fraction"] == best_fr)
        top = {"name": names, "stable_fraction": best_fr}
        pick = r.recommended or r.best
        if pick is None:  # e.g. a `routh` atlas: verdicts only, nothing to rank designs by
            L.append(
                f"- {lab}: stable in all {n} cases on {_pct(r.stable_fraction)} % of the plane, most of all in "
                f"'{top['name']}' ({_pct(top['stable_fraction'])} % of the band); no spectral_abscissa in the "
                "atlas to rank the designs (sweep the `stability` group for a recommendation)."
            )
            continue
        what = "recommended" if r.recommended else "best (none meets the requirement in every case)"
        edge = f", on the grid edge ({', '.join(pick['grid_edge'])})" if pick.get("grid_edge") else ""
        L.append(
            f"- {lab}: {what} (g_d, g_r) = ({_g(pick['g_d'])}, {_g(pick['g_r'])}) rad/s, "
            f"rho = {_g(pick['ratio'])}, worst-case sa = {_g(pick['spectral_abscissa'])} 1/s, "
            f"worst-case Kp* = {_g(pick['max_stable_K_p'])}{edge}; stable in all {n} cases on "
            f"{_pct(r.stable_fraction)} % of the plane, most of all in '{top['name']}' "
            f"({_pct(top['stable_fraction'])} % of the band)."
        )
    L.append("")
    if g.uncertain:
        L += _uncertain_markdown(g, h)
    L += [
        f"{h}# Verdicts on the paper's claims",
        "",
        "| claim | verdict | deciding numbers |",
        "|---|---|---|",
    ]
    for c in g.claims:
        L.append(f"| {c.claim} | **{c.verdict}** | {c.summary} |")
    L.append("")
    L += ["Rules: " + "; ".join(f"*{c.id}*: {c.rule}" for c in g.claims) + ".", ""]
    for a in g.atlases:
        ss = [s for s in g.slices if s.atlas == a["path"]]
        names = list(ss[0].index) if ss else []
        env = ", ".join(f"{k}={_g(a['fixed'][k])}" for k in UNCERTAIN_PARAMS if k in a["fixed"])
        L += [f"{h}# {a['sweep_name'] or a['path']} (`{a['path']}`)", "", f"Fixed: {env}.", ""]
        L += [
            "| slice | stable % (paper) | f1>0 but unstable | << % | ~ % | >> % | best margin | best Kp* | "
            "recommended |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for s in ss:
            b = [_pct(x["stable_fraction"]) for x in s.bands]
            pfs = (
                "-"
                if s.paper_false_stable is None
                else (f"{s.paper_false_stable} ({_pct(s.paper_false_stable_fraction)} %)")
            )
            bk = "none" if s.best_K_p is None else f"{_pt(s.best_K_p)} [{s.best_K_p['n_ties']} ties]"
            L.append(
                f"| {_label(s.params, names)} | {_pct(s.stable_fraction)} "
                f"({_pct(s.stable_fraction_paper)}) | {pfs} | {b[0]} | {b[1]} | {b[2]} | "
                f"{_pt(s.best_margin)} | {bk} | {_pt(s.recommended)} |"
            )
        L.append("")
        perf = [s for s in ss if s.performance is not None]
        if perf:
            L += [
                f"Performance (frequency group): the largest force bandwidth among points meeting: "
                f"{perf[0].performance['requirement']}; Pareto front of force bandwidth vs gain margin "
                "(its size; the points are in the JSON).",
                "",
                "| slice | candidates | best (g_d, g_r) | force bandwidth [rad/s] | GM [dB] | PM [deg] | Ms | "
                "delay margin [s] | Pareto points |",
                "|---|---|---|---|---|---|---|---|---|",
            ]
            for s in perf:
                b = s.performance["best"]
                cells = (
                    ["none", "-", "-", "-", "-", "-"]
                    if b is None
                    else [
                        f"({_g(b['g_d'])}, {_g(b['g_r'])})",
                        _g(b["force_bandwidth"]),
                        _g(b["gain_margin"]),
                        _g(b["phase_margin"]),
                        _g(b["sensitivity_peak"]),
                        _g(b["delay_margin"]),
                    ]
                )
                L.append(
                    f"| {_label(s.params, names)} | {s.performance['n_candidates']} | "
                    + " | ".join(cells)
                    + f" | {len(s.performance['pareto'])} |"
                )
            L.append("")
    nbad = sum(s.inconsistent_max_stable_K_p for s in g.slices)
    if nbad:
        L += [
            f"Note: at {nbad} stable points the atlas's max_stable_K_p is below the point's own K_p "
            "(inconsistent; such points fail the K_p requirement).",
            "",
        ]
    L += [f"{h}# Robust regions (stable in every environment / mismatch case)", ""]
    L += [
        "| design | cases | robust % of plane | << % | ~ % | >> % | g_d range | g_r range "
        "| best (worst-case) | recommended |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in g.robust:
        b = [_pct(x["stable_fraction"]) for x in r.bands]
        cases = "; ".join(
            ", ".join(
                f"{k}={_g(v)}"
                for k, v in c.items()
                if k != "atlas" and (k in ENV_PARAMS or len({_key(cc.get(k, 0)) for cc in r.cases}) > 1)
            )
            for c in r.cases
        )
        rng = lambda x: "-" if x is None else f"{_g(x[0])}..{_g(x[1])}"  # noqa: E731
        L.append(
            f"| {_label(r.design, [k for k in r.design if k != 'K_t'])} | {cases} | "
            f"{_pct(r.stable_fraction)} | {b[0]} | {b[1]} | {b[2]} | {rng(r.g_d_range)} | "
            f"{rng(r.g_r_range)} | {_pt(r.best)} | "
            f"{_pt(r.recommended)} |"
        )
    L.append("")
    # names and attributes come from atlases: no control characters (terminal escapes) in the report
    return safe("\n".join(L) + "\n")


def guidelines_markdown(paths_or_atlases, *, level: int = 2, **options) -> str:
    """Markdown guidelines for atlas files (opened read-only, then closed) or
    open :class:`Atlas` objects; ``options`` go to :func:`guidelines`. What
    ``rtobjax paper`` appends to REPORT.md."""
    from rtobjax.sweeping.atlas import Atlas, open_atlas

    opened, atlases = [], []
    try:
        for p in paths_or_atlases:
            if isinstance(p, Atlas):
                atlases.append(p)
            else:
                a = open_atlas(str(p))
                opened.append(a)
                atlases.append(a)
        return to_markdown(guidelines(atlases, **options), level=level)
    finally:
        for a in opened:
            a.close()
