"""The same MS-NN built in nnodely 1.5.4 (the paper's framework, PyTorch), as the authors
structure it: the kinematic term inside the gated, filtered function.

The parity tests and the MS-NN benchmark use it as the peer; users of nnodely can start a
model there from an rrjax fit (:func:`build` with its ``hd``, ``taps``, ``centres``) and read
a trained one back (:func:`parameters`). nnodely is optional: install it with
``pip install --no-deps nnodely==1.5.4`` (plus torch).
"""

from __future__ import annotations

import numpy as np


def build(kind: str, n: int, w: int, wheelbase: float, hd, taps, centres, seed=0):
    """A neuralized nnodely model with the given initial values; returns the Modely object."""
    import logging

    from nnodely import Fir, Fuzzify, Input, Modely, Output, Parameter, Select, clearNames

    logging.getLogger("nnodely").setLevel(logging.ERROR)
    clearNames()
    rho, v, ay, ax, d = (Input(k) for k in ("rho", "v", "ay", "ax", "delta"))
    R, V, AY, AX = (s.sw([0, w + 1]) for s in (rho, v, ay, ax))
    hd = np.asarray(hd, dtype=float).tolist()
    par = {f"hd{i}": Parameter(f"hd{i}", values=[h]) for i, h in enumerate(hd)}
    if kind == "extended":
        q = par["hd0"] + par["hd1"] * V + par["hd2"] * AX
        s = par["hd3"] + par["hd4"] * V + par["hd5"] * AX
        phi = R * wheelbase + q * AY + s * AY * AY
        gate_in = V
    else:
        phi = R * wheelbase + par["hd0"] * AY
        gate_in = v.next()          # the current speed only
    out = None
    for i in range(n):
        h = Parameter(f"h{i}", sw=w + 1, values=[[float(t)] for t in taps[i]])
        if n == 1:
            f = Fir(W=h)(phi)
        else:
            g = Select(Fuzzify(centers=[float(c) for c in centres])(gate_in), i)
            f = Fir(W=h)(phi * g) if kind == "extended" else Fir(W=h)(phi) * g
        out = f if out is None else out + f
    o = Output("steer", out)
    m = Modely(visualizer=None, seed=seed, log_internal=False)
    m.addModel("msnn", o)
    m.addMinimize("err", d.next(), o, loss_function="rmse")
    m.neuralizeModel(0.05)
    return m


def parameters(m, kind: str, n: int):
    """(hd, taps) out of a trained nnodely model."""
    p = m.parameters
    nh = 6 if kind == "extended" else 1
    hd = np.array([np.asarray(p[f"hd{i}"]).reshape(-1)[0] for i in range(nh)])
    taps = np.stack([np.asarray(p[f"h{i}"]).reshape(-1) for i in range(n)])
    return hd, taps
