"""What docs/architecture.md ("Input validation and reproducibility") promises about bits, tested
as stated:
the same inputs with the same BLAS thread count give bit-identical results (run to run, process
to process); across thread counts they agree to the documented relative bound, not bit for bit.
"""

import os
import subprocess
import sys

import pytest

SCRIPT = r"""
import numpy as np, scipy.sparse as sp
from survival_em import SurvivalModel, evaluate, value_iteration, uniform_policy
rng = np.random.default_rng(20261215)
S, A, K = 60_000, 2, 3          # S large enough for OpenBLAS to split the final `initial @ v`
rows = np.repeat(np.arange(S * A), K)
cols = rng.integers(0, S, size=S * A * K)
vals = rng.dirichlet(np.ones(K), size=S * A).ravel()
P = sp.csr_array((vals, (rows, cols)), shape=(S * A, S))
model = SurvivalModel(P, rng.uniform(0.5, 1.0, size=S), rng.dirichlet(np.ones(S)), atol=1e-9)
ev = evaluate(model, uniform_policy(model), 6)
vi = value_iteration(model, 6)
print(float(ev.log_survival).hex(), float(ev.expected_log_reward).hex(), float(vi.value).hex())
"""

#: The documented bound across thread counts: |Δ| ≤ RTOL·max(1, |x|) (S·ε with S = 6·10⁴ is
#: 1.3e-11; the observed differences are a few ulp).
RTOL = 1e-11


def _run(threads: int) -> list[float]:
    env = dict(os.environ, PYTHONPATH=os.getcwd(), OPENBLAS_NUM_THREADS=str(threads),
               OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True,
                         timeout=300, check=True).stdout.split()
    return [float.fromhex(x) for x in out]


@pytest.fixture(scope="module")
def runs():
    return {t: (_run(t), _run(t)) for t in (1, 2)}


def test_same_thread_count_is_bit_identical(runs):
    for first, second in runs.values():
        assert [x.hex() for x in first] == [x.hex() for x in second]


def test_across_thread_counts_within_the_documented_bound(runs):
    one, two = runs[1][0], runs[2][0]
    for a, b in zip(one, two, strict=True):
        assert abs(a - b) <= RTOL * max(1.0, abs(a))
