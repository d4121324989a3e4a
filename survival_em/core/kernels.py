"""Fused per-row kernels of the recursions, numba or pure numpy (private).

Each kernel reads the ``(S*A, S)`` transition matrix (or its transpose) once and
does all the per-state work of a step while the row is in cache:

* :func:`hard_backup`  Vₜ = max_a [r + γ P z] and the first argmax (value iteration);
* :func:`log_hard_backup`  log Wₜ = max_a [r + log P e^z] and its argmax (survival DP),
  with the exact underflow rule of :func:`survival_em.core.sparse.log_matvec`;
* :func:`em_backup`  one backward step of an E-step (soft-Bellman: Ψ = r + P z; posterior:
  Ψ = r + log P e^z) in the fast form (log π in; π_Q = e/Σe and log π_Q out), and, when
  asked, the same step of the new policy's log βₜ and Jₜ (its survival and T·J_T), all
  from one read of the matrix (a product with two or three columns);
* :func:`forward_step`  d' = Pᵀ w and log f' = log Pᵀ e^{log w} in one pass (``evaluate``).

The numba kernels (:mod:`survival_em.core.numba_kernels`) read the coefficients through
a codebook (:func:`survival_em.core.operands.codebook`: one byte per non-zero
instead of eight when the matrix has at most 256 distinct values, two up to 65,536; the
same values bit for bit), with unsigned counters (no wrap-around test per load); the
E-step's three columns and the forward step's two are gathered from one interleaved array.

The backend: one selector for every kernel of the package, :mod:`survival_em.core.backend`
(re-exported here); the numpy path is the reference, and tests/core/test_kernels.py checks that
the two agree (bitwise for the sums, ~1e-15 relative for exp/log), forcing each.

Extended reals: survival may be 0, so r = −inf; every kernel keeps −inf exact, uses
0·(−inf) = 0 where a probability is 0 (an event of probability 0 contributes nothing),
and never forms −inf − (−inf). A state whose every action has Ψ + log π = −inf keeps its
prior in the E-step (π_Q = π^k there; proofs/recursions.md §8).
"""

from __future__ import annotations

import numpy as np

from survival_em.core import backups as bk
from survival_em.core import sparse as _sparse
from survival_em.core.backend import (  # noqa: F401 - the selector, re-exported
    AUTO_MIN_NNZ,
    COMPILING,
    HAVE_NUMBA,
    MODES,
    BackendError,
    _numpy,
    backend,
    call_backend,
    mode,
    use_backend,
)
from survival_em.core.operands import (  # noqa: F401 - re-exported for the kernels' users
    _VALUES,
    CODEBOOK_MAX,
    codebook,
    matrix_operands,
    reward_operand,
    row_excess,
    row_excess_operand,
    survival_operand,
    survival_table,
    use_codebook,
    use_templates,
)

__all__ = ["backend", "mode", "use_backend", "call_backend", "AUTO_MIN_NNZ", "MODES", "COMPILING",
           "use_codebook", "use_templates", "codebook", "CODEBOOK_MAX",
           "hard_backup", "log_hard_backup", "em_backup", "forward_step", "matvec",
           "matvec_chosen", "policy_backward", "ChosenRows", "HAVE_NUMBA",
           "BackendError"]



from survival_em.core.operands import (
    Correction,
    EStepOut,
    Message,
    PerRow,
    Policy,
    Record,
    Rows,
    Weights,
)

# ---------------------------------------------------------------------------------------
# numba kernels (compiled on first use, cached on disk)
# ---------------------------------------------------------------------------------------
if HAVE_NUMBA:
    from survival_em.core.numba_kernels import (
        _nb_em,
        _nb_forward,
        _nb_hard,
        _nb_log_hard,
        _nb_matvec,
        _nb_matvec_chosen,
        _nb_policy_backward,
        _nb_prepare,
        _nb_scale,
        _nb_support,
    )




