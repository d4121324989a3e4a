"""The numba kernels against their pure-numpy reference (survival_em.core.kernels).

Sums are done in the same order on both paths, so the products and the hard backups agree
bitwise; the E-step's exp/log and the exact underflow rows agree to ~1e-15 relative
(the tolerances below: 1e-13 relative, and subnormal probabilities to 1e-300 absolute).
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from survival_em import evaluate, survival_dp, uniform_policy, value_iteration
from survival_em.core import kernels as _kernels
from survival_em.core.backups import log_of
from survival_em.mdp.em import run_em
from survival_em.verify.testing import models, random_model, random_policy

pytestmark = [
    pytest.mark.skipif(not _kernels.HAVE_NUMBA, reason="numba is not installed"),
    pytest.mark.filterwarnings("error"),
]
REL = {"rtol": 1e-13, "atol": 0.0}
mdps = models(max_states=6, max_actions=3, observed=True, zeros=None)


#: How the numba kernels read the matrix: as stored, through the codebook, or through the
#: row templates (forced on every model that has them, however little they shrink it).
READS = ("stored", "codebook", "templates")


def _reading(read):
    """The context of one way of reading the matrix (True/False: the codebook or not)."""
    read = {True: "codebook", False: "stored"}.get(read, read)
    import contextlib

    stack = contextlib.ExitStack()
    stack.enter_context(_kernels.use_codebook(read != "stored"))
    stack.enter_context(_kernels.use_templates(read == "templates", min_shrink=1))
    return stack


def _both(fn, codebook="codebook"):
    """The numpy reference and the numba kernels (reading the matrix as ``codebook`` says:
    one of READS, or True/False for the codebook or the stored values without templates)."""
    with _kernels.use_backend("numpy"):
        ref = fn()
    with _kernels.use_backend("numba"), _reading(codebook):
        got = fn()
    return ref, got


def _same(a, b, **tol):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert not np.isnan(a).any() and not np.isnan(b).any()
    assert_array_equal(np.isinf(a), np.isinf(b))
    assert_array_equal(a[np.isinf(a)], b[np.isinf(b)])
    fin = np.isfinite(a)
    assert_allclose(b[fin], a[fin], **(tol or REL))


def _messages(model, rng, spread):
    """A backward message with a wide spread (and −inf where a state is dead for sure)."""
    z = -rng.random(model.n_states) * spread
    z[rng.random(model.n_states) < 0.2] = -np.inf
    z[0] = 0.0
    return z


@settings(max_examples=100)
@given(models(max_states=6, max_actions=6, observed=True, zeros=None), st.integers(0, 2**32 - 1),
       st.sampled_from([1.0, 50.0, 2000.0]), st.sampled_from(READS))
def test_backups_agree(model, seed, spread, codebook):
    rng = np.random.default_rng(seed)
    z = _messages(model, rng, spread)
    finite_z = np.where(np.isfinite(z), z, -spread)
    (v0, a0), (v1, a1) = _both(lambda: _kernels.hard_backup(model, finite_z), codebook)
    assert_array_equal(v1, v0)
    assert_array_equal(a1, a0)
    (v0, a0), (v1, a1) = _both(lambda: _kernels.hard_backup(model, finite_z, 0.9, offset=-123.0),
                               codebook)
    _same(v0, v1)
    assert_array_equal(a1, a0)
    (v0, a0), (v1, a1) = _both(lambda: _kernels.log_hard_backup(model, z), codebook)
    # numba takes log(p·y) + top, numpy log y + top + log p: both round to ~ulp of the terms
    # (|z|, |r|), so a value that cancels to near 0 agrees in absolute terms only
    terms = [z[np.isfinite(z)], model.reward[np.isfinite(model.reward)], [1.0]]
    scale = max(float(np.max(np.abs(t), initial=0.0)) for t in terms)
    _same(v0, v1, rtol=1e-13, atol=1e-14 * scale)
    _same_argmax(model, z, a0, a1)


def _same_argmax(model, z, a0, a1):
    """The survival DP's argmax: numba compares p·(P e^z) in linear scale, numpy log P e^z + r,
    so on a near-tie (the best two within rounding) they may choose differently. Where the
    best action leads by more than 1e-12 relative both choose it; everywhere the chosen
    action's exact log-space value is the best to 1e-13."""
    from survival_em.core.backups import log_q_values

    with _kernels.use_backend("numpy"):
        q = log_q_values(model, z)
    rows = np.arange(model.n_states)
    best = q.max(axis=1)
    alive = best > -np.inf
    scale = np.maximum(1.0, np.abs(np.where(alive, best, 0.0)))
    chosen = q[rows, a1]
    assert np.all(~alive | (chosen >= best - 1e-13 * scale))
    second = np.sort(q, axis=1)[:, -2] if model.n_actions > 1 else np.full(model.n_states, -np.inf)
    with np.errstate(invalid="ignore"):  # −inf − (−inf) where the state is dead: not `clear`
        clear = alive & ((second == -np.inf) | (best - second > 1e-12 * scale))
    assert_array_equal(a1[clear], a0[clear])


