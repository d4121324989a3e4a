"""Pruning a set of alpha vectors to the vectors that are the maximum somewhere (private).

The kernels of :mod:`survival_em.pomdp.alpha`. A finite set Γ of vectors in [−∞, ∞)^d
represents the convex piecewise-linear function V_Γ(b) = max_{α∈Γ} b·α on the simplex Δ_d,
read in the extended reals with 0·(−∞) = 0 (proofs/Q9_alpha_vectors.md §4).
:func:`prune` returns a subset Γ' ⊆ Γ with V_Γ' ≥ V_Γ − tol·scale on all of Δ_d, where
scale is the spread of the entries (below), in three passes (a face of at most two states
needs no LP: :func:`_prune_small`, the upper envelope of lines):

1. **Pointwise dominance** (exact): α is dropped when an earlier vector in descending
   lexicographic order is ≥ α entrywise (−∞ ≤ everything); exact duplicates go with it.
   The lexicographic order extends the entrywise order, so a dominator always comes first.
2. **Witness points** (exact): the best vector at each vertex of Δ_d, at the centroid and
   at the caller's points is kept — each is a maximum somewhere.
3. **Lark's filter**: each remaining α is tested by one linear programme against the kept
   set W,

       δ* = max { b·α − t : b ∈ Δ(F_α), b·β ≤ t for β ∈ W(α) },

   on the face F_α = {s : α(s) > −∞} against W(α) = the kept vectors finite on all of F_α
   (on the relative interior of F_α every other vector is −∞; Q9 §4 shows that α is needed
   somewhere iff δ* > 0). δ* ≤ tol drops α; otherwise the best vector of the candidates at a
   point b' of the relative interior near the LP's point joins W (b' = b without −∞).

Values are shifted and scaled first: X = (V − m)/scale with m(s) the largest finite V(s) and
scale the largest |X|, which changes no comparison of b·α − b·β (Σ_s b(s) = 1) and puts the
LP's coefficients in [−1, 0]. ``tol`` is in these units.

LP backends: ``"highs"`` (highspy, the HiGHS library that scipy also wraps, called directly:
the LP's dual, min_{λ∈Δ(W)} max_s (α − Σ λ_β β)(s), one model per prune with d + 1 rows, a
column added per kept vector, only the rows' bounds changed between LPs, warm-started, no
presolve; an order of magnitude less overhead per LP than a fresh linprog call) and
``"linprog"`` (:func:`scipy.optimize.linprog` with ``method="highs"``, the primal above, one
call per LP: the reference the tests compare with). Pointwise dominance and the two-state
envelope: numba kernels when the package's one selector runs numba
(:func:`survival_em.core.kernels.backend`), else the numpy loops they are tested against.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import linprog

from survival_em.core import kernels as _core_kernels

try:  # highspy ships with cvxpy (a dependency); linprog is the fallback
    import highspy
except ImportError:  # pragma: no cover - exercised only without highspy
    highspy = None

try:  # numba is optional (the ``fast`` extra)
    from numba import njit
except ImportError:  # pragma: no cover - exercised only without numba
    njit = None

__all__ = ["PRUNE_TOL", "LP_BACKENDS", "HAVE_HIGHSPY", "prune", "values_at", "pointwise_dominance"]

#: Default tolerance of the LP test, in units of the set's spread (module docstring).
PRUNE_TOL = 1e-10
#: The LP backends: "auto" (highspy when it imports), "highs", "linprog".
LP_BACKENDS = ("auto", "highs", "linprog")
HAVE_HIGHSPY = highspy is not None
#: HiGHS's primal and dual feasibility tolerances (its defaults are 1e-7).
_LP_FEASIBILITY = 1e-10


class Pruned(NamedTuple):
    """keep: indices into the input, ascending; points: the witness points the LPs found ``(P, d)``;
    lps: the number of LPs solved."""

    keep: np.ndarray
    points: np.ndarray
    lps: int


def values_at(points: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """b·α for every point and vector, ``(P, K)``, with 0·(−∞) = 0 (−∞ where b puts mass on a −∞)."""
    dead = np.isneginf(vectors)
    if not dead.any():
        return points @ vectors.T
    out = points @ np.where(dead, 0.0, vectors).T
    out[(points > 0).astype(np.float64) @ dead.T.astype(np.float64) > 0] = -np.inf
    return out


# -- pass 1: pointwise dominance ----------------------------------------------------------


def _descending_lex(x: np.ndarray) -> np.ndarray:
    return np.lexsort(-x.T[::-1]) if x.shape[1] else np.arange(x.shape[0])


def _pointwise_numpy(x: np.ndarray, order: np.ndarray) -> np.ndarray:
    kept = np.empty_like(x)
    idx = []
    for j in order:
        if idx and np.any(np.all(kept[:len(idx)] >= x[j], axis=1)):
            continue
        kept[len(idx)] = x[j]
        idx.append(j)
    return np.asarray(idx, dtype=np.int64)


if njit is not None:
    @njit(cache=True, nogil=True)
    def _pointwise_numba(x, order):  # pragma: no cover - compiled; tested against numpy
        k, d = x.shape
        out = np.empty(k, dtype=np.int64)
        n = 0
        for jj in range(k):
            j = order[jj]
            dominated = False
            for ii in range(n):
                i = out[ii]
                ge = True
                for s in range(d):
                    if x[i, s] < x[j, s]:
                        ge = False
                        break
                if ge:
                    dominated = True
                    break
            if not dominated:
                out[n] = j
                n += 1
        return out[:n]


def _numba_path() -> bool:
    """Whether the numba kernels run (the package's one selector, for a model of any size)."""
    return njit is not None and _core_kernels.backend() == "numba"


def pointwise_dominance(x: np.ndarray) -> np.ndarray:
    """Indices (ascending) of the vectors no earlier vector in descending lexicographic order
    dominates entrywise (the first of equal vectors is kept); exact, no tolerance."""
    if x.shape[0] <= 1:
        return np.arange(x.shape[0])
    order = _descending_lex(x)
    if not _numba_path():
        keep = _pointwise_numpy(x, order)
    else:
        keep = _pointwise_numba(np.ascontiguousarray(x), order.astype(np.int64))
    return np.sort(keep)


# -- pass 3: the LPs ----------------------------------------------------------------------


class _HighsLP:
    """The LP in its dual form, one HiGHS model per prune, a column added per kept vector:

        δ* = min μ  s.t.  Σ_β λ_β β(s) + μ ≥ α(s) (s ∈ F_α),  Σ_β λ_β = 1,  λ ≥ 0,

    (LP duality with the primal of the module docstring); the witness b is the rows' duals.
    d + 1 rows however many vectors are kept, and between LPs only the rows' bounds change,
    so each solve is warm-started from the last basis.
    """

    def __init__(self, d: int):
        h = highspy.Highs()
        h.silent()
        for name in ("primal_feasibility_tolerance", "dual_feasibility_tolerance"):
            h.setOptionValue(name, _LP_FEASIBILITY)
        h.setOptionValue("presolve", "off")  # tiny, warm-started LPs: presolve only costs
        inf = highspy.kHighsInf
        self.inf, self.d, self.h = inf, d, h
        self.rows = np.arange(d, dtype=np.int32)
        empty_i, empty_f = np.zeros(0, dtype=np.int32), np.zeros(0)
        h.addRows(d + 1, np.r_[np.zeros(d), 1.0], np.r_[np.full(d, inf), 1.0], 0, empty_i, empty_i, empty_f)
        h.addCol(1.0, -inf, inf, d, self.rows, np.ones(d))  # μ
        self.all_rows = np.arange(d + 1, dtype=np.int32)
        self.coef = np.ones(d + 1)
        self.off: np.ndarray = np.zeros(0, dtype=np.int32)

    def add(self, beta: np.ndarray) -> None:
        self.coef[:self.d] = beta
        self.coef[:self.d][np.isinf(beta)] = 0.0
        self.h.addCol(0.0, 0.0, self.inf, self.d + 1, self.all_rows, self.coef)

    def solve(self, alpha: np.ndarray, off: np.ndarray, dead_rows: np.ndarray):
        """(δ*, b) with the kept vectors ``off`` (indices into W) held at λ = 0 and the rows of
        α's −∞ entries dropped; None when HiGHS does not report an optimum."""
        h = self.h
        if self.off.size:
            h.changeColsBounds(self.off.size, self.off, np.zeros(self.off.size),
                               np.full(self.off.size, self.inf))
        if off.size:
            h.changeColsBounds(off.size, (off + 1).astype(np.int32), np.zeros(off.size), np.zeros(off.size))
        self.off = (off + 1).astype(np.int32)
        lower = np.where(dead_rows, -self.inf, alpha) if dead_rows.any() else alpha
        h.changeRowsBounds(self.d, self.rows, lower, np.full(self.d, self.inf))
        h.run()
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None
        b = np.clip(np.asarray(h.getSolution().row_dual)[:self.d], 0.0, None)
        b[dead_rows] = 0.0
        total = b.sum()
        if not total > 0:
            return None
        return float(h.getObjectiveValue()), b / total


def _linprog_lp(alpha: np.ndarray, competitors: np.ndarray, face: np.ndarray):
    """The same LP by one scipy.optimize.linprog(method="highs") call, on the face's columns."""
    a, w = alpha[face], competitors[:, face]
    d = a.size
    c = np.r_[-a, 1.0]  # minimise −(b·α − t)
    a_ub = np.c_[w, -np.ones(w.shape[0])]
    res = linprog(c, A_ub=a_ub, b_ub=np.zeros(w.shape[0]), A_eq=np.r_[np.ones(d), 0.0][None],
                  b_eq=[1.0], bounds=[(0.0, 1.0)] * d + [(None, None)], method="highs",
                  options={"primal_feasibility_tolerance": _LP_FEASIBILITY,
                           "dual_feasibility_tolerance": _LP_FEASIBILITY})
    if res.status != 0:
        return None
    b = np.zeros(alpha.size)
    b[face] = res.x[:d]
    return float(-res.fun), b


# -- d ≤ 2: the upper envelope, no LP -----------------------------------------------------


def _prune_small(x: np.ndarray, tol: float) -> np.ndarray:
    """The needed vectors of a set on Δ_1 or Δ_2 (d ≤ 2), by the upper envelope of lines.

    d = 1: the largest. d = 2: b = (1 − u, u) gives the lines α(0) + u (α(1) − α(0)) of the
    finite vectors; their upper envelope on [0, 1] is built by slope (the monotone chain: the
    middle one of three lines is dropped when it is nowhere above both in [0, 1], tested at
    their crossing clipped to [0, 1], since line − max(others) is concave), then lines whose
    margin over their two neighbours (an upper bound on the margin over all the others) is
    ≤ tol are dropped, no two neighbours in one round. A vector −∞ at one vertex only matters
    at the other vertex, where it is kept if it beats every line there.
    """
    k, d = x.shape
    if d == 1:
        return np.array([int(np.argmax(x[:, 0]))])
    fin = np.flatnonzero(np.isfinite(x).all(axis=1))
    keep = np.zeros(0, dtype=np.int64)
    if fin.size:
        slope = x[fin, 1] - x[fin, 0]
        order = fin[np.lexsort((-x[fin, 0], slope))]
        first = np.r_[True, np.diff(x[order, 1] - x[order, 0]) != 0]  # highest of equal slopes
        order = order[first]
        hull_fn = _hull_numba if _numba_path() else _hull_numpy
        keep = order[hull_fn(np.ascontiguousarray(x[order, 0]),
                             np.ascontiguousarray(x[order, 1] - x[order, 0]))]
        keep = _drop_by_margin(x[keep, 0], x[keep, 1] - x[keep, 0], keep, tol)
    extra = []
    for v in (0, 1):  # vectors finite at vertex v only
        at_v = np.flatnonzero(np.isfinite(x[:, v]) & ~np.isfinite(x[:, 1 - v]))
        if at_v.size:
            j = int(at_v[np.argmax(x[at_v, v])])
            if not keep.size or x[j, v] > x[keep, v].max() + tol:
                extra.append(j)
    out = np.union1d(keep, np.asarray(extra, dtype=np.int64))
    return out if out.size else np.zeros(1, dtype=np.int64)


def _needed(a, s, i, j, k) -> bool:
    """Whether line j (slope between i's and k's) is above both somewhere in [0, 1]."""
    u = min(1.0, max(0.0, (a[i] - a[k]) / (s[k] - s[i])))
    return a[j] + u * s[j] > max(a[i] + u * s[i], a[k] + u * s[k])


def _hull_numpy(a: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Positions of the upper envelope on [0, 1] of lines a + u·s (s strictly increasing)."""
    stack: list[int] = []
    for j in range(a.size):
        while len(stack) >= 2 and not _needed(a, s, stack[-2], stack[-1], j):
            stack.pop()
        stack.append(j)
    return np.asarray(stack, dtype=np.int64)


if njit is not None:
    _needed_nb = njit(cache=True, nogil=True)(_needed)

    @njit(cache=True, nogil=True)
    def _hull_numba(a, s):  # pragma: no cover - compiled; tested against numpy
        stack = np.empty(a.size, dtype=np.int64)
        m = 0
        for j in range(a.size):
            while m >= 2 and not _needed_nb(a, s, stack[m - 2], stack[m - 1], j):
                m -= 1
            stack[m] = j
            m += 1
        return stack[:m]


def _drop_by_margin(a: np.ndarray, s: np.ndarray, idx: np.ndarray, tol: float) -> np.ndarray:
    """Drop envelope lines (sorted by slope) whose margin over their neighbours is ≤ tol."""
    while idx.size > 1:
        n = idx.size
        margin = np.full(n, -np.inf)
        for u in (0.0, 1.0, None):
            val = a + (0.0 if u is None else u) * s
            if u is None:  # the neighbours' crossing, clipped to [0, 1]
                with np.errstate(divide="ignore", invalid="ignore"):
                    cu = np.clip((a[:-2] - a[2:]) / (s[2:] - s[:-2]), 0.0, 1.0)
                mid = a[1:-1] + cu * s[1:-1] - np.maximum(a[:-2] + cu * s[:-2], a[2:] + cu * s[2:])
                margin[1:-1] = np.maximum(margin[1:-1], mid)
                continue
            others = np.full(n, -np.inf)
            others[1:] = val[:-1]
            others[:-1] = np.maximum(others[:-1], val[1:])
            ends = np.zeros(n, dtype=bool)
            ends[[0, -1]] = True  # the end lines' margins at 0 and 1; inner ones at the crossing
            margin[ends] = np.maximum(margin[ends], (val - others)[ends])
        low = margin <= tol
        if not low.any():
            break
        drop = low & ~np.r_[False, low[:-1]]  # the first of each run of neighbours
        idx, a, s = idx[~drop], a[~drop], s[~drop]
    return idx


# -- the filter ---------------------------------------------------------------------------


def _normalised(v: np.ndarray) -> np.ndarray:
    fin = np.isfinite(v)
    col = np.where(fin, v, -np.inf).max(axis=0)
    col = np.where(np.isfinite(col), col, 0.0)
    x = v - col
    spread = np.max(np.abs(x[fin])) if fin.any() else 0.0
    return x / spread if spread > 0 else np.where(fin, 0.0, -np.inf)


def _interior(b: np.ndarray, face: np.ndarray, delta: float) -> np.ndarray:
    """A point of the relative interior of Δ(face) where the LP's margin δ stays > δ/2 (|X| ≤ 1)."""
    eps = min(0.5, delta / 4.0)
    u = np.zeros_like(b)
    u[face] = 1.0 / face.sum()
    out = (1.0 - eps) * np.where(face, b, 0.0) + eps * u
    return out / out.sum()


def prune(vectors: np.ndarray, points: np.ndarray | None = None, *, tol: float = PRUNE_TOL,
          lp: str = "auto") -> Pruned:
    """The vectors of ``vectors`` ``(K, d)`` that are needed for max_α b·α on Δ_d (module docstring).

    ``points`` ``(P, d)``: extra witness points (beliefs) to try before the LPs.
    Always keeps at least one vector.
    """
    k, d = vectors.shape
    if k <= 1:
        return Pruned(np.arange(k), np.zeros((0, d)), 0)
    x = _normalised(vectors)
    cand = pointwise_dominance(x)
    if cand.size == 1:
        return Pruned(cand, np.zeros((0, d)), 0)
    if d <= 2:
        return Pruned(cand[_prune_small(x[cand], tol)], np.zeros((0, d)), 0)
    xs = x[cand]
    dead = np.isneginf(xs)
    pts = [np.eye(d), np.full((1, d), 1.0 / d)]
    if points is not None and len(points):
        pts.append(points)
    vals = values_at(np.concatenate(pts), xs)
    best = np.argmax(vals, axis=1)
    winners = sorted({int(j) for j, v in zip(best, vals.max(axis=1), strict=True) if np.isfinite(v)})
    if not winners:  # every vector is −∞ everywhere: one represents the set
        return Pruned(cand[:1], np.zeros((0, d)), 0)
    in_w = np.zeros(cand.size, dtype=bool)
    in_w[winners] = True
    rest = [j for j in range(cand.size) if not in_w[j] and not dead[j].all()]
    backend = "highs" if lp == "auto" and HAVE_HIGHSPY else ("linprog" if lp == "auto" else lp)
    solver = _HighsLP(d) if backend == "highs" else None
    w_list: list[int] = []

    def admit(j: int) -> None:
        in_w[j] = True
        w_list.append(j)
        if solver is not None:
            solver.add(xs[j])

    for j in winners:
        admit(j)
    witness, lps = [], 0
    any_dead = bool(dead.any())
    no_rows = np.zeros(0, dtype=np.int64)
    while rest:
        j = rest.pop()
        face = ~dead[j]
        ok = ~np.any(dead[w_list] & face, axis=1) if any_dead else None  # W(α): finite on F_α
        if any_dead and not ok.any():
            result = (np.inf, np.where(face, 1.0 / face.sum(), 0.0))
        else:
            lps += 1
            result = None
            if solver is not None:
                result = solver.solve(xs[j], np.flatnonzero(~ok) if any_dead else no_rows, dead[j])
            if result is None:
                result = _linprog_lp(xs[j], xs[w_list][ok] if any_dead else xs[w_list], face)
            if result is None:  # no certificate either way: keep α (keeping is always safe)
                admit(j)
                continue
        delta, b = result
        if delta <= tol:
            continue
        b = _interior(b, face, min(delta, 1.0)) if any_dead and dead[j].any() else b
        witness.append(b)
        pool = np.array(rest + [j], dtype=np.int64)
        v = values_at(b[None], xs[pool])[0]
        top = int(np.argmax(v))
        w_best = values_at(b[None], xs[w_list])[0].max()
        if v[top] > w_best:
            pick = int(pool[top])
            admit(pick)
            if pick != j:
                rest.remove(pick)
                rest.append(j)
        else:  # the LP and the direct evaluation disagree at b: keep α
            admit(j)
    keep = np.sort(cand[np.flatnonzero(in_w)])
    return Pruned(keep, np.asarray(witness).reshape(-1, d), lps)
