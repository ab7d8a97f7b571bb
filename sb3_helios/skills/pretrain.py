"""Phase I: pretrain the skill model (encoder, decoder, prior) with a Dirichlet-process prior.

One epoch trains the networks for ``steps_per_epoch`` gradient steps with the DPM frozen, then
(on the epochs the schedule names) refits the DPM, warm-started from the previous one, on the
epoch's posterior samples z ~ q (those the gradient steps drew, as the reference, or a fresh
pass over the training windows). Before the first fit, and always when
``dpm.enabled`` is false (SPIRL), the KL term pulls q toward N(0, I).

Every epoch ends with an atomic checkpoint holding everything a run depends on (weights,
optimiser, DPM, all RNG states, the window sampler's generator, metrics), so ``resume=True``
reproduces an uninterrupted run exactly.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import math
import os
import random
import shutil
import time
import typing
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import atomic_torch_save, atomic_write_csv, atomic_write_text, check_torch_file, clean_stale_tmp
from sb3_helios.common.machine import MACHINE_NAME, append_machine_record
from sb3_helios.common.validate import check_device, check_free_space, check_output_dir, check_seed, dataset_read_errors
from sb3_helios.data.minari_data import (
    Episodes,
    SkillWindows,
    dataset_record,
    is_several,
    load_episodes,
    split_episodes,
)
from sb3_helios.skills.losses import LossConfig, reconstruction_loss, skill_loss
from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig, resolve_obs_features

CHECKPOINT_NAME = "checkpoint.pt"
MODEL_NAME = "skill_model.pt"
METRICS_NAME = "metrics.csv"
CONFIG_NAME = "config.yml"
PLOTS_DIR = "plots"
CHECKPOINT_FORMAT = "sb3-helios-pretrain-checkpoint"
CHECKPOINT_VERSION = 1
#: Packaged configs that ``config="<name>"`` resolves to.
CONFIG_DIR = Path(__file__).resolve().parent.parent / "zoo_configs" / "pretrain"
#: What a config trains, from its optional top-level ``kind`` key: a skill model (default, this
#: module's :func:`pretrain`) or the flat baseline's single-step action prior
#: (``sb3_helios.baselines.pretrain_flat_prior``, which reads the data, optim and four net keys).
CONFIG_KINDS = ("skill_model", "flat_action_prior")

METRIC_COLUMNS = (
    "epoch",
    "loss",
    "rec_loss",
    "kl_dpm",
    "kl_prior",
    "num_clusters",
    "val_rec_loss",
    "dpm_refit",
    "dpm_elbo",
    "steps",
    "train_time_s",
    "dpm_time_s",
    "time_s",
)


# --------------------------------------------------------------------------- config
@dataclass
class DataConfig:
    """Which data, how it is checked and split.

    :param obs_key: the entry of dict observations to train on.
    :param obs_dim: expected observation size (None: take the dataset's).
    :param action_dim: expected action size (None: take the dataset's).
    :param val_fraction: fraction of episodes held out for validation (>= 1 when >= 2 episodes).
    :param split_seed: seed of the episode split (independent of the training seed).
    :param normalize_obs: normalise states with train-data mean/std (the reference does not).
    :param val_windows: at most this many fixed validation windows per evaluation.
    """

    obs_key: str = "observation"
    obs_dim: int | None = None
    action_dim: int | None = None
    val_fraction: float = 0.01
    split_seed: int = 0
    normalize_obs: bool = True
    val_windows: int = 2048


@dataclass
class OptimConfig:
    """RAdam and the epoch length.

    :param steps_per_epoch: gradient steps per epoch (None: from ``epoch_cycles``, or train
        steps // batch_size, one pass over the data's steps).
    :param epoch_cycles: an epoch of the reference: this many passes of SPIRL's data loader,
        whose length is train steps / (L + 1) windows (the closed-loop kitchen config: 50, about
        4.8 k gradient steps on kitchen-mixed). None: one pass over the data's steps.
    :param grad_clip_norm: clip the gradient norm to this (None: no clipping, as the reference).
    """

    lr: float = 1e-3
    batch_size: int = 128
    epochs: int = 100
    steps_per_epoch: int | None = None
    epoch_cycles: int | None = None
    weight_decay: float = 0.0
    grad_clip_norm: float | None = None

    def __post_init__(self) -> None:
        for name in ("steps_per_epoch", "epoch_cycles"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise HeliosError(f"optim.{name} must be at least 1 (or null), not {value}")
        # (torch takes a negative clip norm and flips the gradient: the loss then rises without an error)
        checks = {"lr": (self.lr > 0, "> 0"), "batch_size": (self.batch_size >= 1, "at least 1"),
                  "epochs": (self.epochs >= 1, "at least 1"), "weight_decay": (self.weight_decay >= 0, ">= 0"),
                  "grad_clip_norm": (self.grad_clip_norm is None or self.grad_clip_norm > 0, "> 0 (or null: no clipping)")}  # fmt: skip
        for name, (valid, bound) in checks.items():
            if not valid:
                raise HeliosError(f"optim.{name} must be {bound}, not {getattr(self, name)}")

    def gradient_steps_per_epoch(self, train_steps: int, horizon: int) -> int:
        """Gradient steps of one epoch on ``train_steps`` env steps of data with skills of ``horizon``."""
        if self.steps_per_epoch:
            return int(self.steps_per_epoch)
        if self.epoch_cycles:
            return max(1, int(self.epoch_cycles) * (train_steps // (horizon + 1)) // self.batch_size)
        return max(1, train_steps // self.batch_size)


REFIT_SCHEDULES = ("reference", "dense_then_every")


def _reference_refit_epochs(n_epochs: int) -> set[int]:
    """The reference's refit epochs below ``n_epochs``: each gap is ``int(exp(4 e / 100))`` (>= 1).

    (The literal ``epoch % int(exp(4 * epoch / 100)) == 0`` would give 31 fits, not the 33 the
    reference reports; the gap form gives its list exactly.)
    """
    epochs, epoch = set(), 0
    while epoch < n_epochs:
        epochs.add(epoch)
        epoch += max(1, int(math.exp(4 * epoch / 100)))
    return epochs


@dataclass
class DPMConfig:
    """The Dirichlet-process mixture over z and when it is refit.

    ``refit_schedule: reference`` (default) refits as the HELIOS reference does: after a refit at
    epoch ``e`` the next one comes ``int(exp(4 e / 100))`` epochs later (at least 1), i.e. after
    epochs 0-18, 20, 22, 24, 26, 28, 31, 34, 37, 41, 46, 52, 60, 71 and 88 (33 fits in 100
    epochs). ``refit_schedule: dense_then_every`` is the former default: epochs
    ``0 .. refit_dense_epochs - 1``, then every ``refit_every``-th. An explicit ``refit_epochs``
    list overrides either rule.

    :param enabled: False trains the SPIRL model: KL to N(0, I) throughout, no DPM.
    :param gamma0: DP concentration.
    :param sF: scale of the prior covariance (identity x sF) for the first fit.
    :param sF_later: sF for every later (warm) refit.
    :param n_laps: passes over the samples per refit.
    :param min_birth_atoms: fewest samples a birth move needs for a new component.
    :param samples: where the refit's posterior samples come from: ``"training"`` (the z ~ q
        drawn by the epoch's gradient steps, as the reference; free) or ``"windows"`` (a fresh
        pass of the end-of-epoch encoder over the training windows).
    :param windows_per_epoch: with ``samples: windows``, how many windows (None: every one once).
    :param component_margin: nats per datum a new DPM component must earn (``DirichletProcessMixture``);
        Phase I's 0.1 with ``merge_margin`` 0 keeps the kitchen skill space at the paper's 6-8
        components (the mixture's standalone default, 0.3 with no hysteresis, collapses to one
        here, because the DPM term pulls the posteriors into the components it has).
    :param merge_margin: nats per datum a merge or delete may lose (0: only when the ELBO rises).
    :param extra_kwargs: further keyword arguments of ``DirichletProcessMixture``.
    """

    enabled: bool = True
    gamma0: float = 5.0
    sF: float = 0.1
    sF_later: float = 0.01
    n_laps: int = 2
    min_birth_atoms: int = 800
    component_margin: float = 0.1
    merge_margin: float | None = 0.0
    refit_schedule: str = "reference"
    refit_dense_epochs: int = 19
    refit_every: int = 6
    refit_epochs: list[int] | None = None
    samples: str = "training"
    windows_per_epoch: int | None = None
    extra_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # Configs (and checkpoints) written before the margins were fields carried them in
        # extra_kwargs: lift them, so that both spellings are one config (and resume alike).
        extra = dict(self.extra_kwargs)
        for name in ("component_margin", "merge_margin"):
            if name in extra:
                setattr(self, name, extra.pop(name))
        self.extra_kwargs = extra
        if self.samples not in ("training", "windows"):
            raise HeliosError(f"dpm.samples must be 'training' or 'windows', not {self.samples!r}")
        if self.refit_schedule not in REFIT_SCHEDULES:
            raise HeliosError(f"dpm.refit_schedule must be one of {REFIT_SCHEDULES}, not {self.refit_schedule!r}")

    def refits_after(self, epoch: int) -> bool:
        """Whether the DPM is refit at the end of ``epoch`` (0-based)."""
        if not self.enabled:
            return False
        if self.refit_epochs is not None:
            return epoch in set(self.refit_epochs)
        if self.refit_schedule == "reference":
            return epoch in _reference_refit_epochs(epoch + 1)
        if epoch < self.refit_dense_epochs:
            return True
        return self.refit_every > 0 and (epoch - self.refit_dense_epochs) % self.refit_every == 0


@dataclass
class PlotConfig:
    """Figures written to ``<out>/plots`` at the end of a run."""

    enabled: bool = True
    tsne_samples: int = 2000


@dataclass
class PretrainConfig:
    """Every Phase I setting; reference values as defaults (``zoo_configs/pretrain/kitchen.yml``)."""

    data: DataConfig = field(default_factory=DataConfig)
    net: SkillNetConfig = field(default_factory=SkillNetConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    dpm: DPMConfig = field(default_factory=DPMConfig)
    plots: PlotConfig = field(default_factory=PlotConfig)

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: dataclasses.asdict(getattr(self, f.name)) for f in dataclasses.fields(self)}
        out["net"] = self.net.to_dict()
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> "PretrainConfig":
        """Merge ``values`` (sections of partial settings) onto the defaults; refuse unknown keys."""
        values = dict(values or {})
        sections = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - set(sections))
        if unknown:
            raise HeliosError(f"unknown pretrain config section(s) {unknown}; valid sections: {sorted(sections)}")
        built = {}
        for name in sections:
            section_cls = _SECTION_TYPES[name]
            given = values.get(name) or {}
            if not isinstance(given, dict):
                raise HeliosError(f"pretrain config section {name!r} must be a mapping, not {type(given).__name__}")
            built[name] = _build_section(name, section_cls, given)
        return cls(**built)


_SECTION_TYPES = {
    "data": DataConfig,
    "net": SkillNetConfig,
    "optim": OptimConfig,
    "loss": LossConfig,
    "dpm": DPMConfig,
    "plots": PlotConfig,
}


def _check_type(value: Any, hint: Any) -> bool:
    """Whether a YAML value fits a (simple) type hint."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return any(_check_type(value, a) for a in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            return False
        if origin is tuple and args and args[-1] is not Ellipsis:
            return len(value) == len(args) and all(_check_type(v, a) for v, a in zip(value, args))
        return all(_check_type(v, args[0]) for v in value) if args else True
    if origin is dict or hint is dict:
        return isinstance(value, dict)
    return True


def _yaml_float(value: Any, hint: Any) -> Any:
    """PyYAML reads ``1e-3`` (no dot) as a string: accept it where a float is expected."""
    if isinstance(value, str) and float in (hint, *typing.get_args(hint)):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _build_section(name: str, section_cls: type, given: dict[str, Any]) -> Any:
    fields = {f.name for f in dataclasses.fields(section_cls)}
    unknown = sorted(set(given) - fields)
    if unknown:
        raise HeliosError(f"unknown key(s) {unknown} in pretrain config section {name!r}; valid keys: {sorted(fields)}")
    hints = typing.get_type_hints(section_cls)
    given = {key: _yaml_float(value, hints[key]) for key, value in given.items()}
    if section_cls is SkillNetConfig and given.get("obs_features") is not None:
        given["obs_features"] = resolve_obs_features(given["obs_features"])  # a name or a list
    for key, value in given.items():
        if not _check_type(value, hints[key]):
            raise HeliosError(f"pretrain config {name}.{key}={value!r} has the wrong type; expected {hints[key]}")
    if section_cls is SkillNetConfig:
        return SkillNetConfig.from_dict(given)
    values = dict(given)
    for key, value in values.items():  # YAML writes 1e-3 as a float but 1 as an int
        if hints[key] is float and isinstance(value, int):
            values[key] = float(value)
    return section_cls(**values)


def _deep_merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key != "extra_kwargs":
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def available_configs() -> list[str]:
    """Names of the packaged pretraining configs."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yml"))


def load_config(source: Any = None, overrides: dict[str, Any] | None = None) -> PretrainConfig:
    """A :class:`PretrainConfig` from None (defaults), a dict, a YAML path or a packaged name.

    :param source: ``None``, a ``PretrainConfig``, a mapping of sections, a path to a YAML file,
        or the name of a packaged config (``kitchen``, ``spirl``, ``flat_prior``). A top-level
        ``kind`` key is checked (:data:`CONFIG_KINDS`; see :func:`config_kind`) and dropped.
    :param overrides: sections merged on top (e.g. ``{"optim": {"epochs": 3}}``).
    """
    values = dict(_config_values(source))
    _check_kind(values.pop("kind", CONFIG_KINDS[0]))
    return PretrainConfig.from_dict(_deep_merge(values, overrides or {}))


def config_kind(source: Any = None) -> str:
    """What the config ``source`` (as :func:`load_config` takes it) trains: one of :data:`CONFIG_KINDS`."""
    values = _config_values(source)
    return _check_kind(values.get("kind", CONFIG_KINDS[0]))


def _check_kind(kind: Any) -> str:
    if kind not in CONFIG_KINDS:
        raise HeliosError(f"pretrain config kind {kind!r} is unknown; use one of: {', '.join(CONFIG_KINDS)}")
    return str(kind)


def _config_values(source: Any) -> dict[str, Any]:
    """The raw sections of a config source (a PretrainConfig, None, a mapping, a YAML path or a packaged name)."""
    if isinstance(source, PretrainConfig):
        values = source.to_dict()
    elif source is None:
        values = {}
    elif isinstance(source, dict):
        values = source
    else:
        path = Path(source)
        if not path.is_file() and (CONFIG_DIR / f"{source}.yml").is_file():
            path = CONFIG_DIR / f"{source}.yml"
        if not path.is_file():
            found = "is a directory" if path.is_dir() else "not found"
            raise HeliosError(
                f"pretrain config {str(source)!r} {found}; pass a YAML file or one of: {', '.join(available_configs())}"
            )
        try:
            values = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise HeliosError(f"pretrain config {str(path)!r} is not valid YAML: {str(exc).splitlines()[0]}") from None
        if not isinstance(values, dict):
            raise HeliosError(f"pretrain config {str(path)!r} must be a mapping of sections")
    return values


# --------------------------------------------------------------------------- helpers
def _dpm_class() -> type:
    from sb3_helios.skills.dpm import DirichletProcessMixture

    return DirichletProcessMixture


def _fit_dpm(dpm: Any, z: np.ndarray, cfg: DPMConfig, seed: int) -> Any:
    """First fit (K from 1, ``sF``) or a warm refit from ``dpm`` (``sF_later``)."""
    if dpm is None:
        dpm = _dpm_class()(
            gamma0=cfg.gamma0,
            sF=cfg.sF,
            n_laps=cfg.n_laps,
            min_birth_atoms=cfg.min_birth_atoms,
            component_margin=cfg.component_margin,
            merge_margin=cfg.merge_margin,
            random_state=seed,
            **cfg.extra_kwargs,
        )
        return dpm.fit(z)
    # The reference lowers sF after the first fit; the refit's seed stream is derived from
    # (random_state, number of refits so far), so a restored DPM refits identically.
    return dpm.set_params(sF=cfg.sF_later).partial_fit(z)


def _dataset_fingerprint(episodes: Episodes) -> str:
    """A short hash of episode lengths and actions: resuming on other data is refused."""
    digest = hashlib.sha1()
    digest.update(np.asarray([len(a) for a in episodes.actions], dtype=np.int64).tobytes())
    for obs, act in zip(episodes.observations, episodes.actions):
        digest.update(act.tobytes())
        digest.update(obs[0].tobytes())
    return digest.hexdigest()[:16]


def _rng_state(generator: torch.Generator) -> dict[str, Any]:
    state = {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
        "sampler": generator.get_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any], generator: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    generator.set_state(state["sampler"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _seed_everything(seed: int) -> torch.Generator:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed)


def checkpoint_dataset(ckpt: dict[str, Any]) -> str | list[str]:
    """The dataset(s) a checkpoint was trained on (its ``dataset_source``; older ones: the Minari id)."""
    source = ckpt.get("dataset_source") or ckpt.get("dataset_id")
    if not source:
        raise HeliosError("the checkpoint does not record its dataset; pass --dataset to resume")
    return [str(s) for s in source] if is_several(source) else str(source)


def resume_dataset(out_dir: str | Path) -> str | list[str] | None:
    """The dataset of the run in ``out_dir`` (for ``pretrain --resume`` without ``--dataset``); None without a checkpoint."""
    path = Path(out_dir) / CHECKPOINT_NAME
    return checkpoint_dataset(_load_checkpoint(path)) if path.is_file() else None


def _refuse_finished_run(out_dir: Path, ckpt: dict[str, Any], n_epochs: int) -> None:
    """Refuse to resume a run that finished its epochs (its model written): it would only write its files again."""
    done = int(ckpt["epochs_done"])
    if n_epochs != done or not _holds_final_model(out_dir / MODEL_NAME, ckpt):  # fewer: the "already has" refusal
        return
    raise HeliosError(f"the run in {str(out_dir)!r} already finished its {done} epochs ({MODEL_NAME} is written); "
                      f"pass --epochs larger than {done} to continue it")  # fmt: skip


def _holds_final_model(path: Path, ckpt: dict[str, Any]) -> bool:
    """Whether ``path`` is the model the checkpoint's run wrote at its end (not an older run's, which --force keeps)."""
    if not path.is_file():
        return False
    try:
        meta = SkillModel.load(path).metadata
    except HeliosError:
        return False  # a damaged model: resuming writes it again
    return (meta.get("epochs") == int(ckpt["epochs_done"]) and meta.get("seed") == ckpt.get("seed")
            and meta.get("dataset_fingerprint") == ckpt.get("dataset_fingerprint") and meta.get("config") == ckpt.get("config"))  # fmt: skip


def _resolve_device(device: str | torch.device) -> torch.device:
    if isinstance(device, str):
        device = check_device(device, allow_auto=False)
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise HeliosError(f"unknown device {device!r}; use cpu or cuda") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise HeliosError("device cuda requested but no CUDA GPU is available; use --device cpu")
    return dev


def _run_files(out_dir: Path) -> list[Path]:
    names = (CHECKPOINT_NAME, MODEL_NAME, METRICS_NAME, CONFIG_NAME, MACHINE_NAME)
    return [out_dir / n for n in names if (out_dir / n).exists()]


def _write_metrics(rows: list[dict[str, Any]], path: Path) -> None:
    atomic_write_csv(rows, path, METRIC_COLUMNS)


def _config_diff(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    keys = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict) and key != "extra_kwargs":
            keys += _config_diff(va, vb, f"{prefix}{key}.")
        elif va != vb:
            keys.append(f"{prefix}{key}")
    return keys


# --------------------------------------------------------------------------- the loop
class _Trainer:
    """State of one pretraining run; :func:`pretrain` is the public entry point."""

    def __init__(
        self,
        cfg: PretrainConfig,
        train: SkillWindows,
        val: SkillWindows | None,
        model: SkillModel,
        device: torch.device,
        seed: int,
    ) -> None:
        self.cfg, self.train, self.val, self.model, self.device, self.seed = cfg, train, val, model, device, seed
        # foreach: one fused update over all tensors (torch picks it only on CUDA by default).
        self.optimizer = torch.optim.RAdam(
            model.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay, foreach=True
        )
        self.dpm: Any = None
        self._dpm_tensors: tuple[torch.Tensor, torch.Tensor] | None = None
        self.n_fits = 0
        self.epoch_samples: list[torch.Tensor] = []
        n_steps = int(train.actions.shape[0])
        self.steps_per_epoch = cfg.optim.gradient_steps_per_epoch(n_steps, cfg.net.horizon)
        # Fixed validation windows, drawn from their own generator so they never move the
        # training RNG streams.
        self.val_index = None
        if val is not None and len(val) > 0:
            gen = torch.Generator().manual_seed(seed + 7919)
            self.val_index = torch.randperm(len(val), generator=gen)[: cfg.data.val_windows].sort().values

    def set_dpm(self, dpm: Any) -> None:
        self.dpm = dpm
        self.model.dpm = dpm
        if dpm is None:
            self._dpm_tensors = None
        else:
            means = torch.as_tensor(np.asarray(dpm.means_), dtype=torch.float32, device=self.device)
            variances = torch.as_tensor(np.asarray(dpm.covariances_), dtype=torch.float32, device=self.device)
            self._dpm_tensors = (means, variances)

    def _responsibilities(self, z: torch.Tensor) -> torch.Tensor:
        resp = self.dpm.predict_proba(z.detach().cpu().numpy().astype(np.float64))
        return torch.as_tensor(resp, dtype=torch.float32, device=self.device)

    def train_epoch(self, generator: torch.Generator, on_step: Any = None, keep_samples: bool = False) -> dict[str, float]:
        """``steps_per_epoch`` gradient steps with the DPM frozen; returns mean loss terms.

        :param keep_samples: keep the posterior samples z of every step for the next refit.
        """
        cfg = self.cfg
        self.model.train()
        sums = torch.zeros(4, dtype=torch.float64)
        self.epoch_samples = []
        for step in range(self.steps_per_epoch):
            states, actions = self.train.sample(cfg.optim.batch_size, generator)
            states, actions = states.to(self.device), actions.to(self.device)
            mu, log_std = self.model.encode(states, actions)
            z = mu + torch.exp(log_std) * torch.randn_like(mu)
            recon = self.model.reconstruct(states, z)
            prior_mu, prior_log_std = self.model.prior_params(states[:, 0])
            dpm_args = {}
            if self._dpm_tensors is not None:
                dpm_args = dict(
                    dpm_means=self._dpm_tensors[0],
                    dpm_variances=self._dpm_tensors[1],
                    responsibilities=self._responsibilities(z),
                )
            loss = skill_loss(recon, actions, mu, log_std, prior_mu, prior_log_std, cfg.loss, **dpm_args)
            self.optimizer.zero_grad(set_to_none=True)
            loss.total.backward()
            if cfg.optim.grad_clip_norm is not None:
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.optim.grad_clip_norm)
            self.optimizer.step()
            values = torch.stack([loss.total, loss.rec, loss.kl, loss.prior]).detach().double().cpu()
            if not torch.isfinite(values).all():
                raise HeliosError(
                    f"the pretraining loss became non-finite at step {step}; lower optim.lr or set optim.grad_clip_norm"
                )
            sums += values
            if keep_samples:
                self.epoch_samples.append(z.detach().cpu())
            if on_step is not None:
                on_step(step, float(values[0]))
        means = (sums / self.steps_per_epoch).tolist()
        return dict(zip(("loss", "rec_loss", "kl_dpm", "kl_prior"), means))

    @torch.no_grad()
    def posterior_samples(
        self, windows: SkillWindows, count: int | None, generator: torch.Generator, chunk: int = 4096
    ) -> np.ndarray:
        """z ~ q for every window (count None) or for ``count`` windows sampled like training."""
        self.model.eval()
        if count is None:
            locations = windows.locate(torch.arange(len(windows)))
        else:
            locations = windows.sample_locations(count, generator)
        out = []
        for i in range(0, len(locations[0]), chunk):
            states, actions = windows.gather(locations[0][i : i + chunk], locations[1][i : i + chunk])
            mu, log_std = self.model.encode(states.to(self.device), actions.to(self.device))
            noise = torch.randn(mu.shape, generator=generator).to(self.device)
            out.append((mu + torch.exp(log_std) * noise).cpu())
        self.model.train()
        return torch.cat(out).numpy().astype(np.float64)

    @torch.no_grad()
    def validate(self) -> float:
        """Reconstruction loss (``loss.rec_loss``) of the fixed validation windows, z = posterior mean."""
        if self.val_index is None:
            return math.nan
        self.model.eval()
        total, count = 0.0, 0
        for i in range(0, len(self.val_index), 4096):
            states, actions = self.val.windows(self.val_index[i : i + 4096])
            states, actions = states.to(self.device), actions.to(self.device)
            mu, _ = self.model.encode(states, actions)
            recon = self.model.reconstruct(states, mu)
            total += float(reconstruction_loss(recon, actions, self.cfg.loss.rec_loss)) * len(states)
            count += len(states)
        self.model.train()
        return total / count

    def refit(self, generator: torch.Generator) -> None:
        if self.cfg.dpm.samples == "training":
            z = torch.cat(self.epoch_samples).numpy().astype(np.float64)
        else:
            z = self.posterior_samples(self.train, self.cfg.dpm.windows_per_epoch, generator)
        self.epoch_samples = []
        self.set_dpm(_fit_dpm(self.dpm, z, self.cfg.dpm, self.seed))
        self.n_fits += 1

    # -- checkpointing
    def state(
        self, epoch: int, generator: torch.Generator, metrics: list[dict[str, Any]], extra: dict[str, Any]
    ) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "epochs_done": epoch,
            "model": {k: v.detach().cpu() for k, v in self.model.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "dpm": None if self.dpm is None else self.dpm.get_state(),
            "n_fits": self.n_fits,
            "rng": _rng_state(generator),
            "metrics": list(metrics),
            **extra,
        }

    def restore(self, ckpt: dict[str, Any], generator: torch.Generator) -> None:
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.set_dpm(None if ckpt["dpm"] is None else _dpm_class().from_state(ckpt["dpm"]))
        self.n_fits = int(ckpt["n_fits"])
        _set_rng_state(ckpt["rng"], generator)


def _load_checkpoint(path: Path) -> dict[str, Any]:
    """The checkpoint at ``path``, after its content check; a damaged or foreign file is a one-line error."""
    check_torch_file(path, "checkpoint", "it cannot be resumed: rerun with --force to start over")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # truncated or foreign files: name the file, not the traceback
        raise HeliosError(
            f"cannot read checkpoint {str(path)!r} ({type(exc).__name__}); rerun with --force to start over"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise HeliosError(f"{str(path)!r} is not an sb3-helios pretraining checkpoint; rerun with --force to start over")
    if ckpt.get("format_version") != CHECKPOINT_VERSION:
        raise HeliosError(
            f"checkpoint {str(path)!r} has format version {ckpt.get('format_version')}; this sb3-helios reads {CHECKPOINT_VERSION}"
        )
    return ckpt


def _progress(enabled: bool) -> Any:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("loss {task.fields[loss]:.4g}  K={task.fields[clusters]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        disable=not enabled,
    )


def write_plots(
    out_dir: Path, metrics: list[dict[str, Any]], latents: np.ndarray | None, labels: np.ndarray | None, seed: int = 0
) -> list[Path]:
    """The Phase I figures: loss curves, clusters per epoch, t-SNE of latents by component."""
    from sb3_helios import plots

    plot_dir = out_dir / PLOTS_DIR
    paths = [
        plots.plot_pretrain_loss(metrics, plot_dir / "loss.png"),
        plots.plot_num_clusters(metrics, plot_dir / "num_clusters.png"),
    ]
    if latents is not None and len(latents):
        paths.append(plots.plot_latent_tsne(latents, labels, plot_dir / "latent_tsne.png", seed=seed))
    return paths


def _checkpoint_bytes(state: dict[str, Any], optimizer: torch.optim.Optimizer) -> int:
    """About the size of a checkpoint of ``state`` once trained: a new run's optimizer has no state yet, so RAdam's
    two moments per parameter are added to what ``state`` serializes to."""
    params = [p for group in optimizer.param_groups for p in group["params"]]
    moments = 0 if optimizer.state else 2 * sum(p.numel() * p.element_size() for p in params)
    return _serialized_size(state) + moments


def _serialized_size(obj: Any) -> int:
    """Bytes ``torch.save`` writes for ``obj`` (measured in memory)."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.tell()


def pretrain(
    dataset: Any,
    out_dir: str | Path,
    config: Any = None,
    epochs: int | None = None,
    seed: int | None = None,
    device: str | torch.device = "cpu",
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    threads: int | None = None,
) -> SkillModel:
    """Pretrain a skill model on a Minari dataset; writes ``out_dir/skill_model.pt`` and friends.

    :param dataset: a Minari id, a dataset directory, an open ``minari.MinariDataset``, or a list of these
        (their episodes together, :func:`~sb3_helios.data.minari_data.load_episodes`).
    :param out_dir: run directory: ``checkpoint.pt``, ``metrics.csv``, ``config.yml``,
        ``skill_model.pt`` and ``plots/``.
    :param config: see :func:`load_config`; None gives the reference defaults (or, with
        ``resume``, the checkpoint's config).
    :param epochs: overrides ``optim.epochs``; with ``resume``, the total to reach.
    :param seed: seeds torch, numpy, python and the window sampler (default 0; with
        ``resume``, the checkpoint's).
    :param resume: continue from ``out_dir/checkpoint.pt`` to the same result as an
        uninterrupted run.
    :param force: start over in an ``out_dir`` that already holds a run (its files are replaced).
    :param progress: show a rich progress bar per epoch.
    :param threads: ``torch.set_num_threads`` for this process (None: leave as the caller set it; with ``resume``,
        the count the run was started with, kept in its checkpoint).
    """
    out_dir = Path(out_dir)
    if ".." in out_dir.parts:  # `runs/new/../mine` is runs/mine, whose files the checks below must see
        out_dir = Path(os.path.realpath(out_dir))
    if threads is not None and threads < 1:
        raise HeliosError(f"threads must be >= 1, not {threads}")
    dev = _resolve_device(device)
    # The shared validation path (sb3_helios.common.validate), before any file is read or made.
    check_output_dir(out_dir, "--out")
    seed = check_seed(seed)

    if config_kind(config) != "skill_model":
        raise HeliosError(
            f"pretrain config {str(config)!r} trains a flat action prior (kind: flat_action_prior), not a skill model; "
            "run `helios-sb3 pretrain --config` with it (or sb3_helios.baselines.pretrain_flat_prior)"
        )
    ckpt = None
    stale: list[Path] = []
    if resume:
        if not (out_dir / CHECKPOINT_NAME).is_file():
            raise HeliosError(f"nothing to resume: {str(out_dir / CHECKPOINT_NAME)!r} does not exist; run without --resume")
        ckpt = _load_checkpoint(out_dir / CHECKPOINT_NAME)
        saved = ckpt["config"]
        cfg = load_config(saved if config is None else config)
        # Compared as loaded, so that a checkpoint of an older spelling of the same config resumes.
        diff = [k for k in _config_diff(cfg.to_dict(), load_config(saved).to_dict()) if k != "optim.epochs"]
        if diff:
            raise HeliosError(
                f"the config differs from the checkpoint's in {diff}; resume with the same config or use --force to start over"
            )
        if seed is not None and int(seed) != int(ckpt["seed"]):
            raise HeliosError(f"--seed {seed} differs from the checkpoint's seed {ckpt['seed']}; drop --seed to resume")
        seed = int(ckpt["seed"])
        if threads is None:  # like the seed, the thread count the run was started with (2 runs on 2 cores stay 1 each)
            threads = ckpt.get("threads")
        if dataset is None:  # like config and seed, the data defaults to the run's own
            dataset = checkpoint_dataset(ckpt)
    else:
        if dataset is None:
            raise HeliosError("no dataset: pass --dataset MINARI_ID_OR_DIR (a Minari id or a dataset directory)")
        existing = _run_files(out_dir)
        if existing and not force:
            raise HeliosError(
                f"{str(out_dir)!r} already holds a pretraining run ({existing[0].name}); pass --resume to continue it or --force to overwrite it"
            )
        # Removed only once the config and the data have been checked; the old skill_model.pt stays
        # until the new one replaces it (atomically), so a --force run cut short loses no model.
        stale = [path for path in existing if path.name != MODEL_NAME]
        cfg = load_config(config)
        seed = 0 if seed is None else int(seed)
    if threads is not None:
        torch.set_num_threads(int(threads))
    if epochs is not None:
        if epochs < 1:
            raise HeliosError(f"epochs must be >= 1, not {epochs}")
        cfg.optim.epochs = int(epochs)
    n_epochs = cfg.optim.epochs
    if ckpt is not None:
        _refuse_finished_run(out_dir, ckpt, n_epochs)

    horizon = cfg.net.horizon
    with dataset_read_errors(dataset):
        episodes = load_episodes(dataset, cfg.data.obs_key, horizon, cfg.data.obs_dim, cfg.data.action_dim)
    if cfg.net.squash_actions:
        peak = max(float(np.abs(a).max()) for a in episodes.actions)
        if peak > 1.0 + 1e-5:
            raise HeliosError(
                f"dataset {episodes.dataset_id!r} has actions up to {peak:.3g} in magnitude but the decoder squashes to [-1, 1]; "
                "rescale the actions or set net.squash_actions: false"
            )
    fingerprint = _dataset_fingerprint(episodes)
    train_eps, val_eps = split_episodes(episodes, cfg.data.val_fraction, cfg.data.split_seed)
    train = SkillWindows(train_eps, horizon)
    val = SkillWindows(val_eps, horizon) if len(val_eps) else None
    if val is None:
        warnings.warn(f"dataset {episodes.dataset_id!r} has a single episode: no validation split", stacklevel=2)

    generator = _seed_everything(seed)
    metadata = {
        "dataset_id": episodes.dataset_id,
        **episodes.sources,
        "dataset_fingerprint": fingerprint,
        "n_episodes": len(episodes),
        "n_steps": episodes.n_steps,
        "train_episodes": train_eps.episode_ids,
        "val_episodes": val_eps.episode_ids,
        "config": cfg.to_dict(),
        "seed": seed,
    }
    model = SkillModel(episodes.obs_dim, episodes.action_dim, cfg.net, metadata=metadata)
    if cfg.data.normalize_obs:
        model.set_obs_normalization(*train_eps.obs_stats())
    model.to(dev)
    trainer = _Trainer(cfg, train, val, model, dev, seed)
    metrics: list[dict[str, Any]] = []
    start = 0
    if ckpt is not None:
        if ckpt["dataset_fingerprint"] != fingerprint:
            raise HeliosError(
                f"the dataset {episodes.dataset_id!r} differs from the one the checkpoint was trained on; resume with the same data or use --force"
            )
        start = int(ckpt["epochs_done"])
        if n_epochs < start:
            raise HeliosError(f"the checkpoint already has {start} epochs; pass --epochs >= {start} to resume")
        trainer.restore(ckpt, generator)
        metrics = list(ckpt["metrics"])
    extra = {
        "config": cfg.to_dict(),
        "seed": seed,
        "dataset_fingerprint": fingerprint,
        "dataset_id": episodes.dataset_id,
        "dataset_source": dataset_record(dataset),
        "threads": None if threads is None else int(threads),
    }
    # Room for the checkpoint twice (its next copy is written before the last is replaced), the model and plots.
    checkpoint_bytes = _checkpoint_bytes(trainer.state(start, generator, metrics, extra), trainer.optimizer)
    check_free_space(out_dir, 3 * checkpoint_bytes + 2_000_000, "a pretraining run")
    for path in stale:
        path.unlink()
    # Whether this call makes the folder (then a failure before the first checkpoint removes it; `..` is resolved above,
    # so that `runs/new/../mine` is the folder it names, which may hold the user's files).
    made_here = not out_dir.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        clean_stale_tmp(out_dir)  # the leftovers of this run's interrupted atomic writes
        atomic_write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False), out_dir / CONFIG_NAME)
        append_machine_record(out_dir, epoch=start)  # where this part of the run is made
        with _progress(progress) as bar:
            for epoch in range(start, n_epochs):
                t0 = time.perf_counter()
                task = bar.add_task(
                    f"epoch {epoch + 1}/{n_epochs}", total=trainer.steps_per_epoch, loss=math.nan, clusters=model.n_components
                )

                def on_step(step: int, loss: float, task: Any = task) -> None:
                    if step % 20 == 0 or step + 1 == trainer.steps_per_epoch:
                        bar.update(task, completed=step + 1, loss=loss)

                refit = cfg.dpm.refits_after(epoch)
                row: dict[str, Any] = {"epoch": epoch, **trainer.train_epoch(generator, on_step, keep_samples=refit)}
                t1 = time.perf_counter()
                if refit:
                    bar.update(task, description=f"epoch {epoch + 1}/{n_epochs} (DPM refit)")
                    trainer.refit(generator)
                t2 = time.perf_counter()
                row.update(
                    num_clusters=model.n_components,
                    val_rec_loss=trainer.validate(),
                    dpm_refit=int(refit),
                    dpm_elbo=float(getattr(trainer.dpm, "elbo_", math.nan)) if trainer.dpm is not None else math.nan,
                    steps=trainer.steps_per_epoch,
                    train_time_s=round(t1 - t0, 3),
                    dpm_time_s=round(t2 - t1, 3),
                    time_s=round(time.perf_counter() - t0, 3),
                )
                metrics.append(row)
                bar.update(task, description=f"epoch {epoch + 1}/{n_epochs}", loss=row["loss"], clusters=model.n_components)
                _write_metrics(metrics, out_dir / METRICS_NAME)
                atomic_torch_save(trainer.state(epoch + 1, generator, metrics, extra), out_dir / CHECKPOINT_NAME)

        model.dpm = trainer.dpm
        model.metadata.update(
            epochs=n_epochs,
            num_clusters=model.n_components,
            final_metrics={k: metrics[-1][k] for k in ("loss", "rec_loss", "kl_dpm", "kl_prior", "val_rec_loss")},
        )
        model.save(out_dir / MODEL_NAME)
        if not (out_dir / METRICS_NAME).exists():
            _write_metrics(metrics, out_dir / METRICS_NAME)
        if cfg.plots.enabled:
            plot_gen = torch.Generator().manual_seed(seed + 104729)
            count = min(cfg.plots.tsne_samples, len(train))
            latents = trainer.posterior_samples(train, count, plot_gen) if count > 0 else None
            labels = None
            if latents is not None:
                labels = trainer.dpm.predict(latents) if trainer.dpm is not None else np.zeros(len(latents), dtype=int)
            write_plots(out_dir, metrics, latents, labels, seed)
    except BaseException:
        if made_here and not (out_dir / CHECKPOINT_NAME).is_file():
            shutil.rmtree(out_dir, ignore_errors=True)  # not one epoch saved: leave no half-made run folder
        raise
    return model.eval()
