"""The ``tvpomdp-hil`` command line: a thin shell over library functions.

Each verb lives in its own module under :mod:`tvpomdp_hil.commands` and exposes ``NAME``,
``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``. Verbs are discovered, so adding
one is adding a file. Errors the user can cause print one line and exit 2, never a traceback.

The CLI answers ``--help`` at once: a verb module imports only light modules at its top and its
heavy dependencies (scipy, filterpy, pymavlink, matplotlib, the SDKs) inside ``run``, and
:func:`main` builds the arguments of the one verb on the command line only.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence
from types import ModuleType

from . import __version__, commands, interrupts
from .errors import TvpomdpError


def _command_modules() -> list[ModuleType]:
    mods = []
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        mods.append(importlib.import_module(f"{commands.__name__}.{info.name}"))
    return mods


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole parser, or with ``only`` one whose other verbs have their name and help but no arguments."""
    parser = argparse.ArgumentParser(
        prog="tvpomdp-hil",
        description="MAVLink HIL controller for USVs and rovers with time-varying dynamics (TV-POMDP + MPSE).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for mod in _command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        if only is None or mod.NAME == only:
            mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _verb_of(argv: Sequence[str]) -> str:
    """The verb on a command line: the first word that is not an option (the top level takes no values)."""
    return next((a for a in argv if not a.startswith("-")), "")


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(only=_verb_of(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    # SIGTERM ends a verb like Ctrl-C (a mission stops commanding, holds and closes its log), and
    # neither ever lands in the middle of a log record (see interrupts)
    previous_handlers = interrupts.install()
    try:
        return int(args._run(args) or 0)
    except TvpomdpError as e:
        print(f"tvpomdp-hil {args.verb}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tvpomdp-hil {args.verb}: interrupted", file=sys.stderr)
        return 130
    finally:
        interrupts.restore(previous_handlers)  # main() may be called in-process (tests, notebooks)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
