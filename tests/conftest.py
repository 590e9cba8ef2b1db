"""Parity tests run in float64 (docs/ARCHITECTURE.md, "Conventions"); float32 paths cast explicitly.

Between tests, once the process holds more than :data:`RSS_LIMIT` bytes, the compiled
programs are dropped (JAX's caches and rrjax's runner and predictor caches): the suite
otherwise keeps every program it ever compiled, and the 2-core CI machine crashed in XLA's
compiler near the end. Below the limit they stay, so later tests reuse them; the modules
of :data:`HEAVY_MODULES` start with them dropped. Solved references and loaded tracks
(values, cheap to keep, slow to recompute) always stay.
"""

import os

import jax
import pytest

import rrjax  # noqa: E402  (first: its XLA setting before any test computes, rrjax/_xla.py)
from rrjax._xla import drop_compiled  # noqa: E402

rrjax.use_fast_cpu_reductions()

jax.config.update("jax_enable_x64", True)

# the tests solve their own references: the user's on-disk reference cache is neither read
# nor filled (tests/stack/test_reference_cache.py points it at a folder of its own)
os.environ.setdefault("RRJAX_REFERENCE_CACHE", "off")
# nor JAX's compiled programs (the CLI keeps them between runs; a test run compiles its own)
os.environ.setdefault("RRJAX_COMPILATION_CACHE", "off")

# two xdist workers share the 2-core machine's memory: each keeps less
RSS_LIMIT = 1.5e9 if os.environ.get("PYTEST_XDIST_WORKER") else 2.5e9


def _rss() -> float:
    """Resident memory of this process [bytes] (Linux; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0.0


# modules that compile much of their own (a whole quick reproduction, the tuning): they
# start from an empty cache, so their peak is theirs, not theirs on top of what came before
HEAVY_MODULES = ("test_reproduce", "test_tune")


@pytest.fixture(autouse=True, scope="module")
def _heavy_modules_start_empty(request):
    if request.module.__name__.rsplit(".", 1)[-1] in HEAVY_MODULES:
        drop_compiled()


@pytest.fixture(autouse=True)
def _drop_compiled_programs(_heavy_modules_start_empty):
    yield
    if _rss() >= RSS_LIMIT:
        drop_compiled()


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """For ``pytest -n 2 --dist loadgroup`` (the README's command): a module's tests stay on
    one worker (its module fixtures are built once), the :data:`HEAVY_MODULES` share one
    worker (two of them at once would double the peak memory) and are handed out first, as
    they are the longest (a whole quick reproduction, the tuning)."""
    def group(item):
        mod = item.module.__name__ if item.module is not None else item.nodeid.split("::")[0]
        return "heavy" if mod.rsplit(".", 1)[-1] in HEAVY_MODULES else mod

    for item in items:
        item.add_marker(pytest.mark.xdist_group(group(item)))
    if os.environ.get("PYTEST_XDIST_WORKER"):       # a plain run keeps the collection's order
        items.sort(key=lambda item: group(item) != "heavy")     # stable: the rest keep theirs
