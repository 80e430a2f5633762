"""JAX's persistent compilation cache: on by default in the user's cache folder, movable,
and off on request; a cache folder given to JAX is left alone."""

import os
import subprocess
import sys

import pytest

from cspace_bayes.compilation_cache import CACHE_ENV, MIN_COMPILE_SECONDS

SCRIPT = """
import jax, jax.numpy as jnp
import cspace_bayes
print(jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)  # keep even a quick one
jax.jit(lambda x: jnp.sin(x) @ x.T)(jnp.ones((4, 4))).block_until_ready()
"""


def _run(tmp_path, **env):
    environ = {k: v for k, v in os.environ.items() if k not in (CACHE_ENV, "XDG_CACHE_HOME")}
    environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    environ |= {"XDG_CACHE_HOME": str(tmp_path / "xdg"), **env}
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=environ, capture_output=True, text=True, check=True
    )
    folder, seconds = out.stdout.split()
    return folder, float(seconds)  # the folder and the least compile time kept


@pytest.mark.slow
def test_the_cache_is_on_by_default_and_a_second_process_reads_it(tmp_path):
    folder, least = _run(tmp_path)
    assert folder == str(tmp_path / "xdg" / "cspace-bayes" / "jax")
    assert least == MIN_COMPILE_SECONDS
    assert any((tmp_path / "xdg" / "cspace-bayes" / "jax").iterdir())  # a program kept
    again, _ = _run(tmp_path)
    assert again == folder


@pytest.mark.slow
def test_the_cache_moves_turns_off_and_leaves_jaxs_own_folder(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    folder, _ = _run(tmp_path, **{CACHE_ENV: str(elsewhere)})
    assert folder == str(elsewhere) and any(elsewhere.iterdir())
    folder, _ = _run(tmp_path, **{CACHE_ENV: "off"})
    assert folder == "None" and not (tmp_path / "xdg").exists()
    own = tmp_path / "own"
    folder, _ = _run(tmp_path, JAX_COMPILATION_CACHE_DIR=str(own))
    assert folder == str(own) and not (tmp_path / "xdg").exists()
