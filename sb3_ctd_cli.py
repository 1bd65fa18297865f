"""The ``sb3-ctd`` console script, outside the package so that importing it loads nothing heavy:
``main`` imports the command line (torch and the learners, a few seconds) inside its own
``try``, so that Ctrl-C while Python loads them exits with one line, as it does later."""

from __future__ import annotations

import sys

#: The exit status of an interrupted command (128 + SIGINT), as ``sb3_ctd.cli`` returns it.
EXIT_INTERRUPTED = 130


def main() -> int:
    """Run ``sb3-ctd`` with the process's arguments."""
    try:
        from sb3_ctd.cli import main as run
    except KeyboardInterrupt:
        print("sb3-ctd: interrupted while starting; nothing was run", file=sys.stderr)
        return EXIT_INTERRUPTED
    return run()


if __name__ == "__main__":
    sys.exit(main())
