"""Errors every stage raises for bad input (the command line turns them into a message and exit 2)
and for output it cannot write (exit 1)."""

import contextlib
import sys
import warnings


class StructVPRError(Exception):
    """Base of the errors that the command line reports without a traceback."""


class DataError(StructVPRError):
    """A file on disk is missing, unreadable or inconsistent. The message names the file (and
    the line where there is one) and what is wrong with it."""

    def __init__(self, path, problem, line=None):
        self.path, self.problem, self.line = str(path), problem, line
        where = f"{path}:{line}" if line is not None else str(path)
        super().__init__(f"{where}: {problem}")

    def __reduce__(self):  # so that it crosses from a worker process intact
        return DataError, (self.path, self.problem, self.line)


class WriteError(StructVPRError):
    """A file could not be written (disk full, a file-size limit, no permission). Writers go
    through core.files, which leaves nothing half-written at the file's name, so the same
    command run again once there is room resumes."""

    def __init__(self, path, problem):
        self.path, self.problem = str(path), problem
        super().__init__(f"{path}: could not write it: {problem}")

    def __reduce__(self):
        return WriteError, (self.path, self.problem)


class ConfigError(StructVPRError):
    """A config file or command-line option has an unknown key, a value of the wrong type or one
    outside the key's declared range."""


class EvalError(StructVPRError, ValueError):
    """Inputs to a metric or a fit that cannot give a meaningful number (wrong shapes, NaN, too
    few samples, ...)."""


@contextlib.contextmanager
def one_line_warnings():
    """Warnings (tracking lost at frame ...) as one line each on stderr, every time: how the
    command line and its worker processes report them."""
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = lambda message, *a, **k: print(
            f"warning: {message}", file=sys.stderr
        )
        yield
