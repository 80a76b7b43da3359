"""The ``aclplan`` console entry point, kept free of heavy imports: it installs a Ctrl-C handler
first, so that an interrupt while numpy, scipy or casadi are still loading ends with one line and
exit status 130 (nothing has been written by then), then hands over to :mod:`planner.app.cli`,
whose own handler takes over once the command runs."""

from __future__ import annotations

import os
import signal
import sys
import threading


def _quiet_exit(signum, frame):  # pragma: no cover - exercised through a subprocess
    try:
        sys.stderr.write("aclplan: interrupted (no output written)\n")
        sys.stderr.flush()
    finally:
        os._exit(130)


#: an environment variable naming a file created once the early handler is up (the Ctrl-C tests wait for it
#: instead of guessing how long the interpreter takes to start on a busy machine)
READY_FLAG = "ACLPLAN_EARLY_HANDLER_FLAG"


def install_early_handler() -> None:
    """Ctrl-C ends the process at once with one line and status 130 (until a command installs its own).  Python's
    own start-up, before this runs, is outside that promise."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, _quiet_exit)
        flag = os.environ.get(READY_FLAG)
        if flag:
            open(flag, "w").close()


def finish(status: int) -> int:
    """The exit status of a command-line run; an interrupted run ends here with 130 at once.

    CPython marks a KeyboardInterrupt that passed through code run by ``PyRun_*`` (some extension
    modules' imports do) as unhandled even when the command caught it, and then kills itself with
    SIGINT at exit (status -2 instead of 130); ending the process directly keeps the promised 130."""
    if status == 130:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # pragma: no cover - a closed pipe
                pass
        os._exit(130)
    return status


def main(argv=None) -> int:
    install_early_handler()
    from .cli import main as cli_main

    return finish(cli_main(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
