"""Do the learned skills reproduce the demonstrations in the real env? (prior quality, Phase I)

For each play episode the env is reset with the episode's stored seed (the recorded actions then
replay it exactly; data recorded otherwise, like D4RL's replayed teleoperation logs, has no
seeds and replays only approximately) and driven three ways, and the kitchen tasks completed
(any of the 7, so that play of other objects counts too) are counted:

- ``data``: the recorded actions (the ground truth; replays exactly);
- ``posterior``: every L steps, z = mean of q(z | the data's next window), decoded closed-loop
  for L steps on the env's own states (the skill space's reconstruction of the demonstration);
- ``prior``: every L steps, z ~ p(z | s) (what the RL agent starts from).

    python bench/skill_replay.py runs/bench_v1/priors/helios/skill_model.pt runs/bench_v1/priors/spirl/skill_model.pt \
        --episodes 12 --out bench/results/skill_replay.md
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import minari
import numpy as np
import torch

from sb3_helios.data.kitchen_collect import DEFAULT_DATASET_ID
from sb3_helios.data.minari_data import load_episodes, split_episodes
from sb3_helios.envs.kitchen import KITCHEN_TASKS, make_kitchen_env
from sb3_helios.skills.skill_model import SkillModel

MODES = ("data", "posterior", "prior")


def drive(
    model: SkillModel, states: np.ndarray, actions: np.ndarray, seed: int | None, mode: str, max_episode_steps: int
) -> int:
    """Kitchen tasks completed when the env is driven in ``mode`` over the episode's length."""
    env = make_kitchen_env(tasks=KITCHEN_TASKS, max_episode_steps=max_episode_steps)
    obs, _ = env.reset(seed=seed)
    horizon, completed, z = model.horizon, 0, None
    for t in range(len(actions)):
        if mode == "data":
            action = actions[t]
        else:
            if t % horizon == 0:
                with torch.no_grad():
                    if mode == "posterior":
                        end = min(t + horizon, len(actions))
                        if end - t == horizon:  # the last, short window re-uses the previous skill
                            s = torch.as_tensor(states[None, t : end + 1])
                            a = torch.as_tensor(actions[None, t:end])
                            z = model.encode(s, a)[0][0].numpy()
                    else:
                        mu, log_std = model.prior_params(torch.as_tensor(obs[None]))
                        z = (mu + log_std.exp() * torch.randn(mu.shape)).numpy()[0]
            action = model.act(obs, z)
        obs, reward, term, trunc, _ = env.step(np.clip(action, -1.0, 1.0))
        completed += int(round(float(reward)))
        if term or trunc:
            break
    env.close()
    return completed


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+", type=Path, help="skill_model.pt files")
    parser.add_argument("--dataset", default=DEFAULT_DATASET_ID)
    parser.add_argument("--episodes", type=int, default=12, help="episodes: the validation split first, then training ones")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    episodes = load_episodes(args.dataset)
    train, val = split_episodes(episodes)
    dataset = minari.load_dataset(args.dataset)
    seeds = {m["id"]: m.get("seed") for m in dataset.storage.get_episode_metadata(dataset.episode_indices)}
    seeds = {k: None if v is None else int(v) for k, v in seeds.items()}
    spec = dataset.env_spec
    steps = int(spec.max_episode_steps) if spec is not None and spec.max_episode_steps else 450
    chosen = [
        (part.observations[i], part.actions[i], seeds[part.episode_ids[i]]) for part in (val, train) for i in range(len(part))
    ][: args.episodes]
    start = time.time()
    table = {}
    data_scores: list[int] | None = None
    for path in args.models:
        model = SkillModel.load(path).eval()
        if data_scores is None:  # the recorded actions do not depend on the model
            data_scores = [drive(model, s, a, seed, "data", steps) for s, a, seed in chosen]
        scores = {"data": data_scores}
        scores.update({m: [drive(model, s, a, seed, m, steps) for s, a, seed in chosen] for m in MODES[1:]})
        table[str(path)] = scores
        print(path, {m: float(np.mean(v)) for m, v in scores.items()}, flush=True)
    lines = [
        "# Skill replay: do the skills reproduce the demonstrations in the env?",
        "",
        f"{len(chosen)} episodes of `{args.dataset}` ({len(val)} validation, the rest training); {steps}-step env; "
        f"wall {time.time() - start:.0f} s. Mean kitchen tasks (any of the 7) completed per episode.",
        "",
        "| skill model | data (recorded actions) | posterior skills, decoded closed-loop | prior samples |",
        "|---|---:|---:|---:|",
    ]
    for path, scores in table.items():
        cells = " | ".join(f"{np.mean(scores[m]):.2f} ± {np.std(scores[m]):.2f}" for m in MODES)
        lines.append(f"| `{path}` | {cells} |")
    lines += [
        "",
        "Command: `python bench/skill_replay.py "
        + " ".join(map(str, args.models))
        + f" --episodes {args.episodes} --seed {args.seed}`",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    return text


if __name__ == "__main__":
    main()
