"""Errors an operator can fix (a bad file, a bad option): shown without a traceback."""


class UserError(Exception):
    """An error the operator can fix; the command line prints its message and exits 2."""
