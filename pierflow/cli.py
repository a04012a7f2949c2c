"""``python -m pierflow COMMAND ...``: the command line of DESIGN.md.

Each command lives in the module that does the work; that module exposes
``add_cli(subparsers)``, which registers its sub-command(s) with ``set_defaults(func=...)``.
Errors of bad input (``PierflowError``) are printed as one line and exit with status 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from .errors import PierflowError

# modules that contribute sub-commands, in the order of the book
CLI_MODULES = ["env.scenarios", "eval.calibrate", "expert.collect", "expert.dataset", "expert.episode_length", "policies.train", "eval.latency",
               "eval.bench", "eval.ablate", "deploy.command", "eval.export", "eval.studies", "reproduce"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m pierflow", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in CLI_MODULES:
        try:
            module = importlib.import_module(f"pierflow.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"pierflow.{name}":   # a module not written yet: no command
                continue
            raise
        module.add_cli(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        return int(args.func(args) or 0)
    except PierflowError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: partial work is kept where the command supports resuming", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
