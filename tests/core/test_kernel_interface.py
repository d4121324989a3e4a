"""Every operation of the kernel interface on every backend, against dense arithmetic.

The algorithm code calls these operations and never asks which backend runs them
(``survival_em.core.kernels``, ``survival_em.core.forward``). Each test runs once per backend
through the ``kernel_backend`` fixture (tests/conftest.py) and compares with the same
quantity written out on the dense (A, S, S) array: a different code path from both backends'
CSR walks. Tolerances: sums of at most S products, relative 1e-13; −inf exactly where it
belongs (sure death, unreachable rows).
"""

import numpy as np
import pytest
from scipy.special import logsumexp

from survival_em.core import kernels as _kernels
from survival_em.core.forward import evaluation_steps
from survival_em.core.model import SurvivalModel
from survival_em.worlds.random_models import random_model

RTOL = 1e-13


def _sure_death():
    """Survival exactly 0 on two (s, a) (reward −inf), a sparse matrix."""
    m = random_model(5, 10, 3, sparse=True, survival_per_action=True)
    survival = m.survival.copy()
    survival[1, 0] = survival[4, 2] = 0.0
    return SurvivalModel(m.transition_matrix, survival, m.initial)


MODELS = {
    "dense": random_model(3, 9, 3),
    "sparse": random_model(4, 12, 4, sparse=True),
    # survival 1 on a quarter of the (s, a), some as low as 1e-300
    "extreme": random_model(6, 10, 3, sparse=True, survival_per_action=True,
                            extreme_survival=True),
    "sure death": _sure_death(),
}


@pytest.fixture(params=sorted(MODELS))
def model(request):
    return MODELS[request.param]


def _dense(model):
    return model.dense_transitions()  # (A, S, S')


def _log_q(model, z):
    """r(s, a) + log Σ_{s'} P(s'|s,a) e^{z(s')} as (S, A), by dense logsumexp."""
    p = _dense(model)
    with np.errstate(divide="ignore"):
        lp = np.log(p)  # (A, S, S')
    return logsumexp(lp + z[None, None, :], axis=2).T + model.reward


def _forward_dense(model, weights, log_w):
    """(Σ_{s,a} P(·|s,a) w(s,a), log Σ_{s,a} P(·|s,a) e^{log w(s,a)}) on the dense array."""
    p = _dense(model)
    with np.errstate(divide="ignore"):
        return (np.einsum("ast,sa->t", p, weights),
                logsumexp(np.log(p) + log_w.T[:, :, None], axis=(0, 1)))


def _close(got, want):
    got, want = np.asarray(got), np.asarray(want)
    assert np.array_equal(np.isneginf(got), np.isneginf(want))
    fin = np.isfinite(want)
    np.testing.assert_allclose(got[fin], want[fin], rtol=RTOL, atol=RTOL)


def test_hard_backup(kernel_backend, model):
    z = np.random.default_rng(0).normal(size=model.n_states)
    q = np.einsum("ast,t->sa", _dense(model), 0.9 * z) + model.reward
    v, arg = _kernels.hard_backup(model, z, 0.9)
    _close(v, q.max(axis=1))
    _close(q[np.arange(model.n_states), arg], v)  # the argmax attains the max


def test_log_hard_backup(kernel_backend, model):
    z = np.random.default_rng(1).normal(size=model.n_states) * 5
    q = _log_q(model, z)
    v, arg = _kernels.log_hard_backup(model, z)
    _close(v, q.max(axis=1))
    _close(q[np.arange(model.n_states), arg], v)


def test_matvec_both_ways(kernel_backend, model):
    rng = np.random.default_rng(2)
    p = _dense(model)
    x = rng.random(model.n_states)
    _close(_kernels.matvec(model, x).reshape(model.n_states, model.n_actions),
           np.einsum("ast,t->sa", p, x))
    w = rng.random(model.n_states * model.n_actions)
    _close(_kernels.matvec(model, w, "forward"),
           np.einsum("ast,sa->t", p, w.reshape(model.n_states, model.n_actions)))


def test_chosen_rows(kernel_backend, model):
    rng = np.random.default_rng(3)
    actions = rng.integers(0, model.n_actions, size=model.n_states)
    v = rng.random(model.n_states)
    want = _dense(model)[actions, np.arange(model.n_states)] @ v
    _close(_kernels.matvec_chosen(model, v, actions), want)
    rows = _kernels.ChosenRows(model, actions)
    _close(rows @ v, want)
    _close(rows.csr.toarray(), _dense(model)[actions, np.arange(model.n_states)])
    assert rows.shape == (model.n_states, model.n_states)


