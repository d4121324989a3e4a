"""The foundation: the validated model, policies, errors, and the kernels every recursion runs on.

What the other subpackages may use is public here (a module or name with a leading underscore
is core's own; ``tests/test_architecture.py`` fails when one crosses a subpackage boundary):

``model`` (:class:`SurvivalModel`, immutable, validated where data enters, with its cached
operators), ``policy`` (Markov, deterministic and observation policies), ``errors`` (the
``ValueError`` subclasses that name argument, index and value), ``resources`` (the memory
estimate and budget every command line checks before work), ``checks`` (horizons, discounts,
real dtypes, tolerances), ``csr`` (raw sparse arrays checked before scipy runs), ``sparse`` and
``backups`` (the row-block products), ``kernels`` (the fused step kernels behind one selector,
``backend``: numba in ``numba_kernels``, numpy as the reference), ``forward`` (evaluate's
forward step, the same operations on either backend), ``scan`` (the backward scan's shifted
message and the compensated sum every recursion keeps its shifts in) and ``operands`` (the arrays
they read: row templates or a codebook, row excess, per-state reward and survival),
``atomic`` (atomic, fsync'ed file writes), ``progress`` and ``display`` (progress bars, terminal
tables and the figures' legend). Imports nothing else of the package.

Reproducibility: the same inputs with the same numpy/scipy/BLAS build, CPU and BLAS thread count
give bit-identical results. Across BLAS thread counts the reductions that go through BLAS (e.g.
the final ``initial @ v``) may differ in the last bits, within the reduction's rounding
(|Δ| ≤ S·ε·max(1, |x|)); docs/architecture.md, "Input validation and reproducibility", says exactly
what holds.
"""
