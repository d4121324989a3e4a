"""The numba kernels behind :mod:`survival_em.core.kernels` (imported only when numba is).

Row helpers (inlined in numba's IR) and the four step kernels, each over a range of states
(or of the transpose's rows): the hard backup, the survival DP, the E-step with the record
columns, ``evaluate``'s forward step. ``data`` is the stored float64 coefficient array or a
codebook ``(codes, table)`` (:func:`survival_em.core.operands.codebook`); :func:`_val`
reads either. The formulas and the extended-real rules are those of the dispatching
module's docstring; its numpy path is the reference the tests compare with. The other
subpackages call :mod:`survival_em.core.kernels`; the POMDP kernels alone import the row
helpers from here, to inline them in their own loops. The kernels take their operands in the
named bundles of :mod:`survival_em.core.operands` (``Rows``, ``PerRow``, ``Message``, …).
"""

import numba as _numba
import numpy as np
from numba.extending import overload as _overload

from survival_em.core.sparse import EXACT_BELOW as EXACT_BELOW

_jit = _numba.njit(nogil=True, cache=True)
# Every helper is inlined in numba's IR: a call left to LLVM passes its arrays with
# reference counting, and even a call on a rare branch (the exact row) slowed the
# steps around it several times over (benchmarks/bench_kernels.py times the steps).
_inline = _numba.njit(nogil=True, cache=True, inline="always")
_ONE = np.uint64(1)
_ZERO = np.uint64(0)


def _val(data, k):  # pragma: no cover - replaced by the overload below inside numba
    raise NotImplementedError

@_overload(_val, inline="always")
def _val_impl(data, k):
    """The k-th stored coefficient: ``data[k]``, or ``table[codes[k]]`` for a codebook."""
    if isinstance(data, _numba.types.Array):
        return lambda data, k: data[k]
    return lambda data, k: data[1][data[0][k]]

def _at_row(reward, s, row):  # pragma: no cover - replaced by the overload below inside numba
    raise NotImplementedError

@_overload(_at_row, inline="always")
def _at_row_impl(reward, s, row):
    """A per-(s, a) quantity (the reward, the survival) at row s·A + a: ``reward[row]`` of the
    (S·A,) table, or ``reward[0][s]`` of a 1-tuple holding the (S,) array when it depends on
    the state only (survival per state: the table's A columns are equal bit for bit, and a
    step reads 1/A of the bytes)."""
    if isinstance(reward, _numba.types.Array):
        return lambda reward, s, row: reward[row]
    return lambda reward, s, row: reward[0][s]

# The matrix a kernel walks, ``mat``, is one of two tuples (:func:`matrix_operands`):
#   CSR        (indptr, indices, data): entry k of row i has column indices[k], value
#              _val(data, k);
#   templates  (tid, tptr, offsets, values, mul) (survival_em.core._templates): row i's
#              entries are those of template tid[i]; column anchor·mul + offsets[k] (uint64,
#              wrapping), value values[k].
# A kernel takes a row's base once (row_base(mat, anchor), the anchor being the row's state for
# the (S·A, S) matrix and the row itself for its transpose) and then reads entry k with
# entry_col(mat, base, k) and entry_coef(mat, k); numba compiles each form on its own.
#
# Row spans are walked with unsigned counters: with a signed one numba adds a
# negative-index wrap-around test to every load, which slows the loop about twofold.

def row_span(mat, row):  # pragma: no cover - replaced by the overload below inside numba
    raise NotImplementedError

def row_base(mat, anchor):  # pragma: no cover
    raise NotImplementedError

def entry_col(mat, base, k):  # pragma: no cover
    raise NotImplementedError

def entry_coef(mat, k):  # pragma: no cover
    raise NotImplementedError

def _is_csr(mat):
    return mat.count == 3

@_overload(row_span, inline="always")
def _span_impl(mat, row):
    """The entries ``k, hi`` (uint64) of the row."""
    if _is_csr(mat):
        return lambda mat, row: (np.uint64(mat[0][row]), np.uint64(mat[0][row + 1]))

    def span(mat, row):
        t = mat[0][row]
        return np.uint64(mat[1][t]), np.uint64(mat[1][t + 1])
    return span

