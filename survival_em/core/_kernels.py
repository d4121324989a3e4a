"""Fused per-row kernels of the recursions, numba or pure numpy (private).

Each kernel reads the ``(S*A, S)`` transition matrix (or its transpose) once and
does all the per-state work of a step while the row is in cache:

* :func:`hard_backup`  Vₜ = max_a [r + γ P z] and the first argmax (value iteration);
* :func:`log_hard_backup`  log Wₜ = max_a [r + log P e^z] and its argmax (survival DP),
  with the exact underflow rule of :func:`survival_em.core._sparse.log_matvec`;
* :func:`em_backup`  one backward step of an E-step (soft-Bellman: Ψ = r + P z; posterior:
  Ψ = r + log P e^z) in the fast form (log π in; π_Q = e/Σe and log π_Q out), and, when
  asked, the same step of the new policy's log βₜ and Jₜ (its survival and T·J_T), all
  from one read of the matrix (a product with two or three columns);
* :func:`forward_step`  d' = Pᵀ w and log f' = log Pᵀ e^{log w} in one pass (``evaluate``).

The coefficients are read through a codebook (:func:`codebook`: one byte per non-zero
instead of eight when the matrix has at most 256 distinct values, two up to 65,536; the
same values bit for bit), with unsigned counters (no wrap-around test per load); the
E-step's three columns and the forward step's two are gathered from one interleaved array.

The backend: ``SURVIVAL_EM_KERNELS=numba|numpy`` in the environment (read at import; by
default numba when it imports), or :func:`use_backend` (a context manager, not thread-safe:
for tests and benchmarks). The numpy path is the reference; tests/core/test_kernels.py
checks that the two agree (bitwise for the sums, ~1e-15 relative for exp/log).

Extended reals: survival may be 0, so r = −inf; every kernel keeps −inf exact, uses
0·(−inf) = 0 where a probability is 0 (an event of probability 0 contributes nothing),
and never forms −inf − (−inf). A state whose every action has Ψ + log π = −inf keeps its
prior in the E-step (π_Q = π^k there; proofs/recursions.md §8).
"""

from __future__ import annotations

import contextlib
import os
import weakref

import numpy as np

from survival_em.core import _sparse

__all__ = ["backend", "use_backend", "use_codebook", "codebook", "CODEBOOK_MAX", "hard_backup",
           "log_hard_backup", "em_backup", "forward_step", "HAVE_NUMBA", "BackendError"]

EXACT_BELOW = _sparse._EXACT_BELOW


class BackendError(ValueError):
    """``SURVIVAL_EM_KERNELS`` (or :func:`use_backend`) names no available backend."""


try:  # numba is optional (the ``fast`` extra)
    import numba as _numba
    from numba.extending import overload as _overload
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    _numba = None
    HAVE_NUMBA = False


def _check(name) -> str:
    if name not in ("numba", "numpy"):
        raise BackendError(f"`SURVIVAL_EM_KERNELS` is {name!r}: expected 'numba' or 'numpy'")
    if name == "numba" and not HAVE_NUMBA:
        raise BackendError("`SURVIVAL_EM_KERNELS` is 'numba' but numba is not installed "
                           "(pip install survival-em[fast])")
    return name


_BACKEND = _check(os.environ.get("SURVIVAL_EM_KERNELS", "numba" if HAVE_NUMBA else "numpy"))


def backend() -> str:
    """The kernels in use: ``"numba"`` or ``"numpy"``."""
    return _BACKEND


@contextlib.contextmanager
def use_backend(name: str):
    """Run a block with the given backend (process-wide; not thread-safe)."""
    global _BACKEND
    old, _BACKEND = _BACKEND, _check(name)
    try:
        yield
    finally:
        _BACKEND = old


