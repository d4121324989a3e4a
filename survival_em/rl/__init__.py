"""Ground truth for RL agents: the simulator, the environment, the paper's agent, exact scores.

``simulate`` (draws from the model's own arrays), ``env`` (the Gymnasium environment),
``vector_env`` (``SurvivalVectorEnv``, a native Gymnasium VectorEnv of N copies),
``sarsa`` (tabular Sarsa(λ) over observations), ``experiment`` (the paper's experiment, scored
exactly), ``scoring``, ``reference`` and ``lifetime`` (exact scores, ground truths and the grid's
lifetime statistics), ``groundtruth_file`` and ``groundtruth`` (the export and its command line),
``bench`` (``python -m survival_em.rl.bench sarsa``). On top, beside :mod:`survival_em.verify`.
"""
