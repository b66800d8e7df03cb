"""Errors an operator can fix (a bad file, a bad option): shown without a traceback."""


class UserError(Exception):
    """An error the operator can fix; the command line prints its message and exits 2."""


class RunFileError(UserError):
    """A run file that cannot be used: says which file and what is wrong with it."""

    def __init__(self, path, message: str):
        super().__init__(f"{path}: {message}")
        self.path = str(path)


class RunFileLocked(RunFileError):
    """Another live process is writing the run file (``holder`` says which)."""

    def __init__(self, path, message: str, holder=None):
        super().__init__(path, message)
        self.holder = holder
