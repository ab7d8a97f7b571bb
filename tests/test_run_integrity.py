"""A run folder's integrity: the final save on the run's grid, replay buffers at their fill, one writer per folder, env steps after a resume."""

from __future__ import annotations

import io
import pickle
import signal
import socket
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_helios.cli import main
from sb3_helios.common.io import LOCK_NAME
from sb3_helios.helios_sac import SkillReplayBuffer, save_replay_buffer_at_fill
from sb3_helios.skills.skill_model import SkillModel, SkillNetConfig
from sb3_helios.train import zip_data, zip_problem

ENV = "FrankaKitchen-v1"
EPISODE = 30  # env steps per episode (max_episode_steps), a multiple of the horizon, 3
# Tiny networks and buffers so a run takes seconds (tests/test_train_cli.py's settings).
TINY = ["learning_starts:30", "batch_size:16", "buffer_size:2000", "policy_kwargs:dict(net_arch=[32, 32])"]


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def prior(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("prior") / "sm.pt"
    SkillModel(59, 9, SkillNetConfig(hidden_size=16, latent_dim=4, horizon=3, decoder_layers=1, prior_layers=1)).save(path)
    return path


def train_args(algo: str, logs: Path, prior: Path | None, n: int, *extra: str) -> list[str]:
    args = ["train", "--algo", algo, "-n", str(n), "-f", str(logs), "--seed", "0", "--verbose", "0", "--eval-freq", "60",
            "--eval-episodes", "1", "--env-kwargs", f"max_episode_steps:{EPISODE}", "-params", *TINY]  # fmt: skip
    return args + (["--prior", str(prior)] if prior is not None else []) + list(extra)


def resume_args(algo: str, logs: Path, *extra: str) -> list[str]:
    return ["train", "--algo", algo, "-f", str(logs), "--resume", "--verbose", "0", *extra]


def policy_weights(path: Path) -> dict[str, torch.Tensor]:
    with zipfile.ZipFile(path) as archive:
        return torch.load(io.BytesIO(archive.read("policy.pth")), map_location="cpu", weights_only=True)


def same_weights(a: Path, b: Path) -> bool:
    wa, wb = policy_weights(a), policy_weights(b)
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def overwrite_middle(path: Path, count: int = 16) -> None:
    """Flip ``count`` bytes in the middle of ``path``: a zip that still opens, but fails its CRC check."""
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + count] = bytes(b ^ 0xFF for b in data[middle : middle + count])
    path.write_bytes(bytes(data))


def lose_final_save(run: Path, how: str) -> None:
    """A run's final zip as a kill after its last checkpoint leaves it (none, nor its buffer), or damaged."""
    if how == "deleted":
        (run / f"{ENV}.zip").unlink()
        (run / "replay_buffer.pkl").unlink(missing_ok=True)
    else:
        overwrite_middle(run / f"{ENV}.zip")
        assert zip_problem(run / f"{ENV}.zip") is not None


