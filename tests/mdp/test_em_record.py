"""The EM record, computed inside the E-step's own backward pass, against separate recursions.

run_em reads the matrix once per step: the record of π^{k+1} (T·J_T, log P, −F, KL to the
posterior) comes from extra columns of the E-step's product. Here each number is recomputed
by evaluate (forward), free_energy (forward with backward messages) and the E-steps alone.
"""

from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from survival_em import evaluate, free_energy, uniform_policy
from survival_em.mdp.em import posterior_e_step, run_em, soft_bellman_e_step
from survival_em.verify.testing import models, random_model

TOL = {"atol": 1e-10, "rtol": 1e-12}
mdps = models(max_states=5, max_actions=3, observed=True)


def _check(model, horizon, kind, iterations):
    result = run_em(model, horizon, iterations, e_step=kind, progress=False)
    step = soft_bellman_e_step if kind == "soft-bellman" else posterior_e_step
    prior = uniform_policy(model)
    for record in result.history:
        est = step(model, prior, horizon)
        new = est.policy
        ev = evaluate(model, new, horizon)
        fe = free_energy(model, new, new, horizon)
        assert_allclose(record.e_step_value, est.value, **TOL)
        assert_allclose(record.expected_log_reward, ev.expected_log_reward, **TOL)
        assert_allclose(record.log_survival, ev.log_survival, **TOL)
        assert_allclose(record.kl_to_posterior, fe.kl_posterior, **TOL)
        expected_f = fe.neg_free_energy if kind == "soft-bellman" else est.value
        assert_allclose(record.neg_free_energy, expected_f, **TOL)
        assert_allclose(record.max_policy_change, est.max_change, rtol=1e-9, atol=1e-12)
        prior = new
    assert_allclose(result.policy.table, prior.table, rtol=1e-12, atol=1e-300)


@settings(max_examples=40)
@given(mdps, st.integers(1, 6), st.sampled_from(["soft-bellman", "posterior"]))
def test_records_equal_separate_evaluations(model, horizon, kind):
    _check(model, horizon, kind, 4)


def test_records_on_a_larger_model_with_a_long_horizon():
    # 100 states, T = 150: the shifted J and β columns carry no drift.
    model = random_model(5, 100, 3, sparse=True, survival_per_action=True)
    for kind in ("soft-bellman", "posterior"):
        _check(model, 150, kind, 2)
