"""The skill-level view of an environment: one action is a latent skill z, run for L env steps.

The frozen decoder of a :class:`~sb3_helios.skills.skill_model.SkillModel` turns z into L
low-level actions, closed loop (each action on the current observation), so an RL agent
acting in this wrapper's action space acts in the skill space of Phase I.

The action space is ``Box(-b, b, (nz,))`` with ``b = latent_bound``. By default
(``latent_map="atanh"``) a box action ``a`` means the skill ``z = atanh(a / b)``: the box is the
tanh image of the latent space. SAC's actor samples ``u ~ N(mu, sigma)`` and emits
``a = b * tanh(u)``, so the skill decoded is ``u`` itself: the prior p(z|s) of Phase I is then
exactly a distribution over SAC's pre-tanh variable, the analytic KL of the two Gaussians is
the exact KL of the policy to the prior, and a prior sample decodes to the skill the prior
meant. ``latent_map="identity"`` decodes ``z = a`` (the reference code's behaviour, where the
prior is treated as a distribution over the pre-tanh variable but z = 2 tanh(u) is decoded).
"""

from __future__ import annotations

import os
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_helios.common.errors import HeliosError
from sb3_helios.skills.skill_model import SkillModel

LATENT_MAPS = ("atanh", "identity")
# atanh(1 - 1e-6) ~ 7.25: keeps a saturated tanh (|a| == b in float32) finite.
_ATANH_CLIP = 1.0 - 1e-6


def latent_to_action(z: np.ndarray, latent_bound: float, latent_map: str = "atanh") -> np.ndarray:
    """The box action that decodes to skill ``z`` (inverse of :func:`action_to_latent`)."""
    z = np.asarray(z, dtype=np.float64)
    if latent_map == "atanh":
        return (latent_bound * np.tanh(z)).astype(np.float32)
    return np.clip(z, -latent_bound, latent_bound).astype(np.float32)


def action_to_latent(action: np.ndarray, latent_bound: float, latent_map: str = "atanh") -> np.ndarray:
    """The skill z a box action means: ``atanh(a / b)`` or ``a`` itself (clipped to the box)."""
    a = np.clip(np.asarray(action, dtype=np.float64), -latent_bound, latent_bound)
    if latent_map == "atanh":
        return np.arctanh(np.clip(a / latent_bound, -_ATANH_CLIP, _ATANH_CLIP)).astype(np.float32)
    return a.astype(np.float32)


def _flat_space(space: spaces.Space, obs_key: str) -> tuple[spaces.Box, str | None]:
    """The flat Box the skill model reads, and the dict key to take it from (None if flat)."""
    key = None
    if isinstance(space, spaces.Dict):
        if obs_key not in space.spaces:
            raise HeliosError(
                f"the env's Dict observation has no key {obs_key!r} (keys: {sorted(space.spaces)}); "
                "pass obs_key=<the key holding the flat state vector>"
            )
        key, space = obs_key, space[obs_key]
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise HeliosError(f"the skill model needs a flat (1-D Box) observation, the env gives {space}")
    if space.dtype != np.float32:
        space = spaces.Box(space.low.astype(np.float32), space.high.astype(np.float32), dtype=np.float32)
    return space, key


class SkillActionWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Act with latent skills: each step holds z and runs the frozen decoder for up to L env steps.

    ``step`` returns the L-step summed reward and the final observation, and stops early when the
    inner env terminates or truncates. Its info holds the last inner info's keys, plus
    ``skill_steps`` (the k env steps taken), ``tasks_completed`` (the tasks completed so far this
    episode: the kitchen's own completion lists, and the list a domain's info wrapper keeps, e.g.
    ``['success']`` from :class:`~sb3_helios.envs.observation.SuccessInfo`) and, unless ``return_actions=False``,
    ``decoded_actions`` (a (k, action_dim) array).

    :param env: any Gymnasium env with a flat Box observation (or a Dict one holding ``obs_key``)
        and a Box action space of the decoder's size.
    :param skill_model: a :class:`SkillModel`, or the path of its artifact.
    :param latent_bound: b, the half-width of the latent action box.
    :param obs_key: the key of the flat state in a Dict observation (the kitchen's 59-D vector).
    :param latent_map: how a box action becomes a skill: ``"atanh"`` (z = atanh(a / b), default)
        or ``"identity"`` (z = a); see the module docstring.
    :param return_actions: add the decoded low-level actions to the step info.
    """

    def __init__(
        self,
        env: gym.Env,
        skill_model: SkillModel | str | os.PathLike,
        latent_bound: float = 2.0,
        obs_key: str = "observation",
        latent_map: str = "atanh",
        return_actions: bool = True,
    ) -> None:
        # Recorded so that gymnasium can rebuild the wrapper stack from env.spec.
        gym.utils.RecordConstructorArgs.__init__(
            self,
            skill_model=skill_model,
            latent_bound=latent_bound,
            obs_key=obs_key,
            latent_map=latent_map,
            return_actions=return_actions,
        )
        gym.Wrapper.__init__(self, env)
        if not isinstance(skill_model, SkillModel):
            skill_model = SkillModel.load(skill_model)
        latent_bound = float(latent_bound)
        if not np.isfinite(latent_bound) or latent_bound <= 0:
            raise HeliosError(f"latent_bound must be a positive number, got {latent_bound}")
        if latent_map not in LATENT_MAPS:
            raise HeliosError(f"latent_map must be one of {LATENT_MAPS}, got {latent_map!r}")
        self.skill_model = skill_model.eval()
        self.latent_bound = latent_bound
        self.obs_key = obs_key
        self.latent_map = latent_map
        self.return_actions = bool(return_actions)

        obs_space, self._dict_key = _flat_space(env.observation_space, obs_key)
        if obs_space.shape != (skill_model.obs_dim,):
            raise HeliosError(
                f"the env's observation has shape {obs_space.shape} but the skill model reads "
                f"{skill_model.obs_dim}-D observations; use the env the skill model was trained on"
            )
        act_space = env.action_space
        if not isinstance(act_space, spaces.Box):
            raise HeliosError(f"the skill decoder emits continuous actions; the env's action space is {act_space}")
        if act_space.shape != (skill_model.action_dim,):
            raise HeliosError(
                f"the env takes actions of shape {act_space.shape} but the skill decoder emits "
                f"{skill_model.action_dim}-D actions; use the env the skill model was trained on"
            )
        self._squashed = bool(skill_model.net_config.squash_actions)
        if self._squashed and not (np.all(act_space.low == -1.0) and np.all(act_space.high == 1.0)):
            raise HeliosError(
                "the skill decoder squashes its actions to [-1, 1] but the env's action bounds are "
                f"[{act_space.low.min()}, {act_space.high.max()}]; rescale the env's actions to [-1, 1] "
                "(e.g. gymnasium.wrappers.RescaleAction) before this wrapper"
            )
        self._act_low, self._act_high, self._act_dtype = act_space.low, act_space.high, act_space.dtype
        self.observation_space = obs_space
        self.action_space = spaces.Box(-latent_bound, latent_bound, (skill_model.latent_dim,), dtype=np.float32)
        self._obs: np.ndarray | None = None
        self._tasks: list[str] = []

    @property
    def horizon(self) -> int:
        """L: the most env steps one skill runs for."""
        return self.skill_model.horizon

    @property
    def skill_wrapper_config(self) -> dict[str, Any]:
        """The arguments (besides env and model) that rebuild this wrapper; HeliosSAC stores them."""
        return {
            "latent_bound": self.latent_bound,
            "obs_key": self.obs_key,
            "latent_map": self.latent_map,
            "return_actions": self.return_actions,
        }

    def latent(self, action: np.ndarray) -> np.ndarray:
        """The skill z the box action ``action`` stands for."""
        return action_to_latent(action, self.latent_bound, self.latent_map)

    def _flat(self, obs: Any) -> np.ndarray:
        if self._dict_key is not None:
            obs = obs[self._dict_key]
        return np.asarray(obs, dtype=np.float32).reshape(self.observation_space.shape)

    def _note_tasks(self, info: dict[str, Any]) -> None:
        # The kitchen lists this step's and the episode's completions; a domain's info wrapper (SuccessInfo,
        # SubtaskInfo) its episode's tasks so far: the union, in first-seen order.
        for key in ("episode_task_completions", "step_task_completions", "tasks_completed"):
            for task in info.get(key, ()) or ():
                if task not in self._tasks:
                    self._tasks.append(task)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = self._flat(obs)
        self._tasks = []
        self._note_tasks(info)
        info = dict(info)
        info["skill_steps"] = 0
        info["tasks_completed"] = list(self._tasks)
        return self._obs.copy(), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise HeliosError("call reset() before step() on a SkillActionWrapper")
        z = self.latent(action)
        total_reward, taken = 0.0, []
        terminated = truncated = False
        info: dict[str, Any] = {}
        for _ in range(self.horizon):
            low_action = self.skill_model.act(self._obs, z)
            if not self._squashed:
                low_action = np.clip(low_action, self._act_low, self._act_high)
            low_action = low_action.astype(self._act_dtype)
            obs, reward, terminated, truncated, info = self.env.step(low_action)
            taken.append(low_action)
            total_reward += float(reward)
            self._obs = self._flat(obs)
            self._note_tasks(info)
            if terminated or truncated:
                break
        out = dict(info)
        out["skill_steps"] = len(taken)
        out["tasks_completed"] = list(self._tasks)
        if self.return_actions:
            out["decoded_actions"] = np.stack(taken)
        return self._obs.copy(), total_reward, bool(terminated), bool(truncated), out
