"""XLA flags: added only before JAX starts, never over the user's, and taking effect."""

import os
import subprocess
import sys

import jaxlib
import pytest

from cspace_bayes.xla_flags import DEVICE_COUNT_FLAG, TUNED_JAXLIB, YNN_FUSION_FLAG, add_xla_flag


def _run(code: str, xla_flags: str | None = None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return done.stdout.strip()


@pytest.mark.slow
def test_import_keeps_ynnpack_to_dots_on_a_measured_jaxlib():
    out = _run(
        "import os, cspace_bayes, jax.numpy as jnp; print(float(jnp.ones(3).sum()));"
        " print(os.environ.get('XLA_FLAGS', ''))"
    )
    total, flags = out.splitlines()
    assert float(total) == 3.0  # XLA accepted the flag
    tuned = tuple(int(p) for p in jaxlib.__version__.split(".")[:2]) in TUNED_JAXLIB
    assert (f"{YNN_FUSION_FLAG}=dot" in flags) == tuned


@pytest.mark.slow
def test_a_flag_the_user_set_is_left_alone():
    out = _run(
        "import os, cspace_bayes; print(os.environ['XLA_FLAGS'])",
        xla_flags=f"{YNN_FUSION_FLAG}=dot,reduce",
    )
    assert out == f"{YNN_FUSION_FLAG}=dot,reduce"


@pytest.mark.slow
def test_a_flag_added_before_jax_starts_takes_effect_beside_the_tuning():
    out = _run(
        "import cspace_bayes, jax; from cspace_bayes.xla_flags import add_xla_flag;"
        " print(add_xla_flag('--xla_force_host_platform_device_count', '2'));"
        " print(jax.local_device_count())"
    )
    assert out.splitlines() == ["True", "2"]


def test_no_flag_is_added_once_jax_has_started(monkeypatch):
    import jax.numpy as jnp

    float(jnp.ones(1)[0])  # the backend is running in this process
    monkeypatch.setenv("XLA_FLAGS", "")
    assert add_xla_flag("--xla_force_host_platform_device_count", "2") is False
    assert os.environ["XLA_FLAGS"] == ""


@pytest.mark.slow
def test_spreading_over_cores_gives_jax_a_device_per_core_up_to_the_chains():
    code = (
        "import cspace_bayes, jax; from cspace_bayes.xla_flags import cores, spread_over_cores;"
        " print(spread_over_cores({chains})); print(jax.local_device_count()); print(cores())"
    )
    added, devices, cores = _run(code.format(chains=64)).splitlines()
    assert added == "True" and devices == cores  # every core, fewer than 64 here
    added, devices, _ = _run(code.format(chains=1)).splitlines()
    assert added == "True" and devices == "1"
    kept = _run(code.format(chains=64), xla_flags=f"{DEVICE_COUNT_FLAG}=3")
    assert kept.splitlines()[:2] == ["False", "3"]  # the user's count stands
