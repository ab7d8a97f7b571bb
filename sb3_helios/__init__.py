"""sb3-helios: HELIOS (Dirichlet-process skill priors) for Stable-Baselines3."""

from pathlib import Path

from sb3_helios.data.minari_data import SkillWindows, load_episodes
from sb3_helios.envs.kitchen import make_kitchen_env
from sb3_helios.envs.skill_wrapper import SkillActionWrapper
from sb3_helios.export import InferencePolicy, export_policy
from sb3_helios.helios_sac import HeliosSAC, HeliosSACPolicy, SkillReplayBuffer, SkillStatsCallback
from sb3_helios.skills.dpm import DirichletProcessMixture
from sb3_helios.skills.pretrain import pretrain
from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig

__version__ = (Path(__file__).parent / "version.txt").read_text().strip()

__all__ = [
    "DirichletProcessMixture",
    "HeliosSAC",
    "HeliosSACPolicy",
    "InferencePolicy",
    "SkillActionWrapper",
    "SkillModel",
    "SkillNetConfig",
    "SkillReplayBuffer",
    "SkillStatsCallback",
    "SkillWindows",
    "export_policy",
    "load_episodes",
    "make_kitchen_env",
    "pretrain",
    "__version__",
]
