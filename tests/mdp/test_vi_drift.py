"""Finite-horizon value iteration at T = 10⁵ keeps float64 precision (issue 10).

Unshifted, Vₜ grows like (T − t)|r| and every product P·Vₜ₊₁ rounds relative to |Vₜ₊₁|: the
plain float64 loop is off by 5e-13 relative here (2.8e-12 on the issue's model, enough to
end above the survival-DP optimum). The library shifts Vₜ by a scalar, sums the shifts with
compensation and keeps the rows' excess δ = ΣP − 1 (proofs/recursions.md §6).
"""

import numpy as np
import pytest

from survival_em import survival_dp, value_iteration
from survival_em.worlds.random_models import random_model

HORIZON = 100_000


def _reference(model, horizon: int) -> float:
    """Σ_s P(s₀=s) V₀(s) by the same recursion in extended precision (64-bit mantissa)."""
    p = model.transition_matrix.toarray().astype(np.longdouble)
    r = model.reward.astype(np.longdouble)
    v = np.zeros(model.n_states, dtype=np.longdouble)
    for _ in range(horizon):
        v = (r + (p @ v).reshape(model.n_states, model.n_actions)).max(axis=1)
    return float(model.initial.astype(np.longdouble) @ v)


@pytest.mark.skipif(np.finfo(np.longdouble).eps > 1e-18, reason="needs an 80-bit long double")
def test_value_iteration_at_horizon_1e5_is_exact_and_below_the_survival_dp():
    model = random_model(0, 4, 3)
    vi = value_iteration(model, HORIZON)
    ref = _reference(model, HORIZON)
    # 1e5 steps of extended precision carry < 1e5·5e-20 relative: the float64 result must be
    # within a few units in the last place of the true value.
    assert abs(vi.value - ref) <= 1e-14 * abs(ref)
    assert vi.value <= survival_dp(model, HORIZON).log_survival
