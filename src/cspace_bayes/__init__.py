"""cspace_bayes: configuration-space models estimated from robot demonstrations.

Constraint models are JAX functions of a configuration ``q = (y, z, theta, delta)``
and parameters ``params = (b, c, d, e, f)``; the paper's total least squares is
the baseline, and an errors-in-variables posterior (numpyro) the main method.
All arithmetic is float64: importing the package turns on ``jax_enable_x64``.
Importing it before JAX starts also keeps XLA's YNNPACK fusions on the CPU to
matrix products, where they are fast in float64 (:mod:`cspace_bayes.xla_flags`), and
turns on JAX's persistent compilation cache under the user's cache folder, so that
the next process does not compile again (:mod:`cspace_bayes.compilation_cache`, which
says how to move it or turn it off).

The public API is what this module exports; ``docs/architecture.md`` maps the
modules behind it.

Examples
--------
Simulate a small scene (``"spindle"`` is the paper's task), fit it with the paper's
TLS, save, load and report:

>>> import tempfile, pathlib
>>> import cspace_bayes as cb
>>> sim = cb.simulate("floor-wall", seed=0)
>>> demos = cb.demonstrations_from_frame(sim.demonstrations, sim.task)
>>> problem = cb.build_problem(sim.task, demos)
>>> result = cb.fit(problem, "tls")
>>> result.status
FitStatus(code='ok', message='', codes=())
>>> result.estimates().loc["b-10", ["b", "f"]].round(2).tolist()
[0.2, 1.0]
>>> out = cb.save_results(result, pathlib.Path(tempfile.mkdtemp()) / "results")
>>> loaded = cb.load_results(out)
>>> list(loaded.flags.columns)
['constraint', 'status', 'reasons', 'advice']
>>> cb.write_report(loaded, out / "report.html").name
'report.html'
"""

import jax

from cspace_bayes.compilation_cache import use_compilation_cache
from cspace_bayes.xla_flags import tune_cpu

tune_cpu()
jax.config.update("jax_enable_x64", True)
use_compilation_cache()

from cspace_bayes.advice import Advice, advise  # noqa: E402
from cspace_bayes.data import (  # noqa: E402
    Demonstrations,
    demonstrations_from_frame,
    load_demonstrations,
)
from cspace_bayes.denoise import denoise  # noqa: E402
from cspace_bayes.diagnostics import check  # noqa: E402
from cspace_bayes.errors import (  # noqa: E402
    DependentWarning,
    FitWarning,
    InputError,
    MisfitWarning,
    ModeNotFoundWarning,
    UndeterminedWarning,
)
from cspace_bayes.fitting import fit  # noqa: E402
from cspace_bayes.models import (  # noqa: E402
    MODELS,
    PARAMETER_NAMES,
    ConstraintModel,
    LinearForm,
    get_model,
    register_model,
)
from cspace_bayes.problem import Problem, build_problem  # noqa: E402
from cspace_bayes.report import write_report  # noqa: E402
from cspace_bayes.results import FitResult, FitStatus  # noqa: E402
from cspace_bayes.simulate import simulate  # noqa: E402
from cspace_bayes.store import load_results, save_results  # noqa: E402
from cspace_bayes.task import Constraint, Feature, Task, load_task  # noqa: E402
from cspace_bayes.validation import validate  # noqa: E402
from cspace_bayes.xla_flags import spread_over_cores  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "MODELS",
    "PARAMETER_NAMES",
    "Advice",
    "Constraint",
    "ConstraintModel",
    "Demonstrations",
    "DependentWarning",
    "Feature",
    "FitResult",
    "FitStatus",
    "FitWarning",
    "InputError",
    "LinearForm",
    "MisfitWarning",
    "ModeNotFoundWarning",
    "Problem",
    "Task",
    "UndeterminedWarning",
    "__version__",
    "advise",
    "build_problem",
    "check",
    "demonstrations_from_frame",
    "denoise",
    "fit",
    "get_model",
    "load_demonstrations",
    "load_results",
    "load_task",
    "register_model",
    "save_results",
    "simulate",
    "spread_over_cores",
    "validate",
    "write_report",
]
