"""Flat-action baselines of the learning benchmark: the flat (single-step) prior and BC + fine-tune."""

from sb3_helios.baselines.bc import BC_KEYS, BCSAC, bc_pretrain_actor, make_bc_model
from sb3_helios.baselines.flat_prior import (
    FlatActionPrior,
    FlatPriorSAC,
    FlatPriorSACPolicy,
    fit_flat_prior,
    make_flat_prior_model,
    pretrain_flat_prior,
)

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
