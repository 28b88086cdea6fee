"""Polynomial determinants of sparse matrices by Laplace expansion over column sets.

``det(diag(lead) s - K)`` for a matrix ``K`` (m, m) whose structurally zero
entries are known before tracing (a static 0/1 ``pattern``), expanded row by
row with the sub-determinants shared between expansions: after rows
``0..r-1`` each set ``S`` of ``r`` columns holds the polynomial

    F_r(S) = sum over bijections sigma: {0..r-1} -> S of sgn(sigma) prod_i M[i, sigma(i)],

``M = diag(lead) s - K``, and ``F_{r+1}(S + {j}) += (-1)^{#{c in S: c > j}}
M[r, j] F_r(S)`` (the sign counts the inversions row ``r`` adds). Only
column sets from which the remaining rows can still be matched to the
remaining columns through structural non-zeros are kept, so a sparse loop
matrix costs a small fraction of the ``m 2^(m-1)`` polynomial updates of the
dense expansion (Laplace's expansion with memoised minors; the dynamic
programme over subsets of Bellman / Ryser's permanent).

Accuracy: each coefficient is a sum of products of entries computed with
``O(m)`` roundings per product, so its error is within ``gamma_(2m)`` of the
sum of the absolute values of its terms (Higham, Accuracy and Stability of
Numerical Algorithms, 2002, sec. 3.1): the bound
:func:`rtobjax.numerics.polynomial.charpoly` meets after balancing, met here
without it, because a diagonal similarity ``D K D^-1`` leaves every term of
the expansion unchanged (the ``D`` factors of a permutation's cycle cancel).
No division, no square root: every operation is a multiply-add, elementwise
over a vmapped batch.

The pattern is static: for a loop, :func:`rtobjax.loops.base.structure`
derives it from the state space at random points, and
:func:`rtobjax.analysis.generic.pattern_holds` says where it is checked per
point.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from .fusion import fused

__all__ = ["det_poly", "expansion_cost"]


def _completable(pattern, lead):
    """For each row ``r``, the column sets (bitmasks of size ``r``) from
    which rows ``r..m-1`` can still be matched to the columns left through
    structural non-zeros of ``diag(lead) s - K``."""
    m = len(pattern)
    nz = [[bool(pattern[r][j]) or (bool(lead[r]) and r == j) for j in range(m)] for r in range(m)]
    full = (1 << m) - 1
    ok = [set() for _ in range(m + 1)]
    ok[m] = {full}
    for r in range(m - 1, -1, -1):
        nxt = ok[r + 1]
        for mask in _masks_of_size(m, r):
            if any(nz[r][j] and not mask >> j & 1 and (mask | 1 << j) in nxt for j in range(m)):
                ok[r].add(mask)
    return nz, ok


def _masks_of_size(m, r):
    from itertools import combinations

    for cols in combinations(range(m), r):
        yield sum(1 << c for c in cols)


def _plan(pattern, lead):
    """The expansion's steps, row by row: ``(new_mask, old_mask, j, sign)``;
    cached (the cost estimate and the expansion read the same plan)."""
    pattern = np.asarray(pattern, bool)
    return _plan_of(pattern.shape[0], pattern.tobytes(), tuple(int(x) for x in lead))


@functools.lru_cache(maxsize=256)
def _plan_of(m, pattern_bytes, lead):
    pattern = np.frombuffer(pattern_bytes, bool).reshape(m, m)
    nz, ok = _completable(pattern, lead)
    steps = []
    reached = {0} & ok[0]  # empty: the determinant is structurally zero
    for r in range(m):
        row, nxt = [], set()
        for mask in sorted(reached):
            for j in range(m):
                new = mask | 1 << j
                if nz[r][j] and not mask >> j & 1 and new in ok[r + 1]:
                    row.append((new, mask, j, -1 if bin(mask >> (j + 1)).count("1") % 2 else 1))
                    nxt.add(new)
        steps.append(row)
        reached = nxt
    return steps


def expansion_cost(pattern, lead) -> int:
    """Multiply-adds of :func:`det_poly` for this static pattern (to choose it
    over a Hessenberg reduction; 0 when the determinant is structurally 0)."""
    cost = 0
    for r, row in enumerate(_plan(pattern, lead)):
        for _new, _old, j, _s in row:
            # F_r(S) has degree <= r: r+1 products with K[r, j], and one shift where lead
            cost += (r + 1) * bool(pattern[r][j]) + (r + 1) * bool(lead[r] and r == j)
    return cost


def _accumulate(acc, t, sign):
    """``acc + sign * t`` with ``acc`` None meaning a structural zero."""
    if acc is None:
        return t if sign > 0 else -t
    return acc + t if sign > 0 else acc - t


def det_poly(K, lead, pattern):
    """Coefficients (descending, (m+1,)) of ``det(diag(lead) s - K)`` for ``K``
    given as its entries (m lists of m scalars, or an (m, m) array), static
    0/1 ``lead`` (m,) and static ``pattern`` (m, m) of ``K``'s structurally
    non-zero entries (entries outside it are never read). See the module
    docstring for the method and its accuracy. Each row's partial
    determinants pass through one :func:`~rtobjax.numerics.fusion.fused`
    stage: XLA's CPU backend would otherwise recompute every shared minor
    once per consumer."""
    m = len(pattern)
    pattern = np.asarray(pattern, bool)
    zero = jnp.zeros_like(jnp.asarray(K[0][0]))
    # F[mask]: ascending coefficients (None: structurally zero)
    F = {0: [zero + 1]}
    for r, row in enumerate(_plan(pattern, lead)):
        G: dict[int, list] = {}
        for new, old, j, sign in row:
            f = F[old]
            acc = G.setdefault(new, [None] * (r + 2))
            k = K[r][j] if pattern[r, j] else None
            e = bool(lead[r]) and r == j
            for p, fp in enumerate(f):
                if fp is None:
                    continue
                # M[r, j] = e s - k, so the term is sign * (e fp s^(p+1) - k fp s^p)
                if k is not None:
                    acc[p] = _accumulate(acc[p], k * fp, -sign)
                if e:
                    acc[p + 1] = _accumulate(acc[p + 1], fp, sign)
        # materialise this row's minors once (shared by the next row's updates)
        keys = [(mask, p) for mask in sorted(G) for p, v in enumerate(G[mask]) if v is not None]
        vals = fused([G[mask][p] for mask, p in keys]) if len(keys) > 1 else [G[mask][p] for mask, p in keys]
        F = {mask: [None] * (r + 2) for mask in G}
        for (mask, p), v in zip(keys, vals, strict=True):
            F[mask][p] = v
    full = (1 << m) - 1
    coef = F.get(full, [None] * (m + 1))
    coef = coef + [None] * (m + 1 - len(coef))
    return jnp.stack([zero if c is None else c for c in reversed(coef)])
