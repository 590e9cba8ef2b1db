"""Supervised MS-NN fitting (optax): the paper's recipe, an nnodely-exact mode, a
least-squares warm start, checkpoints and resume.

Paper recipe (Sec. IV-B): RMSE loss, Adam lr 1e-4, batch 200, up to 6000 epochs, early stopping
with patience 400 on the validation loss; the model of the best validation epoch is kept.

Two epoch semantics (``FitConfig.mode``):

* ``"rrjax"``: every sample is used every epoch (the last, short batch included), the epoch's
  training loss is the mean of its batch RMSEs, the validation loss the RMSE over the whole
  validation set.
* ``"nnodely"``: nnodely 1.5.4's loop exactly: optional ``randperm`` shuffle per epoch, batches
  ``[i, i + B)`` for ``i in range(0, N - B + 1, B)`` (the remainder dropped), losses the mean of
  the batch RMSEs (validation in batches of ``val_batch_size``), early stopping by
  ``early_stop_patience`` and ``select_best_model``'s strict-improvement rule.

The epoch loop runs inside one compiled call per ``chunk`` epochs (a ``lax.scan`` whose epochs
freeze once early stopping fires); between chunks progress is printed and, if asked, the whole
state (parameters, Adam moments, best model, history) is written atomically to a checkpoint
that a later call resumes from.

The least-squares warm start (``warm_start=True``, which nnodely lacks) uses that the model is
linear in the FIR taps for a fixed handling diagram and linear in the handling-diagram
coefficients for fixed taps: a few alternating ridge least-squares solves (float64, numpy) give
Adam a starting point already near the minimum of the MSE.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rrjax._xla import program_cache
from rrjax.msnn.logs import Windows
from rrjax.msnn.model import MSNNConfig, MSNNParams, features, init_params, predict

MODES = ("rrjax", "nnodely")


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Training recipe (static). Defaults: the paper's, plus the least-squares warm start."""

    lr: float = 1e-4
    batch_size: int = 200
    epochs: int = 6000
    patience: int | None = 400
    mode: str = "rrjax"
    select: str = "best"
    shuffle: bool = True
    val_batch_size: int | None = None
    warm_start: bool = True
    warm_iters: int = 30
    chunk: int = 500
    seed: int = 0

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"fit mode must be one of {MODES}, got {self.mode!r}")
        if self.select not in ("best", "last"):
            raise ValueError(f"fit select must be 'best' or 'last', got {self.select!r}")
        if not self.lr > 0:
            raise ValueError(f"learning rate must be > 0, got {self.lr}")
        if self.batch_size < 1 or self.epochs < 1 or self.chunk < 1:
            raise ValueError("batch_size, epochs and chunk must be >= 1, got "
                             f"{self.batch_size}, {self.epochs}, {self.chunk}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be >= 1 or None, got {self.patience}")

    @classmethod
    def paper(cls, **kw):
        """Exactly the paper's recipe (no warm start)."""
        return cls(**{"warm_start": False, **kw})


class FitResult(NamedTuple):
    params: MSNNParams
    train_loss: np.ndarray      # (epochs_run,)
    val_loss: np.ndarray        # (epochs_run,) (NaN-free; empty without validation data)
    best_epoch: int             # 0-based epoch of the selected model (-1: the initial one)
    epochs_run: int
    stopped_early: bool
    wall_s: float


def _rmse(e, mask=None):
    if mask is None:
        mse = jnp.mean(e * e)
    else:
        mse = jnp.sum(mask * e * e) / jnp.maximum(jnp.sum(mask), 1.0)
    ok = mse > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, mse, 1.0)), 0.0)


def _as_arrays(win: Windows, dtype):
    return tuple(jnp.asarray(a, dtype) for a in win)


def _loss_fn(trainable, centres, config, x, mask=None):
    hd, taps = trainable
    p = MSNNParams(hd, taps, centres)
    rho, v, ay, ax, y = x
    return _rmse(predict(p, config, rho, v, ay, ax) - y, mask)


