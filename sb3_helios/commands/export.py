"""``helios-sb3 export``: a trained zip's inference export (actor, spaces, skill model: no critics, no optimisers)."""

from __future__ import annotations

import argparse

EPILOG = """\
The export holds what acting needs: the actor's weights (for a skill method a copy of the skill
prior, with the skill model and the skill wrapper's settings), the observation and action
spaces, the run's env and env kwargs, the zip's num_timesteps. It is a plain torch.save dict
(torch.load(..., weights_only=True) reads it), a fraction of the zip's size, and
`helios-sb3 evaluate` takes it as it takes the zip (same episodes, same report).

examples:
  helios-sb3 export logs/helios/FrankaKitchen-v1_1/FrankaKitchen-v1.zip --out helios_policy.pt
  helios-sb3 evaluate helios_policy.pt --episodes 20
"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    # Kept light: every helios-sb3 call builds this parser; the library loads in run().
    parser = subparsers.add_parser(
        "export",
        help="write a trained zip's small inference export (actor + skill model, no critics)",
        description="Export a HeliosSAC, FlatPriorSAC or SAC zip to one small file for re-evaluation: the actor "
        "and what rebuilds it, without the critics, target critics and optimiser states.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("model", help="a model zip written by `helios-sb3 train` (<env>.zip, best_model.zip, a checkpoint)")
    parser.add_argument("--out", required=True, metavar="OUT.pt", help="the export to write (replaced atomically)")
    return parser


def _size(n_bytes: int) -> str:
    return f"{n_bytes / 1e6:.2f} MB" if n_bytes >= 100_000 else f"{n_bytes / 1e3:.1f} kB"


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sb3_helios.export import InferencePolicy, export_policy

    out = export_policy(args.model, args.out)  # checks every input and the output place first
    before, after = Path(args.model).stat().st_size, out.stat().st_size
    policy = InferencePolicy.load(out)
    print(f"{args.model}: {_size(before)} -> {out}: {_size(after)} ({100 * after / before:.1f} % of the zip)")
    print(
        f"  {policy.method} ({policy.family}), {policy.num_timesteps:,} timesteps"
        + (f", env {policy.env_id}" if policy.env_id else "")
    )
    return 0
