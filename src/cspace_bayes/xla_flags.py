"""XLA settings for the CPU, which take effect only before JAX starts its backend.

XLA reads ``XLA_FLAGS`` once, when the first computation starts the backend, and
aborts the process on a flag it does not know. So flags are only ever added
(never changed when the user set them), only before the backend starts, and
only on the jaxlib versions where they were measured.

Measured here (jaxlib 0.12.1, 2 CPU cores, float64): XLA's YNNPACK library
fusions of elementwise and reduction operations made the gradient of the
likelihood of the simulated spindle task (6282 contact samples, 4 chains
vectorised) 2.5-3 times slower than XLA's own loops (``docs/lab/2026-12-model-record.md``,
"Speed"). :func:`tune_cpu` keeps YNNPACK for matrix products only.
"""

from __future__ import annotations

import os

__all__ = [
    "DEVICE_COUNT_FLAG",
    "YNN_FUSION_FLAG",
    "add_xla_flag",
    "cores",
    "spread_over_cores",
    "tune_cpu",
]

#: The flag that selects which operations XLA hands to YNNPACK on the CPU.
YNN_FUSION_FLAG = "--xla_cpu_experimental_ynn_fusion_type"

#: The flag that sets how many CPU devices JAX makes (one, unless told).
DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"

#: jaxlib versions (major, minor) where :data:`YNN_FUSION_FLAG` exists and was measured.
TUNED_JAXLIB = ((0, 12),)


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # a jax without this private module: assume the worst
        return True
    return bool(xla_bridge.backends_are_initialized())


def add_xla_flag(name: str, value: str) -> bool:
    """Append ``name=value`` to ``XLA_FLAGS`` unless it is set there or JAX already started.

    Parameters
    ----------
    name : str
        The flag, with its leading dashes, e.g. ``"--xla_force_host_platform_device_count"``.
    value : str

    Returns
    -------
    bool
        Whether the flag was added (so it will take effect).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if any(flag.split("=")[0] == name for flag in flags.split()):
        return False
    if _backend_started():
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {name}={value}".strip()
    return True


def tune_cpu() -> bool:
    """Keep YNNPACK for matrix products only (see the module's note); returns whether set.

    Nothing is changed when the user's ``XLA_FLAGS`` names the flag already, when
    JAX's backend has started, or on a jaxlib version where the flag was not
    measured.
    """
    import jaxlib

    version = tuple(int(part) for part in jaxlib.__version__.split(".")[:2])
    if version not in TUNED_JAXLIB:
        return False
    return add_xla_flag(YNN_FUSION_FLAG, "dot")


def cores() -> int:
    """The CPU cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def spread_over_cores(chains: int) -> bool:
    """Give JAX one CPU device per core, up to ``chains``, before it starts; returns whether set.

    NUTS's default chain method then spreads the chains over them
    (:func:`cspace_bayes.sampling.spread_chains`); with one device (JAX's default)
    the chains run in lockstep on one core. The command line calls this; from
    Python, call it before the first JAX computation. Nothing is changed when the
    user's ``XLA_FLAGS`` sets the device count already or when JAX has started.

    Examples
    --------
    >>> import os
    >>> spread_over_cores(4)  # here JAX has started already, so nothing changes
    False
    """
    return add_xla_flag(DEVICE_COUNT_FLAG, str(min(chains, cores())))