def test_codebook_reproduces_the_coefficients_bit_for_bit():
    rng = np.random.default_rng(5)
    values = np.array([0.1, 0.2, 0.30000000000000004, 0.3, 1e-300, 5e-324, 1.0])
    data = rng.choice(values, 1000)
    codes, table = _kernels.codebook(data)
    assert codes.dtype == np.uint8
    assert_array_equal(table[codes].view(np.uint64), data.view(np.uint64))
    assert len(table) == len(np.unique(data))  # 0.3 and 0.30000000000000004 kept apart
    many = rng.random(70_000)  # more distinct values than uint16 codes can name
    assert _kernels.codebook(many) is None
    mid = rng.choice(rng.random(3000), 100_000)
    codes, table = _kernels.codebook(mid)
    assert codes.dtype == np.uint16
    assert_array_equal(table[codes], mid)
    assert _kernels.codebook(np.empty(0)) is None


def test_a_broken_codebook_is_caught():
    # The agreement tests above read through the codebook: a table whose entries are each
    # one ulp off makes the hard backup differ from the reference.
    model = random_model(2, 30, 4, sparse=True)
    z = -np.random.default_rng(2).random(model.n_states)
    ref, got = _both(lambda: _kernels.hard_backup(model, z)[0])
    assert_array_equal(got, ref)
    with _kernels.use_backend("numba"):
        _kernels.matrix_operands(model)  # build the cache
        codes, table = _kernels._VALUES[model]["backward"]
        broken = np.nextafter(table, 2.0)
        _kernels._VALUES[model]["backward"] = (codes, broken)
        try:
            bad = _kernels.hard_backup(model, z)[0]
        finally:
            _kernels._VALUES[model]["backward"] = (codes, table)
    assert not np.array_equal(bad, ref)


@settings(max_examples=100)
@given(mdps, st.integers(0, 2**32 - 1), st.booleans(), st.booleans(),
       st.sampled_from([1.0, 800.0]), st.sampled_from(READS), st.booleans())
def test_em_backup_agrees(model, seed, log_space, record, spread, read, keep_log):
    rng = np.random.default_rng(seed)
    z = _messages(model, rng, spread)
    if not log_space:
        z = np.where(np.isfinite(z), z, -np.inf if seed % 2 else -spread)
    pol = random_policy(seed, model, zeros=bool(seed % 3 == 0)).table
    log_pol = log_of(pol)
    rec = (_messages(model, rng, spread), -rng.random(model.n_states)) if record else None

    def run(keep=True):  # keep=False: log π_Q not written (out_log None)
        out_p, out_log = np.empty_like(pol), np.empty_like(pol)
        v, change, b, j = _kernels.em_backup(model, z, log_space, pol, log_pol, out_p,
                                             out_log if keep else None, record=rec,
                                             offsets=(0.0 if log_space else -7.0, -3.0))
        return v, change, b, j, out_p, out_log

    ref, got = _both(run, read)
    if not keep_log:  # the same results without writing log π_Q (the record reads it too)
        _, unkept = _both(lambda: run(False), read)
        for a, b in zip(got[:5], unkept[:5], strict=True):
            assert (a is None and b is None) or np.array_equal(np.asarray(a), np.asarray(b))
    # V = max + log Σ e^{x − max} and log β may cancel to near 0 (−1.3e-11 from terms of
    # size ~0.8 was seen; the two paths take log β in log and in linear scale): their
    # rounding error is relative to the size of their terms, not to the result
    terms = [z, model.reward, log_pol] + (list(rec) if record else [])
    scale = max(1.0, max(float(np.max(np.abs(t[np.isfinite(t)]), initial=0.0)) for t in terms))
    tol = {"rtol": 1e-13, "atol": 1e-14 * scale}
    _same(ref[0], got[0], **tol)
    assert_allclose(got[1], ref[1], rtol=1e-13, atol=1e-300)
    if record:
        _same(ref[2], got[2], **tol)
        _same(ref[3], got[3], **tol)
    else:
        assert ref[2] is None and got[2] is None
    assert_allclose(got[4], ref[4], rtol=1e-13, atol=1e-300)
    _same(ref[5], got[5])


