"""The foundation: the validated model, policies, errors, and the private sparse kernels.

``model`` (:class:`SurvivalModel`, immutable, validated where data enters), ``policy``
(Markov, deterministic and observation policies), ``errors`` (the ``ValueError`` subclasses
that name argument, index and value), ``resources`` (the memory estimate and budget every
command line checks before work), ``_checks`` (real dtypes, tolerances, discounts), ``_csr``
(raw sparse arrays checked before scipy runs), ``_sparse`` and ``_backups`` (the row-block
products every recursion runs on), ``_kernels`` (the fused step kernels: numba in
``_numba_kernels``, numpy as the reference) and ``_operands`` (the arrays they read: the
matrix's row templates from ``_templates`` or its codebook, row excess, per-state reward and
survival), ``_atomic`` (atomic, fsync'ed file writes). Imports nothing else of the package.

Reproducibility: the same inputs with the same numpy/scipy/BLAS build, CPU and BLAS thread count
give bit-identical results. Across BLAS thread counts the reductions that go through BLAS (e.g.
the final ``initial @ v``) may differ in the last bits, within the reduction's rounding
(|Δ| ≤ S·ε·max(1, |x|)); docs/architecture.md, "Input validation and reproducibility", says exactly
what holds.
"""
