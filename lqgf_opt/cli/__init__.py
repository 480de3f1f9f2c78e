"""The ``lqgf`` command line.

Each subcommand lives in its own module with ``register(subparsers)``; the
module sets ``func`` on its parser.  Errors in the input are printed on
stderr as ``lqgf: error: ...`` with exit status 2 and no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ..exceptions import LqgfError

#: Subcommand modules, in the order ``lqgf --help`` lists them.
COMMANDS = ["solve", "simulate", "evaluate", "verify", "reproduce", "sweep", "campaign"]


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = argparse.ArgumentParser(
        prog="lqgf",
        description="LQG control with a time-varying disturbance forecast (Cheng & Tang).",
    )
    parser.add_argument("--version", action="version", version=f"lqgf-opt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        try:
            module = importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as exc:
            if exc.name == f"{__name__}.{name}":
                continue  # subcommand not shipped in this build
            raise
        module.register(sub)
    return parser


def error(message: str) -> int:
    print(f"lqgf: error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except LqgfError as exc:
        return error(str(exc))
    except MemoryError:
        return error("out of memory: the problem is too large for this machine "
                     "(check the horizon and the number of forecast portions)")
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:
        return error("interrupted")

