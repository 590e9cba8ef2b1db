"""MS-NN parity with nnodely 1.5.4, the framework the paper used (PyTorch, float32)."""

import numpy as np
import pytest

import jax.numpy as jnp

from rrjax.msnn import MSNNConfig, MSNNParams, predict, windows_from_signals
from rrjax.train.msnn_fit import FitConfig, fit

pytest.importorskip("nnodely")
from rrjax.msnn import nnodely as nnodely_ref  # noqa: E402

L = 0.33


def _signals(rng, T):
    v = rng.uniform(1.0, 4.5, T)
    rho = 0.8 * np.sin(np.linspace(0, 9, T)) + 0.1 * rng.normal(size=T)
    ay = rho * v ** 2 * 0.6
    ax = rng.normal(0, 1.0, T)
    delta = np.arctan(rho * L) + 0.01 * ay + 0.002 * ay ** 2 + 0.01 * rng.normal(size=T)
    return {k: a.astype(np.float32) for k, a in
            dict(rho=rho, v=v, ay=ay, ax=ax, delta=delta).items()}


def _start(rng, kind, n, w):
    hd = rng.normal(0, 0.01, 6 if kind == "extended" else 1)
    taps = rng.normal(0.1, 0.02, (n, w + 1))
    centres = np.linspace(1.5, 4.0, n) if n > 1 else np.array([2.75])
    return hd, taps, centres


def _ours(hd, taps, centres):
    return MSNNParams(jnp.asarray(hd, jnp.float32), jnp.asarray(taps, jnp.float32),
                      jnp.asarray(centres, jnp.float32))


@pytest.mark.parametrize("kind,n,w", [("extended", 1, 9), ("extended", 3, 9),
                                      ("baseline", 2, 14), ("extended", 2, 14)])
def test_same_parameters_same_predictions(kind, n, w):
    rng = np.random.default_rng(n * 100 + w)
    sig = _signals(rng, 120)
    hd, taps, centres = _start(rng, kind, n, w)
    m = nnodely_ref.build(kind, n, w, L, hd, taps, centres)
    theirs = np.asarray(m({k: sig[k] for k in ("rho", "v", "ay", "ax")}, sampled=False)["steer"])
    win = windows_from_signals(sig["rho"], sig["v"], sig["ay"], sig["ax"], sig["delta"], w)
    win = win.astype(np.float32)
    cfg = MSNNConfig(kind, n, w, wheelbase=L)
    ours = np.asarray(predict(_ours(hd, taps, centres), cfg, *(jnp.asarray(a) for a in win[:4])))
    assert ours.dtype == np.float32
    assert theirs.shape == ours.shape == (120 - w,)
    np.testing.assert_allclose(ours, theirs, atol=1e-6, rtol=0)


@pytest.mark.parametrize("kind,n", [("extended", 2), ("baseline", 1)])
def test_training_loop_matches_nnodely(kind, n):
    """Shuffle off, lr 1e-4, batch 200, 300 epochs from the same start: parameters to 1e-5."""
    w = 9
    rng = np.random.default_rng(7)
    tr, va = _signals(rng, 409 + w), _signals(rng, 130)     # 400 windows: 2 batches of 200
    hd, taps, centres = _start(rng, kind, n, w)
    m = nnodely_ref.build(kind, n, w, L, hd, taps, centres)
    m.loadData("train", tr)
    m.loadData("val", va)
    m.trainModel(train_dataset="train", validation_dataset="val", shuffle_data=False, lr=1e-4,
                 train_batch_size=200, val_batch_size=130 - w, num_of_epochs=300,
                 optimizer="Adam")
    hd_t, taps_t = nnodely_ref.parameters(m, kind, n)

    cfg = MSNNConfig(kind, n, w, wheelbase=L)
    mk = lambda s: windows_from_signals(s["rho"], s["v"], s["ay"], s["ax"], s["delta"], w)
    recipe = FitConfig(mode="nnodely", shuffle=False, lr=1e-4, batch_size=200, epochs=300,
                       patience=None, select="last", warm_start=False, chunk=300)
    res = fit(cfg, mk(tr).astype(np.float32), mk(va).astype(np.float32),
              params0=_ours(hd, taps, centres), recipe=recipe, progress=False)
    assert res.epochs_run == 300
    moved = np.max(np.abs(np.asarray(res.params.taps) - taps))
    assert moved > 1e-3            # the fit really moved the parameters
    np.testing.assert_allclose(np.asarray(res.params.hd), hd_t, atol=1e-5, rtol=0)
    np.testing.assert_allclose(np.asarray(res.params.taps), taps_t, atol=1e-5, rtol=0)
    # nnodely's loss history (mean of batch RMSEs) is ours too
    np.testing.assert_allclose(res.train_loss, m._training["err"]["train"], rtol=2e-5)
    np.testing.assert_allclose(res.val_loss, m._training["err"]["val"], rtol=2e-5)
