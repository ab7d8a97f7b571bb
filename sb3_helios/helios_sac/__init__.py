"""Phase II: HeliosSAC, prior-regularised SAC in the skill space of a pretrained SkillModel."""

from sb3_helios.helios_sac.buffers import SkillReplayBuffer, save_replay_buffer_at_fill
from sb3_helios.helios_sac.callbacks import SkillStatsCallback
from sb3_helios.helios_sac.helios_sac import HeliosSAC
from sb3_helios.helios_sac.policies import (
    HeliosSACPolicy,
    LeakyReLU02,
    MlpPolicy,
    PriorRegularizedSACPolicy,
    SkillPriorActor,
    analytic_kl,
    monte_carlo_kl,
)
from sb3_helios.helios_sac.prior_regularized import PriorRegularizedSAC

__all__ = [
    "HeliosSAC",
    "HeliosSACPolicy",
    "LeakyReLU02",
    "MlpPolicy",
    "PriorRegularizedSAC",
    "PriorRegularizedSACPolicy",
    "SkillPriorActor",
    "SkillReplayBuffer",
    "SkillStatsCallback",
    "analytic_kl",
    "monte_carlo_kl",
    "save_replay_buffer_at_fill",
]
