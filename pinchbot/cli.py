"""The ``pinchbot`` command line: one sub-command per job, each with ``--help``.

Each part of the package registers its own sub-commands (``register(subparsers)``) and imports its
heavy dependencies only when the command runs, so ``pinchbot --help`` is quick.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that contribute sub-commands, in the order they appear in --help.
COMMAND_MODULES = (
    "pinchbot.demo",
    "pinchbot.sim.cli",
    "pinchbot.perception.cli",
    "pinchbot.data.cli",
    "pinchbot.models.cli",
    "pinchbot.policy.cli",
    "pinchbot.eval.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pinchbot",
        description="PinchBot: pinch pottery with goal-conditioned point-cloud diffusion policies.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        # Bad input: one clear sentence, no traceback.
        print(f"pinchbot {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"\npinchbot {args.command}: interrupted; finished work is kept, run again to resume",
            file=sys.stderr,
        )
        return 130


if __name__ == "__main__":
    sys.exit(main())
