"""Errors every stage raises for bad input; the command line turns them into a message and exit 2."""


class StructVPRError(Exception):
    """Base of the errors that the command line reports without a traceback."""


class DataError(StructVPRError):
    """A file on disk is missing, unreadable or inconsistent. The message names the file (and
    the line where there is one) and what is wrong with it."""

    def __init__(self, path, problem, line=None):
        self.path, self.problem, self.line = str(path), problem, line
        where = f"{path}:{line}" if line is not None else str(path)
        super().__init__(f"{where}: {problem}")


class ConfigError(StructVPRError):
    """A config file or command-line option has an unknown key or a value of the wrong type."""


class NotBuiltYet(StructVPRError):
    """A command whose stage is not implemented yet (exit 3)."""
