"""Parity tests run in float64 (docs/ARCHITECTURE.md, "Conventions"); float32 paths cast explicitly.

Between test modules the compiled programs are dropped (JAX's caches and rrjax's runner and
predictor caches): a module's executables are not reused by the next, and the whole suite
otherwise holds every program it ever compiled (the 2-core CI machine ran out of memory in
XLA's compiler near the end). Solved references and loaded tracks (values, cheap to keep,
slow to recompute) stay.
"""

import gc

import jax
import pytest

jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True, scope="module")
def _drop_compiled_programs():
    yield
    from rrjax.dynamics import identify
    from rrjax.stack import batch
    from rrjax.train import msnn_fit

    batch._RUNNERS.clear()
    identify._PREDICTORS.clear()
    msnn_fit._CHUNKS.clear()
    jax.clear_caches()
    gc.collect()
