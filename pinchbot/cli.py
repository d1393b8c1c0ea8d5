"""The ``pinchbot`` command line: one sub-command per job, each with ``--help``.

Each part of the package registers its own sub-commands (``register(subparsers)``) and imports its
heavy dependencies only when the command runs, so ``pinchbot --help`` is quick.

Expected failures (bad input, a missing or existing file, a path that cannot be written) are one
line on stderr, ``pinchbot CMD: error: ...``, exit status 2; ``pinchbot --debug CMD ...`` (or
``PINCHBOT_DEBUG=1``) shows their traceback too. Anything else is a bug and keeps its traceback.
A closed output pipe (``pinchbot dataset info X | head``) ends quietly with status 141, as
``SIGPIPE`` would.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys

# Modules that contribute sub-commands, in the order they appear in --help.
COMMAND_MODULES = (
    "pinchbot.pipeline.cli",
    "pinchbot.sim.cli",
    "pinchbot.perception.cli",
    "pinchbot.data.cli",
    "pinchbot.models.cli",
    "pinchbot.policy.cli",
    "pinchbot.eval.cli",
    "pinchbot.steer.cli",
    "pinchbot.robot.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pinchbot",
        description="PinchBot: pinch pottery with goal-conditioned point-cloud diffusion policies.",
    )
    parser.add_argument(
        "--debug", action="store_true", help="show tracebacks of expected errors too (or PINCHBOT_DEBUG=1)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _parse(parser: argparse.ArgumentParser, argv) -> argparse.Namespace:
    """The command line; ``KEY=VALUE`` overrides may also follow options (``--out X steps=3 --seed 1``),
    and anything else left over is refused by the sub-command's parser (its usage, not the top-level's)."""
    args, extra = parser.parse_known_args(argv)
    if not extra:
        return args
    overrides = [a for a in extra if "=" in a and not a.startswith("-")]
    if hasattr(args, "overrides") and len(overrides) == len(extra):
        args.overrides = [*args.overrides, *overrides]
        return args
    sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
    command = sub.choices.get(getattr(args, "command", None) or "") if sub else None
    bad = extra if not hasattr(args, "overrides") else [a for a in extra if a not in overrides]
    (command or parser).error(f"unrecognized arguments: {' '.join(bad)}")
    raise AssertionError("unreachable")  # ArgumentParser.error exits


# OS errors that are the user's situation (a path that cannot be read or written), not bugs.
_EXPECTED_ERRNOS = {
    errno.EACCES,
    errno.EPERM,
    errno.EROFS,
    errno.ENOENT,
    errno.ENOTDIR,
    errno.EISDIR,
    errno.EEXIST,
    errno.ENOSPC,
    errno.EDQUOT,
    errno.ENAMETOOLONG,
    errno.ENOTEMPTY,
    errno.EXDEV,
    errno.ELOOP,
    errno.EFBIG,
}
# ... of which these mean the disk (or a quota, or the file size limit) is full: say so plainly.
_FULL_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


def _expected(e: BaseException) -> bool:
    expected = (
        ValueError,
        FileNotFoundError,
        FileExistsError,
        PermissionError,
        IsADirectoryError,
        NotADirectoryError,
    )
    if isinstance(e, expected):
        return True
    if isinstance(e, ImportError) and "pip install" in str(e):  # a missing extra, named with its install
        return True
    return isinstance(e, OSError) and e.errno in _EXPECTED_ERRNOS


def _message(e: BaseException) -> str:
    if isinstance(e, OSError) and e.errno in _FULL_ERRNOS:
        where = f" writing {e.filename}" if e.filename is not None else ""
        return (
            f"disk full / file too large{where} ({e.strerror}); everything finished is kept: free space "
            "and run the same command again to resume"
        )
    if isinstance(e, OSError) and e.strerror and e.filename is not None:
        return f"{e.filename}: {e.strerror}"
    return str(e)


def _broken_pipe() -> int:
    # Python flushes stdout at exit and would report the broken pipe again: point it at /dev/null.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    return 141


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = _parse(parser, argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    debug = args.debug or os.environ.get("PINCHBOT_DEBUG", "").strip().lower() in ("1", "true", "yes", "on")
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        return _broken_pipe()
    except KeyboardInterrupt:
        print(
            f"\npinchbot {args.command}: interrupted; finished work is kept, run again to resume",
            file=sys.stderr,
        )
        return 130
    except Exception as e:
        if not _expected(e):
            raise
        if debug:
            import traceback

            traceback.print_exc()
        # Bad input: one clear sentence, no traceback.
        print(f"pinchbot {args.command}: error: {_message(e)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
