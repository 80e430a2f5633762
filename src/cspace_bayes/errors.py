"""The one exception that bad input raises, and the warnings of a fit."""

from __future__ import annotations

__all__ = [
    "DependentWarning",
    "FitWarning",
    "InputError",
    "MisfitWarning",
    "ModeNotFoundWarning",
    "UndeterminedWarning",
]


class InputError(ValueError):
    """Bad input: a task file, a data file or an argument that cannot be used.

    The message is one sentence that names the file, the row or key, what is
    wrong and how to mend it. The command line prints it and exits with status 2.
    """


class FitWarning(UserWarning):
    """Something a user of a fit must know: the base of the warnings below, which the
    command line prints as ``warning: ...``."""


class UndeterminedWarning(FitWarning):
    """The data leave some constraint's parameters to the prior: its posterior is wide."""


class ModeNotFoundWarning(FitWarning):
    """The search for the posterior mode stopped before reaching it.

    ``map``'s estimate and Laplace sds are then those of the point reached
    (:attr:`cspace_bayes.posterior.Mode.message` says how far it was); ``nuts``
    only starts there, so it does not warn.
    """


class MisfitWarning(FitWarning):
    """The estimate does not explain some state's data (:mod:`cspace_bayes.misfit`): a
    local mode, a wrong contact label, or noise larger than the task's ``[noise]``."""


class DependentWarning(FitWarning):
    """At the mode kept, two constraints of some state are one C-surface at its data
    (:mod:`cspace_bayes.dependence`): the search could not part them."""