@_overload(row_base, inline="always")
def _base_impl(mat, anchor):
    if _is_csr(mat):
        return lambda mat, anchor: _ZERO
    return lambda mat, anchor: np.uint64(anchor) * np.uint64(mat[4])

@_overload(entry_col, inline="always")
def _col_impl(mat, base, k):
    if _is_csr(mat):
        return lambda mat, base, k: mat[1][k]
    return lambda mat, base, k: base + mat[2][k]

@_overload(entry_coef, inline="always")
def _coef_impl(mat, k):
    if _is_csr(mat):
        return lambda mat, k: _val(mat[2], k)
    return lambda mat, k: mat[3][k]

@_inline
def _dot(mat, x, row, anchor):
    k, hi = row_span(mat, row)
    base = row_base(mat, anchor)
    acc = 0.0
    while k < hi:
        acc += entry_coef(mat, k) * x[entry_col(mat, base, k)]
        k += _ONE
    return acc

@_inline
def _dot3(mat, columns, row, anchor):
    """The three columns of ``columns`` (n, 3), C order, from one walk of the row: a gather
    reads the three values of a column index from one cache line (three separate vectors
    of the paper grid's size overflow L2 and cost a miss each). Each sum is in _dot's
    order."""
    k, hi = row_span(mat, row)
    base = row_base(mat, anchor)
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    while k < hi:
        p = entry_coef(mat, k)
        j = entry_col(mat, base, k)
        a0 += p * columns[j, 0]
        a1 += p * columns[j, 1]
        a2 += p * columns[j, 2]
        k += _ONE
    return a0, a1, a2

@_inline
def _exact_row(mat, log_x, row, anchor):
    # terms with log_x = −inf are skipped before the log of their coefficient: a row that
    # reaches only impossible states (common in a forward pass) costs no log at all
    lo, hi = row_span(mat, row)
    base = row_base(mat, anchor)
    top = -np.inf
    k = lo
    while k < hi:
        lx = log_x[entry_col(mat, base, k)]
        if lx > -np.inf:
            t = np.log(entry_coef(mat, k)) + lx
            if t > top:
                top = t
        k += _ONE
    if top == -np.inf:
        return -np.inf
    acc = 0.0
    k = lo
    while k < hi:
        lx = log_x[entry_col(mat, base, k)]
        if lx > -np.inf:
            acc += np.exp(np.log(entry_coef(mat, k)) + lx - top)
        k += _ONE
    return np.log(acc) + top

@_inline
def _log_of_sum(mat, y, log_x, top, row, anchor):
    """log y + top for the row's y = Σ P e^{log_x − top}, exactly when y is low."""
    if y >= EXACT_BELOW:
        return np.log(y) + top
    return _exact_row(mat, log_x, row, anchor)

@_inline
def _log_dot(mat, scaled, log_x, top, row, anchor):
    return _log_of_sum(mat, _dot(mat, scaled, row, anchor), log_x, top, row, anchor)

@_jit
def _nb_hard(rows, z, reward, discount, correction, out_v, out_arg):
    mat, n_a, s0, s1 = rows
    corr, offset, _, has_corr = correction
    for s in range(s0, s1):
        best = -np.inf
        arg = 0
        for a in range(n_a):
            row = s * n_a + a
            y = _dot(mat, z, row, s)
            if discount != 1.0:
                y *= discount
            if has_corr:
                y += offset * _val(corr, row)
            q = y + _at_row(reward, s, row)
            if a == 0 or q > best:
                best = q
                arg = a
        out_v[s] = best
        out_arg[s] = arg