# --------------------------------------------------------------------------- the final save is part of the grid
@pytest.mark.parametrize("how", ["deleted", "damaged"])
def test_a_run_without_its_final_save_finishes_on_resume_from_its_checkpoint(tmp_path: Path, prior: Path, how: str,
                                                                            capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    from sb3_helios.helios_sac import HeliosSAC

    assert main(train_args("helios", tmp_path, prior, 60, "--save-freq", "30", "--save-replay-buffer")) == 0
    run = tmp_path / "helios" / f"{ENV}_1"
    checkpoint = run / "rl_model_20_steps.zip"  # 60 env steps = 20 skills: the budget
    with np.load(run / "evaluations.npz") as evals:
        points = list(evals["timesteps"])
    lose_final_save(run, how)
    capsys.readouterr()

    assert main(resume_args("helios", tmp_path)) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [] if how == "deleted" else (len(err) == 1 and err[0].startswith("warning: skipping damaged snapshot"))
    # The end of the run, made from the checkpoint at the budget without training more.
    final = run / f"{ENV}.zip"
    assert zip_problem(final) is None and zip_data(final)["num_timesteps"] == 20
    assert same_weights(final, checkpoint)
    saved, made = HeliosSAC.load(checkpoint, device="cpu"), HeliosSAC.load(final, device="cpu")
    assert (made._n_updates, made.learning_starts, made.num_env_steps) == (saved._n_updates, saved.learning_starts, 60)
    made.load_replay_buffer(run / "replay_buffer.pkl")  # and its replay buffer, as the end of a run saves it
    assert made.replay_buffer.size() == 19  # the checkpoint's (SB3 stores a step's transition after its callbacks)
    with np.load(run / "evaluations.npz") as evals:
        assert list(evals["timesteps"]) == points  # nothing evaluated twice
    assert not (run / LOCK_NAME).exists()
    # Now it is complete: a further --resume says so (and, refused, leaves no lock behind).
    assert main(resume_args("helios", tmp_path)) == 2
    assert "is already at 20 of 20 agent steps" in capsys.readouterr().err
    assert not (run / LOCK_NAME).exists()


@pytest.mark.parametrize("how", ["deleted", "damaged"])
def test_the_bench_finishes_a_run_without_its_final_save(tmp_path: Path, how: str) -> None:
    from sb3_helios.benchmark import RunSpec, read_rows, run_state
    from sb3_helios.benchmark.jobs import execute_run

    kitchen = {"max_episode_steps": EPISODE}
    spec = RunSpec("sac", 0, 60, str(tmp_path / "seed_0"), str(tmp_path / "sac_seed0.log"), None, None,
                   {"learning_starts": 20, "batch_size": 16, "buffer_size": 2000, "policy_kwargs": "dict(net_arch=[32, 32])"},
                   kitchen, kitchen, 30, 1, 30, True, False, True, "cpu", 1, 0)  # fmt: skip
    assert execute_run(spec).status == "trained"
    run, rows = spec.run_dir, read_rows(spec.csv_path)
    assert run_state(spec) == "done"
    lose_final_save(run, how)
    assert run_state(spec) == "resume"  # (a damaged final zip was taken for a finished run: its data record reads)

    outcome = execute_run(spec)
    assert outcome.status == "resumed", outcome
    assert run_state(spec) == "done"
    assert zip_data(run / f"{ENV}.zip")["num_timesteps"] == 60 and same_weights(
        run / f"{ENV}.zip", run / "rl_model_60_steps.zip"
    )
    assert read_rows(spec.csv_path) == rows  # the curve, budget point included, as it was


# --------------------------------------------------------------------------- replay buffers at their fill
BUFFERS = {  # kind -> steps added to its 1000 rows (of 2 envs but for "one env"): "wrapped" ones go round
    "plain": 40, "one env": 80, "memory-optimized": 40, "memory-optimized, wrapped": 1200, "dict": 40, "dict, wrapped": 1200,
    "skill": 40, "skill, wrapped": 1370, "her": 40, "her, wrapped": 1200, "wrapped": 1200, "wrapped, to its last row": 1000,
    "empty": 0,
}  # fmt: skip


def _buffer(kind: str) -> ReplayBuffer:
    box, action = spaces.Box(-1, 1, (5,)), spaces.Box(-1, 1, (2,))
    if kind.startswith("dict"):
        space = spaces.Dict(
            {"a": box, "b": spaces.Box(0, 3, (3,), np.uint8)}
        )  # (4 values: some episodes end on the next one's reset)
        return DictReplayBuffer(2000, space, action, "cpu", n_envs=2)
    if kind.startswith("skill"):
        return SkillReplayBuffer(2000, box, action, "cpu", n_envs=2, gamma=0.9)
    if kind.startswith("her"):
        env = DummyVecEnv([lambda: BitFlippingEnv(n_bits=4, continuous=True)] * 2)
        return HerReplayBuffer(2000, env.observation_space, env.action_space, env, "cpu", n_envs=2)
    memory = kind.startswith("memory-optimized")
    return ReplayBuffer(1000 if kind == "one env" else 2000, box, action, "cpu", n_envs=1 if kind == "one env" else 2,
                        optimize_memory_usage=memory, handle_timeout_termination=not memory)  # fmt: skip


def _fill(buffer: ReplayBuffer, steps: int, rng: np.random.Generator, lengths: tuple[int, int] = (3, 12)) -> None:
    """``steps`` steps of episodes ``lengths`` long in each env: a next observation is the one the step after starts
    from, but where an episode ends (terminated or truncated; the next one starts from a reset)."""
    space, n = buffer.observation_space, buffer.n_envs

    def draw() -> Any:
        if isinstance(space, spaces.Dict):
            return {k: rng.integers(0, 4, (n, *s.shape)).astype(s.dtype) for k, s in space.spaces.items()}
        return rng.standard_normal((n, *space.shape)).astype(space.dtype)

    obs, left = draw(), rng.integers(*lengths, size=n)
    for _ in range(steps):
        next_obs, left = draw(), left - 1
        ends = left == 0
        truncated = ends & (rng.random(n) < 0.5)
        infos = [{"skill_steps": int(rng.integers(1, 4)), "TimeLimit.truncated": bool(t)} for t in truncated]
        actions = rng.uniform(-1, 1, (n, *buffer.action_space.shape))
        buffer.add(obs, next_obs, actions, rng.random(n), ends & ~truncated, infos)
        reset, obs = draw(), next_obs  # (add copies what it stores)
        for part, fresh in zip(obs.values(), reset.values()) if isinstance(obs, dict) else [(obs, reset)]:
            part[ends] = fresh[ends]
        left[ends] = rng.integers(*lengths, size=int(ends.sum()))


def _arrays(buffer: ReplayBuffer) -> dict[str, np.ndarray]:
    found = {}
    for key, value in vars(buffer).items():
        for name, array in value.items() if isinstance(value, dict) else [(key, value)]:
            if isinstance(array, np.ndarray):
                found[f"{key}.{name}"] = array
    return found


def _assert_same_buffer(got: ReplayBuffer, want: ReplayBuffer) -> None:
    """Same class, position and arrays (every row of its capacity, the empty ones too, bit for bit), same samples."""
    assert type(got) is type(want) and (got.pos, got.full, got.buffer_size) == (want.pos, want.full, want.buffer_size)
    arrays, kept = _arrays(got), _arrays(want)
    assert arrays.keys() == kept.keys()
    for key in kept:
        assert arrays[key].shape == kept[key].shape and arrays[key].dtype == kept[key].dtype, key
        bits = (lambda a: a) if kept[key].dtype.hasobject else (lambda a: a.view(np.uint8))  # (HER's infos: dicts)
        assert np.array_equal(bits(arrays[key]), bits(kept[key])), key
        assert arrays[key].flags.writeable, key
    if want.size():  # the same batches, drawn with the same seed
        batches = []
        for buffer in (want, got):
            np.random.seed(3)
            batches.append(_tensors(buffer.sample(32)))
        assert batches[0].keys() == batches[1].keys() and all(torch.equal(t, batches[1][k]) for k, t in batches[0].items())


def _tensors(batch: Any) -> dict[str, torch.Tensor]:
    """A batch's tensors by name (a dict's by name.key; discounts is None but in a SkillReplayBuffer's)."""
    found = {}
    for name, value in batch._asdict().items():
        for key, tensor in value.items() if isinstance(value, dict) else [("", value)]:
            if tensor is not None:
                found[f"{name}.{key}"] = tensor
    return found


@pytest.mark.parametrize("kind", BUFFERS)
def test_replay_buffers_are_pickled_at_their_fill_and_load_exactly_at_their_capacity(tmp_path: Path, kind: str) -> None:
    buffer = _buffer(kind)
    _fill(buffer, BUFFERS[kind], np.random.default_rng(0))
    assert buffer.full == ("wrapped" in kind) and (buffer.pos == 0) == (kind in ("wrapped, to its last row", "empty"))
    path = tmp_path / "buffer.pkl"
    save_replay_buffer_at_fill(buffer, path)
    with open(path, "rb") as handle:
        loaded = pickle.load(handle)  # what SB3's load_replay_buffer does
    if kind.startswith("her"):
        loaded.set_env(buffer.env)  # (as load_replay_buffer does)
    _assert_same_buffer(loaded, buffer)
    capacity = sum(a.nbytes for a in _arrays(buffer).values())
    # at its fill; once it has wrapped, its next observations but at episode ends left out (a third of its bytes) and packed
    assert path.stat().st_size < capacity * (0.1 if not buffer.full else 0.6 if hasattr(buffer, "next_observations") else 0.8)
    if kind.startswith("skill"):  # any pickle of a SkillReplayBuffer (HeliosSAC.save_replay_buffer's too) is at its fill
        _assert_same_buffer(pickle.loads(pickle.dumps(buffer)), buffer)


def test_a_her_buffer_with_as_many_rows_as_envs_keeps_its_episode_starts(tmp_path: Path) -> None:
    """HerReplayBuffer's _current_ep_start is (n_envs,): not a row per transition, though as long as the buffer."""
    env = DummyVecEnv([lambda: BitFlippingEnv(n_bits=4, continuous=True)] * 4)
    buffer = HerReplayBuffer(16, env.observation_space, env.action_space, env, "cpu", n_envs=4)
    assert buffer.buffer_size == buffer.n_envs == 4

    def obs() -> dict[str, np.ndarray]:
        return {key: np.stack([space.sample() for _ in range(4)]) for key, space in env.observation_space.spaces.items()}

    infos = [{"TimeLimit.truncated": False}] * 4
    buffer.add(obs(), obs(), np.zeros((4, 4)), np.zeros(4), np.array([False, False, True, False]), infos)
    assert buffer._current_ep_start.tolist() == [0, 0, 1, 0]  # env 2's next episode starts at row 1
    save_replay_buffer_at_fill(buffer, tmp_path / "buffer.pkl")
    loaded = pickle.loads((tmp_path / "buffer.pkl").read_bytes())
    loaded.set_env(env)
    np.testing.assert_array_equal(loaded._current_ep_start, buffer._current_ep_start)
    _assert_same_buffer(loaded, buffer)


def test_a_replay_buffer_keeps_only_the_next_observations_that_are_not_the_following_ones(tmp_path: Path) -> None:
    """Episodes of 20 to 60 steps: a pickle of about the buffer's observations, not twice them."""
    buffer = ReplayBuffer(4000, spaces.Box(-1, 1, (30,)), spaces.Box(-1, 1, (2,)), "cpu")
    _fill(buffer, 2000, np.random.default_rng(0), lengths=(20, 60))
    save_replay_buffer_at_fill(buffer, tmp_path / "buffer.pkl")
    at_fill = sum(a[:2001].nbytes for a in _arrays(buffer).values())  # the size of the first at-fill pickles
    assert (tmp_path / "buffer.pkl").stat().st_size < 0.6 * at_fill
    _assert_same_buffer(pickle.loads((tmp_path / "buffer.pkl").read_bytes()), buffer)


def test_replay_buffers_pickled_by_the_first_at_fill_format_still_load() -> None:
    """tests/data/at_fill_replay_buffers.pkl: buffers saved by commit 3afc32b (tests/data/make_at_fill_replay_buffers.py)."""
    with open(Path(__file__).with_name("data") / "at_fill_replay_buffers.pkl", "rb") as handle:
        saved = pickle.load(handle)
    assert list(saved) == ["plain, wrapped", "dict", "skill"]
    for kind, record in saved.items():
        assert b"restore_replay_buffer" in record["pickle"] and b"restore_packed" not in record["pickle"]
        loaded = pickle.loads(record["pickle"])
        assert (loaded.pos, loaded.full) == (record["pos"], record["full"]), kind
        arrays = _arrays(loaded)
        assert arrays.keys() == record["arrays"].keys(), kind
        for key, array in record["arrays"].items():
            assert arrays[key].dtype == array.dtype and np.array_equal(arrays[key], array), (kind, key)
        loaded.sample(4)


@pytest.mark.filterwarnings("ignore::UserWarning")  # (gymnasium's checker on the kitchen's observations)
def test_a_model_resumed_with_its_replay_buffer_continues_exactly(tmp_path: Path) -> None:
    """The snapshot of a model and its buffer, loaded, takes the same next updates and actions as the model kept in memory."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure

    from sb3_helios.envs.kitchen import make_kitchen_env
    from sb3_helios.train import atomic_save_replay_buffer, load_replay_buffer_checked

    model = SAC("MlpPolicy", make_kitchen_env(max_episode_steps=EPISODE), buffer_size=100_000, learning_starts=20,
                batch_size=16, policy_kwargs=dict(net_arch=[32, 32]), seed=0)  # fmt: skip
    model.learn(50)
    model.save(tmp_path / "model.zip")
    atomic_save_replay_buffer(model, tmp_path / "buffer.pkl")
    capacity = sum(a.nbytes for a in _arrays(model.replay_buffer).values())  # ~52 MB, of which 50 rows are filled
    assert (tmp_path / "buffer.pkl").stat().st_size < capacity / 1000
    resumed = SAC.load(tmp_path / "model.zip", env=make_kitchen_env(max_episode_steps=EPISODE), device="cpu")
    load_replay_buffer_checked(resumed, tmp_path / "buffer.pkl")
    resumed.set_logger(configure(None, []))  # (learn() would make one)
    kept = _arrays(model.replay_buffer)
    for key, array in _arrays(resumed.replay_buffer).items():  # at its capacity, the unfilled rows too
        assert array.shape == kept[key].shape and np.array_equal(array, kept[key]), key

    observations = np.random.default_rng(1).random((4, 59)).astype(np.float32)
    actions = []
    for agent in (model, resumed):
        np.random.seed(2)  # the batches drawn from the buffer
        torch.manual_seed(2)  # the actor's samples
        agent.train(gradient_steps=5, batch_size=16)
        actions.append(agent.predict(observations, deterministic=False)[0])
    np.testing.assert_array_equal(actions[0], actions[1])
    want, got = model.policy.state_dict(), resumed.policy.state_dict()
    assert all(torch.equal(want[k], got[k]) for k in want)
    assert resumed._n_updates == model._n_updates


# --------------------------------------------------------------------------- one writer per run or bench folder
HOLD = "import sys, time\nfrom sb3_helios.common.io import writer_lock\nwith writer_lock(sys.argv[1], 'folder'):\n" \
       "    print('locked', flush=True)\n    time.sleep(120)\n"  # fmt: skip


def hold_lock(folder: Path) -> subprocess.Popen:
    """A live process that holds ``folder``'s writer lock (until it is killed)."""
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE)
    assert holder.stdout is not None and holder.stdout.readline() == b"locked\n"
    return holder


