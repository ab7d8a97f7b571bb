"""Thin shim so ``python cli.py ...`` works from a checkout, like RL Zoo's ``train.py``."""

import sys

from sb3_helios.cli import main

if __name__ == "__main__":
    sys.exit(main())
