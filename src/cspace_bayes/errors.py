"""The one exception that bad input raises."""

from __future__ import annotations

__all__ = ["InputError", "ModeNotFoundWarning", "UndeterminedWarning"]


class InputError(ValueError):
    """Bad input: a task file, a data file or an argument that cannot be used.

    The message is one sentence that names the file, the row or key, what is
    wrong and how to mend it. The command line prints it and exits with status 2.
    """


class UndeterminedWarning(UserWarning):
    """The data leave some constraint's parameters to the prior: its posterior is wide."""


class ModeNotFoundWarning(UserWarning):
    """The search for the posterior mode stopped before reaching it.

    ``map``'s estimate and Laplace sds are then those of the point reached
    (:attr:`cspace_bayes.posterior.Mode.message` says how far it was); ``nuts``
    only starts there, so it does not warn.
    """