def kill(holder: subprocess.Popen) -> int:
    """``kill -9`` the holder: its lock file stays, naming a dead process. Returns its pid."""
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    return holder.pid


def one_line(capsys: pytest.CaptureFixture[str], start: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(start), err
    return err[0]


def test_a_run_folder_has_one_writer_and_a_dead_writers_lock_is_taken_over(tmp_path: Path, prior: Path,
                                                                          capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_helios.common.io import Terminated
    from sb3_helios.train import parse_key_values, train

    assert main(train_args("helios", tmp_path, prior, 60, "--save-freq", "30")) == 0
    run = tmp_path / "helios" / f"{ENV}_1"
    holder = hold_lock(run)
    try:
        capsys.readouterr()
        assert main(resume_args("helios", tmp_path, "-n", "90")) == 2
        line = one_line(capsys, "error: run folder")
        assert f"is being written by pid {holder.pid} on {socket.gethostname()}" in line, line
        assert zip_data(run / f"{ENV}.zip")["num_timesteps"] == 20  # untouched
    finally:
        pid = kill(holder)
    assert (run / LOCK_NAME).is_file()

    assert main(resume_args("helios", tmp_path, "-n", "90")) == 0
    line = one_line(capsys, "warning: run folder")
    assert f"was locked by pid {pid} on {socket.gethostname()}, which ended without releasing it" in line, line
    assert zip_data(run / f"{ENV}.zip")["num_timesteps"] == 30 and not (run / LOCK_NAME).exists()

    class TerminatedAtFirstStep(BaseCallback):
        """``kill`` (SIGTERM, as the CLI raises it) in a new run's first step, which holds its own folder's lock."""

        def _on_step(self) -> bool:
            assert (tmp_path / "helios" / f"{ENV}_2" / LOCK_NAME).is_file()
            raise Terminated

    with pytest.raises(Terminated):
        train("helios", prior=prior, n_timesteps=60, seed=0, hyperparams=parse_key_values(TINY), eval_freq=0,
              log_folder=tmp_path, env_kwargs={"max_episode_steps": EPISODE}, verbose=0, callback=TerminatedAtFirstStep())  # fmt: skip
    assert not (tmp_path / "helios" / f"{ENV}_2" / LOCK_NAME).exists()  # released on the interrupt


def test_a_bench_folder_has_one_writer_and_a_dead_writers_lock_is_taken_over(tmp_path: Path,
                                                                            capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    out = tmp_path / "bench"
    out.mkdir()
    bench = ["bench", "--out", str(out), "--methods", "sac", "--seeds", "0", "-n", "60", "--workers", "1",
             "--eval-freq", "30", "--eval-episodes", "1", "--env-kwargs", f"max_episode_steps:{EPISODE}", "--verbose", "0",
             "-params", *TINY]  # fmt: skip
    holder = hold_lock(out)
    try:
        capsys.readouterr()
        assert main(bench) == 2  # a second bench in the folder: it would train sac seed 0 into the same run folder
        line = one_line(capsys, "error: bench folder")
        assert f"is being written by pid {holder.pid} on {socket.gethostname()}" in line, line
        assert [p.name for p in out.iterdir()] == [LOCK_NAME]  # nothing written, not even bench.yml
    finally:
        pid = kill(holder)

    assert main(bench) == 0  # the lock of a bench that is gone is taken over
    line = one_line(capsys, "warning: bench folder")
    assert f"was locked by pid {pid} on {socket.gethostname()}, which ended without releasing it" in line, line
    assert not (out / LOCK_NAME).exists()


# --------------------------------------------------------------------------- env steps after a resume
def test_a_resumed_flat_run_counts_its_env_steps_from_the_start(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sb3_helios.train import parse_key_values, train

    settings = dict(hyperparams=parse_key_values(TINY), eval_freq=0, save_freq=30, log_folder=tmp_path,
                    env_kwargs={"max_episode_steps": EPISODE})  # fmt: skip
    assert train("sac", n_timesteps=60, seed=0, verbose=0, **settings).env_steps == 60
    capsys.readouterr()
    result = train("sac", n_timesteps=90, log_folder=tmp_path, resume=True, verbose=1)
    assert (result.num_timesteps, result.env_steps) == (90, 90)  # a flat agent's agent steps are env steps
    assert "(90 agent steps, 90 env steps," in capsys.readouterr().out
