"""The anytime refinement of :func:`survival_em.pomdp.bounds.pomdp_bounds` (Q9 §8).

Finite-horizon heuristic search in the spirit of HSVI2 (Smith & Simmons 2005) and SARSOP
(Kurniawati, Hsu & Lee 2008), with both bounds kept per depth t = 0 … T − 1 on the planning
states:

* **lower** — a growing set Γ_t of alpha vectors, each the exact value of a conditional plan (an
  action, then for each o' a vector of Γ_{t+1}: ``succ``); Γ_{T−1} = one vector per action. A
  point-based backup at b appends the best backed-up vector when it beats Γ_t at b. The sets
  are append-only, so the successor indices stay valid and they *are* a layered plan;
  :meth:`Search.plan` extracts it (the caller evaluates it with ``evaluate_plan``).
* **upper** — the fast informed vectors q_a^t and a growing set of points (b_i, v_i) with
  v_i ≥ V_t(b_i): Ū_t(b) = min(max_a b·q_a^t, min_i [κ_i v_i + (b − κ_i b_i)·c_t]) with
  c_t = max_a q_a^t and κ_i = min_{s ∈ supp b_i} b(s)/b_i(s) (the sawtooth of
  :mod:`survival_em.pomdp._sawtooth`: b − κ_i b_i ≥ 0 and V_t is convex). A backup at b adds
  (b, max_a [R(b,a) + Σ_{o'} P(o'|b,a) Ū_{t+1}(b')]) when it improves Ū_t(b); depth T − 1 is
  exact (max_a b·r_a). Every value is an upper bound by induction (the backup is monotone).
  Both bounds are positively homogeneous, so they are evaluated on the unnormalised successors
  b G_{a,o'} (times p(·,a) for log P) directly.
* **trials** — from the root with the largest weighted gap, descend by the action of the
  largest upper Q and the observation of the largest weighted excess gap P(o')(gap(b') − ε_{t+1})
  (log P: the share of the upper value times the gap in nats), with ε_t = ζ·gap(root)·(T − t)/T;
  stop where gap(b) ≤ ε_t or at depth T − 2 (its successors are exact); back up on the way
  down and again on the way back, there after a lower-bound backup (:meth:`Search.backup_lower`)
  at the :data:`SIBLINGS` successors of the chosen action with the largest scores (the
  observations the trial did not follow: on hallway the lower bound is the slow side, and
  these backups cost no upper-bound evaluation).
* **the vectors compared** — lower_at compares a subset of Γ_t (depths 1 … T − 2): every
  :data:`SWEEP_EVERY` trials, the vectors that were nowhere the best since the last time
  (no backup's successor, no belief backed up) leave it (:meth:`Search.prune_vectors`). They
  stay in Γ_t, which the plan's successor indices point into, so every vector is still the
  exact value of a conditional plan; the root's depth 0 is never pruned, so its lower bound
  cannot fall. At the same time the points whose value the others already give at their own
  belief leave the point sets (:meth:`Search.prune_points`, HSVI2's pruning): Ū stays a
  minimum of upper bounds, and the root's upper is a running minimum.
* **corner sweeps** — every :data:`SWEEP_EVERY` trials, each corner δ_s is backed up at every
  depth (T − 2 down to 0) and the upper corners cup_t(s) (first c_t) lowered to the result:
  V_t(b) ≤ Σ_s b(s) V_t(δ_s) by convexity, so b·cup_t is an upper bound and every chord may
  use cup_t for c_t (benchmarks/RESULTS.md has what the sweeps gained).

A chord is computed as b·cup − κ_i (b_i·cup − v_i): its rounding is at the level of 2^-52 of
b·cup, not certified beyond that; for log P it is never taken below κ_i v_i, the chord's first
term (the rest is ≥ 0). The chords of a block of rows are one kernel
(:mod:`survival_em.pomdp._chords`: numba where the package's selector says so for the model,
numpy otherwise; the same formula pair by pair): a chord is formed only where
supp b_i ⊆ supp b (else κ_i = 0 and the chord is b·cup, already in the minimum), found by 64-bit
support masks in the numba path. A point at a corner (|supp b_i| = 1) is not stored: it lowers
cup_t(s) to v_i instead (v_i ≥ V_t(δ_s), so cup_t stays a corner bound; its chord is b·cup
then, and every other chord through cup_t only tightens). The root's upper bound is the running
minimum and the vector sets only grow, so more trials never loosen either.

The caller runs it under ``np.errstate(divide=, invalid=, over="ignore")`` (logs of 0, masked
0·inf). The survival objective keeps every number in logs or on a fixed per-depth, per-state log scale
c_t(s) = max_a log q_a^t(s) (the fast informed corner, ≥ any policy's value at δ_s): vectors
α = e^{c_t} α̂ with α̂ ∈ [0, 1], and each query row is rescaled by its support's largest c_t
before a product, so nothing underflows at T = 50 (a term below 2^-1074 of its row's largest
is lost). Sure death is exact: p = 0 gives α̂(s) = 0 (log P) or −inf entries (T·J_T, with
0·(−inf) = 0 as in :func:`survival_em.pomdp._prune.values_at`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from survival_em.pomdp._chords import HAVE_NUMBA, Rows, Supports
from survival_em.pomdp._prune import values_at

__all__ = ["Search"]

ZETA = 0.9  # the share of the root's gap a trial aims below (ε_t above)
SIBLINGS = 8  # the path's siblings a trial backs up (lower bound only) on its way back
SWEEP_EVERY = 32  # trials between two corner sweeps (Search.corner_sweep), the first before trial 0
_CHUNK = 2_000_000  # entries of one (rows, points) block of the sawtooth


def _ext_matvec(g: sp.csr_array, v: np.ndarray) -> np.ndarray:
    """G v with 0·(−inf) = 0 (G ≥ 0)."""
    dead = np.isneginf(v)
    out = g @ np.where(dead, 0.0, v)
    if dead.any():
        out[g @ dead.astype(np.float64) > 0] = -np.inf
    return out


def _seg_max(x: np.ndarray, starts: np.ndarray) -> np.ndarray:
    return np.maximum.reduceat(x, starts, axis=1)


def _seg_logsumexp(x: np.ndarray, starts: np.ndarray) -> np.ndarray:
    top = _seg_max(x, starts)
    shift = np.where(np.isfinite(top), top, 0.0)
    rep = np.repeat(shift, np.diff(np.r_[starts, x.shape[1]]), axis=1)
    return np.log(np.add.reduceat(np.exp(x - rep), starts, axis=1)) + shift


class Search:
    """Both bounds per depth and the trials (module docstring)."""

    def __init__(self, form, roots: np.ndarray, horizon: int, objective: str, qs: list,
                 kernels: str = "numpy"):
        self.form, self.T, self.survival = form, horizon, objective == "log_survival"
        n, n_a, n_o = form.n_states, form.n_actions, len(form.blocks[0])
        pairs = [(a, o) for a in range(n_a) for o in range(n_o) if form.blocks[a][o].nnz]
        self.pair_a = np.array([a for a, _ in pairs])
        self.pair_o = np.array([o for _, o in pairs])
        self.starts = np.flatnonzero(np.r_[True, np.diff(self.pair_a) != 0])
        self.gs = [form.blocks[a][o] for a, o in pairs]
        mats = [sp.csr_array(sp.diags(form.survival[:, a]) @ form.blocks[a][o]) if self.survival
                else form.blocks[a][o] for a, o in pairs]
        self.h_t = sp.csr_array(sp.hstack(mats, format="csr").T)  # (P·n, n)
        self.roots = roots
        self.n, self.n_o = n, n_o
        self.corner = [q.max(axis=0) for q in qs]  # c_t (logs for log P): the scale, fixed
        self.cup = [c.copy() for c in self.corner]  # the upper corners ≤ c_t (corner_sweep)
        if self.survival:
            self.fib = [np.where(np.isfinite(c), np.exp(q - np.where(np.isfinite(c), c, 0.0)), 0.0)
                        for q, c in zip(qs, self.corner, strict=True)]
        else:
            self.fib = list(qs)
        self.gamma = [Rows(n) for _ in range(horizon - 1)] + [None]
        # the vectors lower_at compares (a subset of Γ_t), their indices in Γ_t, the last trial
        # each was the best somewhere (prune_vectors)
        self.active = [Rows(n) for _ in range(horizon - 1)]
        self.ids = [Rows(1, dtype=np.int64) for _ in range(horizon - 1)]
        self.used = [Rows(1, dtype=np.int64) for _ in range(horizon - 1)]
        self.act = [[] for _ in range(horizon - 1)]
        self.succ = [[] for _ in range(horizon - 1)]
        self.keys = [dict() for _ in range(horizon - 1)]
        self.points = [Rows(n) for _ in range(horizon - 1)]
        self.ragged = [Supports(n) for _ in range(horizon - 1)]  # each point's support, 1/b_i
        self.numba = kernels == "numba" and HAVE_NUMBA
        self.extra = [Rows(1) for _ in range(horizon - 1)]  # v_i (log P), b_i·c − v_i (T·J_T)
        self.pvals = [Rows(1) for _ in range(horizon - 1)]  # v_i
        self.last = self.fib[horizon - 1]  # Γ_{T−1}: one vector per action (scaled for log P)
        self.trials, self.root_upper, self._blocks, self._stacks = 0, np.inf, {}, {}
        self.dead = [False] * (horizon - 1) + [bool(np.isneginf(self.last).any())]  # −inf in Γ_t
        self.cfac = [np.where(np.isfinite(c), 1.0, 0.0) for c in self.corner]  # e^{cup − c} (log P)

    # -- the two bounds at unnormalised rows ------------------------------------------------

    def _scaled(self, t: int, u: np.ndarray):
        """(rows on depth t's scale, their log shift): u ∘ e^{c_t − m} with m the support's max."""
        c = self.corner[t]
        m = np.where(u > 0, c[None, :], -np.inf).max(axis=1)
        shift = np.where(np.isfinite(m), m, 0.0)
        fin = np.isfinite(c)
        f = np.exp(np.minimum(np.where(fin, c, 0.0)[None, :] - shift[:, None], 0.0))
        return np.where((u > 0) & fin[None, :], u * f, 0.0), np.where(np.isfinite(m), m, -np.inf)

    def _vectors(self, t: int) -> np.ndarray:
        return self.last if t == self.T - 1 else self.gamma[t].view

    def lower_at(self, t: int, u: np.ndarray, scaled=None) -> tuple[np.ndarray, np.ndarray]:
        """(the best active vector's value, its index in Γ_t) at each row (logs for log P; −inf,
        0 with no vector yet). log P compares e^{−m} b·α̂ and takes one log per row."""
        last = t == self.T - 1
        g = self.last if last else self.active[t].view
        if not len(g):
            return np.full(len(u), -np.inf), np.zeros(len(u), dtype=np.int64)
        if not self.survival:
            vals = values_at(u, g) if self.dead[t] else u @ g.T  # (values_at's −inf scan)
            k = np.argmax(vals, axis=1)
            best = vals[np.arange(len(u)), k]
        else:
            s, m = scaled or self._scaled(t, u)
            vals = s @ g.T
            k = np.argmax(vals, axis=1)
            best = np.log(vals[np.arange(len(u)), k]) + m
        if last:
            return best, k
        self.used[t].data[k, 0] = self.trials
        return best, self.ids[t].view[k, 0]

    def bounds_at(self, t: int, u: np.ndarray):
        """(the upper bound, the best vector's value, its index) at each row of ``u`` (depth t)."""
        scaled = self._scaled(t, u) if self.survival else None
        low, k = self.lower_at(t, u, scaled)
        if t == self.T - 1:
            return low, low, k
        return self._upper(t, u, scaled), low, k

    def upper_at(self, t: int, u: np.ndarray) -> np.ndarray:
        if t == self.T - 1:
            return self.lower_at(t, u)[0]
        return self._upper(t, u, self._scaled(t, u) if self.survival else None)

    def _upper(self, t: int, u: np.ndarray, scaled) -> np.ndarray:
        if self.survival:
            s, m = scaled
            out = np.log(np.minimum((s @ self.fib[t].T).max(axis=1), s @ self.cfac[t])) + m
        else:
            out = np.minimum(values_at(u, self.fib[t]).max(axis=1),
                             values_at(u, self.cup[t][None, :])[:, 0])
        n_pts = self.points[t].n
        if not n_pts:
            return out
        extra = self.extra[t].view[:, 0]
        if self.survival:  # base_j − κ (b_i·ĉ_j − e^{v_i − m_j}) on the row's scale, ĉ_j = e^{c − m_j}
            c = self.cup[t]
            fin = np.isfinite(c)
            hat = np.where(fin[None, :], np.exp(np.minimum(
                np.where(fin, c, 0.0)[None, :] - np.where(np.isfinite(m), m, 0.0)[:, None], 0.0)), 0.0)
            base = s @ self.cfac[t]
        else:
            base = values_at(u, self.cup[t][None, :])[:, 0]
        scale = (hat, m) if self.survival else None
        step = max(1, _CHUNK // (n_pts * self.n))
        for lo in range(0, len(u), step):
            hi = min(len(u), lo + step)
            best = self.ragged[t].chords(u[lo:hi], base[lo:hi], extra, None if scale is None
                                         else (hat[lo:hi], m[lo:hi]), self.numba)
            if self.survival:
                best = np.where(np.isfinite(best), np.log(best) + m[lo:hi], np.inf)
            out[lo:hi] = np.minimum(out[lo:hi], best)
        return out

    def _add_point(self, t: int, b: np.ndarray, v: float) -> None:
        sup = b > 0
        if np.count_nonzero(sup) == 1:  # a corner: its chord is b·cup once cup(s) ≤ v
            self._lower_corners(t, np.where(sup, v, np.inf))
            return
        self._store_point(t, b, v)

    def _store_point(self, t: int, b: np.ndarray, v: float) -> None:
        self.points[t].add(b)
        self.ragged[t].add(b)
        self.pvals[t].add(v)
        # log P: v; T·J_T: b·cup − v ≥ 0 (v is below the upper bound there, ≤ b·cup)
        self.extra[t].add(v if self.survival else
                          float(values_at(b[None], self.cup[t][None, :])[0, 0]) - v)

    # -- backups -------------------------------------------------------------------------------

    def backup(self, t: int, b: np.ndarray):
        """Back both bounds up at the rows of ``b`` (normalised beliefs of depth t ≤ T − 2).

        Returns (upper, lower) at b after the update, the action of the largest upper Q, and the
        successors with their bounds (each row's pairs, flattened)."""
        kids, live = self._successors(b)
        up = np.full(len(kids), -np.inf if self.survival else 0.0)
        lo = up.copy()
        karg = np.zeros(len(kids), dtype=np.int64)
        if live.any():
            up[live], lo[live], karg[live] = self.bounds_at(t + 1, kids[live])
        r = None if self.survival else values_at(b, self.form.reward.T)
        q_up = self._action_values(up, len(b), r)
        new_up = q_up.max(axis=1)
        cur_up, cur_lo, _ = self.bounds_at(t, b)
        for k in np.flatnonzero(new_up < cur_up):
            self._add_point(t, b[k], float(new_up[k]))
        new_lo = self._keep_lower(t, self._action_values(lo, len(b), r), karg, cur_lo)
        return (np.minimum(new_up, cur_up), np.maximum(new_lo, cur_lo), np.argmax(q_up, axis=1),
                (kids, up, lo, karg))

    def backup_lower(self, t: int, b: np.ndarray) -> None:
        """The lower half of :meth:`backup` alone at the rows of ``b`` (depth t ≤ T − 2)."""
        kids, live = self._successors(b)
        lo = np.full(len(kids), -np.inf if self.survival else 0.0)
        karg = np.zeros(len(kids), dtype=np.int64)
        if live.any():
            lo[live], karg[live] = self.lower_at(t + 1, kids[live])
        r = None if self.survival else values_at(b, self.form.reward.T)
        self._keep_lower(t, self._action_values(lo, len(b), r), karg, self.lower_at(t, b)[0])

    def _successors(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The unnormalised successor beliefs of each row of ``b``, one per (action, observation)
        pair (flattened, row by row), and which of them are reached (mass > 0)."""
        kids = np.asarray(self.h_t @ b.T).T.reshape(len(b) * len(self.gs), self.n)
        return kids, kids.sum(axis=1) > 0

    def _action_values(self, per_pair: np.ndarray, nb: int, reward) -> np.ndarray:
        """(nb, A) Q from the pairs' values: log-sum per action (log P; ``reward`` None), else
        the sum plus the expected reward ``reward`` (nb, A)."""
        pairs = per_pair.reshape(nb, len(self.gs))
        if reward is None:
            return _seg_logsumexp(pairs, self.starts)
        return np.add.reduceat(pairs, self.starts, axis=1) + reward

    def _keep_lower(self, t: int, q_lo: np.ndarray, karg: np.ndarray, cur_lo: np.ndarray) -> np.ndarray:
        """Add the vector of each row's best lower action where it beats ``cur_lo`` (or Γ_t is
        empty); the rows' best lower Q."""
        nb = len(q_lo)
        a_lo = np.argmax(q_lo, axis=1)
        new_lo = q_lo[np.arange(nb), a_lo]
        karg2 = karg.reshape(nb, len(self.gs))
        for k in range(nb):
            if new_lo[k] > cur_lo[k] or not self.gamma[t].n:
                self._add_vector(t, int(a_lo[k]), karg2[k])
        return new_lo

    def _add_vector(self, t: int, a: int, karg: np.ndarray) -> None:
        mine = np.flatnonzero(self.pair_a == a)
        succ = np.full(self.n_o, -1, dtype=np.int64)
        succ[self.pair_o[mine]] = karg[mine]
        key = (a, succ.tobytes())
        if key in self.keys[t]:
            return
        nxt = self._vectors(t + 1)
        x = nxt[karg[mine]].ravel()  # Σ_p G_p g_p = [G_p …] [g_p; …], one product per action
        if self.survival:  # log α = log p + M_a + log Σ_p G̃_p α̂, α̂_t = e^{log α − c_t}
            mats, top = self._scaled_blocks(t, a)
            total = mats @ x
            log_v = np.log(self.form.survival[:, a]) + top + np.log(total)
            c = self.corner[t]
            if np.any(np.isfinite(log_v) & ~np.isfinite(c)):
                raise RuntimeError("a plan survives where the fast informed bound says it cannot")
            vec = np.where(np.isfinite(c), np.exp(log_v - np.where(np.isfinite(c), c, 0.0)), 0.0)
        else:
            if a not in self._stacks:
                self._stacks[a] = sp.csr_array(sp.hstack([self.gs[p] for p in mine], format="csr"))
            vec = self.form.reward[:, a] + _ext_matvec(self._stacks[a], x)
        self.dead[t] = self.dead[t] or bool(np.isneginf(vec).any())
        self.keys[t][key] = self.gamma[t].add(vec)
        self.active[t].add(vec)
        self.ids[t].add(self.keys[t][key])
        self.used[t].add(self.trials)
        self.act[t].append(a)
        self.succ[t].append(succ)

    def _scaled_blocks(self, t: int, a: int):
        """[G̃_p …] with G̃_p[s, s'] = G_p[s, s'] e^{c_{t+1}(s') − M_a(s)} for the pairs p of a side
        by side, and M_a (the largest c_{t+1} on row s of any of them; 0 where none is finite),
        cached per (t, a)."""
        key = (t, a)
        if key not in self._blocks:
            c = self.corner[t + 1]
            mine = np.flatnonzero(self.pair_a == a)
            top = np.full(self.n, -np.inf)
            for p in mine:
                g = self.gs[p]
                rows = np.repeat(np.arange(self.n), np.diff(g.indptr))
                np.maximum.at(top, rows, c[g.indices])
            top = np.where(np.isfinite(top), top, 0.0)
            mats = []
            for p in mine:
                g = self.gs[p]
                rows = np.repeat(np.arange(self.n), np.diff(g.indptr))
                cc = c[g.indices]
                fin = np.isfinite(cc)
                data = np.where(fin, g.data * np.exp(np.where(fin, cc, 0.0) - top[rows]), 0.0)
                mats.append(sp.csr_array((data, g.indices, g.indptr), shape=g.shape))
            self._blocks[key] = (sp.csr_array(sp.hstack(mats, format="csr")), top)
        return self._blocks[key]

    def prune_points(self) -> None:
        """Drop, depth by depth, each point whose upper value the rest already give at its own
        belief (the fast informed or corner bound, or a kept point's chord ≤ v_i there; oldest
        first, so of two that cover each other one stays: HSVI2's pruning). Ū stays a minimum
        of upper bounds, so nothing certified changes; it may rise off the points (the root's
        upper is a running minimum). log P: the chords on the depth's scale e^{max cup}, and a
        depth whose corners span more than e^{±600} is left as it is."""
        for t in range(self.T - 1):
            n_pts = self.points[t].n
            if n_pts < 2:
                continue
            pts, v = self.points[t].view, self.pvals[t].view[:, 0]
            on = pts > 0
            with np.errstate(divide="ignore", invalid="ignore"):
                kappa = np.where(on[None, :, :], pts[:, None, :] / np.where(on, pts, 1.0)[None],
                                 np.inf).min(axis=2)  # κ_j(b_i) at [i, j]
            cup = self.cup[t]
            if self.survival:
                fin = np.isfinite(cup)
                top = np.max(cup[fin], initial=-np.inf)
                if not np.isfinite(top) or np.any(cup[fin] < top - 600.0) or np.any(v < top - 600.0):
                    continue
                e = np.where(fin, np.exp(cup - top), 0.0)
                base, ev = pts @ e, np.exp(v - top)
                chord = np.maximum(base[:, None] - kappa * (base[None, :] - ev[None, :]),
                                   kappa * ev[None, :])
                own = np.minimum(base, (pts @ self.fib[t].T).max(axis=1)) <= ev
                covered = chord <= ev[:, None]
            else:
                base = values_at(pts, cup[None, :])[:, 0]
                chord = base[:, None] - kappa * (base - v)[None, :]
                own = np.minimum(base, values_at(pts, self.fib[t]).max(axis=1)) <= v
                covered = chord <= v[:, None]
            np.fill_diagonal(covered, False)
            keep = ~own
            for i in range(n_pts):
                if keep[i] and np.any(covered[i] & keep):
                    keep[i] = False
            if keep.all():
                continue
            kept, vals = pts[keep].copy(), v[keep].copy()
            self.points[t], self.ragged[t] = Rows(self.n), Supports(self.n)
            self.pvals[t], self.extra[t] = Rows(1), Rows(1)
            for b, val in zip(kept, vals, strict=True):
                self._store_point(t, b, float(val))

    def prune_vectors(self, since: int) -> None:
        """Stop comparing the vectors of depths 1 … T − 2 that were nowhere the best since trial
        ``since``. They stay in Γ_t (the plan's successors point into it), so every vector is
        still a conditional plan's value and the root's lower bound (depth 0, never pruned)
        cannot fall; the search only sees fewer candidates."""
        for t in range(1, self.T - 1):
            keep = np.flatnonzero(self.used[t].view[:, 0] >= since)
            if len(keep) == self.used[t].n:
                continue
            for rows in (self.active[t], self.ids[t], self.used[t]):
                kept = rows.view[keep].copy()
                rows.n = len(keep)
                rows.data[:rows.n] = kept

    def corner_sweep(self) -> None:
        """Back up every corner δ_s, depth T − 2 down to 0, and lower the upper corners to the
        result: V_t(δ_s) ≤ it, and V_t(b) ≤ Σ_s b(s) V_t(δ_s) (convexity), so b·cup stays an
        upper bound, and so does every chord through it (the sawtooth needs cup(s) ≥ V_t(δ_s)
        alone; a point's b_i·cup − v_i may turn negative, and its chord is then above b·cup)."""
        eye = np.eye(self.n)
        for t in range(self.T - 2, -1, -1):
            self._lower_corners(t, self.backup(t, eye)[0])

    def _lower_corners(self, t: int, up: np.ndarray) -> None:
        """cup_t = min(cup_t, up) for ``up`` ≥ V_t(δ_s) (+inf: no news), and what reads it."""
        if not np.any(up < self.cup[t]):
            return
        self.cup[t] = np.minimum(self.cup[t], up)
        if self.survival:
            c = self.corner[t]
            fin = np.isfinite(c)
            self.cfac[t] = np.where(fin, np.exp(self.cup[t] - np.where(fin, c, 0.0)), 0.0)
        elif self.points[t].n:
            ex = values_at(self.points[t].view, self.cup[t][None, :])[:, 0] - self.extra_values(t)
            self.extra[t].data[:self.points[t].n, 0] = ex

    def extra_values(self, t: int) -> np.ndarray:
        """The points' upper values v_i."""
        return self.pvals[t].view[:, 0]

    # -- the roots, a trial, the plan ----------------------------------------------------------

    def root_bounds(self) -> tuple[float, float, np.ndarray, np.ndarray]:
        """(upper, lower) over all roots (running minimum of the upper) and per root."""
        up, lo = self.upper_at(0, self.roots), self.lower_at(0, self.roots)[0]
        total = (lambda x: float(np.logaddexp.reduce(x))) if self.survival else (lambda x: float(np.sum(x)))
        self.root_upper = min(self.root_upper, total(up))
        return self.root_upper, total(lo), up, lo

    def _gap(self, up, lo):
        return np.where(up == lo, 0.0, up - lo)

    def trial(self) -> None:
        if self.trials % SWEEP_EVERY == 0:
            self.corner_sweep()
            if self.trials:
                self.prune_vectors(self.trials - SWEEP_EVERY)
                self.prune_points()
        _, _, up, lo = self.root_bounds()
        mass = self.roots.sum(axis=1)
        if self.survival:
            g = self._gap(up, lo)
            score = np.where(g > 0, np.exp(up - np.max(up)) * g, 0.0)
        else:
            score = self._gap(up, lo)
        r = int(np.argmax(score))
        b = self.roots[r] / mass[r]
        eps0 = ZETA * (score[r] / (np.exp(up[r] - np.max(up)) if self.survival else mass[r]))
        path, t = [], 0
        while True:
            u_b, l_b, a_star, kin = self.backup(t, b[None])
            eps = eps0 * (self.T - t) / self.T
            if t + 1 >= self.T - 1 or self._gap(u_b, l_b)[0] <= eps:
                break
            kids, up, lo = kin[0], kin[1], kin[2]
            mine = np.flatnonzero(self.pair_a == a_star[0])
            cu, cl = up[mine], lo[mine]
            g = self._gap(cu, cl)
            eps1 = eps0 * (self.T - t - 1) / self.T
            w = kids[mine].sum(axis=1)
            if self.survival:
                share = np.exp(cu - np.logaddexp.reduce(cu)) if np.isfinite(cu).any() else 0 * cu
                score = np.where(g > 0, share * (g - eps1), -np.inf)
            else:
                score = np.where(g > 0, g - w * eps1, -np.inf)
            j = int(np.argmax(score))
            if not score[j] > 0:
                break
            top = np.argsort(-score, kind="stable")[:SIBLINGS]
            sib = mine[top[score[top] > -np.inf]]  # the largest scores, each with a gap
            path.append((t, b, kids[sib] / kids[sib].sum(axis=1, keepdims=True)))
            b = kids[mine[j]] / w[j]
            t += 1
        for t, b, sib in reversed(path):  # every successor anew: the new points and vectors reach
            if len(sib) and t + 1 <= self.T - 2:  # the siblings of the path too
                self.backup_lower(t + 1, sib)
            self.backup(t, b[None])
        self.trials += 1

    def plan(self):
        """(root nodes, actions per depth, successors per depth) of the vectors' plan."""
        node = self.lower_at(0, self.roots)[1]
        actions = [np.asarray(a, dtype=np.int64) for a in self.act]
        actions.append(np.arange(self.form.n_actions, dtype=np.int64))
        succ = [np.stack(s).astype(np.int64) for s in self.succ]
        return node, tuple(actions), tuple(succ)
