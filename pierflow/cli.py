"""``python -m pierflow COMMAND ...``: the command line; the files it reads and writes are described in book/formats.md.

Each command lives in the module that does the work; that module exposes
``add_cli(subparsers)``, which registers its sub-command(s) with ``set_defaults(func=...)``.
Errors of bad input (``PierflowError``) are printed as one line and exit with status 2.
The computing parts write their JSON and draw nothing; once a command has succeeded, the
markdown and figures it was asked for (``--md``, ``--figure``, ``deploy --all``) are drawn from
that JSON by ``pierflow.viz.outputs.after_command``.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from .errors import PierflowError

# modules that contribute sub-commands, in the order of the book
CLI_MODULES = ["env.scenarios", "eval.calibrate", "expert.collect", "expert.dataset", "expert.episode_length", "policies.train", "policies.networks",
               "eval.latency",
               "eval.bench", "eval.dagger", "eval.ablate", "deploy.command", "eval.export", "eval.studies", "reproduce",
               "reproduce.confirm",
               "viz.outputs"]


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
        rc = int(args.func(args) or 0)
        if rc == 0:      # the markdown and figures asked for are drawn from the JSON just written
            from .viz.outputs import after_command
            after_command(args)
        return rc
    except PierflowError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: partial work is kept where the command supports resuming", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
