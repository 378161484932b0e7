"""``python -m experiments``: the command line of :mod:`experiments.cli`.

Importing the CLI loads JAX, MuJoCo and the pipeline (seconds); a Ctrl-C in that time ends the
process with one line, as it does once the CLI runs, instead of an import's traceback.
"""

import os
import signal
import sys


def _interrupted_while_starting(signum, frame) -> None:
    sys.stderr.write("interrupted\n")
    sys.stderr.flush()
    os._exit(130)  # nothing has started: no file to finish, nothing to resume


if __name__ == "__main__":
    signal.signal(signal.SIGINT, _interrupted_while_starting)
    from experiments.cli import main

    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.exit(main())