@_jit
def _nb_log_hard(rows, message, per_row, out_v, out_arg):
    mat, n_a, s0, s1 = rows
    z, scaled, top = message
    reward, surv = per_row
    # In linear scale first: u_a = p(s,a)·(P e^{z − top})(s,a), the first argmax, one log per
    # state. Exact when every sum is ≥ EXACT_BELOW (no term of it underflowed) and the best
    # u is too (a u that underflowed is then far below the best); else the state is redone
    # in log space, row by row, with the exact rows. The values equal the log-space ones to
    # rounding (log(y·p) against log y + log p); the argmax can differ only on near-ties.
    for s in range(s0, s1):
        best_u = 0.0
        arg = 0
        linear = True
        for a in range(n_a):
            row = s * n_a + a
            y = _dot(mat, scaled, row, s)
            if y < EXACT_BELOW:
                linear = False
                break
            u = y * _at_row(surv, s, row)
            if a == 0 or u > best_u:
                best_u = u
                arg = a
        if linear and best_u >= EXACT_BELOW:
            out_v[s] = np.log(best_u) + top
            out_arg[s] = arg
            continue
        best = -np.inf
        arg = 0
        for a in range(n_a):
            row = s * n_a + a
            q = _log_dot(mat, scaled, z, top, row, s) + _at_row(reward, s, row)
            if a == 0 or q > best:
                best = q
                arg = a
        out_v[s] = best
        out_arg[s] = arg

@_jit
def _nb_em(rows, message, log_space, rec, correction, per_row, prior_policy, out):
    mat, n_a, s0, s1 = rows
    z, scaled, top = message
    record, z_beta, top_beta, columns = rec
    corr, off_v, off_j, has_corr = correction
    reward, surv = per_row
    prior, log_prior = prior_policy
    out_p, out_log, write_log, out_v, out_b, out_j = out
    # write_log: log π_Q goes to out_log (else it is kept for the state only, in lq: the
    # record's exact path reads it)
    x = np.empty(n_a)
    xs = np.empty(n_a)
    lq = np.empty(n_a)
    yb = np.empty(n_a)
    pj = np.empty(n_a)
    change = 0.0
    for s in range(s0, s1):
        m = -np.inf
        for a in range(n_a):
            row = s * n_a + a
            if record:
                y0, yb[a], pj[a] = _dot3(mat, columns, row, s)
                if has_corr:
                    pj[a] += off_j * _val(corr, row)
            else:
                y0 = _dot(mat, scaled if log_space else z, row, s)
            if log_space:
                psi = _log_of_sum(mat, y0, z, top, row, s)
            else:
                psi = y0
                if has_corr:
                    psi += off_v * _val(corr, row)
            xa = (psi + _at_row(reward, s, row)) + log_prior[row]
            x[a] = xa
            if xa > m:
                m = xa
        if m == -np.inf:  # every action impossible: keep the prior (never reached by Q)
            out_v[s] = -np.inf
            for a in range(n_a):
                x[a] = prior[s * n_a + a]
                lq[a] = log_prior[s * n_a + a]
                if write_log:
                    out_log[s * n_a + a] = lq[a]
                out_p[s * n_a + a] = x[a]
        else:
            tot = 0.0
            for a in range(n_a):
                xs[a] = x[a] - m
                # e^0 = 1 exactly: the best action's exp is never computed
                x[a] = 1.0 if xs[a] == 0.0 else np.exp(xs[a])
                tot += x[a]
            lt = np.log(tot)
            out_v[s] = m + lt
            for a in range(n_a):
                row = s * n_a + a
                p = x[a] / tot
                d = abs(p - prior[row])
                if d > change:
                    change = d
                lq[a] = xs[a] - lt
                if write_log:
                    out_log[row] = lq[a]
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
                    acc_b += x[a] * _at_row(surv, s, row) * yb[a]
                    acc_j += x[a] * (_at_row(reward, s, row) + pj[a])
            out_j[s] = acc_j
            if acc_b >= EXACT_BELOW:
                out_b[s] = np.log(acc_b) + top_beta
            else:
                bt = -np.inf
                for a in range(n_a):
                    row = s * n_a + a
                    if x[a] > 0:
                        yb[a] = _log_of_sum(mat, yb[a], z_beta, top_beta, row, s)
                        u = lq[a] + _at_row(reward, s, row) + yb[a]
                        if u > bt:
                            bt = u
                acc_b = 0.0
                if bt > -np.inf:
                    for a in range(n_a):
                        row = s * n_a + a
                        if x[a] > 0:
                            acc_b += np.exp(lq[a] + _at_row(reward, s, row) + yb[a] - bt)
                    out_b[s] = np.log(acc_b) + bt
                else:
                    out_b[s] = -np.inf
    return change