def block_ranges(op: _sparse.BlockedCSR, align: int) -> list[tuple[int, int]]:
    return [(a // align, b // align) for a, b in zip(op.starts[:-1], op.starts[1:], strict=True)]


def run_blocks(op: _sparse.BlockedCSR, align: int, fn) -> list:
    """``[fn(lo, hi)]`` over the row blocks of ``op`` (in units of ``align`` rows), on the pool."""
    ranges = block_ranges(op, align)
    if len(ranges) == 1:
        return [fn(*ranges[0])]
    pool = _sparse.thread_pool()
    return [f.result() for f in [pool.submit(fn, lo, hi) for lo, hi in ranges]]


def masked_dot(weights: np.ndarray, values: np.ndarray) -> float:
    """Σ weights·values over weights > 0 (0·(−inf) = 0)."""
    pos = weights > 0
    if pos.all():
        return float(weights @ values)
    return float(weights[pos] @ values[pos])


# ---------------------------------------------------------------------------------------
# the kernels, dispatched
# ---------------------------------------------------------------------------------------
_NO_CORR = np.zeros(1)  # no row-sum correction (never read)
_NO_OUT = np.zeros(1)  # log π_Q not kept (never written)
_NO_COLUMNS = np.zeros((1, 3))


def hard_backup(model, z: np.ndarray, discount: float = 1.0, offset: float = 0.0,
                out_arg: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``max_a [r + γ P z + offset·δ]`` and its first argmax, shape (S,) each.

    ``offset``: the scalar M that ``z`` is shifted by (z = V − M), so that the result is
    ``max_a [r + P V] − M`` exactly for rows whose sums are off 1 by δ (:func:`row_excess`).
    ``out_arg``: an (S,) integer array the argmax is written to (and returned), e.g. a row of
    a planner's action table.
    """
    n_s, n_a = model.n_states, model.n_actions
    excess = row_excess(model)
    corr = excess if offset != 0.0 else None
    if _numpy(model):
        y = _sparse.matvec(model.backward_operator, z)
        if discount != 1.0:
            y *= discount
        if corr is not None:
            y += offset * corr
        from survival_em.core.backups import max_actions

        return _into(max_actions(y.reshape(n_s, n_a) + model.reward), out_arg)
    v, arg = np.empty(n_s), _arg_out(n_s, out_arg)
    mat = matrix_operands(model)
    reward = reward_operand(model)
    correction = Correction(_corr_operand(model, excess), float(offset), 0.0, corr is not None)
    run_blocks(model.backward_operator, n_a, lambda lo, hi: _nb_hard(
        Rows(mat, n_a, lo, hi), z, reward, float(discount), correction, v, arg))
    return v, arg


def log_hard_backup(model, z: np.ndarray, out_arg: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """``max_a [r + log P e^z]`` and its first argmax, exact in log space (``out_arg`` as in
    :func:`hard_backup`)."""
    top = float(np.max(z))
    n_s, n_a = model.n_states, model.n_actions
    if top == -np.inf:
        return _into((np.full(n_s, -np.inf), np.zeros(n_s, dtype=np.int32)), out_arg)
    if _numpy(model):
        return _into(bk.max_actions(bk.log_q_values(model, z)), out_arg)
    scaled = np.exp(z - top)
    v, arg = np.empty(n_s), _arg_out(n_s, out_arg)
    mat = matrix_operands(model)
    message = Message(z, scaled, top)
    per_row = PerRow(reward_operand(model), survival_operand(model))
    run_blocks(model.backward_operator, n_a, lambda lo, hi: _nb_log_hard(
        Rows(mat, n_a, lo, hi), message, per_row, v, arg))
    return v, arg


def _corr_operand(model, excess: np.ndarray | None):
    """The row-sum correction as the kernels read it, whether or not a call applies it: the
    model's :func:`row_excess_operand` when it has an excess, else a placeholder. One type
    per model, so a kernel compiles once for the calls with and without an offset."""
    return _NO_CORR if excess is None else row_excess_operand(model)


def _read_only(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a``: numba compiles a kernel per writeable flag of its inputs,
    and a policy's table comes either way; one flag, one compile."""
    if not a.flags.writeable:
        return a
    view = a.view()
    view.flags.writeable = False
    return view


def _arg_out(n_s: int, out_arg: np.ndarray | None) -> np.ndarray:
    return np.empty(n_s, dtype=np.int32) if out_arg is None else out_arg


def _into(result, out_arg):
    """``(v, arg)`` with ``arg`` copied into ``out_arg`` (and returned as it) when given."""
    v, arg = result
    if out_arg is None:
        return v, arg
    out_arg[...] = arg
    return v, out_arg


def _scaled_into(z: np.ndarray, out: np.ndarray) -> float:
    """:func:`_scaled` written into ``out``; returns the top. A message already shifted to
    top 0 (the E-step's) is exp'd directly: e^{z − 0} is e^z bit for bit."""
    top = float(np.max(z))
    if top == -np.inf:
        out[...] = 0.0
        return 0.0
    np.exp(z if top == 0.0 else z - top, out=out)
    return top


def _scaled(z: np.ndarray) -> tuple[np.ndarray, float]:
    """``(e^{z − top}, top)`` with top = max z (zeros and 0 when z is all −inf)."""
    out = np.empty_like(z)
    return out, _scaled_into(z, out)


def em_backup(model, z: np.ndarray, log_space: bool, prior: np.ndarray, log_prior: np.ndarray,
              out_p: np.ndarray, out_log: np.ndarray, *, record: tuple | None = None,
              offsets: tuple[float, float] = (0.0, 0.0), columns: np.ndarray | None = None):
    """One backward E-step: ``x = Ψ + log π``, ``V = log Σ_a e^x``, ``π_Q = e^{x−max}/Σ``.

    ``z``: Vₜ₊₁ (soft-Bellman, Ψ = r + P z) or log βₜ₊₁ (posterior, ``log_space``), shifted.
    ``prior``, ``log_prior``: π^k_t and log π^k_t, (S, A); ``out_p``, ``out_log`` receive
    π_Q,t and log π_Q,t and may be the same arrays (each state is read before it is written);
    ``out_log`` None: log π_Q,t is not kept (one (S, A) table less to write a step).
    ``record = (z_beta, z_j)``: the new policy's shifted log βₜ₊₁ and Jₜ₊₁; then its log βₜ and
    Jₜ are returned too (unshifted by this step). ``offsets``: the shifts of the additive
    columns (Vₜ₊₁ when not ``log_space``, and Jₜ₊₁), for the row-sum correction of
    :func:`hard_backup`. ``columns``: an (S, 3) float64 scratch array the record's three
    columns are packed into (a caller running many steps passes the same one: a fresh 4.7 MB
    array a step on the paper grid cost more than the packing).

    Returns ``(V, max |π_Q − π^k|, log β or None, J or None)``.
    """
    n_s, n_a = model.n_states, model.n_actions
    v = np.empty(n_s)
    out_b = np.empty(n_s) if record is not None else None
    out_j = np.empty(n_s) if record is not None else None
    excess = row_excess(model)
    corr = excess if any(o != 0.0 for o in offsets) else None
    if _numpy(model):
        change = _em_numpy(model, z, log_space, (prior, log_prior), record,
                           (out_p, out_log, v, out_b, out_j), (corr, offsets))
        return v, change, out_b, out_j
    scaled, top = _scaled(z) if log_space else (z, 0.0)
    if record is not None:
        z_beta, z_j = record
        columns = np.empty((n_s, 3)) if columns is None else columns
        columns[:, 0] = scaled if log_space else z
        top_beta = _scaled_into(z_beta, columns[:, 1])
        columns[:, 2] = z_j
    else:
        z_beta = z
        columns = _NO_COLUMNS
        top_beta = 0.0
        out_b = out_j = v  # not written
    mat = matrix_operands(model)
    write_log = out_log is not None
    message = Message(z, scaled, top)
    rec = Record(record is not None, z_beta, top_beta, columns)
    correction = Correction(_corr_operand(model, excess), float(offsets[0]), float(offsets[1]),
                            corr is not None)
    per_row = PerRow(reward_operand(model), survival_operand(model))
    prior_policy = Policy(prior.reshape(-1), log_prior.reshape(-1))
    out = EStepOut(out_p.reshape(-1), out_log.reshape(-1) if write_log else _NO_OUT, write_log,
                   v, out_b, out_j)
    changes = run_blocks(model.backward_operator, n_a, lambda lo, hi: _nb_em(
        Rows(mat, n_a, lo, hi), message, log_space, rec, correction, per_row, prior_policy,
        out))
    if record is None:
        out_b = out_j = None
    return v, max(changes), out_b, out_j


def _log_column(model, y: np.ndarray, z: np.ndarray, top: float) -> np.ndarray:
    """log of the column ``y = P e^{z − top}`` with the exact rule for low rows."""
    return _sparse.log_finish(model.backward_operator, y, z, top)


def _em_numpy(model, z, log_space, prior_policy, record, out, correction):
    """The reference of :func:`em_backup`: scipy products (2-3 columns at once), numpy rows.
    ``prior_policy`` = (π^k, log π^k), ``out`` = (π_Q, log π_Q or None, V, log β, J),
    ``correction`` = (the row excess or None, the two offsets)."""
    prior, log_prior = prior_policy
    out_p, out_log, v, out_b, out_j = out
    corr, offsets = correction
    n_s, n_a = model.n_states, model.n_actions
    cols = []
    if log_space:
        scaled, top = _scaled(z)
        cols.append(scaled)
    else:
        cols.append(z)
    if record is not None:
        z_beta, z_j = record
        scaled_beta, top_beta = _scaled(z_beta)
        cols += [scaled_beta, z_j]
    y = _sparse.matvec(model.backward_operator, np.stack(cols, axis=1) if len(cols) > 1 else cols[0])
    y = y.reshape(n_s * n_a, -1)
    if log_space:
        psi = _log_column(model, np.ascontiguousarray(y[:, 0]), z, top)
    else:
        psi = y[:, 0].copy()
        if corr is not None:
            psi += offsets[0] * corr
    x = psi.reshape(n_s, n_a)
    x += model.reward
    x += log_prior
    m = x.max(axis=1)
    dead = m == -np.inf
    shift = np.where(dead, 0.0, m)
    with np.errstate(invalid="ignore"):
        x -= shift[:, None]
    e = np.exp(x)
    tot = e.sum(axis=1)
    with np.errstate(divide="ignore"):
        lt = np.log(tot)
    v[:] = np.where(dead, -np.inf, m + lt)
    p = e / np.where(dead, 1.0, tot)[:, None]
    with np.errstate(invalid="ignore"):
        lp = x - lt[:, None]
    p[dead] = prior[dead]
    lp[dead] = log_prior[dead]
    change = float(np.max(np.abs(p - prior))) if p.size else 0.0
    out_p[...] = p
    if out_log is not None:
        out_log[...] = lp
    if record is not None:
        lb = _log_column(model, np.ascontiguousarray(y[:, 1]), z_beta, top_beta).reshape(n_s, n_a)
        pj = y[:, 2].copy()
        if corr is not None:
            pj += offsets[1] * corr
        pj = pj.reshape(n_s, n_a)
        pos = p > 0
        with np.errstate(invalid="ignore"):
            u = np.where(pos, lp + model.reward + lb, -np.inf)
        bt = u.max(axis=1)
        fin = bt > -np.inf
        with np.errstate(invalid="ignore", divide="ignore"):
            acc = np.exp(u - np.where(fin, bt, 0.0)[:, None]).sum(axis=1)
            out_b[:] = np.where(fin, np.log(acc) + bt, -np.inf)
        with np.errstate(invalid="ignore"):
            out_j[:] = np.where(pos, p * (model.reward + pj), 0.0).sum(axis=1)
    return change


def forward_step(model, weights: np.ndarray, log_w: np.ndarray, top: float,
                 scaled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``d' = Pᵀ w`` and ``log Pᵀ e^{log w}`` (``scaled = e^{log w − top}``), one read of Pᵀ."""
    if _numpy(model):
        return bk.push_forward(model, weights), bk.log_push_forward(model, log_w, top, scaled)
    pair = np.empty((weights.size, 2))
    pair[:, 0], pair[:, 1] = weights.reshape(-1), scaled.reshape(-1)
    return forward_fused(model, pair, log_w.reshape(-1), top, False)


# ---------------------------------------------------------------------------------------
# evaluate's step on the numba kernels (numba only: the numpy reference is
# survival_em.core.forward.NumpySteps)
# ---------------------------------------------------------------------------------------
_NO_LOG = np.zeros((1, 1))


def forward_fused(model, pair: np.ndarray, log_w: np.ndarray, top: float, zero_dead: bool
                  ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`forward_step` from the interleaved ``pair`` = (w, e^{log w − top}), shape (S·A, 2).

    ``zero_dead``: no product of a coefficient and a finite input's scaled value underflows
    (:func:`evaluate_scale`'s smallest value times the smallest coefficient is normal), so a
    row summing to exactly 0 is −inf without its exact walk."""
    n_s = model.n_states
    d, lf = np.empty(n_s), np.empty(n_s)
    mat = matrix_operands(model, "forward")
    weights = Weights(pair, log_w, top)
    run_blocks(model.forward_operator, 1, lambda lo, hi: _nb_forward(
        Rows(mat, 1, lo, hi), weights, bool(zero_dead), d, lf))
    return d, lf


def evaluate_prepare(model, forward: tuple[np.ndarray, np.ndarray],
                     policy: tuple[np.ndarray, np.ndarray | None], sure_death: bool,
                     written: tuple[np.ndarray, np.ndarray], live_rows: np.ndarray, cap: int
                     ) -> tuple[list[float], float, np.ndarray | None]:
    """w = d·π into ``pair[:, 0]`` and log w = (log f + log π) + r into ``log_w`` (S·A,), in one
    pass, for ``forward`` = (d, log f), ``written`` = (pair, log w). ``policy`` = (π as (S, A),
    log π), or a deterministic policy's (actions (S,), None). Returns the blocks' Σ w·r
    (over w > 0 when ``sure_death``: 0·log 0 = 0), max log w, and the live rows (log w finite
    or w > 0), increasing, when they are at most ``cap`` (else None); ``live_rows`` (S·A,)
    int64 is the buffer they are written to."""
    n_a = model.n_actions
    probs, log_probs = policy
    reward = reward_operand(model)
    lp = _NO_LOG if log_probs is None else log_probs
    probs = _read_only(probs)
    ranges = block_ranges(model.backward_operator, n_a)
    read = Policy(probs, lp)
    res = run_blocks(model.backward_operator, n_a, lambda lo, hi: _nb_prepare(
        (n_a, lo, hi), forward, read, reward, bool(sure_death), written, live_rows,
        min(cap, (hi - lo) * n_a)))
    counts = [r[2] for r in res]
    rows = None
    if sum(counts) <= cap:
        rows = np.concatenate([live_rows[lo * n_a: lo * n_a + c]
                               for (lo, _), c in zip(ranges, counts, strict=True)])
    return [r[0] for r in res], max(r[1] for r in res), rows


def support_forward(model, rows: np.ndarray, pair: np.ndarray, log_w: np.ndarray, top: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`forward_fused` from the live rows (s, a) only (increasing): P's rows scattered,
    the same sums bit for bit; one thread (the rows are few)."""
    n_s = model.n_states
    d, y, lf = np.empty(n_s), np.empty(n_s), np.empty(n_s)
    reached = np.empty(n_s, dtype=np.uint8)
    _nb_support(matrix_operands(model), matrix_operands(model, "forward"), rows,
                model.n_actions, Weights(pair, log_w, top), (d, y, reached, lf))
    return d, lf


def evaluate_scale(model, log_w: np.ndarray, top: float, pair: np.ndarray) -> tuple[float, float]:
    """``pair[:, 1] = e^{log w − top}``; returns (Σ, the smallest over finite log w, +inf if none)."""
    res = run_blocks(model.backward_operator, 1, lambda lo, hi: _nb_scale(log_w, top, pair, lo, hi))
    return sum(r[0] for r in res), min(r[1] for r in res)


def matvec(model, x: np.ndarray, which: str = "backward") -> np.ndarray:
    """``P x`` (``"backward"``: (S·A,) from x (S,)) or ``Pᵀ x`` (``"forward"``: (S,) from x
    (S·A,)), bitwise scipy's product (each row summed from 0 in storage order); numba reads the
    matrix through its codebook. Other shapes and dtypes, and the numpy backend, take scipy."""
    op = model.backward_operator if which == "backward" else model.forward_operator
    if (_numpy(model) or x.ndim != 1 or x.dtype != np.float64
            or not x.flags.c_contiguous):
        return _sparse.matvec(op, x)
    out = np.empty(op.matrix.shape[0])
    div = model.n_actions if which == "backward" else 1
    mat = matrix_operands(model, which)
    run_blocks(op, div, lambda lo, hi: _nb_matvec(mat, x, div, lo, hi, out))
    return out


def matvec_chosen(model, x: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``y[s] = Σ_{s'} P(s'|s, a(s)) x(s')``: the rows s·A + a(s) of ``P x`` alone, bitwise
    :func:`matvec`'s entries (numba; the numpy backend takes scipy's product of the rows)."""
    n_s, n_a = model.n_states, model.n_actions
    if _numpy(model) or x.dtype != np.float64 or not x.flags.c_contiguous:
        rows = np.arange(n_s) * n_a + np.asarray(actions, dtype=np.intp)
        return model.transition_matrix[rows] @ x
    out = np.empty(n_s)
    acts = np.ascontiguousarray(actions)
    mat = matrix_operands(model)
    run_blocks(model.backward_operator, n_a, lambda lo, hi: _nb_matvec_chosen(mat, x, acts, n_a, lo, hi, out))
    return out


class ChosenRows:
    """P_a[s, s'] = P(s'|s, a(s)) for the actions a(s) of a deterministic policy: the rows
    s·A + a(s) of the model's own matrix, (S, S).

    ``P_a @ v``: numba reads those rows in place (:func:`matvec_chosen`, through the model's
    templates or codebook); numpy multiplies their CSR copy. Either makes scipy's sums of
    the rows bit for bit. ``csr``: that copy, built when first asked for (ρ, the direct
    solve, and the numpy product)."""

    def __init__(self, model, actions: np.ndarray) -> None:
        self.model, self.actions = model, np.ascontiguousarray(actions)
        self._csr = None

    @property
    def csr(self):
        if self._csr is None:
            m = self.model
            self._csr = m.transition_matrix[np.arange(m.n_states) * m.n_actions + self.actions]
        return self._csr

    @property
    def shape(self) -> tuple[int, int]:
        return (self.model.n_states, self.model.n_states)

    def __matmul__(self, v: np.ndarray) -> np.ndarray:
        if _numpy(self.model):
            return self.csr @ v
        return matvec_chosen(self.model, np.ascontiguousarray(v, dtype=np.float64), self.actions)


def policy_backward(model, z_next: np.ndarray, probs: np.ndarray, log_probs: np.ndarray | None
                    ) -> np.ndarray:
    """log βₜ(s) = log Σ_a π(a|s) exp(r(s,a) + log (P e^{z_next})(s,a)) for the shifted
    log βₜ₊₁ ``z_next``. ``probs``: π (S, A) with ``log_probs``, or a deterministic policy's
    actions (S,) (``log_probs`` None). numba: one read of the rows π uses, one log per state;
    numpy: the exact log-space product and a log-sum-exp over the actions (one-hot rows for
    actions: log 1 = 0, log 0 = −inf)."""
    n_s, n_a = model.n_states, model.n_actions
    if _numpy(model):
        if log_probs is None:
            one_hot = np.zeros((n_s, n_a))
            one_hot[np.arange(n_s), probs] = 1.0
            log_probs = np.where(one_hot > 0, 0.0, -np.inf)
        return bk.logsumexp_actions(log_probs + bk.log_q_values(model, z_next))
    scaled, top = _scaled(z_next)
    out = np.empty(n_s)
    mat = matrix_operands(model)
    lp = _NO_LOG if log_probs is None else log_probs
    probs = _read_only(probs)
    policy = Policy(probs, lp)
    message = Message(z_next, scaled, top)
    per_row = PerRow(reward_operand(model), survival_operand(model))
    run_blocks(model.backward_operator, n_a, lambda lo, hi: _nb_policy_backward(
        Rows(mat, n_a, lo, hi), policy, message, per_row, out))
    return out
