"""JAX's persistent compilation cache, on by default under the user's cache folder.

Much of a fit's time in a new process is XLA compiling the likelihood, the mode
search and the sampler for the task's shapes. JAX can keep compiled programs on disk
and read them back in the next process; importing :mod:`cspace_bayes` turns that on
with :func:`use_compilation_cache`:

- the folder is ``$XDG_CACHE_HOME/cspace-bayes/jax`` (``~/.cache/cspace-bayes/jax``
  when ``XDG_CACHE_HOME`` is not set);
- the environment variable ``CSPACE_BAYES_COMPILATION_CACHE`` names another folder,
  or turns the cache off with ``off`` (or ``0``, ``false``, ``no``, empty);
- a cache folder that JAX was already given (``JAX_COMPILATION_CACHE_DIR``, or
  ``jax.config.update("jax_compilation_cache_dir", ...)`` before the import) is left
  as it is.

The cache holds compiled code that the next process runs: keep it in a folder that
only you can write to (JAX's documentation says the same of any cache folder).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["CACHE_ENV", "MIN_COMPILE_SECONDS", "cache_folder", "use_compilation_cache"]

#: The environment variable that moves the cache or turns it off.
CACHE_ENV = "CSPACE_BAYES_COMPILATION_CACHE"

#: Programs that took at least this long to compile are kept: every one (JAX's default is
#: 1 s). A map fit compiles about 150 programs, most under 0.2 s each, which together take
#: several seconds to compile again and about 2 MB to keep.
MIN_COMPILE_SECONDS = 0.0

_OFF = {"", "0", "off", "false", "no"}


def cache_folder(environ=None) -> Path | None:
    """The cache folder that ``environ`` (``os.environ`` by default) asks for, or
    ``None`` when it turns the cache off.

    Examples
    --------
    >>> str(cache_folder({"XDG_CACHE_HOME": "/var/cache/me"}))
    '/var/cache/me/cspace-bayes/jax'
    >>> cache_folder({"CSPACE_BAYES_COMPILATION_CACHE": "off"}) is None
    True
    >>> str(cache_folder({"CSPACE_BAYES_COMPILATION_CACHE": "/tmp/jax-cache"}))
    '/tmp/jax-cache'
    """
    environ = os.environ if environ is None else environ
    if CACHE_ENV in environ:
        value = environ[CACHE_ENV].strip()
        return None if value.lower() in _OFF else Path(value).expanduser()
    base = environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cspace-bayes" / "jax"


def use_compilation_cache() -> Path | None:
    """Turn JAX's persistent compilation cache on in :func:`cache_folder`, unless JAX
    already has a cache folder or the environment turns it off; returns the folder in
    use (``None``: no cache)."""
    import jax

    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    folder = cache_folder()
    if folder is None:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return folder
