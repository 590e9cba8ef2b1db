"""rrjax/_xla.py: the flag rrjax sets on import, when it sets it, and what it does."""

import jax
import jax.numpy as jnp
import pytest

import rrjax
from rrjax import _xla


def test_import_set_the_flag_and_reductions_stay_in_xla():
    # conftest imports rrjax before the first computation (RRJAX_XLA_DEFAULTS unset in CI)
    assert rrjax.XLA_SETUP in ("set", "user", "defaults")
    if rrjax.XLA_SETUP != "set" or jax.default_backend() != "cpu":
        pytest.skip(f"XLA setup {rrjax.XLA_SETUP} on {jax.default_backend()}")
    x = jnp.ones((256, 256), jnp.float32)
    sums = lambda v: (jnp.sin(v) * v).sum(-1)
    ours = jax.jit(sums).lower(x).compile().as_text()
    xla = jax.jit(sums, compiler_options=rrjax.XLA_DEFAULTS).lower(x).compile().as_text()
    assert "__ynn_fusion" not in ours
    assert "__ynn_fusion" in xla          # the setting is what differs, not the program
    opt = jax.jit(sums, compiler_options=rrjax.COMPILER_OPTIONS).lower(x).compile().as_text()
    assert "__ynn_fusion" not in opt


def test_configure_keeps_the_users_choice_and_warns_when_late(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", f"--{_xla.FLAG}=")
    assert _xla.configure() == "user"
    # rrjax's own value, inherited from a parent that configured it (a pytest-xdist worker)
    monkeypatch.setenv("XLA_FLAGS", f"--{_xla.FLAG}={_xla.ENV_VALUE}")
    assert _xla.configure() == "set"
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    monkeypatch.setenv("RRJAX_XLA_DEFAULTS", "1")
    assert _xla.configure() == "defaults"
    monkeypatch.delenv("RRJAX_XLA_DEFAULTS")
    jnp.zeros(1).block_until_ready()           # the backends run: XLA has read its flags
    with pytest.warns(RuntimeWarning, match="imported after JAX had started"):
        assert _xla.configure() == "late"
    assert "ynn" not in __import__("os").environ["XLA_FLAGS"]   # nothing appended in vain


def test_importing_rrjax_leaves_xla_flags_alone_until_asked():
    """A library import changes nothing in the process; ``rrjax.use_fast_cpu_reductions()``
    (what the CLI calls) sets the flag."""
    import os
    import subprocess
    import sys

    code = ("import os; import rrjax, rrjax.stack, rrjax.control.mpc; "
            "print(os.environ.get('XLA_FLAGS', ''), rrjax.XLA_SETUP); "
            "print(rrjax.use_fast_cpu_reductions(), os.environ.get('XLA_FLAGS', '')); "
            "print(rrjax.use_fast_cpu_reductions())")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "RRJAX_XLA_DEFAULTS")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300, check=True).stdout.splitlines()
    assert out[0].strip() == "off"
    assert out[1].startswith("set ") and _xla.FLAG in out[1]
    assert out[2] == "set"            # a second call (the CLI's after a script's) keeps it


def test_drop_compiled_forgets_every_program_cache_and_keeps_results():
    """``drop_compiled`` (between reproduce's stages, between tests): every registered cache
    of compiled programs is emptied and JAX recompiles on the next call, to the same value."""
    cache = _xla.program_cache()
    f = jax.jit(lambda x: jnp.sin(x) * 2.0)
    cache["f"] = f
    x = jnp.linspace(0.0, 1.0, 7)
    before = f(x)
    assert f._cache_size() == 1
    from rrjax.stack import batch
    assert any(c is batch._RUNNERS for c in _xla._PROGRAM_CACHES)   # the stack's are registered
    _xla.drop_compiled()
    assert cache == {} and f._cache_size() == 0
    assert jnp.array_equal(f(x), before)
