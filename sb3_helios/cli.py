"""``helios-sb3``: the command-line entry point.

Each sub-command lives in ``sb3_helios/commands/<name>.py`` with two functions:
``add_parser(subparsers)`` (argument parsing only) and ``run(args) -> int`` (calls one
library function). Bad input surfaces as a one-line ``error: ...`` and exit code 2.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import sys
from collections.abc import Sequence

from sb3_helios.common.errors import HeliosError
from sb3_helios.common.io import Terminated, terminate_as_interrupt

COMMANDS = ("collect", "pretrain", "train", "evaluate", "export", "bench")
#: OSErrors of an output place that cannot be written: a one-line error, not a traceback.
_WRITE_ERRNOS = {errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC, errno.EDQUOT}


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with one sub-parser per command."""
    from sb3_helios import __version__

    parser = argparse.ArgumentParser(
        prog="helios-sb3",
        description="HELIOS for Stable-Baselines3: Dirichlet-process skill priors for long-horizon RL.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"sb3_helios.commands.{name}")
        except ModuleNotFoundError as exc:  # a command whose module is not installed
            if exc.name != f"sb3_helios.commands.{name}":
                raise
            continue
        sub = module.add_parser(subparsers)
        sub.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen command; return the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:  # a bare `helios-sb3`: show what there is to run
        parser.print_help()
        return 0
    try:
        with terminate_as_interrupt():  # `kill <pid>` stops a command like Ctrl-C: runs are saved
            return int(args._run(args) or 0)
    except HeliosError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        # The checks up front (sb3_helios.common.validate) test the output places; a place that
        # stops being writable mid-run (a full disk, a read-only remount) still gets one line.
        if exc.errno not in _WRITE_ERRNOS:
            raise
        where = f" {exc.filename!r}" if exc.filename else ""
        print(f"error: cannot write{where}: {exc.strerror or exc}; free space or pass a writable output path",
              file=sys.stderr)  # fmt: skip
        return 2
    except KeyboardInterrupt as exc:
        print("terminated" if isinstance(exc, Terminated) else "interrupted", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130


if __name__ == "__main__":
    sys.exit(main())
