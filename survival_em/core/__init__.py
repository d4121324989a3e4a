"""The foundation: the validated model, policies, errors, and the private sparse kernels.

``model`` (:class:`SurvivalModel`, immutable, validated where data enters), ``policy``
(Markov, deterministic and observation policies), ``errors`` (the ``ValueError`` subclasses
that name argument, index and value), ``_sparse`` and ``_backups`` (the row-block kernels every
recursion runs on), ``_atomic`` (atomic file writes). Imports nothing else of the package.
"""
