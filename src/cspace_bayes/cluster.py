"""Fits fanned out over processes and machines with Dask distributed.

A :func:`dask_client` is either a ``LocalCluster`` of worker processes on this
machine, one task at a time each, or the existing cluster whose scheduler address
is given. Local workers start with :data:`WORKER_ENVIRONMENT` (through Dask's
``distributed.nanny.pre-spawn-environ``, which takes effect before the worker's
Python starts), so that W workers share W cores instead of each starting a thread
per core for XLA and BLAS. Workers of an existing cluster keep the environment
they were started with (``docs/calibration.md`` says how to start them).
"""

from __future__ import annotations

import contextlib
import logging
import os

from cspace_bayes.errors import InputError

__all__ = ["SCHEDULER_TIMEOUT", "WORKER_ENVIRONMENT", "dask_client", "worker_environment"]

#: Seconds to wait for an existing scheduler to answer.
SCHEDULER_TIMEOUT = 10

#: What each local worker's environment adds: BLAS and OpenMP on one thread, and
#: XLA's CPU backend with one device whose operations run on the calling thread.
WORKER_ENVIRONMENT = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}

_XLA_FLAGS = (
    ("--xla_cpu_multi_thread_eigen", "false"),
    ("intra_op_parallelism_threads", "1"),
    ("--xla_force_host_platform_device_count", "1"),
)


def worker_environment(xla_flags: str | None = None) -> dict[str, str]:
    """The environment variables a local worker starts with: :data:`WORKER_ENVIRONMENT`
    and ``XLA_FLAGS`` (``xla_flags``, this process's by default, with the one-thread
    flags added where it does not set them)."""
    flags = os.environ.get("XLA_FLAGS", "") if xla_flags is None else xla_flags
    present = {flag.split("=")[0] for flag in flags.split()}
    added = [f"{name}={value}" for name, value in _XLA_FLAGS if name not in present]
    return {**WORKER_ENVIRONMENT, "XLA_FLAGS": " ".join([*flags.split(), *added])}


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int = 2):
    """A Dask ``Client``: of a new local cluster of ``workers`` processes (one thread
    each), or of the running cluster at ``scheduler`` (``tcp://host:8786``).

    Raises
    ------
    InputError
        When no scheduler answers at ``scheduler`` within :data:`SCHEDULER_TIMEOUT` s.
    """
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as err:
            raise InputError(
                f"--scheduler {scheduler}: no Dask scheduler answered there within "
                f"{SCHEDULER_TIMEOUT} s ({err}); start one with 'dask scheduler' and give the "
                "address it prints (tcp://HOST:8786), or leave --scheduler out to use local "
                "worker processes"
            ) from None
        with client:
            yield client
        return
    environ = {**dask.config.get("distributed.nanny.pre-spawn-environ"), **worker_environment()}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",  # any free port: runs side by side do not collide
            silence_logs=logging.ERROR,
        )
    with cluster, Client(cluster) as client:
        yield client
