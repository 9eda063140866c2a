"""The package logger.

Every module logs to `logging.getLogger(__name__)`; the loggers of the six packages (ROOTS) are
configured once, by the command line (`configure`): progress at INFO on stdout, where `print`
put it before, or only warnings with `--quiet`. Used from Python, nothing is configured and the
standard library's defaults apply (warnings and errors on stderr). Each run and report folder
keeps a log file of what produced it (`log_to`). A spawned worker process logs to stderr, each
line prefixed with its job's label (`in_worker`, called by core.parallel).
"""

import contextlib
import logging
import os
import sys

ROOTS = ("core", "simworld", "recon", "learning", "eval", "structvpr")
LOG_FILE = "log.txt"
_LEVEL_VAR = "STRUCTVPR_LOG_LEVEL"  # what configure() chose, read by spawned workers
_CONSOLE = "structvpr-console"


class _QuietFileHandler(logging.FileHandler):
    # A log line lost to a full disk must not replace the error that the full disk causes.
    def handleError(self, record):
        pass


class _Console(logging.StreamHandler):
    """Writes to whatever sys.stdout (or sys.stderr) is when a record comes, not the stream of
    the moment it was made: a test harness or a worker replaces them between commands."""

    def __init__(self, name):
        super().__init__()
        self._which = name

    @property
    def stream(self):
        return getattr(sys, self._which)

    @stream.setter
    def stream(self, value):  # StreamHandler.__init__ sets it; the property decides
        pass


def _roots():
    return [logging.getLogger(name) for name in ROOTS]


def _replace_console(handler, level):
    for logger in _roots():
        for h in [h for h in logger.handlers if h.get_name() == _CONSOLE]:
            logger.removeHandler(h)
        handler.set_name(_CONSOLE)
        logger.addHandler(handler)
        logger.setLevel(logging.DEBUG)
        logger.propagate = False
    handler.setLevel(level)


def configure(quiet=False):
    """Progress (INFO) to stdout, or warnings only when quiet. Idempotent: a second call
    replaces the first's handler."""
    level = logging.WARNING if quiet else logging.INFO
    handler = _Console("stdout")
    handler.setFormatter(logging.Formatter("%(message)s"))
    _replace_console(handler, level)
    os.environ[_LEVEL_VAR] = logging.getLevelName(level)


def in_worker():
    """In a worker process, per job: log to the job's stderr (which core.parallel prefixes with
    the job's label) at the level the parent configured; nothing when it configured nothing."""
    level = os.environ.get(_LEVEL_VAR)
    if level is None:
        return
    handler = _Console("stderr")
    handler.setFormatter(logging.Formatter("%(message)s"))
    _replace_console(handler, logging.getLevelName(level))


@contextlib.contextmanager
def log_to(folder, name=LOG_FILE):
    """Append every record of the block (DEBUG and above, with time and module) to folder/name:
    a quiet step logs its progress at DEBUG, off the console but still in its folder's log.
    A log is appended to, never rewritten: a resumed job adds to the log of the first try."""
    os.makedirs(folder, exist_ok=True)
    # delay: the file is made at the first record, so that a step refused before it logs
    # anything (a damaged input) writes nothing
    handler = _QuietFileHandler(os.path.join(folder, name), encoding="utf-8", delay=True)
    handler.setLevel(logging.DEBUG)
    handler.setFormatter(
        logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s", "%Y-%m-%d %H:%M:%S")
    )
    for logger in _roots():
        logger.addHandler(handler)
        if logger.level == logging.NOTSET or logger.level > logging.DEBUG:
            logger.setLevel(logging.DEBUG)
    try:
        yield handler
    finally:
        for logger in _roots():
            logger.removeHandler(handler)
        handler.close()
