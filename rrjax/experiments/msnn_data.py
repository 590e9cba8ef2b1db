"""MS-NN training data from the virtual car, the way the paper collected it on the real one:
closed-loop logs of Pure Pursuit (kinematic steering) following the nominal raceline of
Track B; ~18 s for training and the next ~6 s for validation. Inputs are what the stack
*measured* (IMU yaw rate and accelerations, mocap speed), the target the commanded steering.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from rrjax.dynamics import preset as vehicle_preset
from rrjax.msnn.logs import DriveLog, write_log_csv
from rrjax.msnn.model import MSNNConfig
from rrjax.stack import rollout


def collect_logs(track: str = "B", ggv: str = "nominal", duration: float = 24.0,
                 preset: str = "paper", seed: int = 7, warmup: float = 1.0,
                 envelope=None) -> DriveLog:
    """A closed-loop log of PP + kinematic steering on the ``ggv`` raceline of ``track``
    (``duration`` seconds after a ``warmup`` that is dropped). ``envelope``: a
    :class:`~rrjax.fbga_jax.GGV` to use instead of the named one (``ggv`` then names it)."""
    from rrjax.scenario import build

    sc = build(track, "pp-kinematic-raceline", ggv if envelope is None else envelope, preset,
               log_every=1)
    sc = sc.with_config(n_laps=int(duration / float(sc.ref64.lap_time)) + 2)
    cfg = sc.config
    n = int((duration + warmup) / cfg.dt)
    final, log = jax.jit(rollout, static_argnums=(2, 4))(sc.ref, sc.params, cfg,
                                                         jax.random.PRNGKey(seed), n, sc.s0)
    if bool(final.crashed):
        raise RuntimeError(f"data collection crashed at t = {float(final.crash_time):.2f} s "
                           f"(PP on the {ggv} raceline of Track {track})")
    L = {k: np.asarray(v, dtype=float) for k, v in log._asdict().items()}
    keep = L["t"] >= warmup
    return DriveLog(t=L["t"][keep] - warmup, x=L["est_x"][keep], y=L["est_y"][keep],
                    psi=L["est_psi"][keep], v=L["est_v"][keep], r=L["est_r"][keep],
                    ax=L["est_ax"][keep], ay=L["est_ay"][keep], steer_cmd=L["steer"][keep],
                    v_cmd=L["v_cmd"][keep], steer_meas=L["delta"][keep],
                    source=f"virtual car, PP on the {ggv} raceline of Track {track}")


def paper_split(log: DriveLog, train_s: float = 18.0):
    """(training, validation): the first ``train_s`` seconds and the rest."""
    t0 = float(log.t[0])
    return log.slice_time(t0, t0 + train_s), log.slice_time(t0 + train_s, float(log.t[-1]) + 1)


def default_msnn(out_dir=None, progress: bool = True, kind: str = "extended", n: int = 1,
                 w: int = 9, recipe=None, log: DriveLog | None = None,
                 target: str = "commanded", overwrite: bool = False, preset: str = "paper"):
    """Collect the paper's data set on the virtual car and fit an MS-NN (paper recipe, with
    the least-squares warm start). Writes logs, parameters and metrics to ``out_dir`` (if
    given) and reuses a fit found there unless ``overwrite``. ``preset``: the car whose logs
    these are (its wheelbase enters the MS-NN; the logs collected when ``log`` is None come
    from it). Returns the :class:`~rrjax.msnn.MSNN`."""
    from rrjax.msnn.io import load
    from rrjax.train.msnn_fit import FitConfig
    from rrjax.train.msnn_grid import train_one

    if out_dir is not None and not overwrite and (Path(out_dir) / "params.json").exists():
        return load(Path(out_dir))
    vp, _ = vehicle_preset(preset)
    log = collect_logs(preset=preset) if log is None else log
    trn, val = paper_split(log)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        write_log_csv(trn, Path(out_dir) / "train_log.csv")
        write_log_csv(val, Path(out_dir) / "val_log.csv")
    cfg = MSNNConfig(kind, n, w, wheelbase=float(vp.wheelbase))
    m, msnn = train_one(cfg, [trn], [val], recipe or FitConfig(), out_dir, progress=progress,
                        target=target)
    if out_dir is not None and progress:
        print(json.dumps({k: m[k] for k in ("train", "val")}, indent=1), flush=True)
    return msnn


def tuning_msnn(settings, out_dir, say=lambda m: None):
    """The MS-NN a ``rrjax tune`` run of ``settings`` starts from: None for kinematic steering,
    else the default MS-NN fitted by the paper's recipe in ``out_dir/msnn`` (reused when there:
    a resumed run does not fit again)."""
    if settings.steering != "msnn":
        return None
    say("MS-NN: supervised fit on closed-loop logs (the paper's recipe) ...")
    return paper_msnn(Path(out_dir) / "msnn")


def paper_msnn(train_to):
    """The default MS-NN fitted by the paper's recipe in ``train_to`` (reused when there)."""
    from rrjax.train.msnn_fit import FitConfig

    return msnn_or_default(None, train_to=train_to, progress=False, recipe=FitConfig.paper())


def msnn_or_default(spec, *, train_to=None, progress: bool = True, recipe=None):
    """:func:`rrjax.scenario.resolve_msnn`, and for ``None`` with ``train_to`` (a directory)
    the default MS-NN fitted on closed-loop logs of the virtual car there (reused if already
    fitted, :func:`default_msnn`)."""
    from rrjax.scenario.resolve import resolve_msnn

    if spec is not None or train_to is None:
        return resolve_msnn(spec)
    if progress:
        print("no MS-NN given: training the default one on closed-loop logs of PP on Track B "
              "(nominal raceline) ...", flush=True)
    return default_msnn(train_to, progress=progress, recipe=recipe)
