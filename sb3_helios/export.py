"""Inference exports: a trained zip's acting part in one small plain-data file (``helios-sb3 export``).

A full SB3 zip of a HeliosSAC carries its twin critics, their targets and the optimisers' states
(~7 MB at the reference sizes) besides what acting needs. :func:`export_policy` writes one
``torch.save`` file holding only that: the actor's weights and what rebuilds it, the spaces, the
skill model and skill-wrapper settings (skill methods), the run's env, the zip's ``num_timesteps``.
:meth:`InferencePolicy.load` reads it back (``torch.load(..., weights_only=True)``: a plain dict of
tensors and plain data, no pickled classes) into an object with SB3's ``predict``, so
:func:`~sb3_helios.training.evaluation.make_eval_env`, ``run_episode`` and ``evaluate_episodes``
(and ``helios-sb3 evaluate``) take it as they take the zip's model.

What is rebuilt, and why: only the actor, not the whole SB3 policy. ``SACPolicy.predict`` is
``BasePolicy.predict`` around ``self.actor(obs, deterministic)``, and the actor is itself a
``BasePolicy`` with ``squash_output=True``: its own ``predict`` runs the same observation
preprocessing, the same Gaussian (a seeded sample draws the same noise) and the same rescaling
to the action box, so the actions are the zip's bit for bit. Rebuilding the policy class from the
zip's ``policy_class`` / ``policy_kwargs`` would also build critics and optimisers nothing uses
(6 x 256 twin critics), and tie the file to that class's constructor and to classes stored by
name in the kwargs. The actor is one of three closed kinds, each rebuilt from plain data:
SB3's ``Actor`` (SAC, BC + SAC: its net_arch, activation class path, log-std settings), or a
:class:`~sb3_helios.helios_sac.policies.SkillPriorActor` around a copy of the skill prior
(HeliosSAC: rebuilt from the exported skill model's architecture) or of the flat action prior
(FlatPriorSAC: rebuilt from its spec). :func:`export_policy` checks the rebuilt actor's actions
against the zip's before writing.

The skill model is stored in :meth:`SkillModel.save`'s artifact layout (format, version, spec,
state_dict), its spec's numpy arrays (the DPM's state) as tensors: the whole model, so a gallery
or an encoder call works on it as on the zip's.
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import io
import os
import pickle
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import Actor
from torch import nn

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import atomic_path, check_torch_file
from sb3_helios.methods import LOAD_FAMILIES, METHODS, SKILL_LOAD_FAMILY

#: The payload's ``"format"`` header, also how :func:`is_export_file` tells an export by content.
EXPORT_FORMAT = "sb3-helios-inference-policy"
#: The ``"format_version"`` this code writes and reads.
EXPORT_VERSION = 1
#: The actor kinds an export rebuilds: SB3's SAC actor, or a SkillPriorActor around the skill / flat prior's network.
ACTOR_KINDS = ("sac", "skill_prior", "flat_prior")
#: Packages whose classes (activations, features extractors) an export may name, by ``module:qualname``.
_CLASS_PACKAGES = ("torch.nn.", "stable_baselines3.", "sb3_helios.")
#: The key that marks a numpy array stored as a tensor in plain data (a DPM's state).
_NDARRAY = "__ndarray__"
_MISSING_HINT = "pass a file written by `helios-sb3 export`"


# --------------------------------------------------------------------------- plain data
def to_plain(value: Any, where: str) -> Any:
    """``value`` as data ``torch.load(weights_only=True)`` reads: numpy arrays as marked tensors, numpy scalars and paths as Python's.

    :param where: what ``value`` is, for the message when it holds something else (a class, an object).
    """
    if isinstance(value, np.generic):
        return value.item()
    if value is None or type(value) in (bool, int, float, str):
        return value
    for plain in (bool, int, float, str):  # a subclass (an IntEnum, torch's TorchVersion): its plain value
        if isinstance(value, plain):
            return plain(value)
    if isinstance(value, th.Tensor):
        return value.detach().cpu().clone()
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise HeliosError(f"cannot export {where}: it holds an object array")
        return {_NDARRAY: th.from_numpy(np.ascontiguousarray(value).copy())}
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Mapping):
        return {(k if isinstance(k, (str, int)) else str(k)): to_plain(v, f"{where}[{k!r}]") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        items = [to_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
        return items if isinstance(value, list) else tuple(items)
    raise HeliosError(f"cannot export {where}: a {type(value).__name__} is not plain data")


def from_plain(value: Any) -> Any:
    """The inverse of :func:`to_plain`: marked tensors back to numpy arrays."""
    if isinstance(value, dict):
        if set(value) == {_NDARRAY} and isinstance(value[_NDARRAY], th.Tensor):
            return value[_NDARRAY].numpy().copy()
        return {k: from_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        items = [from_plain(v) for v in value]
        return items if isinstance(value, list) else tuple(items)
    return value


def space_to_data(space: spaces.Space, what: str) -> dict[str, Any]:
    """A Box space as plain data (bounds as tensors, the dtype's name); other spaces are refused."""
    if not isinstance(space, spaces.Box):
        raise HeliosError(f"cannot export: the {what} space {space} is not a Box (an export holds Box spaces only)")
    return {"type": "Box", "low": th.from_numpy(np.array(space.low)), "high": th.from_numpy(np.array(space.high)),
            "dtype": str(space.dtype)}  # fmt: skip


def space_from_data(data: Mapping[str, Any]) -> spaces.Box:
    """The Box of :func:`space_to_data`."""
    if data.get("type") != "Box":
        raise KeyError(f"space type {data.get('type')!r}")
    return spaces.Box(data["low"].numpy(), data["high"].numpy(), dtype=np.dtype(data["dtype"]))


def class_path(cls: type, what: str) -> str:
    """``module:qualname`` of a class an export may name (:data:`_CLASS_PACKAGES`), checked to import back."""
    path = f"{cls.__module__}:{cls.__qualname__}"
    try:
        if resolve_class(path, object) is not cls:
            raise ImportError(path)
    except (ImportError, AttributeError, KeyError):
        raise HeliosError(
            f"cannot export: the {what} {path} is not a class of torch.nn, stable_baselines3 or sb3_helios "
            "(an export names classes by import path)"
        ) from None
    return path


def resolve_class(path: str, base: type) -> type:
    """The class ``module:qualname`` of an allowed package, a subclass of ``base``; KeyError otherwise."""
    module, _, name = str(path).partition(":")
    if not name or not (module + ".").startswith(_CLASS_PACKAGES):
        raise KeyError(f"class {path!r}")
    obj: Any = importlib.import_module(module)
    for part in name.split("."):
        obj = getattr(obj, part)
    if not (isinstance(obj, type) and issubclass(obj, base)):
        raise KeyError(f"class {path!r}")
    return obj


def _state_dict(module: nn.Module) -> dict[str, th.Tensor]:
    """CPU copies of ``module``'s tensors (compact storages: a view would save its whole base)."""
    return {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}


# --------------------------------------------------------------------------- the actor
def _actor_record(model: Any, family: str) -> dict[str, Any]:
    """The actor's kind, constructor arguments (plain data), features extractor and weights."""
    from sb3_helios.helios_sac.policies import SkillPriorActor

    policy, actor = model.policy, model.policy.actor
    extractor_cls = policy.features_extractor_class
    if type(actor.features_extractor) is not extractor_cls:
        raise HeliosError(f"cannot export: the actor's features extractor is not a {extractor_cls.__name__}")
    record: dict[str, Any] = {
        "features_extractor": {
            "class": class_path(extractor_cls, "features extractor"),
            "kwargs": to_plain(dict(policy.features_extractor_kwargs or {}), "features_extractor_kwargs"),
        },
        "features_dim": int(actor.features_dim),
        "normalize_images": bool(actor.normalize_images),
    }
    if isinstance(actor, SkillPriorActor):
        if family == SKILL_LOAD_FAMILY:
            record["kind"] = "skill_prior"  # the network is the exported skill model's prior architecture
        else:
            record["kind"] = "flat_prior"
            record["flat_prior_spec"] = to_plain(policy.flat_prior_spec, "the flat prior's spec")
    elif type(actor) is Actor:
        if actor.use_sde:
            raise HeliosError("cannot export a gSDE actor (use_sde=True): its exploration matrix is not in its weights")
        record.update(kind="sac", net_arch=[int(n) for n in actor.net_arch],
                      activation_fn=class_path(actor.activation_fn, "activation"), log_std_init=float(actor.log_std_init),
                      full_std=bool(actor.full_std), use_expln=bool(actor.use_expln), clip_mean=float(actor.clip_mean))  # fmt: skip
    else:
        raise HeliosError(f"cannot export an actor of class {type(actor).__name__}")
    record["state_dict"] = _state_dict(actor)
    return record


def build_actor(record: Mapping[str, Any], observation_space: spaces.Box, action_space: spaces.Box,
                skill_model: Any | None) -> BasePolicy:  # fmt: skip
    """The actor of an export's record, its weights loaded (all of them: a missing or extra tensor is an error), in eval mode."""
    from sb3_helios.helios_sac.policies import SkillPriorActor

    kind = record["kind"]
    extractor_cls = resolve_class(record["features_extractor"]["class"], BaseFeaturesExtractor)
    extractor = extractor_cls(observation_space, **from_plain(record["features_extractor"]["kwargs"]))
    features_dim, normalize_images = int(record["features_dim"]), bool(record["normalize_images"])
    actor: BasePolicy
    if kind == "sac":
        actor = Actor(observation_space, action_space, list(record["net_arch"]), extractor, features_dim,
                      activation_fn=resolve_class(record["activation_fn"], nn.Module), use_sde=False,
                      log_std_init=record["log_std_init"], full_std=record["full_std"], use_expln=record["use_expln"],
                      clip_mean=record["clip_mean"], normalize_images=normalize_images)  # fmt: skip
    elif kind in ("skill_prior", "flat_prior"):
        if kind == "skill_prior":
            if skill_model is None:
                raise KeyError("skill_model")
            network = skill_model.new_prior_network()
        else:
            from sb3_helios.baselines.flat_action_prior import FlatActionPrior

            network = FlatActionPrior.from_spec(from_plain(record["flat_prior_spec"])).make_network()
        actor = SkillPriorActor(observation_space, action_space, network, extractor, features_dim, normalize_images)
    else:
        raise KeyError(f"actor kind {kind!r}")
    actor.load_state_dict(record["state_dict"])
    actor.set_training_mode(False)
    return actor


# --------------------------------------------------------------------------- the skill model
def _skill_model_record(skill_model: Any) -> dict[str, Any]:
    """The skill model in :meth:`SkillModel.save`'s layout, its spec as plain data."""
    from sb3_helios.skills.skill_model import ARTIFACT_FORMAT, FORMAT_VERSION

    return {"format": ARTIFACT_FORMAT, "format_version": FORMAT_VERSION,
            "spec": to_plain(skill_model.to_spec(), "the skill model's spec"), "state_dict": _state_dict(skill_model)}  # fmt: skip


def _build_skill_model(record: Mapping[str, Any]) -> Any:
    """The SkillModel of :func:`_skill_model_record`, in eval mode."""
    from sb3_helios.skills.skill_model import ARTIFACT_FORMAT, FORMAT_VERSION, SkillModel

    if record.get("format") != ARTIFACT_FORMAT or record.get("format_version") != FORMAT_VERSION:
        raise KeyError(f"skill model format {record.get('format')!r} version {record.get('format_version')!r}")
    model = SkillModel.from_spec(from_plain(record["spec"]))
    model.load_state_dict(record["state_dict"])
    return model.eval()


# --------------------------------------------------------------------------- files
def is_export_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is an inference export, by content: a ``torch.save`` zip whose pickle carries :data:`EXPORT_FORMAT`.

    Only the small pickle record is read (no tensors): cheap enough for every model-path check.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            records = [n for n in names if n.endswith("/data.pkl") and n.count("/") == 1]
            if "data" in names or len(records) != 1:  # an SB3 zip has a "data" record; torch.save files one data.pkl
                return False
            return EXPORT_FORMAT.encode() in archive.read(records[0])
    except (OSError, EOFError, zipfile.BadZipFile, ValueError, RuntimeError, NotImplementedError):
        return False


def read_export(path: str | os.PathLike) -> dict[str, Any]:
    """The payload of an export, after checking it exists, is intact, reads as plain data and has this format and version."""
    path = Path(path)
    if not path.is_file():
        raise HeliosError(f"inference export {str(path)!r} does not exist; {_MISSING_HINT}")
    check_torch_file(path, "inference export", "export the zip again (`helios-sb3 export MODEL.zip --out ...`)")
    if not is_export_file(path):  # a skill model, an SB3 zip, another file: not loaded at all
        raise HeliosError(
            f"{str(path)!r} is not an sb3-helios inference export (no {EXPORT_FORMAT!r} header); {_MISSING_HINT}"
        )
    try:
        payload = th.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        raise HeliosError(
            f"{str(path)!r} is not a readable inference export ({type(exc).__name__}); it may be truncated or of another kind"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != EXPORT_FORMAT:
        raise HeliosError(
            f"{str(path)!r} is not an sb3-helios inference export (no {EXPORT_FORMAT!r} header); {_MISSING_HINT}"
        )
    if payload.get("format_version") != EXPORT_VERSION:
        raise HeliosError(f"{str(path)!r} has inference-export format version {payload.get('format_version')}; "
                          f"this sb3-helios reads version {EXPORT_VERSION}")  # fmt: skip
    return payload


def export_run_args(path: str | os.PathLike) -> dict[str, Any]:
    """The run arguments an export carries, as :func:`sb3_helios.evaluate.run_args` gives them ({} if its zip was in no run folder)."""
    payload = read_export(path)
    run = payload.get("run")
    if not isinstance(run, dict) or not run.get("env"):
        return {}
    return {"algo": payload["method"], "env": run["env"], "env_kwargs": from_plain(run.get("env_kwargs") or {})}


def _file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _check_export_args(zip_path: Path, out_path: Path) -> None:
    """Every input and the output place, before the zip loads: one-line errors, nothing written."""
    from sb3_helios.common.validate import check_output_file
    from sb3_helios.training.zips import check_zip, detect_algo_family

    if not zip_path.is_file():
        raise HeliosError(f"model {str(zip_path)!r} does not exist; pass a model zip written by `helios-sb3 train`")
    if is_export_file(zip_path):
        raise HeliosError(f"{str(zip_path)!r} is already an inference export; pass the model zip it came from")
    check_zip(zip_path)
    detect_algo_family(zip_path)  # a zip of another algorithm (PPO, ...) is refused here
    check_output_file(out_path, "--out")
    if out_path.exists() and out_path.resolve() == zip_path.resolve():
        raise HeliosError(f"--out {str(out_path)!r} is the model zip itself; pass another file path")


def export_policy(zip_path: str | os.PathLike, out_path: str | os.PathLike) -> Path:
    """Write the inference export of a HeliosSAC, FlatPriorSAC or SAC zip to ``out_path`` (atomically); returns the path.

    The inputs and the output place are checked before the zip loads; the rebuilt actor's
    deterministic actions are checked against the zip's on sampled observations before anything
    is written.
    """
    from sb3_helios import __version__
    from sb3_helios.evaluate import run_args
    from sb3_helios.training.zips import detect_algo_family, load_algorithm, method_of_zip

    zip_path, out_path = Path(zip_path), Path(out_path)
    _check_export_args(zip_path, out_path)
    family = detect_algo_family(zip_path)
    saved_method = method_of_zip(zip_path)
    run = run_args(zip_path)
    # As `evaluate` names it: the method saved in the zip, else (an older zip) its run's, else the family.
    method = saved_method or run.get("algo")
    if method not in METHODS or METHODS[method].load_family != family:
        method = family
    model = load_algorithm(saved_method or family, zip_path, device="cpu")
    payload: dict[str, Any] = {
        "format": EXPORT_FORMAT,
        "format_version": EXPORT_VERSION,
        "method": str(method),
        "family": family,
        "num_timesteps": int(model.num_timesteps),
        "observation_space": space_to_data(model.observation_space, "observation"),
        "action_space": space_to_data(model.action_space, "action"),
        "actor": _actor_record(model, family),
        "skill_model": None,
        "skill_wrapper": None,
        "run": None,
        "source": {
            "file": zip_path.name,
            "bytes": zip_path.stat().st_size,
            "sha256": _file_digest(zip_path),
            "policy_class": f"{type(model.policy).__module__}:{type(model.policy).__qualname__}",
        },  # fmt: skip
        "versions": {"sb3_helios": __version__, "stable_baselines3": _sb3_version(), "torch": str(th.__version__)},
    }
    if family == SKILL_LOAD_FAMILY:
        payload["skill_model"] = _skill_model_record(model.skill_model)
        wrapper = to_plain(dict(model.skill_wrapper_kwargs), "the skill wrapper's settings")
        payload["skill_wrapper"] = {"kwargs": wrapper, "horizon": int(model.skill_model.horizon)}
    if run.get("env"):
        payload["run"] = {"env": str(run["env"]), "env_kwargs": to_plain(dict(run.get("env_kwargs") or {}), "env_kwargs")}
    # What is written is what loads: serialised, read back as plain data, rebuilt and checked first.
    buffer = io.BytesIO()
    th.save(to_plain(payload, "the export"), buffer)
    data = buffer.getvalue()
    _check_faithful(model, InferencePolicy.from_payload(th.load(io.BytesIO(data), map_location="cpu", weights_only=True)))
    with atomic_path(out_path) as tmp:
        tmp.write_bytes(data)
    return out_path


def _sb3_version() -> str:
    import stable_baselines3

    return str(stable_baselines3.__version__)


def _check_faithful(model: Any, policy: InferencePolicy, n: int = 64) -> None:
    """Refuse to write an export whose rebuilt actor does not give the zip's deterministic actions (sampled observations)."""
    space = policy.observation_space
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((n, *space.shape)).astype(space.dtype)
    obs = np.clip(
        obs, np.where(np.isfinite(space.low), space.low, -np.inf), np.where(np.isfinite(space.high), space.high, np.inf)
    )
    ours, theirs = policy.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    if not np.array_equal(ours, theirs):
        raise HeliosError(
            "the rebuilt actor does not reproduce the zip's actions; the export was not written (a bug: report it)"
        )


# --------------------------------------------------------------------------- the policy
class InferencePolicy:
    """A trained model's policy from an inference export: SB3's ``predict`` and what evaluation reads of a model.

    Built by :meth:`load`. Its ``predict`` is the zip's (same actor, same preprocessing, same
    squashing); a skill method's also has ``skill_model`` and ``wrap_env`` (the SkillActionWrapper
    it was trained with), so ``make_eval_env(policy, policy.family, ...)`` builds its env.

    :param actor: the rebuilt SB3 actor (a ``BasePolicy``).
    :param payload: the export's payload (spaces, method, family, run, ...).
    :param skill_model: the skill model (skill methods), else None.
    """

    def __init__(self, actor: BasePolicy, payload: Mapping[str, Any], skill_model: Any | None = None) -> None:
        self.actor = actor
        self.method: str = str(payload["method"])
        self.helios_method = self.method  # METHOD_ATTR, as a loaded zip's model has it
        self.family: str = str(payload["family"])
        self.num_timesteps: int = int(payload["num_timesteps"])
        self.observation_space: spaces.Box = actor.observation_space  # type: ignore[assignment]
        self.action_space: spaces.Box = actor.action_space  # type: ignore[assignment]
        self.skill_model = skill_model
        wrapper = payload.get("skill_wrapper") or {}
        self.skill_wrapper_kwargs: dict[str, Any] = dict(from_plain(wrapper.get("kwargs") or {}))
        run = payload.get("run") or {}
        self.env_id: str | None = run.get("env")
        self.env_kwargs: dict[str, Any] = dict(from_plain(run.get("env_kwargs") or {}))
        self.source: dict[str, Any] = dict(payload.get("source") or {})

    @classmethod
    def from_payload(cls, payload: Mapping[str, Any], device: th.device | str = "cpu") -> InferencePolicy:
        """Rebuild from an export's payload (KeyError / TypeError / RuntimeError for a damaged one)."""
        from stable_baselines3.common.utils import get_device

        if (
            payload["family"] not in {spec.load_family for spec in METHODS.values()}
            or payload["actor"]["kind"] not in ACTOR_KINDS
        ):
            raise KeyError(f"family {payload['family']!r}")
        obs_space, act_space = space_from_data(payload["observation_space"]), space_from_data(payload["action_space"])
        skill_model = None
        if payload["family"] == SKILL_LOAD_FAMILY:
            skill_model = _build_skill_model(payload["skill_model"])
            if int(payload["skill_wrapper"]["horizon"]) != skill_model.horizon:
                raise KeyError("skill_wrapper.horizon")
        actor = build_actor(payload["actor"], obs_space, act_space, skill_model)
        return cls(actor.to(get_device(device)), payload, skill_model)

    @classmethod
    def load(cls, path: str | os.PathLike, device: th.device | str = "cpu") -> InferencePolicy:
        """Load an export written by :func:`export_policy` (one-line HeliosError for a missing, damaged or foreign file)."""
        payload = read_export(path)
        try:
            return cls.from_payload(payload, device)
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, ImportError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise HeliosError(f"{str(Path(path))!r} is a damaged inference export ({type(exc).__name__}: {reason[:200]}); "
                              "export the zip again") from None  # fmt: skip

    @property
    def device(self) -> th.device:
        """The torch device the actor runs on."""
        return self.actor.device

    @property
    def policy(self) -> BasePolicy:
        """The actor: an SB3 ``BasePolicy`` whose ``predict`` is the full policy's."""
        return self.actor

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict``: the action(s) for ``observation`` (one or a batch), and ``state`` (None: no recurrence)."""
        return self.actor.predict(observation, state, episode_start, deterministic)

    def wrap_env(self, env: Any, **overrides: Any) -> Any:
        """Wrap ``env`` in the SkillActionWrapper the model was trained with (a copy of its skill model); skill methods only."""
        from sb3_helios.envs.skill_wrapper import SkillActionWrapper

        if self.skill_model is None:
            raise HeliosError(f"a {self.family} policy acts on the raw env: it has no skill wrapper")
        return SkillActionWrapper(env, copy.deepcopy(self.skill_model).cpu(), **{**self.skill_wrapper_kwargs, **overrides})

    def __repr__(self) -> str:
        return f"InferencePolicy(method={self.method!r}, family={self.family!r}, num_timesteps={self.num_timesteps})"


# --------------------------------------------------------------------------- evaluation hooks
def export_family(path: str | os.PathLike) -> str:
    """The load family an export records (``'helios'``, ``'flat_prior'`` or ``'sac'``)."""
    return str(read_export(path)["family"])


def load_export(path: str | os.PathLike, algo: str = "auto", device: str = "cpu") -> tuple[InferencePolicy, str]:
    """Load an export for evaluation: ``(policy, family)``; an ``algo`` of another load family is refused in one line."""
    family = export_family(path)
    if algo != "auto" and METHODS[algo].load_family != family:
        choices = "/".join(name for name, spec in METHODS.items() if spec.load_family == family)
        raise HeliosError(f"{str(path)!r} is an export of {LOAD_FAMILIES.get(family, f'a {family}')} model; "
                          f"it cannot be used as --algo {algo} (use --algo {choices})")  # fmt: skip
    return InferencePolicy.load(path, device=device), family


def check_export_spaces(
    path: str | os.PathLike, obs_shape: tuple[int, ...], action_shape: tuple[int, ...], env_id: str
) -> None:
    """Refuse an export of another env (as :func:`~sb3_helios.training.zips.check_zip_spaces` does for a zip)."""
    payload = read_export(path)
    skill = payload["family"] == SKILL_LOAD_FAMILY
    ours = tuple(payload["observation_space"]["low"].shape), tuple(payload["action_space"]["low"].shape)
    if ours[0] == tuple(obs_shape) and (skill or ours[1] == tuple(action_shape)):
        return
    theirs = f"observations of shape {ours[0]}" + ("" if skill else f" and actions of shape {ours[1]}")
    env = f"{tuple(obs_shape)}" + ("" if skill else f" and {tuple(action_shape)}")
    raise HeliosError(f"inference export {str(path)!r} was trained on {theirs}, but {env_id} has {env} (an export of "
                      f"another env); pass one trained on {env_id}")  # fmt: skip
