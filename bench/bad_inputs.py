"""Every bad input tried on the CLI and its one-line message: writes docs/bad_inputs.md.

Each case runs ``python -m sb3_helios.cli ...`` in a subprocess, in a scratch folder with tiny
artifacts made here (a skill model, a flat prior, a 60-step trained zip, a small Minari dataset,
and damaged copies of them), and records the exit code and the last line of stderr. The table is
the tool's actual output, so rerun this after changing a message:

    python bench/bad_inputs.py            # ~3 min on 2 CPU cores
    python bench/bad_inputs.py --check    # exit 1 if a case is not a one-line `error:` with exit 2
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "bad_inputs.md"
ENV = "FrankaKitchen-v1"
TINY = ["learning_starts:30", "batch_size:16", "buffer_size:2000", "policy_kwargs:dict(net_arch=[32, 32])"]
TINY_PRETRAIN = """\
data: {obs_dim: 6, action_dim: 2}
net: {hidden_size: 16, latent_dim: 2, horizon: 5, prior_layers: 1, decoder_layers: 1}
optim: {batch_size: 16, epochs: 1, steps_per_epoch: 3}
dpm: {enabled: false}
plots: {enabled: false}
"""


def cli(args: list[str], cwd: Path, env: dict[str, str]) -> tuple[int, list[str]]:
    proc = subprocess.run([sys.executable, "-m", "sb3_helios.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    return proc.returncode, [line for line in proc.stderr.splitlines() if line.strip()]


def make_fixtures(work: Path, env: dict[str, str]) -> dict[str, Path]:
    """Tiny artifacts, good and damaged, in ``work``."""
    import torch

    from sb3_helios.baselines import FlatActionPrior
    from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig

    torch.manual_seed(0)
    f: dict[str, Path] = {}
    f["prior"] = SkillModel(59, 9, SkillNetConfig(hidden_size=16, latent_dim=4, horizon=3, decoder_layers=1,
                                                  prior_layers=1)).save(work / "skill_model.pt")  # fmt: skip
    f["flat"] = FlatActionPrior(59, 9, hidden_size=16, n_hidden=1).save(work / "flat_prior.pt")
    f["file"] = work / "a_file"
    f["file"].write_text("a file, not a folder")
    f["not_a_model"] = work / "notes.pt"
    f["not_a_model"].write_text("hello")
    f["config"] = work / "tiny.yml"
    f["config"].write_text(TINY_PRETRAIN)
    f["config_clip"] = work / "tiny_clip.yml"  # a negative clip norm: torch would flip the gradient, silently
    f["config_clip"].write_text(TINY_PRETRAIN.replace("steps_per_epoch: 3}", "steps_per_epoch: 3, grad_clip_norm: -1}"))
    f["config_cell"] = work / "tiny_cell.yml"
    f["config_cell"].write_text(TINY_PRETRAIN.replace("decoder_layers: 1}", "decoder_layers: 1, encoder_cell: lstmx}"))
    f["ro"] = Path("/sys/sb3_helios_bad_inputs") if os.geteuid() == 0 else _read_only(work)
    # A trained run with checkpoints and its replay buffer.
    rc, err = cli(["train", "--algo", "helios", "--prior", str(f["prior"]), "-n", "60", "-f", str(work / "logs"), "--seed",
                   "0", "--verbose", "0", "--eval-freq", "0", "--save-freq", "30", "--save-replay-buffer", "--env-kwargs",
                   "max_episode_steps:30", "-params", *TINY], work, env)  # fmt: skip
    assert rc == 0, err
    run = work / "logs" / "helios" / f"{ENV}_1"
    f["zip"] = run / f"{ENV}.zip"
    f["overwritten_zip"] = work / "overwritten.zip"
    data = bytearray(f["zip"].read_bytes())
    middle = len(data) // 2
    data[middle : middle + 16] = bytes(b ^ 0xFF for b in data[middle : middle + 16])
    f["overwritten_zip"].write_bytes(bytes(data))
    f["truncated_zip"] = work / "truncated.zip"
    f["truncated_zip"].write_bytes(f["zip"].read_bytes()[: len(data) // 2])
    # The same run with a truncated replay buffer (for --resume).
    shutil.copytree(work / "logs", work / "logs_buffer")
    for buffer in (work / "logs_buffer" / "helios" / f"{ENV}_1").glob("*.pkl"):  # the checkpoint's and the final one
        buffer.write_bytes(buffer.read_bytes()[: buffer.stat().st_size // 2])
    f["logs_buffer"] = work / "logs_buffer"
    # A small Minari dataset, and a copy with its HDF5 file cut in half.
    f["dataset"] = _dataset(work / "minari", env)
    f["truncated_dataset"] = work / "truncated_dataset"
    shutil.copytree(f["dataset"], f["truncated_dataset"])
    (h5,) = f["truncated_dataset"].rglob("*.hdf5")
    h5.write_bytes(h5.read_bytes()[: h5.stat().st_size // 2])
    # A finished pretraining run (for --resume), and a plain SB3 zip of another env.
    f["pretrained"] = work / "pretrained"
    rc, err = cli(["pretrain", "--dataset", str(f["dataset"]), "--config", str(f["config"]), "--out", str(f["pretrained"]),
                   "--no-progress"], work, env)  # fmt: skip
    assert rc == 0, err
    f["pendulum_zip"] = _pendulum_zip(work)
    _damaged_content(work, f, env)
    return f


def _damaged_content(work: Path, f: dict[str, Path], env: dict[str, str]) -> None:
    """Artifacts with 8 bytes overwritten in their middle: torch files (zip CRCs), a dataset with checksums, one without."""
    from sb3_helios.data.minari_data import write_checksums

    for name in ("prior", "flat"):
        f[f"damaged_{name}"] = work / f"damaged_{f[name].name}"
        shutil.copy(f[name], f[f"damaged_{name}"])
        _overwrite_middle(f[f"damaged_{name}"])
    f["damaged_checkpoint"] = work / "damaged_checkpoint"
    rc, err = cli(["pretrain", "--dataset", str(f["dataset"]), "--config", str(f["config"]), "--out",
                   str(f["damaged_checkpoint"]), "--no-progress"], work, env)  # fmt: skip
    assert rc == 0, err
    _overwrite_middle(f["damaged_checkpoint"] / "checkpoint.pt")
    f["damaged_collected"] = work / "damaged_collected"  # with checksums, as `helios-sb3 collect` writes them
    shutil.copytree(f["dataset"], f["damaged_collected"])
    write_checksums(f["damaged_collected"])
    _overwrite_middle(f["damaged_collected"] / "data" / "main_data.hdf5")
    f["absurd_dataset"] = work / "absurd_dataset"  # without checksums (as D4RL's): what it holds is checked
    shutil.copytree(f["dataset"], f["absurd_dataset"])
    _overwrite_value(f["absurd_dataset"] / "data" / "main_data.hdf5", "episode_1/observations", 2.5e29)


def _overwrite_middle(path: Path, count: int = 8) -> None:
    """Flip ``count`` bytes in the middle of ``path`` (a bad sector, a faulty copy)."""
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + count] = bytes(b ^ 0xFF for b in data[middle : middle + count])
    path.write_bytes(bytes(data))


def _overwrite_value(h5: Path, name: str, value: float) -> None:
    """Overwrite the 8 bytes in the middle of the HDF5 dataset ``name``'s first chunk with copies of ``value``."""
    import h5py

    with h5py.File(h5, "r") as file:
        dtype = file[name].dtype
        chunk = file[name].id.get_chunk_info(0)
    with open(h5, "r+b") as handle:
        handle.seek(chunk.byte_offset + chunk.size // 16 * 8)
        handle.write(np.full(8 // dtype.itemsize, value, dtype).tobytes())


def _pendulum_zip(work: Path) -> Path:
    """A plain SB3 SAC zip of Pendulum-v1 (3-D observations, 1-D actions), trained for a few steps."""
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", "Pendulum-v1", learning_starts=10, batch_size=16, buffer_size=100,
                policy_kwargs={"net_arch": [8]}, seed=0)  # fmt: skip
    model.learn(20)
    model.save(work / "pendulum_sac.zip")
    return work / "pendulum_sac.zip"


def _read_only(work: Path) -> Path:
    folder = work / "read_only"
    folder.mkdir()
    folder.chmod(0o555)
    return folder / "out"


def _dataset(root: Path, env: dict[str, str]) -> Path:
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    rng = np.random.default_rng(0)
    buffers = []
    for i in range(4):
        steps = 30
        buffers.append(EpisodeBuffer(
            id=i, observations=rng.normal(size=(steps + 1, 6)).astype(np.float32),
            actions=rng.uniform(-1, 1, (steps, 2)).astype(np.float32), rewards=[0.0] * steps,
            terminations=[False] * steps, truncations=[False] * (steps - 1) + [True],
        ))  # fmt: skip
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # minari's notes on missing authors, links, ...
            minari.create_dataset_from_buffers(
                "bad/inputs-v0", buffers, algorithm_name="bad_inputs",
                observation_space=gym.spaces.Box(-np.inf, np.inf, (6,), np.float32),
                action_space=gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
            )  # fmt: skip
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old
    return root / "bad" / "inputs-v0"


def cases(work: Path, f: dict[str, Path]) -> list[tuple[str, str, list[str]]]:
    """(command, bad input, argv) of every case."""
    logs = str(work / "new_logs")
    train = ["train", "--algo", "sac", "-n", "60", "-f", logs, "--verbose", "0", "--env-kwargs", "max_episode_steps:30"]
    helios = ["train", "--algo", "helios", "-n", "60", "-f", logs, "--verbose", "0"]
    pre = ["pretrain", "--dataset", str(f["dataset"]), "--config", str(f["config"]), "--no-progress"]
    bench = ["bench", "--out", str(work / "bench"), "--methods", "sac", "-n", "100"]
    ev = ["evaluate", str(f["zip"]), "--episodes", "1"]
    resume = ["train", "--algo", "helios", "--resume", "--verbose", "0"]
    flat = ["train", "--algo", "flat_prior", "-n", "60", "-f", logs, "--verbose", "0"]
    bc = ["train", "--algo", "bc", "-n", "60", "-f", logs, "--verbose", "0"]
    damaged_data = ["pretrain", "--config", str(f["config"]), "--out", str(work / "p9"), "--no-progress", "--dataset"]
    with_missing = ["--dataset", str(f["dataset"]), str(work / "missing")]  # a list with a missing member
    return [
        ("train", "negative seed", train + ["--seed", "-1"]),
        ("train", "unknown --device", train + ["--device", "gpu"]),
        ("train", "--device cuda without a GPU", train + ["--device", "cuda"]),
        ("train", "unknown --env-kwargs key", train + ["--env-kwargs", "episode_steps:30"]),
        ("train", "--env-kwargs value of the wrong type", train + ["--env-kwargs", "terminate_on_tasks_completed:yes"]),
        ("train", "learning_rate:-1", train + ["-params", "learning_rate:-1"]),
        ("train", "batch_size:abc", train + ["-params", "batch_size:abc"]),
        ("train", "gamma:1.5", train + ["-params", "gamma:1.5"]),
        ("train", "buffer_size:0", train + ["-params", "buffer_size:0"]),
        ("train", "tau:0", train + ["-params", "tau:0"]),
        ("train", "train_freq:0", train + ["-params", "train_freq:0"]),
        ("train", "unknown hyperparameter", train + ["-params", "batchsize:8"]),
        ("train", "negative --eval-freq", train + ["--eval-freq", "-5"]),
        ("train", "negative --save-freq", train + ["--save-freq", "-30"]),
        ("train", "-f is a file", train[:5] + ["-f", str(f["file"])] + train[7:]),
        ("train", "-f in a read-only place", train[:5] + ["-f", str(f["ro"])] + train[7:]),
        ("train", "unknown --algo", ["train", "--algo", "ppo", "-f", logs]),
        ("train", "skill method without --prior", helios),
        ("train", "--prior not a skill model", helios + ["--prior", str(f["not_a_model"])]),
        ("train", "a flat prior as --prior of helios", helios + ["--prior", str(f["flat"])]),
        ("train", "-i with a few bytes overwritten", helios + ["-i", str(f["overwritten_zip"])]),
        ("train", "-i truncated", helios + ["-i", str(f["truncated_zip"])]),
        ("train", "-i not a zip", helios + ["-i", str(f["not_a_model"])]),
        ("train", "--prior with a few bytes overwritten", helios + ["--prior", str(f["damaged_prior"])]),
        ("train", "flat_prior --prior with a few bytes overwritten", flat + ["--prior", str(f["damaged_flat"])]),
        ("train", "bc on a truncated dataset .hdf5", bc + ["--dataset", str(f["truncated_dataset"])]),
        ("train", "bc on a collected dataset with a few bytes overwritten", bc + ["--dataset", str(f["damaged_collected"])]),
        ("train", "bc on a dataset with an absurd observation", bc + ["--dataset", str(f["absurd_dataset"])]),
        ("train", "--resume with a truncated replay_buffer.pkl", resume + ["-f", str(f["logs_buffer"]), "-n", "90"]),
        ("train", "--resume with another --seed", resume + ["-f", str(work / "logs"), "-n", "90", "--seed", "7"]),
        ("train", "--resume with other -params", resume + ["-f", str(work / "logs"), "-n", "90", "-params", "batch_size:64"]),
        ("train", "--resume of a finished run", resume + ["-f", str(work / "logs")]),
        ("train", "--resume without a run", resume + ["-f", logs]),
        ("train", "--num-threads 0", train + ["--num-threads", "0"]),
        ("train", "--verbose 5", train + ["--verbose", "5"]),
        ("train", "bc with a missing dataset in a --dataset list", train[:2] + ["bc"] + train[3:] + with_missing),
        ("pretrain", "negative seed", pre + ["--out", str(work / "p1"), "--seed", "-1"]),
        ("pretrain", "unknown --device", pre + ["--out", str(work / "p2"), "--device", "gpu"]),
        ("pretrain", "--device cuda without a GPU", pre + ["--out", str(work / "p3"), "--device", "cuda"]),
        ("pretrain", "--out is a file", pre + ["--out", str(f["file"])]),
        ("pretrain", "--out in a read-only place", pre + ["--out", str(f["ro"])]),
        (
            "pretrain",
            "truncated dataset .hdf5",
            [
                "pretrain",
                "--dataset",
                str(f["truncated_dataset"]),
                "--config",
                str(f["config"]),
                "--out",
                str(work / "p4"),
                "--no-progress",
            ],
        ),  # fmt: skip
        ("pretrain", "--resume without a run", ["pretrain", "--out", str(work / "p5"), "--resume"]),
        ("pretrain", "--resume and --force", ["pretrain", "--out", str(work / "p6"), "--resume", "--force"]),
        (
            "pretrain",
            "--resume with a few bytes of checkpoint.pt overwritten",
            ["pretrain", "--out", str(f["damaged_checkpoint"]), "--resume", "--epochs", "2", "--no-progress"],
        ),  # fmt: skip
        ("pretrain", "a collected dataset with a few bytes overwritten", damaged_data + [str(f["damaged_collected"])]),
        ("pretrain", "a dataset with an absurd observation", damaged_data + [str(f["absurd_dataset"])]),
        (
            "pretrain",
            "--config flat_prior on a truncated dataset .hdf5",
            ["pretrain", "--config", "flat_prior", "--out", str(work / "p10"), "--dataset", str(f["truncated_dataset"])],
        ),  # fmt: skip
        ("pretrain", "--threads 0", pre + ["--out", str(work / "p7"), "--threads", "0"]),
        ("pretrain", "optim.grad_clip_norm: -1", [*pre[:4], str(f["config_clip"]), *pre[5:], "--out", str(work / "p11")]),
        ("pretrain", "net.encoder_cell: lstmx", [*pre[:4], str(f["config_cell"]), *pre[5:], "--out", str(work / "p12")]),
        ("pretrain", "--config a directory", [*pre[:4], str(work), *pre[5:], "--out", str(work / "p13")]),
        ("pretrain", "a missing dataset in a --dataset list", pre[:1] + with_missing + pre[3:] + ["--out", str(work / "p8")]),
        ("pretrain", "--resume of a finished run", ["pretrain", "--out", str(f["pretrained"]), "--resume", "--no-progress"]),
        ("evaluate", "negative seed", ev + ["--seed", "-2"]),
        ("evaluate", "unknown --device", ev + ["--device", "tpu"]),
        ("evaluate", "unknown --env-kwargs key", ev + ["--env-kwargs", "foo:1"]),
        ("evaluate", "model zip with a few bytes overwritten", ["evaluate", str(f["overwritten_zip"]), "--episodes", "1"]),
        ("evaluate", "truncated model zip", ["evaluate", str(f["truncated_zip"]), "--episodes", "1"]),
        ("evaluate", "--json is a folder", ev + ["--json", str(work)]),
        ("evaluate", "--json in a read-only place", ev + ["--json", str(f["ro"] / "e.json")]),
        ("evaluate", "--episodes 0 without --video", ["evaluate", str(f["zip"]), "--episodes", "0"]),
        ("evaluate", "--num-threads 0", ev + ["--num-threads", "0"]),
        ("evaluate", "an SB3 zip of another env (Pendulum-v1)", ["evaluate", str(f["pendulum_zip"]), "--episodes", "1"]),
        ("bench", "negative seed", bench + ["--seeds", "-1"]),
        ("bench", "unknown --device", bench + ["--device", "gpu"]),
        ("bench", "unknown --env-kwargs key", bench + ["--env-kwargs", "foo:1"]),
        ("bench", "-params gamma:2", bench + ["-params", "gamma:2"]),
        ("bench", "--out is a file", ["bench", "--out", str(f["file"]), "--methods", "sac", "-n", "100"]),
        ("bench", "--out in a read-only place", ["bench", "--out", str(f["ro"]), "--methods", "sac", "-n", "100"]),
        (
            "bench",
            "--prior-helios not a prior",
            ["bench", "--out", str(work / "b2"), "--methods", "helios", "-n", "100", "--prior-helios", str(f["not_a_model"])],
        ),  # fmt: skip
        (
            "bench",
            "a flat prior as --prior-helios",
            ["bench", "--out", str(work / "b3"), "--methods", "helios", "-n", "100", "--prior-helios", str(f["flat"])],
        ),  # fmt: skip
        (
            "bench",
            "a prior without DPM as --prior-helios",
            ["bench", "--out", str(work / "b4"), "--methods", "helios", "-n", "100", "--prior-helios", str(f["prior"])],
        ),  # fmt: skip
        (
            "bench",
            "a skill model as --prior-flat",
            ["bench", "--out", str(work / "b5"), "--methods", "flat_prior", "-n", "100", "--prior-flat", str(f["prior"])],
        ),  # fmt: skip
        (
            "bench",
            "unknown --pretrain-params key",
            ["bench", "--out", str(work / "b6"), "--methods", "spirl", "-n", "100", "--pretrain-params", "optim.batchsize:8"],
        ),  # fmt: skip
        ("bench", "unknown --backend", bench + ["--backend", "dask"]),
        ("bench", "a --ray-* option with --backend local", bench + ["--ray-address", "auto"]),
        ("bench", "--ray-num-cpus 0", bench + ["--backend", "ray", "--ray-num-cpus", "0"]),
        ("bench", "--backend slurm without Slurm", bench + ["--backend", "slurm"]),
        (
            "bench",
            "an unknown --slurm-params key",
            bench + ["--backend", "slurm", "--slurm-cluster", "local", "--slurm-params", "qos_level:high"],
        ),  # fmt: skip
        ("bench", "--num-threads 0", bench + ["--num-threads", "0"]),
        ("bench", "--verbose 5", bench + ["--verbose", "5"]),
        ("bench", "negative --checkpoint-freq", bench + ["--checkpoint-freq", "-5"]),
        (
            "bench",
            "bc with a missing dataset in a --dataset list",
            ["bench", "--out", str(work / "b7"), "--methods", "bc", "-n", "100", *with_missing],
        ),  # fmt: skip
        ("bench", "--seeds beyond 2**32 - 1", bench + ["--seeds", "99999999999"]),
        (
            "bench",
            "an env with discrete actions",
            ["bench", "--out", str(work / "b8"), "--env", "CartPole-v1", "--methods", "sac", "-n", "100"],
        ),  # fmt: skip
        (
            "bench",
            "a maze map without a goal cell",
            [
                "bench",
                "--out",
                str(work / "b9"),
                "--env",
                "PointMaze_Large-v3",
                "--methods",
                "sac",
                "-n",
                "100",
                "--env-kwargs",
                "maze_map:[[1]]",
            ],
        ),  # fmt: skip
        ("bench", "--report-only of a folder no bench wrote", ["bench", "--out", str(work / "b10"), "--report-only"]),
        (
            "train",
            "bc_epochs:0",
            [
                "train",
                "--algo",
                "bc",
                "--dataset",
                str(f["dataset"]),
                "-n",
                "100",
                "-f",
                str(work / "logs_bc0"),
                "-params",
                "bc_epochs:0",
            ],
        ),  # fmt: skip
        ("collect", "negative seed", ["collect", "--out", str(work / "c1"), "--seed", "-1"]),
        (
            "collect",
            "PointMaze data under the kitchen's data id",
            ["collect", "--env", "PointMaze_Large-v3", "--out", "helios/kitchen-scripted-v2", "--episodes", "1"],
        ),  # fmt: skip
        (
            "collect",
            "a kitchen flag for PointMaze",
            ["collect", "--env", "PointMaze_Large-v3", "--out", str(work / "c2"), "--profile", "v2"],
        ),  # fmt: skip
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(DOC), help=f"the table (default {DOC.relative_to(ROOT)})")
    parser.add_argument("--check", action="store_true", help="exit 1 unless every case is a one-line error with exit 2")
    args = parser.parse_args()
    env = dict(os.environ, CUDA_VISIBLE_DEVICES="")  # "--device cuda without a GPU" on any machine
    rows, bad = [], []
    with tempfile.TemporaryDirectory(prefix="sb3_helios_bad_inputs_") as scratch:
        work = Path(scratch)
        fixtures = make_fixtures(work, env)
        for command, what, argv in cases(work, fixtures):
            rc, err = cli(argv, work, env)
            message = err[-1] if err else "(nothing on stderr)"
            ok = rc == 2 and len(err) == 1 and message.startswith("error: ")
            if not ok:
                bad.append(f"{command}: {what}: exit {rc}, {len(err)} stderr line(s)")
            shown = message.replace(scratch, "…").replace("|", "\\|")
            rows.append(f"| `{command}` | {what} | {rc} | {'' if ok else '**not one line** '}`{shown}` |")
            print(f"{command:9s} {what:45s} {rc}  {shown[:120]}", flush=True)
    text = "\n".join([
        "# Bad input and its one-line message",
        "",
        "Every case below was run through the CLI by `bench/bad_inputs.py` (which wrote this table; rerun it",
        "after changing a message). Each is refused before any work starts and before any run folder is made,",
        "with exit code 2 and one line on stderr. `…` stands for the script's scratch folder.",
        "",
        "| command | bad input | exit | message |",
        "|---|---|---|---|",
        *rows,
        "",
    ])  # fmt: skip
    Path(args.out).write_text(text)
    print(f"{len(rows)} cases, {len(bad)} not a one-line error: {args.out}")
    for line in bad:
        print(f"  {line}")
    return 1 if (args.check and bad) else 0


if __name__ == "__main__":
    sys.exit(main())
