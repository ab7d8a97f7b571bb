"""Frames/s of FrankaKitchen-v1 rgb_array frames (env.step + env.render) for this process's MUJOCO_GL.

Configs SIZE,LOOK: LOOK 'env' is the kitchen model's own render settings (4 shadow-casting lights,
8x multisampling, 4096 shadow maps); 'fast' is shadows off, 4x multisampling.
"""

import json
import os
import sys
import time

from sb3_helios.envs.kitchen import make_kitchen_env


def run(size: int, look: str, n: int = 8) -> dict:
    env = make_kitchen_env(render_mode="rgb_array", max_episode_steps=300, width=size, height=size)
    env.reset(seed=0)
    m = env.unwrapped.robot_env.model
    if look == "fast":
        m.vis.quality.offsamples = 4
        m.light_castshadow[:] = False
    t0 = time.perf_counter()
    env.render()
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(n):
        env.step(env.action_space.sample())
        f = env.render()
    dt = (time.perf_counter() - t0) / n
    env.close()
    return dict(
        backend=os.environ["MUJOCO_GL"],
        size=size,
        look=look,
        fps=round(1 / dt, 3),
        first_frame_s=round(first, 2),
        load1=round(os.getloadavg()[0], 1),
        std=round(float(f.std()), 1),
    )


for cfg in sys.argv[1:]:
    size, look = cfg.split(",")
    print(json.dumps(run(int(size), look)), flush=True)
