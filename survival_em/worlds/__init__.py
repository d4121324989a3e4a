"""Models to study: the paper grid, POMDP worlds, seeded random models, counterexamples.

``grid`` (the paper's grid world, rules in docs/paper-grid.md), ``pomdps`` (the grid as a POMDP,
the noisy grid, the tiger), ``random_models`` (seeded random models and policies),
``counterexamples`` (the C11 counterexample, the C9 gap example), ``catalog`` (models by name:
the ``--model`` specs of the command lines). Depends on the layers below.
"""
