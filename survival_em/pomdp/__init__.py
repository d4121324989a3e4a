"""Partially observed models: policy classes over observations and their exact optima.

``gradient`` (the exact −F(φ, θ) and its gradient for memoryless policies), ``ascent`` (the
inner L-BFGS-B ascent), ``gradient_em`` (parametric Algorithm 1), ``fsc`` (finite-state
controllers), ``observation_em`` (exact-posterior EM for memoryless policies and controllers),
``memoryless`` (deterministic enumeration, the aliased rooms), ``belief_space`` and
``belief_planning`` (the reachable belief space and exact planning and EM on it), ``ordering``
(the policy-class ordering). Depends on :mod:`survival_em.core` and :mod:`survival_em.mdp`.
"""
