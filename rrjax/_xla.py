"""rrjax's one XLA setting: on the CPU, reductions are compiled by XLA, not handed to YNNPACK.

XLA's CPU backend (jax 0.10) passes each large float reduction to the YNNPACK library as a
"library fusion". The elementwise work that produces the reduced array then stays in XLA's
own kernels, and there it is computed once for each reduction that reads it. So a quadrature
that sums ``cos`` and ``sin`` over nodes computed the polynomial sine and cosine twice, and
then passed through a library call. With reductions left to XLA, the producer and the sum are
one loop kernel. Measured on the 2-core CI machine (benchmarks/RESULTS.md, "G2 clothoids"):
a float32 G2 clothoid fit runs 4.7-5.0 -> 1.05-1.18 us, float64 5.2-5.6 -> 2.8-3.2 us. Dots
keep YNNPACK.

``configure()`` runs when a user opts in (``rrjax.use_fast_cpu_reductions()``; the ``rrjax``
command and the test suite do, importing rrjax alone does not). It appends
``--xla_cpu_experimental_ynn_fusion_type=-reduce`` to ``XLA_FLAGS``, which is XLA's default
list less reductions, for the whole process. Three exceptions:

* ``XLA_FLAGS`` already names the flag: that is your choice, and it is kept (``"set"`` where
  it is rrjax's own value, inherited from a parent process that configured it).
* ``RRJAX_XLA_DEFAULTS=1`` is set: XLA's defaults are kept.
* JAX has already started its backends: XLA reads ``XLA_FLAGS`` once, so the flag cannot
  take effect. A ``RuntimeWarning`` says so. Import rrjax before the first JAX computation,
  or jit with ``compiler_options=rrjax.COMPILER_OPTIONS``.

The results are the same computation summed in another order, so they move in the last bit.
"""

from __future__ import annotations

import os
import sys
import warnings

FLAG = "xla_cpu_experimental_ynn_fusion_type"
ENV_VALUE = "-reduce"                                   # XLA_FLAGS form: the defaults less reduce
COMPILER_OPTIONS = {FLAG: "LIBRARY_FUSION_TYPE_DOT"}    # jax.jit(compiler_options=...) form
XLA_DEFAULTS = {FLAG: "LIBRARY_FUSION_TYPE_DOT,LIBRARY_FUSION_TYPE_REDUCE"}  # XLA's own (jax 0.10)


def configure() -> str:
    """Sets the flag where it can take effect. Returns ``"set"``, ``"user"`` (``XLA_FLAGS``
    names it), ``"defaults"`` (``RRJAX_XLA_DEFAULTS`` is set) or ``"late"`` (JAX's backends
    were already running: warned)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if f"--{FLAG}={ENV_VALUE}" in flags.split():
        return "set"            # rrjax's own setting, inherited (a test worker, a subprocess)
    if FLAG in flags:
        return "user"
    if os.environ.get("RRJAX_XLA_DEFAULTS", "") not in ("", "0"):
        return "defaults"
    # JAX not imported yet: its backends cannot be running (and the check would import it,
    # 2 s of a command that may never need it)
    xla_bridge = sys.modules.get("jax._src.xla_bridge")
    if xla_bridge is not None and xla_bridge.backends_are_initialized():
        warnings.warn(
            "rrjax was imported after JAX had started its backends, so XLA will not read the "
            f"flag rrjax sets (--{FLAG}={ENV_VALUE}). On the CPU, rrjax's quadratures then run "
            "2-4x slower. Import rrjax before the first JAX computation, or jit with "
            "compiler_options=rrjax.COMPILER_OPTIONS. Set RRJAX_XLA_DEFAULTS=1 to silence "
            "this.", RuntimeWarning, stacklevel=3)
        return "late"
    os.environ["XLA_FLAGS"] = f"{flags} --{FLAG}={ENV_VALUE}".strip()
    return "set"


# ---------------------------------------------------------------------- compiled programs
_PROGRAM_CACHES: list = []


def program_cache() -> dict:
    """A module's dict of compiled programs (jitted functions by their static key), known to
    :func:`drop_compiled`."""
    cache: dict = {}
    _PROGRAM_CACHES.append(cache)
    return cache


def drop_compiled() -> None:
    """Forget every compiled program this process holds (JAX's caches and every
    :func:`program_cache`), and hand the freed memory back to the system. Values (solved
    references, loaded tracks) stay. For long jobs whose parts compile programs of their own
    (``rrjax reproduce`` between its stages, the test suite): otherwise every program
    compiled stays in memory until the process ends."""
    import gc

    import jax

    for cache in _PROGRAM_CACHES:
        cache.clear()
    jax.clear_caches()
    gc.collect()
    try:            # glibc keeps freed blocks in its heap: give them back
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):       # not glibc: nothing to trim
        pass