@pytest.mark.parametrize("deterministic", [False, True])
def test_policy_backward(kernel_backend, model, deterministic):
    rng = np.random.default_rng(4)
    z = rng.normal(size=model.n_states)
    if deterministic:
        actions = rng.integers(0, model.n_actions, size=model.n_states)
        probs = np.eye(model.n_actions)[actions]
        got = _kernels.policy_backward(model, z, actions, None)
    else:
        probs = rng.random((model.n_states, model.n_actions))
        probs /= probs.sum(axis=1, keepdims=True)
        with np.errstate(divide="ignore"):
            got = _kernels.policy_backward(model, z, probs, np.log(probs))
    with np.errstate(divide="ignore"):
        want = logsumexp(np.log(probs) + _log_q(model, z), axis=1)
    _close(got, want)


def test_forward_step(kernel_backend, model):
    rng = np.random.default_rng(5)
    shape = (model.n_states, model.n_actions)
    weights = rng.random(shape)
    log_w = np.log(weights) + model.reward
    top = float(np.max(log_w))
    d, log_d = _kernels.forward_step(model, weights, log_w, top, np.exp(log_w - top))
    want_d, want_log = _forward_dense(model, weights, log_w)
    _close(d, want_d)
    _close(log_d, want_log)


@pytest.mark.parametrize("deterministic", [False, True])
def test_evaluation_steps(kernel_backend, model, deterministic):
    """prepare, scale and forward of one step of evaluate, from a filter (d, log f)."""
    rng = np.random.default_rng(6)
    n_s, n_a = model.n_states, model.n_actions
    d = rng.random(n_s)
    d[0] = 0.0  # a state of weight 0
    with np.errstate(divide="ignore"):
        log_f = np.log(d)
    if deterministic:
        actions = rng.integers(0, n_a, size=n_s)
        probs, policy = np.eye(n_a)[actions], (actions, None)
    else:
        probs = rng.random((n_s, n_a))
        probs /= probs.sum(axis=1, keepdims=True)
        policy = (probs, np.log(probs))
    steps = evaluation_steps(model, bool(np.isneginf(model.reward).any()))
    parts, top = steps.prepare((d, log_f), policy)
    w = d[:, None] * probs
    with np.errstate(divide="ignore"):
        log_w = np.log(w) + model.reward
    pos = w > 0
    np.testing.assert_allclose(sum(parts), np.sum(w[pos] * model.reward[pos]), rtol=RTOL)
    assert top == np.max(log_w)
    np.testing.assert_allclose(steps.scale(top), np.sum(np.exp(log_w - top)), rtol=RTOL)
    d1, log_d1 = steps.forward(top)
    want_d, want_log = _forward_dense(model, w, log_w)
    _close(d1, want_d)
    _close(log_d1, want_log)


@pytest.mark.parametrize("log_space", [False, True])
def test_em_backup(kernel_backend, model, log_space):
    """x = Ψ + log π, V = log Σ_a e^x, π_Q = softmax(x); Ψ = r + P z or r + log P e^z."""
    rng = np.random.default_rng(7)
    n_s, n_a = model.n_states, model.n_actions
    z = rng.normal(size=n_s)
    prior = rng.random((n_s, n_a))
    prior /= prior.sum(axis=1, keepdims=True)
    log_prior = np.log(prior)
    out_p, out_log = np.empty((n_s, n_a)), np.empty((n_s, n_a))
    v, change, _, _ = _kernels.em_backup(model, z, log_space, prior, log_prior, out_p, out_log)
    psi = (_log_q(model, z) if log_space
           else np.einsum("ast,t->sa", _dense(model), z) + model.reward)
    x = psi + log_prior
    want_v = logsumexp(x, axis=1)
    _close(v, want_v)
    live = np.isfinite(want_v)
    want_p = np.where(live[:, None], np.exp(x - np.where(live, want_v, 0.0)[:, None]), prior)
    np.testing.assert_allclose(out_p, want_p, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(change, np.max(np.abs(want_p - prior)), rtol=1e-10, atol=1e-15)


def test_the_fixture_forces_the_backend(kernel_backend, model):
    assert _kernels.backend(model) == kernel_backend
    assert type(evaluation_steps(model, False)).__name__ == (
        "NumpySteps" if kernel_backend == "numpy" else "NumbaSteps")
