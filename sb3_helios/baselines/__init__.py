"""Flat-action baselines of the learning benchmark: the flat (single-step) prior and BC + fine-tune.

``flat_action_prior``: Phase I, the single-step action prior and its fit; ``flat_prior``: Phase II,
SAC regularised towards it; ``bc``: behaviour cloning of the actor, then SAC fine-tuning.
"""

from sb3_helios.baselines.bc import BC_KEYS, BCSAC, bc_pretrain_actor, make_bc_model
from sb3_helios.baselines.flat_action_prior import FlatActionPrior, fit_flat_prior, pretrain_flat_prior
from sb3_helios.baselines.flat_prior import FlatPriorSAC, FlatPriorSACPolicy, make_flat_prior_model

__all__ = [
    "BCSAC",
    "BC_KEYS",
    "FlatActionPrior",
    "FlatPriorSAC",
    "FlatPriorSACPolicy",
    "bc_pretrain_actor",
    "fit_flat_prior",
    "make_bc_model",
    "make_flat_prior_model",
    "pretrain_flat_prior",
]
