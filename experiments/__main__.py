"""``python -m experiments``: the command line of :mod:`experiments.cli`.

Importing the CLI loads JAX, MuJoCo and the pipeline (seconds); a Ctrl-C or SIGTERM in that time
ends the process with one line and the status the CLI gives them, instead of an import's
traceback or death by the signal.
"""

import os
import signal
import sys


def _stopped_while_starting(signum, frame) -> None:
    term = signum == signal.SIGTERM
    sys.stderr.write("terminated\n" if term else "interrupted\n")
    sys.stderr.flush()
    os._exit(143 if term else 130)  # nothing has started: no file to finish, nothing to resume


if __name__ == "__main__":
    signal.signal(signal.SIGINT, _stopped_while_starting)
    signal.signal(signal.SIGTERM, _stopped_while_starting)  # until the CLI installs its own
    from experiments.cli import EXIT_INTERRUPTED, EXIT_TERMINATED, main

    signal.signal(signal.SIGINT, signal.default_int_handler)
    status = main()
    if status in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        # Every file is written whole or not at all; the interpreter's finalization could only
        # add a crash of an extension the interrupt cut short (a half-imported module, a thread
        # of XLA's) after the one line.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)
