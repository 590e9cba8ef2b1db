"""Fit metrics for steering models, as the paper and nnodely report them.

* RMSE ``sqrt(mean(e^2))`` with ``e = y - yhat`` [rad].
* FVU (fraction of variance unexplained), three forms as nnodely reports:
  ``Var(e)/Var(y)``, ``Var(e)/Var(yhat)`` and their mean (``fvu``).
* AIC with a Gaussian likelihood at the maximum-likelihood noise variance
  ``sigma^2 = mean(e^2)``: ``AIC = 2k + N (ln(2 pi sigma^2) + 1)``, ``k`` the trainable scalars,
  ``N`` the number of samples. Lower is better; only differences between models on the same
  data mean anything.
"""

from __future__ import annotations

import math

import numpy as np


def _errors(y, yhat):
    y = np.asarray(y, dtype=float).reshape(-1)
    yhat = np.asarray(yhat, dtype=float).reshape(-1)
    if y.shape != yhat.shape:
        raise ValueError(f"metrics: target {y.shape} and prediction {yhat.shape} differ in size")
    if y.size < 2:
        raise ValueError("metrics need at least 2 samples")
    return y, yhat, y - yhat


def rmse(y, yhat) -> float:
    _, _, e = _errors(y, yhat)
    return float(np.sqrt(np.mean(e * e)))


def fvu(y, yhat) -> dict:
    """``{"fvu_y": Var(e)/Var(y), "fvu_yhat": Var(e)/Var(yhat), "fvu": their mean}``."""
    y, yhat, e = _errors(y, yhat)
    ve = float(np.var(e))
    vy, vh = float(np.var(y)), float(np.var(yhat))
    a = ve / vy if vy > 0 else math.inf
    b = ve / vh if vh > 0 else math.inf
    return {"fvu_y": a, "fvu_yhat": b, "fvu": 0.5 * (a + b)}


def aic(y, yhat, k: int) -> float:
    y, _, e = _errors(y, yhat)
    n = y.size
    s2 = max(float(np.mean(e * e)), 1e-300)
    return float(2 * k + n * (math.log(2 * math.pi * s2) + 1.0))


def report(y, yhat, k: int) -> dict:
    """RMSE, the FVU forms, AIC and N, as one JSON-able dict."""
    out = {"rmse": rmse(y, yhat)}
    out.update(fvu(y, yhat))
    out["aic"] = aic(y, yhat, k)
    out["n_samples"] = int(np.asarray(y).size)
    return out
