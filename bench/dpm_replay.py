"""Replay the reference's 33 DPM refits on a frozen encoder (the settling rules), old vs new rules.

Loads a committed helios skill model, freezes its encoder, encodes every window of a kitchen
dataset once (mu, log sigma of q), then runs the reference schedule (refits after epochs 0-18, 20,
22, 24, 26, 28, 31, 34, 37, 41, 46, 52, 60, 71, 88: 33 fits): a cold fit (sF 0.1), then
warm refits (sF 0.01), each on a FRESH draw: windows sampled the training way (episode
uniformly, then start uniformly) and z = mu + sigma * eps with fresh eps. The encoder does
not move, so the distribution is unchanged and a settled DPM keeps its count.

"old" is ``sb3_helios/skills/dpm.py`` at ``--old-rev`` (git show), "new" this tree.

    nice python bench/dpm_replay.py --data /tmp/dpm_data [--model PATH] [--samples N]

Writes ``bench/results/dpm_replay.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dpm_settle import OLD_REV, ROOT, load_dpm_class  # noqa: E402

from sb3_helios import SkillModel  # noqa: E402
from sb3_helios.common.io import atomic_write_text  # noqa: E402
from sb3_helios.data.minari_data import SkillWindows, load_episodes  # noqa: E402
from sb3_helios.skills.dpm import DirichletProcessMixture  # noqa: E402

# The reference's refit epochs as listed in its notes (33 fits, last at 88).
SCHEDULE = list(range(19)) + [20, 22, 24, 26, 28, 31, 34, 37, 41, 46, 52, 60, 71, 88]


@torch.no_grad()
def encode_all(model: SkillModel, windows: SkillWindows) -> tuple[np.ndarray, np.ndarray]:
    episode, start = windows.locate(torch.arange(len(windows)))
    mus, stds = [], []
    for i in range(0, len(episode), 4096):
        states, actions = windows.gather(episode[i : i + 4096], start[i : i + 4096])
        mu, log_std = model.encode(states, actions)
        mus.append(mu.numpy())
        stds.append(np.exp(log_std.numpy()))
    return np.concatenate(mus).astype(np.float64), np.concatenate(stds).astype(np.float64)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="bench/results/prior_helios_e100/skill_model.pt")
    parser.add_argument("--data", default="helios/kitchen-scripted-v1", help="Minari id or dataset directory")
    parser.add_argument("--samples", type=int, default=100_000, help="z samples per refit")
    parser.add_argument("--old-rev", default=OLD_REV, help="git revision of the old DPM")
    parser.add_argument("--data-note", default="", help="where the data came from (for the table)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    parser.add_argument(
        "--margins", type=float, nargs="*", default=[], help="also replay the new rules with these component_margin values"
    )
    parser.add_argument("--no-old", action="store_true", help="skip the old rules")
    parser.add_argument("--name", default="dpm_replay", help="output file stem")
    args = parser.parse_args(argv)

    model = SkillModel.load(ROOT / args.model if not Path(args.model).is_absolute() else args.model)
    model.eval()
    episodes = load_episodes(args.data, "observation", model.horizon)
    windows = SkillWindows(episodes, model.horizon)
    mu, std = encode_all(model, windows)
    # window index = window_offsets[episode] + start: sample like training
    n_starts = windows.n_starts.numpy()
    offsets = windows.window_offsets.numpy()[:-1]
    print(f"{len(episodes)} episodes, {len(mu)} windows, schedule {len(SCHEDULE)} refits", flush=True)

    versions: dict[str, tuple[type, dict]] = {} if args.no_old else {"old": (load_dpm_class(args.old_rev), {})}
    versions["new"] = (DirichletProcessMixture, {})
    for m in args.margins:
        versions[f"margin {m:g}"] = (DirichletProcessMixture, {"component_margin": m})
    rows = {}
    for name, (cls, extra) in versions.items():
        rng = np.random.default_rng(args.seed)  # the same draws for every version
        dpm, rows[name] = None, []
        for epoch in SCHEDULE:
            ep = rng.integers(len(n_starts), size=args.samples)
            idx = offsets[ep] + (rng.random(args.samples) * n_starts[ep]).astype(np.int64)
            z = mu[idx] + std[idx] * rng.normal(size=mu[idx].shape)
            t = time.perf_counter()
            if dpm is None:
                dpm = cls(gamma0=5.0, sF=0.1, n_laps=2, min_birth_atoms=800, random_state=args.seed, **extra).fit(z)
            else:
                dpm.set_params(sF=0.01).partial_fit(z)
            rows[name].append(
                {
                    "epoch": epoch,
                    "components": int(dpm.n_components_),
                    "used_w>1%": int((dpm.weights_ > 0.01).sum()),
                    "time_s": time.perf_counter() - t,
                }
            )
            print(name, rows[name][-1], flush=True)

    command = (
        f"nice python bench/dpm_replay.py --data {args.data} --samples {args.samples}"
        + (f" --model {args.model}" if args.model != parser.get_default("model") else "")
        + (f" --old-rev {args.old_rev}" if args.old_rev != OLD_REV else "")
        + (" --margins " + " ".join(f"{m:g}" for m in args.margins) if args.margins else "")
        + (" --no-old" if args.no_old else "")
        + (f" --name {args.name}" if args.name != "dpm_replay" else "")
    )
    margin = DirichletProcessMixture().component_margin
    lines = [
        "# DPM replay: the reference's 33 refits on a frozen encoder, old vs new rules",
        "",
        f"Model: `{args.model}` (its encoder frozen; its stored DPM is not used). Data: "
        f"`{args.data}` ({len(episodes)} episodes, {len(mu):,} windows{args.data_note}). "
        f"Each refit draws "
        f"{args.samples:,} fresh z ~ q (windows sampled the training way, fresh noise); the "
        "cold fit uses sF 0.1, every warm refit sF 0.01; gamma0 5, 2 laps, min_birth_atoms "
        f"800. `old` = dpm.py at `{args.old_rev}`, `new` = this tree (component_margin "
        f"{margin}). `used` = components with weight > 1 %.",
        "",
        "| refit | epoch | " + " | ".join(f"{n}: K | {n}: used | {n}: s" for n in rows) + " |",
        "|---:|---:|" + "---:|---:|---:|" * len(rows),
    ]
    for i, epoch in enumerate(SCHEDULE):
        lines.append(
            f"| {i} | {epoch} | "
            + " | ".join(f"{r[i]['components']} | {r[i]['used_w>1%']} | {r[i]['time_s']:.1f}" for r in rows.values())
            + " |"
        )
    lines += ["", f"Command: `{command}`", ""]
    text = "\n".join(lines)
    print("\n" + text)
    atomic_write_text(text, args.out / f"{args.name}.md")
    atomic_write_text(
        json.dumps(
            {
                "command": command,
                "model": args.model,
                "data": args.data,
                "samples": args.samples,
                "component_margin": margin,
                "margins": args.margins,
                "schedule": SCHEDULE,
                "rows": rows,
            },
            indent=2,
        ),
        args.out / f"{args.name}.json",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
