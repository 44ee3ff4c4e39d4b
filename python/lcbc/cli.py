"""The ``lcbc`` console script: the same Rust command line as the binary."""

from __future__ import annotations

import sys

from . import _lcbc


def main() -> None:
    """Run ``lcbc`` with this process's arguments and exit with its code."""
    sys.stdout.flush()
    sys.stderr.flush()
    raise SystemExit(_lcbc.run_cli(["lcbc", *sys.argv[1:]]))


if __name__ == "__main__":
    main()
