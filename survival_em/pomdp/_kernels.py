"""Fused kernels of the gradient's forward and backward steps (private).

One step of :func:`survival_em.pomdp.gradient.neg_free_energy_and_grad` reads the model's
matrix once per direction and touches each (S, A) array once:

* forward, a scatter over the rows s·A + a of P itself, shape (S·A, S), each row block into
  its own buffer (summed after, block by block in order)::

      d'(s') = Σ_{s,a} P[s·A + a, s'] · (d(s) · π(s,a))
      dsum(s') += d'(s')                                   (the running Σₜ dₜ)

  It reads P, d and π in storage order (a gather over the transpose would read π at random),
  and skips the rows whose weight d(s)·π(s,a) is 0 (they add exact zeros).

* backward, over the states s (rows s·A .. s·A + A − 1 of P, shape (S·A, S))::

      q(s,a)   = r(s,a) + Σ_{s'} P[s·A + a, s'] u(s')       (q = r when there is no u)
      acc(s,a) += d(s) · q(s,a)                              (only when asked)
      u'(s)    = Σ_a π(s,a) q(s,a) − κ(s)

The numba kernels (``@njit(nogil=True, cache=True)``, float64) run over row ranges on the
package's thread pool; :data:`HAVE_NUMBA` is False when numba is not installed and then
:func:`forward_step` and :func:`backward_step` compute the same formulas with numpy and
scipy. Which path runs is the package's one selector's choice for the model
(:func:`survival_em.core.kernels.backend`: ``SURVIVAL_EM_KERNELS``, numpy for a small model,
a public call's ``backend=`` argument through :func:`survival_em.core.kernels.call_backend`);
the tests compare the two. The products are
taken as in the numpy path (``data·(d·π)``); the sums differ from scipy's and numpy's only
in their order (relative differences ~1e-16 per step).

The coefficients are read through the matrix's codebook when it has one
(:func:`survival_em.core.kernels.codebook`: the same values, fewer bytes streamed). CSR
indices are passed as unsigned views and the rows are walked with unsigned counters
(``range`` over them would give a signed one): numba then skips the negative-index
wrap-around test on every non-zero.
"""

from __future__ import annotations

import numpy as np

from survival_em.core import kernels as _core_kernels
from survival_em.core import sparse as _sparse
from survival_em.core.kernels import block_ranges, run_blocks  # the row blocks, on the package's pool
from survival_em.core.model import SurvivalModel
from survival_em.core.operands import Rows, matrix_operands

__all__ = ["HAVE_NUMBA", "forward_step", "backward_step",
           "survival_backward_step"]

try:  # numba is optional: the numpy path below computes the same numbers
    from numba import njit
except ImportError:  # pragma: no cover - exercised only without numba
    HAVE_NUMBA = False
else:
    HAVE_NUMBA = True

def _numpy_path(model: SurvivalModel) -> bool:
    return _core_kernels.backend(model) == "numpy"


if HAVE_NUMBA:
    from survival_em.core.numba_kernels import (  # a row, CSR or templates
        entry_coef,
        entry_col,
        row_base,
        row_span,
    )

    _ONE = np.uint64(1)

    @njit(nogil=True, cache=True)
    def _forward_scatter(mat, d, pi_s, out, s0, s1, n_actions):
        out[:] = 0.0
        for s in range(s0, s1):
            ds = d[s]
            base = row_base(mat, s)
            for a in range(n_actions):
                w = ds * pi_s[s, a]
                if w == 0.0:
                    continue
                i = s * n_actions + a
                k, hi = row_span(mat, i)
                while k < hi:
                    out[entry_col(mat, base, k)] += entry_coef(mat, k) * w
                    k += _ONE

    @njit(nogil=True, cache=True)
    def _sum_into(parts, out, dsum):
        n = out.shape[0]
        for i in range(n):
            x = 0.0
            for b in range(parts.shape[0]):
                x += parts[b, i]
            out[i] = x
            dsum[i] += x

    @njit(nogil=True, cache=True)
    def _backward_states(rows, message, reward, policy, accumulate, u_out):
        """u_out(s) = Σ_a π(s,a)·(r + P u)(s,a) − κ(s) over the states of ``rows``;
        ``message`` = (u, whether there is one), ``policy`` = (π, κ), ``accumulate`` =
        (whether, dₜ, acc): acc += dₜ·q."""
        mat, n_actions, s0, s1 = rows
        u, has_u = message
        pi_s, kappa = policy
        want_acc, d_t, acc = accumulate
        for s in range(s0, s1):
            tot = 0.0
            base = row_base(mat, s)
            for a in range(n_actions):
                i = s * n_actions + a
                y = 0.0
                if has_u:
                    k, hi = row_span(mat, i)
                    while k < hi:
                        y += entry_coef(mat, k) * u[entry_col(mat, base, k)]
                        k += _ONE
                q = y + reward[s, a]
                if want_acc:
                    acc[s, a] += d_t[s] * q
                tot += pi_s[s, a] * q
            u_out[s] = tot - kappa[s]

    @njit(nogil=True, cache=True)
    def _survival_backward_states(rows, message, surv, pi_s, accumulate, beta_out):
        """β_out(s) = Σ_a π(s,a)·p(s,a)·(P β)(s,a) over the states of ``rows``; ``message``
        = (β, whether there is one), ``accumulate`` = (weight, αₜ, acc): acc += weight·αₜ·q."""
        mat, n_actions, s0, s1 = rows
        beta, has_beta = message
        weight, alpha_t, acc = accumulate
        for s in range(s0, s1):
            tot = 0.0
            ws = weight * alpha_t[s]
            base = row_base(mat, s)
            for a in range(n_actions):
                i = s * n_actions + a
                y = 1.0
                if has_beta:
                    y = 0.0
                    k, hi = row_span(mat, i)
                    while k < hi:
                        y += entry_coef(mat, k) * beta[entry_col(mat, base, k)]
                        k += _ONE
                q = surv[s, a] * y
                acc[s, a] += ws * q
                tot += pi_s[s, a] * q
            beta_out[s] = tot


