"""Each claim on one model (no Dask): the definitions of survival_em.sweep.claims."""

from __future__ import annotations

import math

import numpy as np
import pytest

from survival_em.sweep.claims import (
    SUPPORTED_CLAIMS,
    ClaimSelectionError,
    check_model_claims,
    model_runs,
    parse_claims,
)
from survival_em.verify.claims import CLAIMS
from survival_em.worlds.catalog import load_model_spec, parse_model_spec
from survival_em.worlds.counterexamples import c9_gap_example


def _safe_or_gamble_drops(iterations: int) -> np.ndarray:
    """L_k − L_{k+1} on the safe-or-gamble model (c11_counterexample's docstring):
    P(Ā₂ | π^k) = 0.55 − 0.05·π^k(safe), the odds safe : gamble multiplied by 0.5/√0.1 per step."""
    r = 0.5 / math.sqrt(0.1)
    safe = np.array([r**k / (1 + r**k) for k in range(iterations + 1)])
    log_p = np.log(0.55 - 0.05 * safe)
    return log_p[:-1] - log_p[1:]


@pytest.mark.parametrize("iterations", [1, 4])
def test_c11_value_is_the_largest_drop_of_the_closed_form(iterations):
    ex = c9_gap_example()
    (row,) = check_model_claims(model_runs(ex.model, ex.horizon, iterations, 0, ["C11"]), ["C11"])
    expected = _safe_or_gamble_drops(iterations).max()
    assert row.claim == "C11" and row.verdict == "finding"
    assert abs(row.value - expected) <= 1e-12
    assert row.residual == row.value


def test_c9_value_is_log_1_1_on_the_gap_example():
    ex = c9_gap_example()
    (row,) = check_model_claims(model_runs(ex.model, ex.horizon, 3, 0, ["C9"]), ["C9"])
    assert row.verdict == "finding"
    assert abs(row.value - math.log(1.1)) <= 1e-12
    assert row.residual <= CLAIMS["C9"].tolerance  # the chain holds


def test_pass_verdicts_where_survival_does_not_depend_on_the_policy():
    """p = 0.7 everywhere: log P(Ā_3 | π) = 3 log 0.7 for every π, so the gap and every drop are
    0 up to rounding: C9 and C11 pass."""
    from survival_em.core.model import SurvivalModel

    move = np.array([[0.2, 0.8], [0.6, 0.4]])
    model = SurvivalModel(np.stack([move, move[::-1]]), np.array([0.7, 0.7]), np.array([1.0, 0.0]))
    (c9, c11) = check_model_claims(model_runs(model, 3, 4, 0, ["C9", "C11"]), ["C9", "C11"])
    assert (c9.verdict, c11.verdict) == ("pass", "pass")
    assert abs(c9.value) <= 1e-14 and 0.0 <= c11.value <= 1e-14


def test_asserted_claims_pass_on_random_models():
    for seed in range(5):
        model = load_model_spec(*parse_model_spec(f"random:{seed}:4,3"))
        rows = check_model_claims(model_runs(model, 3, 5, seed), SUPPORTED_CLAIMS)
        assert [r.claim for r in rows] == list(SUPPORTED_CLAIMS)
        for r in rows:
            if not CLAIMS[r.claim].finding:
                assert r.verdict == "pass", r
                assert r.residual <= CLAIMS[r.claim].tolerance


def test_parse_claims_orders_and_refuses():
    assert parse_claims("C11,C9") == ("C9", "C11")
    with pytest.raises(ClaimSelectionError, match=r"`claims\[1\]` is 'C6'.*not a per-model check.*C9"):
        parse_claims("C9,C6")
    with pytest.raises(ClaimSelectionError, match=r"`claims\[0\]` is 'X1': not a claim id"):
        parse_claims("X1")
