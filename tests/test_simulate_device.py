"""`rrjax simulate --device`: one car runs on the CPU when JAX's default device is an
accelerator (measured faster there), and the results do not depend on where it ran."""

import jax
import numpy as np
import pytest

from rrjax.experiments.simulate import DEVICES, one_car_device, run_scenario
from rrjax.scenario import build


def test_the_device_choice():
    cpu = jax.devices("cpu")[0]
    assert one_car_device("cpu") == cpu
    assert one_car_device("default") is None
    # here JAX's default is the CPU: auto leaves it
    assert jax.default_backend() == "cpu" and one_car_device("auto") is None
    with pytest.raises(ValueError, match="device must be one of auto, cpu, default"):
        one_car_device("tpu")
    assert DEVICES == ("auto", "cpu", "default")


def test_a_run_placed_on_the_cpu_equals_the_default_one():
    sc = build("A", "pp-kinematic-raceline", "cautious", laps=1, log_every=1)
    a = run_scenario(sc, seed=1, n_ticks=60, device="default")
    b = run_scenario(sc, seed=1, n_ticks=60, device="cpu")
    for k in ("x", "y", "steer", "v_cmd"):
        np.testing.assert_array_equal(a.log[k], b.log[k])


def test_a_cpu_only_process_where_it_can_still_be_one():
    """``rrjax simulate --device auto|cpu`` makes its process's JAX CPU-only (on a GPU host
    one car's CPU rollout ran 2.7x faster so): only before JAX's backends start and only when
    the user has not set ``JAX_PLATFORMS``."""
    import os
    import subprocess
    import sys

    from rrjax.stack.drive import cpu_only_process

    assert cpu_only_process() is False            # this process's backends are running
    code = ("import jax; from rrjax.stack.drive import cpu_only_process as c; a = c(); "
            "print(a, jax.config.jax_platforms, jax.default_backend(), c())")
    env = {k: v for k, v in os.environ.items() if k != "JAX_PLATFORMS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["True", "cpu", "cpu", "False"]
    out = subprocess.run([sys.executable, "-c", code], env={**env, "JAX_PLATFORMS": "cpu"},
                         capture_output=True, text=True, check=True).stdout.split()
    assert out[0] == "False"                      # the user's setting is kept
