"""Writes at_fill_replay_buffers.pkl: replay buffers saved in the first at-fill format (commit 3afc32b), which must still load.

git archive 3afc32b sb3_helios | tar -x -C /tmp/at_fill
PYTHONPATH=/tmp/at_fill python tests/data/make_at_fill_replay_buffers.py
"""

import pickle
import tempfile
from pathlib import Path

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer

from sb3_helios.helios_sac import SkillReplayBuffer, save_replay_buffer_at_fill

box, action = spaces.Box(-1, 1, (5,)), spaces.Box(-1, 1, (2,))
buffers = {  # 20 rows of 2 envs
    "plain, wrapped": (ReplayBuffer(40, box, action, "cpu", n_envs=2), 27),
    "dict": (DictReplayBuffer(40, spaces.Dict({"a": box, "b": spaces.Box(0, 9, (3,), np.uint8)}), action, "cpu", n_envs=2), 7),
    "skill": (SkillReplayBuffer(40, box, action, "cpu", n_envs=2, gamma=0.9), 7),
}
rng = np.random.default_rng(0)
written = {}
for kind, (buffer, steps) in buffers.items():
    space = buffer.observation_space
    for step in range(steps):
        obs, next_obs = ({k: rng.integers(0, 9, (2, *s.shape)).astype(s.dtype) for k, s in space.spaces.items()}
                         if kind == "dict" else rng.random((2, 5)).astype(np.float32) for _ in range(2))  # fmt: skip
        buffer.add(obs, next_obs, rng.random((2, 2)), rng.random(2), np.array([step % 3 == 2, False]),
                   [{"skill_steps": 1 + step % 3, "TimeLimit.truncated": False}] * 2)  # fmt: skip
    arrays = {}  # every array of the buffer, at its capacity
    for key, value in vars(buffer).items():
        for name, array in value.items() if isinstance(value, dict) else [(key, value)]:
            if isinstance(array, np.ndarray):
                arrays[f"{key}.{name}"] = array
    with tempfile.TemporaryDirectory() as folder:
        save_replay_buffer_at_fill(buffer, Path(folder) / "buffer.pkl")
        saved = (Path(folder) / "buffer.pkl").read_bytes()
    written[kind] = {"pickle": saved, "arrays": arrays, "pos": buffer.pos, "full": buffer.full}
with open(Path(__file__).with_name("at_fill_replay_buffers.pkl"), "wb") as handle:
    pickle.dump(written, handle, protocol=pickle.HIGHEST_PROTOCOL)
