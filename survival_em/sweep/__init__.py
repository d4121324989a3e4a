"""Sweeps on Dask: the claims over thousands of models, grid parameter sweeps, many seeds.

The top layer: it may use every other. Split by concept:

* :mod:`~survival_em.sweep.claims`: each ledger claim on one model as a row (verdict,
  residual, value, defined exactly there): :data:`SUPPORTED_CLAIMS`, :func:`check_model_claims`,
  :func:`model_runs`, :class:`ClaimRow`, :class:`ClaimSelectionError`.
* :mod:`~survival_em.sweep.tasks`: the three kinds as task lists, counted and made on demand
  (never listed): :func:`claims_sweep`, :func:`grid_sweep`, :func:`sarsa_sweep` →
  :class:`SweepSpec` of :class:`Task`; :func:`run_batch` (what a worker runs), :class:`SweepError`.
* :mod:`~survival_em.sweep.engine`: :func:`plan_sweep` (every check that needs no cluster and
  creates nothing), :func:`connect` (a ``distributed.Client`` on a running scheduler or a
  ``LocalCluster``) and :func:`run_sweep` (journal, ``--resume``, the CSV in row order, progress)
  → :class:`SweepResult`; :class:`SweepWarning` (a torn journal line dropped).
* :mod:`~survival_em.sweep.summary`: :func:`summarize` (counts, binomial intervals,
  quantiles) and :func:`write_figure`.
* :mod:`~survival_em.sweep.cli`: ``python -m survival_em.sweep {claims,grid,sarsa}``.

``dask[distributed]`` is the ``sweep`` extra; it is imported only when a sweep runs.
"""

from survival_em.sweep.claims import (
    SUPPORTED_CLAIMS,
    ClaimRow,
    ClaimSelectionError,
    check_model_claims,
    model_runs,
)
from survival_em.sweep.engine import SweepResult, SweepWarning, connect, plan_sweep, run_sweep
from survival_em.sweep.summary import summarize, write_figure
from survival_em.sweep.tasks import (
    SweepError,
    SweepSpec,
    Task,
    claims_sweep,
    grid_sweep,
    run_batch,
    sarsa_sweep,
)

__all__ = ["SUPPORTED_CLAIMS", "ClaimRow", "ClaimSelectionError", "check_model_claims", "model_runs",
           "SweepResult", "SweepWarning", "connect", "plan_sweep", "run_sweep", "summarize", "write_figure",
           "SweepError", "SweepSpec", "Task", "claims_sweep", "grid_sweep", "run_batch", "sarsa_sweep"]
