"""The sawtooth upper bound at sampled beliefs, on top of the fast informed bound (Q9 §8).

V_t is convex on the simplex, so at any b it lies below every chord: for a point b_i with an
upper value v_i ≥ V_t(b_i) and the corner values c(s) ≥ V_t(δ_s),

    V_t(b) ≤ b·c − κ_i(b) (b_i·c − v_i),     κ_i(b) = min_{s: b_i(s) > 0} b(s) / b_i(s)

(b = κ b_i + (1 − κ) q with q in the simplex, and V_t(q) ≤ q·c; Hauskrecht 2000's sawtooth).
With c(s) = max_a α_a^t(s) and the fast informed bound max_a b·α_a^t itself, the upper value of
depth t + 1 is Ū_{t+1}(b) = min(FIB_{t+1}(b), min_i sawtooth_i(b)); the sampled beliefs of depth
t are backed up against it, v_t(b) = min(FIB_t(b), max_a [R(b,a) + Σ_{o'} P(o'|b,a) Ū_{t+1}(b')]),
every step an upper bound by induction (the Bellman backup is monotone). The survival objective
is the same in linear space on a per-depth scale e^{m_t} (W is positively homogeneous, so a
scalar changes no comparison); T·J_T with a −inf corner (sure death) falls back to the fast
informed bound (chords through −inf are not formed).
"""

from __future__ import annotations

import numpy as np

__all__ = ["sawtooth_upper"]

_CHUNK = 4_000_000  # entries of one (queries, points, states) ratio block


def _upper_at(b: np.ndarray, points: np.ndarray, gap: np.ndarray, corner: np.ndarray,
              fib: np.ndarray) -> np.ndarray:
    """min(max_a b·α_a, min_i [b·c − κ_i(b) gap_i]) for each row of ``b``.

    κ_i(b) > 0 only when supp b_i ⊆ supp b (found by one product of 0/1 matrices); the ratios
    are formed for those pairs alone (beliefs after an observation have small supports)."""
    base = b @ corner
    out = np.minimum((b @ fib.T).max(axis=1), base)
    support = points > 0
    inv = np.where(support, 1.0 / np.where(support, points, 1.0), np.inf)
    useful = np.flatnonzero(gap > 0)
    if not useful.size:
        return out
    sup_f = support[useful].astype(np.float64)
    step = max(1, _CHUNK // max(1, useful.size * b.shape[1]))
    for lo in range(0, len(b), step):
        chunk = b[lo:lo + step]
        q, i = np.nonzero(((chunk == 0).astype(np.float64) @ sup_f.T) == 0)
        if not q.size:
            continue
        k = useful[i]
        with np.errstate(invalid="ignore"):  # 0·inf off the support
            kappa = np.where(support[k], chunk[q] * inv[k], np.inf).min(axis=1)
        cut = np.zeros(len(chunk))
        np.maximum.at(cut, q, kappa * gap[k])
        out[lo:lo + step] = np.minimum(out[lo:lo + step], base[lo:lo + step] - cut)
    return out


def _scaled(qs: list, survival: bool):
    """Per depth t ≥ 1: (α_a^t on the depth's scale, the scale m_t)."""
    out = [None] * len(qs)
    for t, q in enumerate(qs):
        if q is None:
            continue
        if not survival:
            out[t] = (q, 0.0)
            continue
        fin = q[np.isfinite(q)]
        m = float(fin.max()) if fin.size else 0.0
        out[t] = (np.exp(q - m), m)
    return out


def sawtooth_upper(form, roots: np.ndarray, beliefs: list, qs: list, objective: str) -> float:
    """The sawtooth bound at the roots (module docstring), in the units of the optimum; +inf
    where it does not apply (T·J_T with −inf in the fast informed vectors, one depth)."""
    survival = objective == "log_survival"
    horizon = len(beliefs)
    if horizon == 1 or (not survival and not all(np.all(np.isfinite(q)) for q in qs[1:])):
        return np.inf
    scaled = _scaled(qs, survival)
    table = form.survival if survival else form.reward
    fib_last, m_next = scaled[horizon - 1]
    values = (beliefs[-1] @ (table / np.exp(m_next) if survival else table)).max(axis=1)
    for t in range(horizon - 2, -1, -1):
        fib_next, m_next = scaled[t + 1]
        corner = fib_next.max(axis=0)
        points = beliefs[t + 1]
        gap = np.maximum(points @ corner - values, 0.0)
        m_t = scaled[t][1] if t > 0 else m_next
        pts = beliefs[t]
        best = np.full(len(pts), -np.inf)
        for a, per_o in enumerate(form.blocks):
            acc = np.zeros(len(pts)) if survival else pts @ form.reward[:, a]
            base = pts * form.survival[:, a][None, :] if survival else pts
            for g in per_o:
                u = np.asarray((g.T @ base.T).T)
                mass = u.sum(axis=1)
                live = mass > 0
                if live.any():
                    kid = u[live] / mass[live, None]
                    acc[live] += mass[live] * _upper_at(kid, points, gap, corner, fib_next)
            best = np.maximum(best, acc * np.exp(m_next - m_t) if survival else acc)
        values = best if t == 0 else np.minimum(best, (pts @ scaled[t][0].T).max(axis=1))
    w = roots.sum(axis=1)
    if survival:
        total = float(w @ values)
        with np.errstate(divide="ignore"):
            return float(np.log(total)) + m_t if total > 0 else -np.inf
    return float(w @ values)