@settings(max_examples=80)
@given(mdps, st.integers(0, 2**32 - 1), st.sampled_from([1.0, 800.0]), st.sampled_from(READS))
def test_forward_step_agrees(model, seed, spread, codebook):
    rng = np.random.default_rng(seed)
    shape = (model.n_states, model.n_actions)
    log_w = -rng.random(shape) * spread
    log_w[rng.random(shape) < 0.2] = -np.inf
    log_w.flat[0] = 0.0
    weights = rng.random(shape)
    scaled = np.exp(log_w)
    (d0, f0), (d1, f1) = _both(lambda: _kernels.forward_step(model, weights, log_w, 0.0, scaled),
                               codebook)
    assert_array_equal(d1, d0)
    _same(f0, f1)


@pytest.mark.parametrize(("seed", "n_actions", "codebook"), [(0, 4, True), (1, 4, False),
                                                              (2, 7, True), (3, 4, "templates")])
def test_recursions_agree_on_a_larger_model(seed, n_actions, codebook):
    # 300 states and 4 or 7 actions, sparse rows, tiny survival: the exact-row path is taken.
    model = random_model(seed, 300, n_actions, sparse=True, extreme_survival=True,
                         survival_per_action=True)
    horizon = 40
    pol = random_policy(seed, model, horizon)
    ref, got = _both(lambda: (value_iteration(model, horizon), survival_dp(model, horizon),
                              evaluate(model, pol, horizon)), codebook)
    assert_allclose(got[0].value, ref[0].value, **REL)
    assert_array_equal(got[0].policy.table, ref[0].policy.table)
    assert_allclose(got[1].state_log_survival, ref[1].state_log_survival, **REL)
    assert_allclose(got[2].log_survival_curve, ref[2].log_survival_curve, **REL)
    assert_allclose(got[2].expected_log_reward, ref[2].expected_log_reward, **REL)
    for kind in ("soft-bellman", "posterior"):
        r0, r1 = _both(lambda kind=kind: run_em(model, horizon, 3, e_step=kind, progress=False),
                       codebook)
        assert_allclose(r1.policy.table, r0.policy.table, rtol=1e-12, atol=1e-300)
        for a, b in zip(r0.history, r1.history, strict=True):
            assert_allclose(np.array(b[1:], dtype=float), np.array(a[1:], dtype=float), **REL)


def test_backend_selection():
    assert _kernels.mode() in _kernels.MODES
    assert _kernels.backend() in ("numba", "numpy")
    with _kernels.use_backend("numpy"):
        assert _kernels.backend() == "numpy"
    with _kernels.use_backend("auto"):
        assert _kernels.mode() == "auto"
    with pytest.raises(_kernels.BackendError, match="`SURVIVAL_EM_KERNELS` is 'fortran'"):
        with _kernels.use_backend("fortran"):
            pass