def _batched_val(trainable, centres, config, fit: FitConfig, val):
    n = val[-1].shape[0]
    if fit.mode == "rrjax" or fit.val_batch_size is None or fit.val_batch_size >= n:
        return _loss_fn(trainable, centres, config, val)
    b = fit.val_batch_size
    nb = n // b
    xb = tuple(a[: nb * b].reshape((nb, b) + a.shape[1:]) for a in val)
    return jnp.mean(jax.vmap(lambda *x: _loss_fn(trainable, centres, config, x))(*xb))


def _make_chunk(config: MSNNConfig, fit: FitConfig, n_train: int, has_val: bool, length: int):
    opt = optax.adam(fit.lr)
    b = min(fit.batch_size, n_train)
    if fit.mode == "nnodely":
        nb, pad = n_train // b, 0
    else:
        nb = -(-n_train // b)
        pad = nb * b - n_train
    grad = jax.value_and_grad(_loss_fn)

    def chunk(state, perms, train, val, centres, limit):
        def epoch(carry, perm):
            tr, st, best, best_loss, best_ep, ep, stopped = carry

            def run(_):
                idx = jnp.concatenate([perm, jnp.zeros((pad,), perm.dtype)])
                idx = idx[: nb * b].reshape(nb, b)
                mask = (jnp.arange(nb * b) < n_train).astype(train[0].dtype).reshape(nb, b)

                def step(c, bi):
                    tr_, st_ = c
                    ib, mb = bi
                    xb = tuple(a[ib] for a in train)
                    loss, g = grad(tr_, centres, config, xb, None if pad == 0 else mb)
                    upd, st_ = opt.update(g, st_, tr_)
                    return (optax.apply_updates(tr_, upd), st_), loss

                (tr2, st2), losses = jax.lax.scan(step, (tr, st), (idx, mask))
                tl = jnp.mean(losses)
                vl = _batched_val(tr2, centres, config, fit, val) if has_val else tl
                improved = vl < best_loss
                new_best = jax.tree_util.tree_map(lambda a, c: jnp.where(improved, a, c),
                                                  tr2, best)
                best_ep2 = jnp.where(improved, ep, best_ep)
                stop = jnp.asarray(False) if fit.patience is None else \
                    (ep - best_ep2 >= fit.patience)
                stop = jnp.logical_or(stop, ep + 1 >= limit)
                return (tr2, st2, new_best, jnp.minimum(vl, best_loss), best_ep2, ep + 1,
                        stop), (tl, vl, jnp.array(True))

            def skip(_):
                z = jnp.zeros((), train[0].dtype)
                return (tr, st, best, best_loss, best_ep, ep, stopped), (z, z, jnp.array(False))

            return jax.lax.cond(stopped, skip, run, None)

        return jax.lax.scan(epoch, state, perms)

    return jax.jit(chunk), opt


_CHUNKS: dict = program_cache()


def _chunk_fn(config, fit, n_train, has_val, length):
    key = (config, dataclasses.replace(fit, epochs=1, seed=0, warm_start=False, warm_iters=0), n_train, has_val, length)
    if key not in _CHUNKS:
        _CHUNKS[key] = _make_chunk(config, key[1], n_train, has_val, length)
    return _CHUNKS[key]


def least_squares_start(config: MSNNConfig, params: MSNNParams, win: Windows, iters: int = 30,
                        prior: float = 1e-5) -> MSNNParams:
    """Damped Gauss-Newton (Levenberg-Marquardt) on the MSE, exact for this bilinear model,
    with a weak Gaussian prior toward the starting parameters.

    The prediction is linear in the taps for a fixed handling diagram and linear in the
    handling diagram for fixed taps, so its Jacobian is ``[X_taps, X_hd]`` from
    :func:`~rrjax.msnn.features`. Minimised (float64):

        mean(e^2) + prior * sum_i (s_i (theta_i - theta0_i))^2

    with ``s_i`` the RMS of Jacobian column ``i`` at the start (the penalty is in units of the
    prediction). Closed-loop logs are smooth, so their windows are nearly collinear and the
    plain least-squares taps oscillate (a fit that extrapolates badly to other speeds and
    racelines); the prior keeps the taps near the neutral averaging filter in the directions
    the data do not determine, and costs nothing where they do.
    """
    y = np.asarray(win.target, np.float64)
    x = [jnp.asarray(a, params.taps.dtype) for a in win[:4]]
    feats = _features_jit
    hd = np.asarray(params.hd, np.float64)
    taps = np.asarray(params.taps, np.float64).reshape(-1)
    theta0 = np.concatenate([taps, hd])
    dt = params.taps.dtype
    mk = lambda h, t: MSNNParams(jnp.asarray(h, dt), jnp.asarray(t.reshape(config.n, -1), dt),
                                 params.centres)

    def residual(h, t):
        xt, _, xh = (np.asarray(a, np.float64) for a in feats(mk(h, t), config, *x))
        return xt @ t - y, xt, xh

    r, xt, xh = residual(hd, taps)
    s = np.sqrt(np.mean(np.concatenate([xt, xh], axis=1) ** 2, axis=0)) + 1e-12
    obj = lambda r, th: float(np.mean(r * r) + prior * np.sum((s * (th - theta0)) ** 2))
    cur, lam = obj(r, theta0), 1e-3
    for _ in range(iters):
        if lam > 1e8:                                   # no step helps: converged
            break
        th = np.concatenate([taps, hd])
        jn = np.concatenate([xt, xh], axis=1) / s
        a = jn.T @ jn / y.size
        g = jn.T @ r / y.size + prior * s * (th - theta0)
        eye = np.eye(a.shape[0])
        for _ in range(8):
            step = -np.linalg.solve(a + prior * eye + lam * eye * np.trace(a) / a.shape[0],
                                    g) / s
            t2, h2 = taps + step[: taps.size], hd + step[taps.size:]
            r2, xt2, xh2 = residual(h2, t2)
            new = obj(r2, np.concatenate([t2, h2]))
            if new < cur:
                taps, hd, r, xt, xh, cur, lam = t2, h2, r2, xt2, xh2, new, lam * 0.3
                break
            lam *= 10.0
    return mk(hd, taps)


_features_jit = jax.jit(features, static_argnums=1)


def _fingerprint(config, fit, params0, train, val) -> str:
    h = hashlib.sha256(repr((config, dataclasses.replace(fit, chunk=1))).encode())
    for a in (params0.hd, params0.taps, params0.centres, *train, *(val or ())):
        h.update(np.ascontiguousarray(np.asarray(a)).tobytes())
    return h.hexdigest()[:20]


def _save_checkpoint(path: Path, fp: str, state, hist_t, hist_v):
    leaves = jax.tree_util.tree_leaves(state)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, fingerprint=np.array(fp), hist_t=np.asarray(hist_t), hist_v=np.asarray(hist_v),
             **{f"leaf{i}": np.asarray(a) for i, a in enumerate(leaves)})
    os.replace(tmp, path)


