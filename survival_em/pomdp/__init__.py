"""Partially observed models: policy classes over observations and their exact optima.

``gradient`` (the exact −F(φ, θ) and its gradient for memoryless policies), ``ascent`` (the
inner L-BFGS-B ascent), ``gradient_em`` (parametric Algorithm 1), ``fsc`` (finite-state
controllers), ``observation_em`` (exact-posterior EM for memoryless policies and controllers),
``memoryless`` (deterministic enumeration, the aliased rooms), ``memoryless_grad`` (the exact
log P(Ā_T | π) of a memoryless π and its gradient, one sweep), ``memoryless_opt`` (EM, SQUAREM,
mirror ascent and L-BFGS-B on it, with a KKT certificate), ``belief_space`` and
``belief_planning`` (the reachable belief space and exact planning and EM on it), ``ordering``
(the policy-class ordering). Depends on :mod:`survival_em.core` and :mod:`survival_em.mdp`.
"""
