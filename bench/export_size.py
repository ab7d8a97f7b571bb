"""Size of a HeliosSAC zip against its inference export (``helios-sb3 export``), the reference networks, untrained.

python bench/export_size.py --out bench/results/export_size.md
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from sb3_helios import HeliosSAC, SkillActionWrapper, SkillModel, make_kitchen_env
from sb3_helios.export import InferencePolicy, export_policy
from sb3_helios.priors import resolve_prior


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--prior", default="kitchen-helios")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    skills = SkillModel.load(resolve_prior(args.prior))
    env = SkillActionWrapper(make_kitchen_env(), skills)
    critic = dict(net_arch=dict(qf=[256] * 6))  # zoo_configs/helios.yml's critic
    model = HeliosSAC("MlpPolicy", env, skill_model=skills, policy_kwargs=critic, buffer_size=1000)
    with tempfile.TemporaryDirectory() as tmp:
        zip_path = Path(tmp) / "helios.zip"
        model.save(zip_path)
        exported = export_policy(zip_path, Path(tmp) / "helios_policy.pt")
        InferencePolicy.load(exported)  # it loads
        sizes = zip_path.stat().st_size / 1e6, exported.stat().st_size / 1e6
    env.close()
    text = (f"# HeliosSAC zip vs inference export ({args.prior} prior, 256 x 6 critic, untrained)\n\n"
            f"    python bench/export_size.py --prior {args.prior}\n\n"
            f"| zip | export | share |\n|---:|---:|---:|\n| {sizes[0]:.2f} MB | {sizes[1]:.2f} MB | {100 * sizes[1] / sizes[0]:.1f} % |\n")  # fmt: skip
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
