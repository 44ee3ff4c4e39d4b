"""The ``lcbc`` console script: the same Rust command line as the binary."""

from __future__ import annotations

import os
import sys

from . import _lcbc


def _flush(stream) -> bool:
    """Flush ``stream``; False when it is closed or broken."""
    if stream is None:
        return False
    try:
        stream.flush()
    except (OSError, ValueError):
        return False
    return True


def main() -> None:
    """Run ``lcbc`` with this process's arguments and exit with its code.

    Arguments are passed as the bytes the OS gave (non-UTF-8 ones included),
    and a closed or broken stdout or stderr exits 2 without a traceback.
    """
    if not _flush(sys.stdout) or not _flush(sys.stderr):
        which = "stdout" if not _flush(sys.stdout) else "stderr"
        if which == "stdout" and _flush(sys.stderr):
            try:
                sys.stderr.write("error: stdout is closed\n")
                sys.stderr.flush()
            except (OSError, ValueError):
                pass
        # no flush at exit of streams that cannot take it
        os._exit(2)
    # str arguments carry undecodable bytes as surrogates; run_cli gets the bytes back
    code = _lcbc.run_cli(["lcbc", *sys.argv[1:]])
    if not _flush(sys.stdout):
        os._exit(2)
    raise SystemExit(code)


if __name__ == "__main__":
    main()
