"""survival-em: exact verification of "On Reward Function for Survival".

The public API; everything not listed in ``__all__`` is private.
"""

#: The library version (the CLIs and the exported files carry it; pyproject.toml says the same).
__version__ = "0.1.0"

from survival_em.algorithm1 import run_em
from survival_em.core.errors import (
    HorizonError,
    ModelError,
    ModelFileError,
    ObservabilityError,
    PolicyError,
)
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import (
    Policy,
    as_policy,
    deterministic_policy,
    markov_policy,
    observation_policy,
    policy_table,
    uniform_policy,
)
from survival_em.formats import FormatError, from_gymnasium, from_mdptoolbox, load
from survival_em.formats.npz import load_model, save_model
from survival_em.mdp.em import (
    EMRecord,
    EMResult,
    EStep,
    m_step,
    posterior_e_step,
    soft_bellman_e_step,
    soft_bellman_e_step_discounted,
)
from survival_em.mdp.inference import (
    Evaluation,
    ForwardMessages,
    FreeEnergy,
    backward_messages,
    evaluate,
    forward_messages,
    free_energy,
    posterior_marginals,
    state_marginals,
)
from survival_em.mdp.planning import SurvivalDP, ValueIteration, survival_dp, value_iteration
from survival_em.worlds.grid import GridLayout, paper_grid

__all__ = [
    "__version__",
    "SurvivalModel",
    "ModelError",
    "ModelFileError",
    "ObservabilityError",
    "PolicyError",
    "HorizonError",
    "Policy",
    "as_policy",
    "markov_policy",
    "deterministic_policy",
    "observation_policy",
    "uniform_policy",
    "policy_table",
    "Evaluation",
    "ForwardMessages",
    "FreeEnergy",
    "evaluate",
    "state_marginals",
    "forward_messages",
    "backward_messages",
    "posterior_marginals",
    "free_energy",
    "ValueIteration",
    "SurvivalDP",
    "value_iteration",
    "survival_dp",
    "EStep",
    "EMRecord",
    "EMResult",
    "soft_bellman_e_step",
    "soft_bellman_e_step_discounted",
    "posterior_e_step",
    "m_step",
    "run_em",
    "paper_grid",
    "GridLayout",
    "save_model",
    "load_model",
    "load",
    "FormatError",
    "from_gymnasium",
    "from_mdptoolbox",
]
