"""MS-NN files: ``params.json`` (named coefficients and the structure, human-readable) and
``params.npz`` (the same arrays), written by :func:`save` and read by :func:`load`."""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from rrjax.msnn.model import MSNN, MSNNConfig, MSNNParams


def save(msnn: MSNN, out_dir) -> None:
    """Write ``out_dir/params.json`` and ``out_dir/params.npz``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    p = msnn.params
    np.savez(out / "params.npz", hd=np.asarray(p.hd), taps=np.asarray(p.taps),
             centres=np.asarray(p.centres))
    (out / "params.json").write_text(json.dumps(msnn.describe(), indent=2))


def load(path) -> MSNN:
    """Read :func:`save`'s ``params.json`` (or the directory holding it); a malformed file is
    a ``ValueError`` naming it and what is wrong."""
    path = Path(path)
    if path.is_dir():
        path = path / "params.json"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no MS-NN parameter file (rrjax msnn train writes "
                                "params.json)")
    try:
        d = json.loads(path.read_text())
        config = MSNNConfig(kind=d["kind"], n=int(d["n"]), w=int(d["w"]), ts=float(d["ts"]),
                            wheelbase=float(d["wheelbase"]))
        hd = np.array(list(d["hd"].values()), dtype=np.float32)
        p = MSNNParams(jnp.asarray(hd), jnp.asarray(np.array(d["taps"], np.float32)),
                       jnp.asarray(np.array(d["centres"], np.float32)))
    except (KeyError, ValueError, TypeError, AttributeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not an MS-NN parameter file ({type(e).__name__}: {e})") \
            from None
    if p.taps.shape != (config.n, config.w + 1) or p.hd.shape != (config.n_hd,):
        raise ValueError(f"{path}: taps {p.taps.shape} / hd {p.hd.shape} do not match "
                         f"{config.kind} n={config.n} w={config.w}")
    return MSNN(p, config)