def _sized(nnz_rows: int):
    """A sparse model with 8 non-zeros a row and 2 actions: 16·S non-zeros."""
    import scipy.sparse as sp

    from survival_em.core.model import SurvivalModel

    n_s = max(8, nnz_rows // 16)
    cols = (np.arange(n_s * 2)[:, None] // 2 + np.arange(8)[None, :]) % n_s
    rows = np.repeat(np.arange(n_s * 2), 8)
    m = sp.csr_array((np.full(rows.size, 0.125), (rows, np.sort(cols, axis=1).reshape(-1))),
                     shape=(n_s * 2, n_s))
    return SurvivalModel(m, np.full(n_s, 0.99), np.full(n_s, 1.0 / n_s))


def test_auto_takes_numpy_below_the_size_and_numba_from_it():
    small, large = _sized(_kernels.AUTO_MIN_NNZ - 16), _sized(_kernels.AUTO_MIN_NNZ)
    assert small.transition_matrix.nnz < _kernels.AUTO_MIN_NNZ <= large.transition_matrix.nnz
    with _kernels.use_backend("auto"):
        assert _kernels.backend(small) == "numpy"
        assert _kernels.backend(large) == "numba"
        with _kernels.call_backend("auto"):  # a public call's backend="auto": the same rule
            assert _kernels.backend(small) == "numpy" and _kernels.backend(large) == "numba"
        with _kernels.call_backend("numba"):  # a call may still force a path, for itself
            assert _kernels.backend(small) == _kernels.backend(large) == "numba"
            with _kernels.call_backend("numpy"):  # nested: the innermost call's
                assert _kernels.backend(large) == "numpy"
            assert _kernels.backend(large) == "numba"
        assert _kernels.backend(small) == "numpy"  # restored when the call returns
    for forced in ("numba", "numpy"):
        with _kernels.use_backend(forced):
            assert _kernels.backend(small) == _kernels.backend(large) == forced
            with _kernels.call_backend("auto"):
                assert _kernels.backend(small) == forced


def test_a_calls_backend_is_its_own_thread_s():
    """call_backend sets the selector for the calling thread only: a thread running beside it
    keeps the process's setting."""
    import threading

    large = _sized(_kernels.AUTO_MIN_NNZ)
    seen = []
    with _kernels.use_backend("auto"), _kernels.call_backend("numpy"):
        worker = threading.Thread(target=lambda: seen.append(_kernels.backend(large)))
        worker.start()
        worker.join()
        assert _kernels.backend(large) == "numpy"
    assert seen == ["numba"]


@pytest.mark.parametrize("bad", ["gpu", "NUMBA", "", None])
def test_call_backend_names_the_argument(bad):
    with pytest.raises(_kernels.BackendError, match=f"`backend` is {bad!r}"):
        with _kernels.call_backend(bad):
            pass


def test_auto_runs_each_model_on_its_path():
    # under auto, a small model's results are the numpy path's and a large one's the numba
    # path's, bit for bit; the two paths agree to rounding
    small, large = random_model(4, 12, 3, sparse=True), _sized(2 * _kernels.AUTO_MIN_NNZ)
    assert small.transition_matrix.nnz < _kernels.AUTO_MIN_NNZ
    for model in (small, large):
        pol = random_policy(4, model, 20)
        run = {}
        for name in ("auto", "numba", "numpy"):
            with _kernels.use_backend(name):
                ev = evaluate(model, pol, 20)
                run[name] = np.concatenate([ev.log_survival_curve, [ev.expected_log_reward]])
        expected = run["numpy" if model is small else "numba"]
        assert_array_equal(run["auto"], expected)
        _same(run["numba"], run["numpy"])


def test_a_small_model_compiles_nothing(tmp_path):
    # the README's quick start in a fresh interpreter with an empty numba cache: under auto
    # it writes no cache file, so it compiled nothing (the goal: no compile wait for it)
    import os
    import re
    import subprocess
    import sys
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    quick = re.findall(r"```python\n(.*?)```", readme, re.S)[0]
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "SURVIVAL_EM_KERNELS": "auto"}
    out = subprocess.run([sys.executable, "-c", quick], env=env, capture_output=True, text=True,
                         cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert sorted(p.name for p in cache.rglob("*") if p.is_file()) == []


def test_uniform_prior_e_step_is_exact_on_both_backends():
    model = random_model(3, 20, 3)
    ref, got = _both(lambda: run_em(model, 5, 1, initial_policy=uniform_policy(model),
                                    progress=False).history[0])
    assert_allclose(got.e_step_value, ref.e_step_value, **REL)


@pytest.mark.parametrize(("value", "expected"), [("numpy", "numpy numpy"),
                                                 ("numba", "numba numba"),
                                                 ("auto", "auto numba"), (None, "auto numba"),
                                                 ("cuda", "BackendError")])
def test_environment_variable_selects_the_backend(value, expected):
    import os
    import subprocess
    import sys

    code = ("from survival_em.core import kernels as _kernels\n"
            "print(_kernels.mode(), _kernels.backend())")
    env = {k: v for k, v in os.environ.items() if k != "SURVIVAL_EM_KERNELS"}
    if value is not None:
        env["SURVIVAL_EM_KERNELS"] = value
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert expected in (out.stdout if out.returncode == 0 else out.stderr)
    assert (out.returncode == 0) == (expected != "BackendError")


@settings(max_examples=60)
@given(models(max_states=6, max_actions=4, observed=True, zeros=None), st.integers(0, 2**32 - 1),
       st.sampled_from(READS))
def test_matvec_is_scipys_product_bit_for_bit(model, seed, codebook):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(model.n_states)
    w = rng.random(model.n_states * model.n_actions)
    actions = rng.integers(0, model.n_actions, model.n_states).astype(np.int8)
    with _kernels.use_backend("numba"), _reading(codebook):
        back, fwd = _kernels.matvec(model, x), _kernels.matvec(model, w, "forward")
        chosen = _kernels.matvec_chosen(model, x, actions)
    with _kernels.use_backend("numpy"):
        chosen_ref = _kernels.matvec_chosen(model, x, actions)
    full = (model.transition_matrix @ x).reshape(model.n_states, model.n_actions)
    assert_array_equal(chosen, full[np.arange(model.n_states), actions])
    assert_array_equal(chosen_ref, chosen)
    assert_array_equal(back, model.transition_matrix @ x)
    assert_array_equal(fwd, model.transition_matrix.T.tocsr() @ w)


@settings(max_examples=80)
@given(mdps, st.integers(0, 2**32 - 1), st.sampled_from([1.0, 800.0]), st.sampled_from(READS),
       st.sampled_from(["random", "zeros", "deterministic"]))
def test_backward_messages_agree(model, seed, spread, read, kind):
    # the numba kernel (linear scale, one log per state, the exact rows when low) against the
    # numpy loop (logsumexp over log π + r + log P e^z); tiny survival makes the exact path run
    from survival_em.core.policy import deterministic_policy
    from survival_em.mdp.inference import backward_messages

    rng = np.random.default_rng(seed)
    horizon = 6
    if kind == "deterministic":
        pol = deterministic_policy(model, rng.integers(0, model.n_actions,
                                                       (horizon, model.n_states)))
    else:
        pol = random_policy(seed, model, horizon, zeros=kind == "zeros")
    if spread > 1.0:  # survival as low as e^{-800}: sums far below EXACT_BELOW
        from survival_em.core.model import SurvivalModel

        surv = np.exp(-rng.random(model.survival.shape) * spread)
        surv[rng.random(surv.shape) < 0.2] = 0.0
        model = SurvivalModel(model.transition_matrix, surv, model.initial)
    ref, got = _both(lambda: backward_messages(model, pol, horizon), read)
    _same(ref, got, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("dead", [False, True])
def test_backups_write_the_argmax_into_out_arg(kernel_backend, dead):
    """hard_backup and log_hard_backup with ``out_arg`` (the planners pass a row of their int8
    action table): the same values, and the argmax they return without it, written into
    ``out_arg`` and returned as it; ``dead``: z = −inf everywhere (the DP's early return)."""
    model = random_model(5, 40, 3, sparse=True)
    z = np.full(model.n_states, -np.inf) if dead else -np.random.default_rng(5).random(40) * 3
    with _kernels.use_backend(kernel_backend):
        for fn in (lambda o: _kernels.hard_backup(model, np.where(np.isinf(z), -9.0, z),
                                                  offset=2.0, out_arg=o),
                   lambda o: _kernels.log_hard_backup(model, z, out_arg=o)):
            v0, a0 = fn(None)
            out = np.full(model.n_states, 99, dtype=np.int8)
            v1, a1 = fn(out)
            assert a1 is out
            assert_array_equal(v1, v0)
            assert_array_equal(out, a0)
