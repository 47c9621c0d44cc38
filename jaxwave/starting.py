"""Ctrl-C while the ``jaxwave`` command starts: one line and exit 130.

Stdlib only, so that the package imports it before anything slow.
"""

import contextlib
import os
import re
import signal
import sys
import threading

_STARTING_INTERRUPTED = "\njaxwave: interrupted while starting, before the command did anything; run it again\n"


@contextlib.contextmanager
def command_starting(command: bool):
    """While the ``jaxwave`` command starts (``command``; else the package's
    imports, where this program is the ``jaxwave`` script), Ctrl-C is held
    to the end of the step (an import cut short can fail as something else),
    then answered with one line and exit status 130, as
    :func:`jaxwave.cli.main` answers it later. A program that imports
    jaxwave, or a SIGINT that is ignored, is left alone."""
    program = re.sub(r"(-script\.pyw|\.exe)?$", "", os.path.basename(sys.argv[0] if sys.argv else ""))
    if (not (command or program == "jaxwave") or threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is signal.SIG_IGN):
        yield
        return
    held = []
    previous = signal.signal(signal.SIGINT, lambda *_: held.append(True))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if held:
        sys.stderr.write(_STARTING_INTERRUPTED)
        raise SystemExit(130)