@_jit
def _nb_forward(rows, weights, zero_dead, out_d, out_lf):
    mat, _, r0, r1 = rows
    pair, log_w, top = weights
    # pair (n, 2): w and e^{log w − top} side by side, one cache line per gather.
    # zero_dead: no product of a coefficient and a finite input's e^{log w − top} underflows
    # to 0, so a row whose sum is exactly 0 reaches only log w = −inf: its log is −inf
    # without the exact walk (common in a forward pass: states not reached yet).
    for i in range(r0, r1):
        k, hi = row_span(mat, i)
        base = row_base(mat, i)
        acc = 0.0
        y = 0.0
        while k < hi:
            j = entry_col(mat, base, k)
            p = entry_coef(mat, k)
            acc += p * pair[j, 0]
            y += p * pair[j, 1]
            k += _ONE
        out_d[i] = acc
        if zero_dead and y == 0.0:
            out_lf[i] = -np.inf
        else:
            out_lf[i] = _log_of_sum(mat, y, log_w, top, i, i)


@_jit
def _nb_matvec_chosen(mat, x, actions, n_a, s0, s1, out):
    """``out[s] = (P x)[s·A + a(s)]`` over the states s0..s1: the chosen rows only, each the
    sum _nb_matvec makes."""
    for s in range(s0, s1):
        out[s] = _dot(mat, x, s * n_a + actions[s], s)


@_jit
def _nb_matvec(mat, x, div, s0, s1, out):
    """``out[i] = Σ_k data·x[indices]`` over the rows s·div .. s·div + div − 1 of the anchors
    s0..s1: scipy's csr_matvec, the same sums in the same order (from 0.0, in storage order),
    read through the codebook or the templates."""
    for s in range(s0, s1):
        for a in range(div):
            row = s * div + a
            out[row] = _dot(mat, x, row, s)


# --- evaluate's step: the weights and their logs, their scaled exponentials -----------------

def _policy_at(probs, log_probs, s, a):  # pragma: no cover - replaced by the overload below
    raise NotImplementedError

@_overload(_policy_at, inline="always")
def _policy_at_impl(probs, log_probs, s, a):
    """π(a|s) and log π(a|s): from the (S, A) tables, or from the actions (S,) of a
    deterministic policy (1 and 0 where the action is taken, 0 and −inf elsewhere)."""
    if probs.ndim == 2:
        return lambda probs, log_probs, s, a: (probs[s, a], log_probs[s, a])

    def one_hot(probs, log_probs, s, a):
        if probs[s] == a:
            return 1.0, 0.0
        return 0.0, -np.inf
    return one_hot

@_jit
def _nb_prepare(states, forward, policy, reward, sure_death, written, live_rows, cap):
    """w = d·π into pair[:, 0], log w = (log f + log π) + r, over the states s0..s1; returns
    (Σ w·r over w > 0 when ``sure_death``, else over all; max log w; #(s, a) with log w
    finite or w > 0: the live rows, the first ``cap`` of them written to live_rows from
    s0·A on). ``states`` = (A, s0, s1), ``forward`` = (d, log f), ``written`` = (pair, log w)."""
    n_a, s0, s1 = states
    d, log_f = forward
    probs, log_probs = policy
    pair, log_w = written
    part = 0.0
    top = -np.inf
    n_live = 0
    out = s0 * n_a
    for s in range(s0, s1):
        ds = d[s]
        lf = log_f[s]
        for a in range(n_a):
            row = s * n_a + a
            p, lp = _policy_at(probs, log_probs, s, a)
            w = ds * p
            r = _at_row(reward, s, row)
            lw = (lf + lp) + r
            pair[row, 0] = w
            log_w[row] = lw
            if lw > top:
                top = lw
            if lw > -np.inf or w > 0.0:
                if n_live < cap:
                    live_rows[out + n_live] = row
                n_live += 1
            if w > 0.0 or not sure_death:
                part += w * r
    return part, top, n_live

