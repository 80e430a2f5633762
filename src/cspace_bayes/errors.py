"""The one exception that bad input raises."""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad input: a task file, a data file or an argument that cannot be used.

    The message is one sentence that names the file, the row or key, what is
    wrong and how to mend it. The command line prints it and exits with status 2.
    """


class UndeterminedWarning(UserWarning):
    """The data leave some constraint's parameters to the prior: its posterior is wide."""