def forward_step(model: SurvivalModel, d: np.ndarray, pi_s: np.ndarray, out: np.ndarray,
                 dsum: np.ndarray) -> None:
    """``out = Σ_{s,a} P(·|s,a) d(s) π(s,a)`` and ``dsum += out``."""
    if _numpy_path(model):
        out[:] = _sparse.matvec(model.forward_operator, (d[:, None] * pi_s).reshape(-1))
        dsum += out
        return
    mat = matrix_operands(model)
    n_actions = model.n_actions
    ranges = block_ranges(model.backward_operator, n_actions)
    parts = np.empty((len(ranges), model.n_states))

    def fn(s0, s1):
        k = ranges.index((s0, s1))  # each row block scatters into its own buffer
        _forward_scatter(mat, d, pi_s, parts[k], s0, s1, n_actions)

    run_blocks(model.backward_operator, n_actions, fn)
    _sum_into(parts, out, dsum)


def backward_step(model: SurvivalModel, u: np.ndarray | None, pi_s: np.ndarray, kappa: np.ndarray,
                  d_t: np.ndarray | None, acc: np.ndarray | None, u_out: np.ndarray) -> None:
    """``q = r + P u`` (``q = r`` when ``u`` is None), ``acc += d_t[:, None]·q`` (when ``acc``
    is given) and ``u_out = Σ_a π q − κ``."""
    if _numpy_path(model):
        q = model.reward.copy() if u is None else _sparse.matvec(
            model.backward_operator, u).reshape(model.n_states, model.n_actions) + model.reward
        if acc is not None:
            acc += d_t[:, None] * q
        u_out[:] = np.einsum("sa,sa->s", pi_s, q) - kappa
        return
    mat = matrix_operands(model)
    n_actions = model.n_actions
    has_u = u is not None
    u_arg = u if has_u else u_out  # never read when has_u is False
    want_acc = acc is not None
    acc_arg = acc if want_acc else pi_s  # never written when want_acc is False
    d_arg = d_t if want_acc else kappa
    reward = model.reward

    def fn(s0, s1):
        _backward_states(Rows(mat, n_actions, s0, s1), (u_arg, has_u), reward, (pi_s, kappa),
                         (want_acc, d_arg, acc_arg), u_out)

    run_blocks(model.backward_operator, n_actions, fn)


def survival_backward_step(model: SurvivalModel, beta: np.ndarray | None, surv: np.ndarray,
                           pi_s: np.ndarray, alpha_t: np.ndarray, weight: float, acc: np.ndarray,
                           beta_out: np.ndarray) -> None:
    """The multiplicative step of the survival gradient (:mod:`survival_em.pomdp.memoryless_grad`)::

        q(s,a)       = p(s,a) · Σ_{s'} P[s·A + a, s'] β(s')     (q = p when ``beta`` is None)
        acc(s,a)    += weight · α(s) · q(s,a)
        β_out(s)     = Σ_a π(s,a) q(s,a)

    ``surv`` is p(s,a) as an (S, A) float64 array; one pass over P."""
    if _numpy_path(model):
        q = surv.copy() if beta is None else _sparse.matvec(
            model.backward_operator, beta).reshape(model.n_states, model.n_actions) * surv
        acc += (weight * alpha_t)[:, None] * q
        beta_out[:] = np.einsum("sa,sa->s", pi_s, q)
        return
    mat = matrix_operands(model)
    n_actions = model.n_actions
    has_beta = beta is not None
    beta_arg = beta if has_beta else beta_out  # never read when has_beta is False

    def fn(s0, s1):
        _survival_backward_states(Rows(mat, n_actions, s0, s1), (beta_arg, has_beta), surv, pi_s,
                                  (float(weight), alpha_t, acc), beta_out)

    run_blocks(model.backward_operator, n_actions, fn)
