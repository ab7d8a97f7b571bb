"""Steps/s of a bare FrankaKitchen-v1 env.step on this machine (the README's timings scale with it)."""

import time

import gymnasium as gym
import gymnasium_robotics

gym.register_envs(gymnasium_robotics)
env = gym.make("FrankaKitchen-v1", tasks_to_complete=["microwave"])
env.reset(seed=0)
start, n = time.perf_counter(), 500
for _ in range(n):
    env.step(env.action_space.sample() * 0.1)
print(f"{n / (time.perf_counter() - start):.1f} steps/s")
