"""cspace_bayes: configuration-space models estimated from robot demonstrations.

Constraint models are JAX functions of a configuration ``q = (y, z, theta, delta)``
and parameters ``params = (b, c, d, e, f)``; the paper's total least squares is
the baseline, and an errors-in-variables posterior (numpyro) the main method.
All arithmetic is float64: importing the package turns on ``jax_enable_x64``.
Importing it before JAX starts also keeps XLA's YNNPACK fusions on the CPU to
matrix products, where they are fast in float64 (:mod:`cspace_bayes.xla_flags`).
"""

import jax

from cspace_bayes.xla_flags import tune_cpu

tune_cpu()
jax.config.update("jax_enable_x64", True)

from cspace_bayes.data import Demonstrations, load_demonstrations  # noqa: E402
from cspace_bayes.errors import InputError  # noqa: E402
from cspace_bayes.models import (  # noqa: E402
    MODELS,
    PARAMETER_NAMES,
    ConstraintModel,
    LinearForm,
    get_model,
    register_model,
)
from cspace_bayes.problem import Problem, build_problem  # noqa: E402
from cspace_bayes.store import Results, load_results, save_results  # noqa: E402
from cspace_bayes.task import Constraint, Feature, Task, load_task  # noqa: E402
from cspace_bayes.tls import fit_tls  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "MODELS",
    "PARAMETER_NAMES",
    "Constraint",
    "ConstraintModel",
    "Demonstrations",
    "Feature",
    "InputError",
    "LinearForm",
    "Problem",
    "Results",
    "Task",
    "build_problem",
    "fit_tls",
    "get_model",
    "load_demonstrations",
    "load_results",
    "load_task",
    "register_model",
    "save_results",
]