# ---------------------------------------------------------------------------------------
# numba kernels (compiled on first use, cached on disk)
# ---------------------------------------------------------------------------------------
if HAVE_NUMBA:
    _jit = _numba.njit(nogil=True, cache=True)
    # Every helper is inlined in numba's IR: a call left to LLVM passes its arrays with
    # reference counting, and even a call on a rare branch (the exact row) slowed the
    # steps around it (measured: the survival-DP step 6x, the E-step 2.6x on the grid).
    _inline = _numba.njit(nogil=True, cache=True, inline="always")
    _ONE = np.uint64(1)

    def _val(data, k):  # pragma: no cover - replaced by the overload below inside numba
        raise NotImplementedError

    @_overload(_val, inline="always")
    def _val_impl(data, k):
        """The k-th stored coefficient: ``data[k]``, or ``table[codes[k]]`` for a codebook."""
        if isinstance(data, _numba.types.Array):
            return lambda data, k: data[k]
        return lambda data, k: data[1][data[0][k]]

    # Row spans are walked with unsigned counters: with a signed one numba adds a
    # negative-index wrap-around test to every load, which halves the speed of the loop
    # (measured on the paper grid: 37 ms against 18 ms per hard step on one core).
    @_inline
    def _span(indptr, row):
        return np.uint64(indptr[row]), np.uint64(indptr[row + 1])

    @_inline
    def _dot(indptr, indices, data, x, row):
        k, hi = _span(indptr, row)
        acc = 0.0
        while k < hi:
            acc += _val(data, k) * x[indices[k]]
            k += _ONE
        return acc

    @_inline
    def _dot3(indptr, indices, data, x3, row):
        """The three columns of ``x3`` (n, 3), C order, from one walk of the row: a gather
        reads the three values of a column index from one cache line (three separate vectors
        of the paper grid's size overflow L2 and cost a miss each). Each sum is in _dot's
        order."""
        k, hi = _span(indptr, row)
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        while k < hi:
            p = _val(data, k)
            j = indices[k]
            a0 += p * x3[j, 0]
            a1 += p * x3[j, 1]
            a2 += p * x3[j, 2]
            k += _ONE
        return a0, a1, a2

    @_inline
    def _exact_row(indptr, indices, data, log_x, row):
        # terms with log_x = −inf are skipped before the log of their coefficient: a row that
        # reaches only impossible states (common in a forward pass) costs no log at all
        lo, hi = _span(indptr, row)
        top = -np.inf
        k = lo
        while k < hi:
            lx = log_x[indices[k]]
            if lx > -np.inf:
                t = np.log(_val(data, k)) + lx
                if t > top:
                    top = t
            k += _ONE
        if top == -np.inf:
            return -np.inf
        acc = 0.0
        k = lo
        while k < hi:
            lx = log_x[indices[k]]
            if lx > -np.inf:
                acc += np.exp(np.log(_val(data, k)) + lx - top)
            k += _ONE
        return np.log(acc) + top

    @_inline
    def _log_of_sum(indptr, indices, data, y, log_x, top, row):
        """log y + top for the row's y = Σ P e^{log_x − top}, exactly when y is low."""
        if y >= EXACT_BELOW:
            return np.log(y) + top
        return _exact_row(indptr, indices, data, log_x, row)

    @_inline
    def _log_dot(indptr, indices, data, scaled, log_x, top, row):
        return _log_of_sum(indptr, indices, data, _dot(indptr, indices, data, scaled, row),
                           log_x, top, row)

    @_jit
    def _nb_hard(indptr, indices, data, z, reward, discount, corr, offset, has_corr, n_a, s0, s1,
                 out_v, out_arg):
        for s in range(s0, s1):
            best = -np.inf
            arg = 0
            for a in range(n_a):
                row = s * n_a + a
                y = _dot(indptr, indices, data, z, row)
                if discount != 1.0:
                    y *= discount
                if has_corr:
                    y += offset * corr[row]
                q = y + reward[row]
                if a == 0 or q > best:
                    best = q
                    arg = a
            out_v[s] = best
            out_arg[s] = arg

    @_jit
    def _nb_log_hard(indptr, indices, data, scaled, z, top, reward, n_a, s0, s1, out_v, out_arg):
        for s in range(s0, s1):
            best = -np.inf
            arg = 0
            for a in range(n_a):
                row = s * n_a + a
                q = _log_dot(indptr, indices, data, scaled, z, top, row) + reward[row]
                if a == 0 or q > best:
                    best = q
                    arg = a
            out_v[s] = best
            out_arg[s] = arg

    @_jit
    def _nb_em(indptr, indices, data, n_a, s0, s1, log_space, z, scaled, top, record,
               zb, x3, topb, corr, off_v, off_j, has_corr, reward, surv, prior, log_prior,
               out_p, out_log, out_v, out_b, out_j):
        x = np.empty(n_a)
        xs = np.empty(n_a)
        yb = np.empty(n_a)
        pj = np.empty(n_a)
        change = 0.0
        for s in range(s0, s1):
            m = -np.inf
            for a in range(n_a):
                row = s * n_a + a
                if record:
                    y0, yb[a], pj[a] = _dot3(indptr, indices, data, x3, row)
                    if has_corr:
                        pj[a] += off_j * corr[row]
                else:
                    y0 = _dot(indptr, indices, data, scaled if log_space else z, row)
                if log_space:
                    psi = _log_of_sum(indptr, indices, data, y0, z, top, row)
                else:
                    psi = y0
                    if has_corr:
                        psi += off_v * corr[row]
                xa = (psi + reward[row]) + log_prior[row]
                x[a] = xa
                if xa > m:
                    m = xa
            if m == -np.inf:  # every action impossible: keep the prior (never reached by Q)
                out_v[s] = -np.inf
                for a in range(n_a):
                    x[a] = prior[s * n_a + a]
                    out_log[s * n_a + a] = log_prior[s * n_a + a]
                    out_p[s * n_a + a] = x[a]
            else:
                tot = 0.0
                for a in range(n_a):
                    xs[a] = x[a] - m
                    x[a] = np.exp(xs[a])
                    tot += x[a]
                lt = np.log(tot)
                out_v[s] = m + lt
                for a in range(n_a):
                    row = s * n_a + a
                    p = x[a] / tot
                    d = abs(p - prior[row])
                    if d > change:
                        change = d
                    out_log[row] = xs[a] - lt
                    out_p[row] = p
                    x[a] = p
            if record:
                # The new policy's βₜ(s) = Σ_a π(a) p(s,a) (P βₜ₊₁)(s,a), in linear scale (one
                # log per state), and Jₜ(s) = Σ_a π(a) (r + P Jₜ₊₁). Actions with π(a) = 0
                # contribute nothing (0·(−inf) = 0). A low sum is redone exactly in log space.
                acc_b = 0.0
                acc_j = 0.0
                for a in range(n_a):
                    if x[a] > 0:
                        row = s * n_a + a
                        acc_b += x[a] * surv[row] * yb[a]
                        acc_j += x[a] * (reward[row] + pj[a])
                out_j[s] = acc_j
                if acc_b >= EXACT_BELOW:
                    out_b[s] = np.log(acc_b) + topb
                else:
                    bt = -np.inf
                    for a in range(n_a):
                        row = s * n_a + a
                        if x[a] > 0:
                            yb[a] = _log_of_sum(indptr, indices, data, yb[a], zb, topb, row)
                            u = out_log[row] + reward[row] + yb[a]
                            if u > bt:
                                bt = u
                    acc_b = 0.0
                    if bt > -np.inf:
                        for a in range(n_a):
                            row = s * n_a + a
                            if x[a] > 0:
                                acc_b += np.exp(out_log[row] + reward[row] + yb[a] - bt)
                        out_b[s] = np.log(acc_b) + bt
                    else:
                        out_b[s] = -np.inf
        return change

    @_jit
    def _nb_forward(indptr, indices, data, x2, log_w, top, r0, r1, out_d, out_lf):
        # x2 (n, 2): w and e^{log w − top} side by side, one cache line per gather
        for i in range(r0, r1):
            k, hi = _span(indptr, i)
            acc = 0.0
            y = 0.0
            while k < hi:
                j = indices[k]
                p = _val(data, k)
                acc += p * x2[j, 0]
                y += p * x2[j, 1]
                k += _ONE
            out_d[i] = acc
            out_lf[i] = _log_of_sum(indptr, indices, data, y, log_w, top, i)


