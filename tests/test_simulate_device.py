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
