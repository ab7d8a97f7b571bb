"""Benchmark: does it learn? HELIOS, SPIRL, SSP, flat prior, BC and SAC on FrankaKitchen-v1 (issue #5).

The paper's protocol: every method x 5 seeds x 1.5 M env steps, the priors pretrained first
(once, seed 0), all runs evaluated the same way (deterministic and stochastic policy, 10 episodes
each, every 25k env steps), in parallel worker processes, resumable. This script is
``helios-sb3 bench`` with the output in ``bench/results/learning/`` beside it; it takes the
same arguments (``--help``).

    nice python bench/learning.py                      # the full benchmark (days on CPUs)
    nice python bench/learning.py --workers 4 --device cuda
    nice python bench/learning.py -n 2000 --eval-freq 500 --eval-episodes 2 --pretrain-epochs 1 \\
        --pretrain-params optim.steps_per_epoch:5 -params learning_starts:200 bc.bc_epochs:1 \\
        --out bench/results/learning_smoke      # a smoke test of the pipeline

Writes ``evaluations.csv``, ``learning_curves.png``, ``results.md``, ``phase1/`` and ``logs/``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sb3_helios.cli import main

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "learning"

if __name__ == "__main__":
    argv = sys.argv[1:]
    if "--out" not in argv and not any(a.startswith("--out=") for a in argv):
        argv += ["--out", str(DEFAULT_OUT)]
    sys.exit(main(["bench", *argv]))