#: Matrices with at most this many distinct coefficients are read through a codebook.
CODEBOOK_MAX = 65536
_USE_CODEBOOK = True
_VALUES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def codebook(data: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(codes, table)`` with ``table[codes]`` equal to ``data`` bit for bit, or None when
    ``data`` has more than :data:`CODEBOOK_MAX` distinct values.

    Most models have few distinct transition probabilities (the paper grid: 6 among 8.9
    million non-zeros), so one byte per non-zero replaces eight: the matrix a step streams
    shrinks from 12 to 5 bytes per non-zero (with its 4-byte column index), and the
    coefficient is looked up in a table that stays in L1. The values are compared as bit
    patterns, so the products are those of ``data`` exactly.
    """
    if data.size == 0:
        return None
    bits = data.view(np.uint64)
    # a sample first: a matrix with many distinct values is not sorted in full for nothing
    if np.unique(bits[:: max(1, bits.size // 65536)]).size > CODEBOOK_MAX // 4:
        return None
    table, codes = np.unique(bits, return_inverse=True)
    if table.size > CODEBOOK_MAX:
        return None
    codes = codes.reshape(-1).astype(np.uint8 if table.size <= 256 else np.uint16)
    return codes, table.view(np.float64)


@contextlib.contextmanager
def use_codebook(flag: bool):
    """Read the matrices through their codebook (True, the default) or as stored (tests and
    benchmarks; process-wide, not thread-safe)."""
    global _USE_CODEBOOK
    old, _USE_CODEBOOK = _USE_CODEBOOK, bool(flag)
    try:
        yield
    finally:
        _USE_CODEBOOK = old


def _csr(model, which: str = "backward", codes: bool = True):
    """``(indptr, indices, values)`` of the model's (S·A, S) matrix (``"backward"``) or of its
    transpose (``"forward"``): indices as an unsigned view, values the codebook when there is
    one and ``codes`` is true."""
    op = model._backward_op if which == "backward" else model._forward_op
    m = op.matrix
    idx = m.indices.view(np.uint32 if m.indices.dtype == np.int32 else np.uint64)
    if not (_USE_CODEBOOK and codes):
        return m.indptr, idx, m.data
    cache = _VALUES.get(model)
    if cache is None:
        cache = _VALUES.setdefault(model, {})
    if which not in cache:
        cache[which] = codebook(m.data)
    book = cache[which]
    return m.indptr, idx, (m.data if book is None else book)


def _ranges(op: _sparse.BlockedCSR, align: int) -> list[tuple[int, int]]:
    return [(a // align, b // align) for a, b in zip(op.starts[:-1], op.starts[1:], strict=True)]


def _run(op: _sparse.BlockedCSR, align: int, fn) -> list:
    """``[fn(lo, hi)]`` over the row blocks of ``op`` (in units of ``align`` rows), on the pool."""
    ranges = _ranges(op, align)
    if len(ranges) == 1:
        return [fn(*ranges[0])]
    pool = _sparse._pool()
    return [f.result() for f in [pool.submit(fn, lo, hi) for lo, hi in ranges]]


def _masked_dot(weights: np.ndarray, values: np.ndarray) -> float:
    """Σ weights·values over weights > 0 (0·(−inf) = 0)."""
    pos = weights > 0
    if pos.all():
        return float(weights @ values)
    return float(weights[pos] @ values[pos])


# ---------------------------------------------------------------------------------------
# the kernels, dispatched
# ---------------------------------------------------------------------------------------
def row_excess(model) -> np.ndarray | None:
    """δ(s,a) = Σ_{s'} P(s'|s,a) − 1 of the stored rows, correctly rounded (extended-precision
    row sums); None when every row sums to 1 exactly. Cached per model.

    A backward message shifted by a scalar M, z = V − M, needs P V = P z + M(1 + δ): dropping
    M·δ (|δ| ≤ ~1e-15 for rows normalised in float64) drifts by T²·|r|·|δ|/2 over T steps.
    """
    try:
        return _EXCESS[model]
    except KeyError:
        pass
    m = model.transition_matrix
    if np.finfo(np.longdouble).eps < 1e-18:
        rho = np.add.reduceat(m.data.astype(np.longdouble), m.indptr[:-1].astype(np.intp))
        excess = (rho - 1).astype(np.float64)
    else:  # pragma: no cover - platforms whose long double is a double
        import math

        excess = np.array([math.fsum(m.data[a:b]) - 1.0
                           for a, b in zip(m.indptr[:-1], m.indptr[1:], strict=True)])
    out = excess if np.any(excess != 0) else None
    _EXCESS[model] = out
    return out


_EXCESS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_SURVIVAL: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def survival_table(model) -> np.ndarray:
    """P(A = 1 | s, a) as one contiguous (S·A,) array (the model's own numbers, broadcast over
    the actions when survival is per state). Cached per model."""
    try:
        return _SURVIVAL[model]
    except KeyError:
        pass
    p = model.survival if model.survival.ndim == 2 else model.survival[:, None]
    out = np.ascontiguousarray(np.broadcast_to(p, (model.n_states, model.n_actions)),
                               dtype=np.float64).reshape(-1)
    _SURVIVAL[model] = out
    return out
_NO_CORR = np.zeros(1)
_NO_X3 = np.zeros((1, 3))


def hard_backup(model, z: np.ndarray, discount: float = 1.0, offset: float = 0.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """``max_a [r + γ P z + offset·δ]`` and its first argmax, shape (S,) each.

    ``offset``: the scalar M that ``z`` is shifted by (z = V − M), so that the result is
    ``max_a [r + P V] − M`` exactly for rows whose sums are off 1 by δ (:func:`row_excess`).
    """
    n_s, n_a = model.n_states, model.n_actions
    corr = row_excess(model) if offset != 0.0 else None
    if _BACKEND == "numpy":
        y = _sparse.matvec(model._backward_op, z)
        if discount != 1.0:
            y *= discount
        if corr is not None:
            y += offset * corr
        from survival_em.core._backups import max_actions

        return max_actions(y.reshape(n_s, n_a) + model.reward)
    v, arg = np.empty(n_s), np.empty(n_s, dtype=np.int32)
    indptr, idx, data = _csr(model)
    reward = model.reward.reshape(-1)
    c = _NO_CORR if corr is None else corr
    _run(model._backward_op, n_a, lambda lo, hi: _nb_hard(
        indptr, idx, data, z, reward, float(discount), c, float(offset), corr is not None,
        n_a, lo, hi, v, arg))
    return v, arg


def log_hard_backup(model, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``max_a [r + log P e^z]`` and its first argmax, exact in log space."""
    top = float(np.max(z))
    n_s, n_a = model.n_states, model.n_actions
    if top == -np.inf:
        return np.full(n_s, -np.inf), np.zeros(n_s, dtype=np.int32)
    if _BACKEND == "numpy":
        from survival_em.core import _backups as bk

        return bk.max_actions(bk.log_q_values(model, z))
    scaled = np.exp(z - top)
    v, arg = np.empty(n_s), np.empty(n_s, dtype=np.int32)
    indptr, idx, data = _csr(model)
    reward = model.reward.reshape(-1)
    _run(model._backward_op, n_a, lambda lo, hi: _nb_log_hard(
        indptr, idx, data, scaled, z, top, reward, n_a, lo, hi, v, arg))
    return v, arg


def _scaled(z: np.ndarray) -> tuple[np.ndarray, float]:
    top = float(np.max(z))
    if top == -np.inf:
        return np.zeros_like(z), 0.0
    return np.exp(z - top), top


def em_backup(model, z: np.ndarray, log_space: bool, prior: np.ndarray, log_prior: np.ndarray,
              out_p: np.ndarray, out_log: np.ndarray, record: tuple | None = None,
              offsets: tuple[float, float] = (0.0, 0.0)):
    """One backward E-step: ``x = Ψ + log π``, ``V = log Σ_a e^x``, ``π_Q = e^{x−max}/Σ``.

    ``z``: Vₜ₊₁ (soft-Bellman, Ψ = r + P z) or log βₜ₊₁ (posterior, ``log_space``), shifted.
    ``prior``, ``log_prior``: π^k_t and log π^k_t, (S, A); ``out_p``, ``out_log`` receive
    π_Q,t and log π_Q,t and may be the same arrays (each state is read before it is written).
    ``record = (zb, zj)``: the new policy's shifted log βₜ₊₁ and Jₜ₊₁; then its log βₜ and
    Jₜ are returned too (unshifted by this step). ``offsets``: the shifts of the additive
    columns (Vₜ₊₁ when not ``log_space``, and Jₜ₊₁), for the row-sum correction of
    :func:`hard_backup`.

    Returns ``(V, max |π_Q − π^k|, log β or None, J or None)``.
    """
    n_s, n_a = model.n_states, model.n_actions
    v = np.empty(n_s)
    out_b = np.empty(n_s) if record is not None else None
    out_j = np.empty(n_s) if record is not None else None
    corr = row_excess(model) if any(o != 0.0 for o in offsets) else None
    if _BACKEND == "numpy":
        change = _em_numpy(model, z, log_space, prior, log_prior, out_p, out_log, record, v,
                           out_b, out_j, corr, offsets)
        return v, change, out_b, out_j
    scaled, top = _scaled(z) if log_space else (z, 0.0)
    if record is not None:
        zb, zj = record
        sb, topb = _scaled(zb)
        x3 = np.empty((n_s, 3))
        x3[:, 0], x3[:, 1], x3[:, 2] = (scaled if log_space else z), sb, zj
    else:
        zb = z
        x3 = _NO_X3
        topb = 0.0
        out_b = out_j = v  # not written
    indptr, idx, data = _csr(model)
    reward = model.reward.reshape(-1)
    args = (prior.reshape(-1), log_prior.reshape(-1), out_p.reshape(-1), out_log.reshape(-1))
    changes = _run(model._backward_op, n_a, lambda lo, hi: _nb_em(
        indptr, idx, data, n_a, lo, hi, log_space, z, scaled, top, record is not None,
        zb, x3, topb, _NO_CORR if corr is None else corr, float(offsets[0]),
        float(offsets[1]), corr is not None, reward, survival_table(model), *args, v, out_b,
        out_j))
    if record is None:
        out_b = out_j = None
    return v, max(changes), out_b, out_j


def _log_column(model, y: np.ndarray, z: np.ndarray, top: float) -> np.ndarray:
    """log of the column ``y = P e^{z − top}`` with the exact rule for low rows."""
    return _sparse.log_finish(model._backward_op, y, z, top)


def _em_numpy(model, z, log_space, prior, log_prior, out_p, out_log, record, v, out_b, out_j,
              corr, offsets):
    """The reference of :func:`em_backup`: scipy products (2-3 columns at once), numpy rows."""
    n_s, n_a = model.n_states, model.n_actions
    cols = []
    if log_space:
        scaled, top = _scaled(z)
        cols.append(scaled)
    else:
        cols.append(z)
    if record is not None:
        zb, zj = record
        sb, topb = _scaled(zb)
        cols += [sb, zj]
    y = _sparse.matvec(model._backward_op, np.stack(cols, axis=1) if len(cols) > 1 else cols[0])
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
    out_log[...] = lp
    if record is not None:
        lb = _log_column(model, np.ascontiguousarray(y[:, 1]), zb, topb).reshape(n_s, n_a)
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
    op = model._forward_op
    if _BACKEND == "numpy":
        from survival_em.core import _backups as bk

        return bk.push_forward(model, weights), bk.log_push_forward(model, log_w, top, scaled)
    n_s = model.n_states
    d, lf = np.empty(n_s), np.empty(n_s)
    indptr, idx, data = _csr(model, "forward")
    x2 = np.empty((weights.size, 2))
    x2[:, 0], x2[:, 1] = weights.reshape(-1), scaled.reshape(-1)
    lw = log_w.reshape(-1)
    _run(op, 1, lambda lo, hi: _nb_forward(indptr, idx, data, x2, lw, top, lo, hi, d, lf))
    return d, lf
