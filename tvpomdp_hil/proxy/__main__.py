"""``python -m tvpomdp_hil.proxy``: the ``tvpomdp-hil proxy`` verb without loading the other verbs."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from tvpomdp_hil.commands import proxy as command
from tvpomdp_hil.errors import TvpomdpError


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tvpomdp-hil proxy", description=command.HELP)
    command.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return command.run(args)
    except TvpomdpError as e:
        print(f"tvpomdp-hil proxy: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