@_jit
def _nb_scale(log_w, top, pair, r0, r1):
    """pair[:, 1] = e^{log w − top} over the rows r0..r1; returns (their sum, the smallest of
    them whose log w is finite: 0 when one underflowed)."""
    tot = 0.0
    low = np.inf
    for i in range(r0, r1):
        lw = log_w[i]
        if lw == -np.inf:
            pair[i, 1] = 0.0
        else:
            e = np.exp(lw - top)
            pair[i, 1] = e
            tot += e
            if e < low:
                low = e
    return tot, low


@_jit
def _nb_support(back, fwd, rows, n_a, weights, out):
    """evaluate's forward step from its live rows (s, a) only, increasing: each row of P
    scattered into d' and y = Σ P e^{log w − top}, so every output adds its terms in the
    order of its row of Pᵀ (the other terms are exact zeros: the same sums bit for bit as
    _nb_forward's); then log f' = log y + top, exactly for a low y that a finite input
    reaches (the row of Pᵀ, ``fwd``), −inf for one that none reaches. ``out`` = (d', y,
    reached, log f')."""
    pair, log_w, top = weights
    out_d, out_y, reached, out_lf = out
    out_d[:] = 0.0
    out_y[:] = 0.0
    reached[:] = 0
    for r in rows:
        s = r // n_a
        w = pair[r, 0]
        e = pair[r, 1]
        finite = log_w[r] > -np.inf
        k, hi = row_span(back, r)
        base = row_base(back, s)
        while k < hi:
            j = entry_col(back, base, k)
            p = entry_coef(back, k)
            out_d[j] += p * w
            out_y[j] += p * e
            if finite:
                reached[j] = 1
            k += _ONE
    for j in range(out_y.shape[0]):
        y = out_y[j]
        if y >= EXACT_BELOW:
            out_lf[j] = np.log(y) + top
        elif reached[j]:
            out_lf[j] = _exact_row(fwd, log_w, j, j)
        else:
            out_lf[j] = -np.inf


@_jit
def _nb_policy_backward(rows, policy, message, per_row, out_b):
    """A policy's log βₜ(s) = log Σ_a π(a|s) p(s,a) (P βₜ₊₁)(s,a) over the states s0..s1, in
    linear scale from ``scaled`` = e^{z_beta − top_beta} (one log per state), the actions with
    π(a|s) = 0 left out (0·(−inf) = 0); a sum below EXACT_BELOW is redone in log space
    with each action's exact row, as in _nb_em's record. Each action's term of the exact
    path is taken once and kept (``u``): the same numbers as taking it in each of the two
    loops, and one inlined copy of the exact row instead of two (compile time)."""
    mat, n_a, s0, s1 = rows
    probs, log_probs = policy
    z_beta, scaled, top_beta = message
    reward, surv = per_row
    u = np.empty(n_a)
    for s in range(s0, s1):
        acc = 0.0
        for a in range(n_a):
            p, lp = _policy_at(probs, log_probs, s, a)
            if p > 0.0:
                row = s * n_a + a
                acc += p * _at_row(surv, s, row) * _dot(mat, scaled, row, s)
        if acc >= EXACT_BELOW:
            out_b[s] = np.log(acc) + top_beta
            continue
        bt = -np.inf
        for a in range(n_a):
            p, lp = _policy_at(probs, log_probs, s, a)
            u[a] = -np.inf
            if p > 0.0:
                row = s * n_a + a
                u[a] = lp + _at_row(reward, s, row) + _log_dot(mat, scaled, z_beta, top_beta, row, s)
                if u[a] > bt:
                    bt = u[a]
        if bt == -np.inf:
            out_b[s] = -np.inf
            continue
        acc = 0.0
        for a in range(n_a):
            p, lp = _policy_at(probs, log_probs, s, a)
            if p > 0.0:
                acc += np.exp(u[a] - bt)
        out_b[s] = np.log(acc) + bt