def _load_checkpoint(path: Path, fp: str, state):
    with np.load(path) as z:
        if str(z["fingerprint"]) != fp:
            return None
        treedef = jax.tree_util.tree_structure(state)
        n = treedef.num_leaves
        leaves = [jnp.asarray(z[f"leaf{i}"]) for i in range(n)]
        return jax.tree_util.tree_unflatten(treedef, leaves), list(z["hist_t"]), list(z["hist_v"])


def fit(config: MSNNConfig, train: Windows, val: Windows | None = None,
        params0: MSNNParams | None = None, recipe: FitConfig = FitConfig(),
        checkpoint=None, progress: bool = True, dtype=jnp.float32) -> FitResult:
    """Fit an MS-NN to windows (``train``; ``val`` drives early stopping and selection).

    ``params0`` defaults to :func:`~rrjax.msnn.init_params` with gate centres over the
    training speed range. ``checkpoint``: a ``.npz`` path; an existing checkpoint of the same
    problem (configuration, recipe, data, start) is resumed, and it is rewritten after every
    chunk, so an interrupted fit loses at most one chunk.
    """
    if train.size < 1:
        raise ValueError("fit: no training windows")
    if train.rho.shape[1] != config.w + 1:
        raise ValueError(f"fit: windows hold {train.rho.shape[1]} samples, the model expects "
                         f"w + 1 = {config.w + 1}")
    if val is not None and val.rho.shape[1] != config.w + 1:
        raise ValueError(f"fit: validation windows hold {val.rho.shape[1]} samples, expected "
                         f"{config.w + 1}")
    if params0 is None:
        vs = np.asarray(train.v)
        params0 = init_params(config, (float(vs.min()), float(vs.max())), dtype)
    t0 = time.perf_counter()
    if recipe.warm_start:
        params0 = least_squares_start(config, params0, train, recipe.warm_iters)
    tr = (jnp.asarray(params0.hd, dtype), jnp.asarray(params0.taps, dtype))
    centres = jnp.asarray(params0.centres, dtype)
    xt = _as_arrays(train, dtype)
    xv = _as_arrays(val, dtype) if val is not None else None
    length = min(recipe.chunk, recipe.epochs)
    run, opt = _chunk_fn(config, recipe, train.size, val is not None, length)
    inf = jnp.asarray(np.inf, dtype)
    state = (tr, opt.init(tr), tr, inf, jnp.asarray(-1), jnp.asarray(0), jnp.asarray(False))
    hist_t: list = []
    hist_v: list = []
    ckpt = Path(checkpoint) if checkpoint is not None else None
    fp = _fingerprint(config, recipe, params0, train, val) if ckpt is not None else ""
    if ckpt is not None and ckpt.exists():
        loaded = _load_checkpoint(ckpt, fp, state)
        if loaded is not None:
            state, hist_t, hist_v = loaded
            if progress:
                print(f"  resumed {ckpt} at epoch {int(state[5])}", file=sys.stderr)
    while not bool(state[6]) and int(state[5]) < recipe.epochs:
        e0 = int(state[5])
        if recipe.shuffle:     # host-side permutations, reproducible per (seed, epoch)
            perms = np.stack([np.random.default_rng([recipe.seed, e0 + i]).permutation(
                train.size) for i in range(length)]).astype(np.int32)
        else:
            perms = np.broadcast_to(np.arange(train.size, dtype=np.int32), (length, train.size))
        state, (tl, vl, active) = run(state, jnp.asarray(perms), xt, xv if xv is not None else xt, centres,
                                          jnp.asarray(recipe.epochs))
        act = np.asarray(active)
        hist_t += np.asarray(tl)[act].tolist()
        hist_v += np.asarray(vl)[act].tolist()
        if ckpt is not None:
            _save_checkpoint(ckpt, fp, state, hist_t, hist_v)
        if progress:
            ep = int(state[5])
            bar = "#" * int(30 * ep / recipe.epochs)
            print(f"  [{bar:<30}] epoch {ep:5d}/{recipe.epochs}  train {hist_t[-1]:.5f}  "
                  f"val {hist_v[-1]:.5f}  best {float(state[3]):.5f} @ {int(state[4]) + 1}",
                  file=sys.stderr)
    tr_last, best, best_ep = state[0], state[2], int(state[4])
    chosen = best if (recipe.select == "best" and best_ep >= 0) else tr_last
    if recipe.select == "last":
        best_ep = int(state[5]) - 1
    params = MSNNParams(chosen[0], chosen[1], centres)
    stopped = int(state[5]) < recipe.epochs
    return FitResult(params, np.asarray(hist_t), np.asarray(hist_v) if val is not None else
                     np.zeros(0), best_ep, int(state[5]), stopped, time.perf_counter() - t0)


def evaluate(params: MSNNParams, config: MSNNConfig, win: Windows) -> np.ndarray:
    """Predictions ``(N,)`` [rad] on windows (float64 for metrics)."""
    p = MSNNParams(*(jnp.asarray(np.asarray(a, np.float64)) for a in
                     (params.hd, params.taps, params.centres)))
    x = [jnp.asarray(np.asarray(a, np.float64)) for a in win[:4]]
    return np.asarray(_predict_jit(p, config, *x))


_predict_jit = jax.jit(predict, static_argnums=1)
