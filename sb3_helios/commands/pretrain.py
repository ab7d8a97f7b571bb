"""``helios-sb3 pretrain``: Phase I, the skill model and its Dirichlet-process prior (or the flat action prior)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``pretrain`` sub-command."""
    # Kept light: the registries import no torch; the library loads in run().
    from sb3_helios.domains import DOMAINS, default_domain
    from sb3_helios.methods import DEFAULT_PRIOR, PRIORS

    configs = sorted({config for spec in DOMAINS.values() for config in spec.prior_configs.values()})
    flat_configs = sorted({config for spec in DOMAINS.values() for prior, config in spec.prior_configs.items()
                           if prior in PRIORS and PRIORS[prior].kind == "flat"})  # fmt: skip
    default_config = default_domain().prior_configs.get(DEFAULT_PRIOR)
    parser = subparsers.add_parser(
        "pretrain",
        help="Phase I: pretrain the skill encoder/decoder/prior and the DPM on a Minari dataset",
        description=(
            "Train the skill model on windows of a Minari dataset and write OUT/skill_model.pt, "
            "OUT/metrics.csv, OUT/checkpoint.pt and OUT/plots/. A config of kind flat_action_prior "
            "(--config flat_prior) instead fits the flat baseline's single-step action prior p(a | s) "
            "and writes OUT/flat_prior.pt (its per-epoch metrics are in the artifact's metadata)."
        ),
    )
    parser.add_argument(
        "--dataset",
        nargs="+",
        default=None,
        metavar="DATASET",
        help="Minari dataset id (under MINARI_DATASETS_PATH) or dataset directory; several are used as one, their "
        "episodes concatenated (play data plus demonstrations of new tasks, say) (default: the play data of "
        "--env's domain, collected if missing; on --resume, the run's own)",
    )
    parser.add_argument("--out", required=True, help="run directory")
    parser.add_argument(
        "--env", default=None,
        help="the domain whose default data and config to use (default: the --dataset's env, else "
        f"{default_domain().env_id})",
    )  # fmt: skip
    parser.add_argument(
        "--config",
        default=None,
        help=f"a packaged name: {', '.join(configs)} ({', '.join(flat_configs)}: the flat action prior, kind: "
        f"flat_action_prior); or a YAML file merged onto the generic defaults (copy "
        f"zoo_configs/pretrain/{default_config}.yml to change that one). Default: the data's domain's "
        f"{DEFAULT_PRIOR} config ({default_config} on {default_domain().env_id} data), the generic defaults for "
        "data of another env. On --resume the default is the run's own config",
    )
    parser.add_argument("--epochs", type=int, default=None, help="number of epochs (overrides the config)")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default 0; on --resume, the run's)")
    parser.add_argument("--device", default="cpu", help="torch device: cpu, cuda, cuda:N or mps")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    parser.add_argument("--force", action="store_true", help="overwrite a run already in --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def run(args: argparse.Namespace) -> int:
    """Run :func:`sb3_helios.skills.pretrain.pretrain` with the parsed arguments."""
    from sb3_helios.common.errors import HeliosError
    from sb3_helios.skills.pretrain import MODEL_NAME, config_kind, pretrain

    if args.resume and args.force:
        raise HeliosError("--resume and --force contradict each other; pass one of them")
    from sb3_helios.data.minari_data import dataset_arg

    dataset = dataset_arg(args.dataset)
    generic = False  # the generic defaults for data of no registered domain: said once the inputs are checked
    if args.config is None and not args.resume:
        args.config = _default_config(args.env, dataset)
        generic = args.config is None
    kind = config_kind(args.config)
    if kind == "flat_action_prior" and args.resume:
        raise HeliosError("the flat action prior is fit in one go and has no checkpoint: drop --resume (add --force to refit)")
    from sb3_helios.common.validate import check_datasets, check_device, check_num_threads, check_output_dir, check_seed

    check_output_dir(args.out, "--out")
    check_seed(args.seed)
    check_device(args.device, allow_auto=False)
    check_num_threads(args.threads, "--threads", torch_default=None)
    _check_resumable(args)
    from sb3_helios import domains

    if dataset is None and args.resume:
        from sb3_helios.skills.pretrain import resume_dataset

        # The run's own data, as its config and seed (pretrain() refuses a missing checkpoint).
        dataset = resume_dataset(args.out)
    if dataset is not None:
        check_datasets(dataset, collected=domains.default_datasets())  # every other one is there before any is collected
    # A domain's default data, named (alone or in a list) or implied, is collected once if missing.
    dataset = domains.ensure_play_data(dataset, env_id=args.env)
    _check_env_matches_data(args.env, dataset)
    if generic:
        print("note: the data is of no registered domain: the generic pretrain defaults (dims from the data); "
              "pass --config to choose one", file=sys.stderr)  # fmt: skip
    try:
        if kind == "flat_action_prior":
            return _run_flat_prior(args, dataset)
        model = pretrain(
            dataset,
            args.out,
            config=args.config,
            epochs=args.epochs,
            seed=args.seed,
            device=args.device,
            resume=args.resume,
            force=args.force,
            progress=not args.no_progress,
            threads=args.threads,
        )
    except KeyboardInterrupt:
        print(_interrupted_note(args.out, kind), file=sys.stderr)
        raise
    beside = "metrics.csv, plots/" if (Path(args.out) / "plots").is_dir() else "metrics.csv"
    print(f"skill model with {model.n_components} skill cluster(s) written to {args.out}/{MODEL_NAME} ({beside} beside it)")
    return 0


def _check_env_matches_data(env_id: str | None, dataset: Any) -> None:
    """Refuse ``--env`` naming another env than the one the data records (the prior is of the data's env, whatever
    ``--env`` says)."""
    from sb3_helios.common.errors import HeliosError
    from sb3_helios.data.minari_data import dataset_env_id, is_several
    from sb3_helios.domains import canonical_env_id

    if env_id is None or dataset is None:
        return
    for one in dataset if is_several(dataset) else [dataset]:
        recorded = dataset_env_id(one)
        if recorded is not None and canonical_env_id(recorded) != canonical_env_id(env_id):
            raise HeliosError(f"--env {env_id} but the dataset {str(one)!r} is {recorded} data; drop --env (the data "
                              f"decides) or pass data of {env_id}")  # fmt: skip


def _default_config(env_id: str | None, dataset: Any) -> str | None:
    """The packaged HELIOS config of ``--env``'s domain, else of the data's domain (None: the generic defaults)."""
    from sb3_helios.domains import dataset_domain, default_domain, get_domain
    from sb3_helios.methods import DEFAULT_PRIOR

    if env_id is not None:
        domain = get_domain(env_id)
    else:
        domain = default_domain() if dataset is None else dataset_domain(dataset)
    if domain is None or DEFAULT_PRIOR not in domain.prior_configs:
        return None
    return domain.prior_config(DEFAULT_PRIOR)


def _run_flat_prior(args: argparse.Namespace, dataset: Any) -> int:
    """``--config`` of kind flat_action_prior: :func:`sb3_helios.baselines.pretrain_flat_prior` into OUT/flat_prior.pt."""
    from pathlib import Path

    from sb3_helios.baselines import pretrain_flat_prior
    from sb3_helios.baselines.flat_action_prior import PRIOR_NAME
    from sb3_helios.common.errors import HeliosError

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise HeliosError(f"output path {str(out)!r} exists and is not a directory")
    from sb3_helios.common.validate import check_device

    device = check_device(args.device, allow_auto=False)
    # No folder made up front: the data is read and checked (a damaged file is one line) before the prior is written.
    prior = pretrain_flat_prior(
        dataset, out / PRIOR_NAME, config=args.config, epochs=args.epochs, seed=0 if args.seed is None else args.seed,
        device=device, force=args.force, threads=args.threads,
    )  # fmt: skip
    last = prior.metadata["metrics"][-1]
    print(
        f"flat action prior (NLL {last['nll']:.3f}, validation {last['val_nll']:.3f} nats per step) "
        f"written to {out / PRIOR_NAME}"
    )
    return 0


def _check_resumable(args: argparse.Namespace) -> None:
    """``--resume`` needs the run's checkpoint: refused before any dataset is looked for or collected (minutes)."""
    from pathlib import Path

    from sb3_helios.common.errors import HeliosError
    from sb3_helios.skills.pretrain import CHECKPOINT_NAME

    checkpoint = Path(args.out) / CHECKPOINT_NAME
    if args.resume and not checkpoint.is_file():
        raise HeliosError(f"nothing to resume: {str(checkpoint)!r} does not exist; run without --resume")


def _interrupted_note(out: str, kind: str) -> str:
    """What an interrupted pretraining left in ``out`` and the call that goes on from it (the line before ``interrupted``)."""
    import shlex
    from pathlib import Path

    from sb3_helios.skills.pretrain import CHECKPOINT_NAME, CONFIG_NAME

    if kind == "flat_action_prior":
        return "Interrupted: the flat action prior is fit in one go (no checkpoint); run the same call again to fit it"
    if (Path(out) / CHECKPOINT_NAME).is_file():
        return (f"Interrupted: the finished epochs are saved in {str(Path(out) / CHECKPOINT_NAME)!r}; continue with "
                f"`helios-sb3 pretrain --out {shlex.quote(str(out))} --resume` (--resume with the same --out)")  # fmt: skip
    again = " with --force" if (Path(out) / CONFIG_NAME).is_file() else ""
    return f"Interrupted before the first epoch ended: nothing to resume; run the same call again{again} to start over"
