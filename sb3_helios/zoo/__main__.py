"""``python -m sb3_helios.zoo {train,enjoy,...} ARGS``: rl_zoo3's own command with the plugin registered first.

Also adds ``--gym-packages sb3_helios.zoo`` (so rl_zoo3's worker processes register the env) and,
for ``train`` without ``-conf``, the packaged ``zoo_configs/rl_zoo3/<algo>.yml``.
"""

from __future__ import annotations

import sys

import sb3_helios.zoo as plugin


def _with_defaults(argv: list[str]) -> list[str]:
    """``argv`` with the plugin's defaults added where the caller set none."""
    argv = list(argv)
    if "--gym-packages" not in argv and argv and argv[0] in ("train", "enjoy"):
        argv += ["--gym-packages", "sb3_helios.zoo"]
    if argv and argv[0] == "train" and "-conf" not in argv and "--conf-file" not in argv and "--algo" in argv:
        algo = argv[argv.index("--algo") + 1]
        if algo in plugin.zoo_algos():
            argv += ["-conf", str(plugin.config_path(algo))]
    return argv


def _given_prior(argv: list[str]) -> str | None:
    """The skill model a call names: ``--env-kwargs prior:"'PATH'"``, else ``$HELIOS_PRIOR``."""
    import ast
    import os

    if "--env-kwargs" in argv:
        for token in argv[argv.index("--env-kwargs") + 1 :]:
            if token.startswith("-"):
                break
            key, _, value = token.partition(":")
            if key == "prior":
                try:
                    return str(ast.literal_eval(value))
                except (ValueError, SyntaxError):
                    return value
    return os.environ.get(plugin.PRIOR_ENV_VAR) or None


def check_prior(argv: list[str]) -> None:
    """Refuse a missing, unreadable or wrong-kind skill model, or one of another env's dims, before rl_zoo3 starts (and
    makes its folders)."""
    from sb3_helios.common.errors import HeliosError
    from sb3_helios.domains import get_domain
    from sb3_helios.priors import shipped_names
    from sb3_helios.skills.skill_model import SkillModel
    from sb3_helios.training.envs import check_skill_model_dims

    env = argv[argv.index("--env") + 1 :][:1] if "--env" in argv else []
    if not env or env[0] not in plugin.skill_env_ids():
        return
    prior = _given_prior(argv)
    try:
        if prior is None:
            raise HeliosError(
                f"{env[0]} needs a skill model: set {plugin.PRIOR_ENV_VAR}=runs/prior/skill_model.pt "
                f"(or a shipped prior: {shipped_names()}) or pass --env-kwargs prior:\"'runs/prior/skill_model.pt'\""
            )
        model = SkillModel.load(prior)
        obs_dim, action_dim = get_domain(plugin.skill_env_ids()[env[0]]).dims()  # a prior of another domain's data
        check_skill_model_dims(model, obs_dim, action_dim, str(prior))
    except HeliosError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def main() -> None:
    """Run ``rl_zoo3 train`` / ``enjoy`` / ``plot_train`` ... with ``sys.argv[1]`` naming the script, as ``rl_zoo3``'s CLI does."""
    import importlib

    # rl_zoo3.cli would import every plotting script (rliable & co.) for train too: each script is imported on use.
    scripts = {"train": "rl_zoo3.train:train", "enjoy": "rl_zoo3.enjoy:enjoy", "plot_train": "rl_zoo3.plots:plot_train",
               "plot_from_file": "rl_zoo3.plots:plot_from_file", "all_plots": "rl_zoo3.plots:all_plots"}  # fmt: skip
    if len(sys.argv) < 2 or sys.argv[1] not in scripts:
        raise SystemExit(f"usage: python -m sb3_helios.zoo {{{','.join(scripts)}}} [rl_zoo3 arguments]")
    argv = _with_defaults(sys.argv[1:])
    if argv[0] in ("train", "enjoy"):
        check_prior(argv)
    module, _, name = scripts[argv[0]].partition(":")
    sys.argv = [f"rl_zoo3 {argv[0]}", *argv[1:]]
    getattr(importlib.import_module(module), name)()


if __name__ == "__main__":
    main()
