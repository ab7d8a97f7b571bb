"""Where one HeliosSAC update's and one Phase I step's time goes, against the floor of their matrix work.

The torch profiler counts each step's ops and the FLOPs of its GEMMs (``with_flops``); its
per-op *times* are not used: on a shared machine they include the time the process waits for a
core (a profiled update read 76-530 ms against 37-48 ms unprofiled). Times come from the
process's CPU time instead, without the profiler:

- the library's update (``HeliosSAC.train(1, 256)``, ``bench/train_throughput.py``'s setup: batch
  256, critic 256 x 6, 10-sample MC KL, reference-size skill model) and its parts, each run alone
  on one batch (the parts overlap a little and do not sum to the update exactly);
- the library's Phase I step (``_Trainer.train_epoch``, ``bench/pretrain_throughput.py``'s setup:
  kitchen.yml, batch 128, the DPM KL);
- a plain 256 x 256 x 256 ``torch.mm``, the GEMM rate this core reaches on these shapes.

The *matrix floor* is FLOPs / that rate: what one step would cost if it did nothing but its GEMMs
at that rate. ``update / floor`` bounds any speed-up that keeps the float32 maths. One torch thread.

    python bench/profile_steps.py [--reps 5] [--no-save]
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pretrain_epoch import synthetic_kitchen_like  # noqa: E402
from pretrain_throughput import kitchen_trainer  # noqa: E402
from train_throughput import update_model  # noqa: E402

from sb3_helios.common.io import atomic_write_text  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "profile_steps.md"
PHASE1_STEPS = 20  # gradient steps per timed Phase I block


def cpu_ms(step: Callable[[], object], calls: int, reps: int) -> float:
    """Median over ``reps`` blocks of the CPU ms per call of ``step`` (after 3 warm-up calls)."""
    for _ in range(3):
        step()
    blocks = []
    for _ in range(reps):
        c0 = time.process_time()
        for _ in range(calls):
            step()
        blocks.append(1000 * (time.process_time() - c0) / calls)
    return float(np.median(blocks))


def op_counts(step: Callable[[], object]) -> tuple[int, float]:
    """(op calls, GEMM GFLOP) of one call of ``step``, from the torch profiler."""
    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        step()
    events = prof.key_averages()
    return sum(e.count for e in events), sum(e.flops or 0 for e in events) / 1e9


def update_parts(reps: int) -> tuple[dict[str, float], Callable[[], None]]:
    """CPU ms of the library update and of its parts, each alone on one batch; the update as a callable."""
    model = update_model("cpu", plain=False)
    data = model.replay_buffer.sample(256)
    obs, next_obs, actions = data.observations, data.next_observations, data.actions

    def regularizer() -> None:
        actions_pi, reg, _, _ = model._regularized_actions(obs, next_obs)
        (actions_pi.sum() + reg.sum()).backward()

    def target() -> None:
        with torch.no_grad():
            model.critic_target(next_obs, actions)

    def critic() -> None:
        sum(q.sum() for q in model.critic(obs, actions)).backward()

    def actor_pass() -> None:  # the critic frozen, the gradient to the actions only, as in the update
        pi_actions = actions.clone().requires_grad_(True)
        for param in model.critic.parameters():
            param.requires_grad_(False)
        sum(q.sum() for q in model.critic(obs, pi_actions)).backward()
        for param in model.critic.parameters():
            param.requires_grad_(True)

    def update() -> None:
        model.train(1, 256)

    parts = {
        "the update (`HeliosSAC.train(1, 256)`)": cpu_ms(update, 10, reps),
        "replay-buffer sample (256)": cpu_ms(lambda: model.replay_buffer.sample(256), 20, reps),
        "actor + frozen prior on [s; s'], MC KL, backward": cpu_ms(regularizer, 10, reps),
        "target critics forward (no grad)": cpu_ms(target, 10, reps),
        "critics forward + backward (critic loss)": cpu_ms(critic, 10, reps),
        "critic Adam step (fused)": cpu_ms(model.critic.optimizer.step, 20, reps),
        "critics forward + backward to the actions (actor loss)": cpu_ms(actor_pass, 10, reps),
    }
    return parts, update


def phase1_step(reps: int) -> tuple[float, Callable[[], None]]:
    """CPU ms of one library Phase I gradient step (DPM KL), and one block of steps as a callable."""
    trainer, generator, dpm = kitchen_trainer(synthetic_kitchen_like(120, 250), PHASE1_STEPS)
    trainer.set_dpm(dpm)

    def block() -> None:
        trainer.train_epoch(generator)

    return cpu_ms(block, 1, reps) / PHASE1_STEPS, block


def gemm_gflops(reps: int) -> float:
    """GFLOP/s of a plain 256 x 256 x 256 float32 ``torch.mm`` on this thread (median of ``reps`` blocks)."""
    a, b = torch.randn(256, 256), torch.randn(256, 256)
    return 2 * 256**3 / cpu_ms(lambda: a @ b, 200, reps) / 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5, help="timed blocks per measurement (median)")
    parser.add_argument("--no-save", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    load, t0 = [os.getloadavg()[0]], time.perf_counter()
    rate = gemm_gflops(args.reps)
    parts, update = update_parts(args.reps)
    update_ops, update_gflop = op_counts(update)
    load.append(os.getloadavg()[0])
    phase1_ms, block = phase1_step(args.reps)
    phase1_ops, phase1_gflop = op_counts(block)
    phase1_ops, phase1_gflop = phase1_ops / PHASE1_STEPS, phase1_gflop / PHASE1_STEPS
    rate_end = gemm_gflops(args.reps)
    load.append(os.getloadavg()[0])
    update_ms = parts["the update (`HeliosSAC.train(1, 256)`)"]
    update_floor, phase1_floor = 1000 * update_gflop / rate, 1000 * phase1_gflop / rate
    command = "python bench/profile_steps.py " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    lines = [
        "# One update's time against the floor of its matrix work (HeliosSAC and Phase I)",
        "",
        f"Machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, CPU, 1 torch thread; "
        f"{os.cpu_count()} cores shared with other jobs (load average {', '.join(f'{x:.1f}' for x in load)}; "
        f"{(time.perf_counter() - t0) / 60:.1f} min). CPU time of this process, medians of {args.reps} blocks.",
        "",
        f"A plain 256 x 256 x 256 `torch.mm` runs at {rate:.0f} GFLOP/s on this thread ({rate_end:.0f} at the end).",
        "",
        "| step | CPU ms | op calls | GEMM GFLOP | matrix floor (ms) | step / floor |",
        "|---|---:|---:|---:|---:|---:|",
        f"| one HeliosSAC update | {update_ms:.1f} | {update_ops} | {update_gflop:.2f} | {update_floor:.1f} | "
        f"{update_ms / update_floor:.2f} |",
        f"| one Phase I step (DPM KL) | {phase1_ms:.1f} | {phase1_ops:.0f} | {phase1_gflop:.2f} | {phase1_floor:.1f} | "
        f"{phase1_ms / phase1_floor:.2f} |",
        "",
        "`step / floor` bounds any speed-up that keeps the same float32 GEMMs: the rest of each step is the cost of",
        "its other ops (elementwise, reductions, copies, the optimizer) and of dispatching them (Python, autograd).",
        "",
        "## The update's parts, each alone on one batch",
        "",
        "| part | CPU ms |",
        "|---|---:|",
        *[f"| {name} | {ms:.2f} |" for name, ms in parts.items()],
        "",
        f"Command: `{command.strip()}`",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_save:
        atomic_write_text(text, RESULTS)
        print(f"saved {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
