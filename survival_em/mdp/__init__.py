"""Exact inference, planning and Algorithm 1 for fully observed models (MDPs).

``inference`` (evaluation, forward/backward messages, the free energy), ``planning`` (value
iteration on log p, the survival DP), ``discounted`` (discounted values by a sparse solve;
``discounted_optimum`` by modified policy iteration, certified by its Bellman residual),
``em`` (the soft-Bellman and exact-posterior E-steps, the M-step, the MDP EM loop), ``convex``
(the E-step as a cvxpy program), ``reward_mdp`` (a reward MDP as a survival problem).
Depends on :mod:`survival_em.core`.
"""
