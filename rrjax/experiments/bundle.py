"""``rrjax export``: the deploy bundle (the only contract between rrjax and export/rrdeploy).

A directory with ``manifest.json`` (schema version, rrjax version, units, the stack
configuration, each array's name, shape, dtype and sha256) and ``arrays.npz``. The sha256 of
an array covers its dtype, shape and bytes (``rrdeploy.bundle.array_sha256`` is the reader's
copy of :func:`array_sha256`; a test keeps the two in step).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

SCHEMA_VERSION = 1
STACKS = {f"{c}-{st}-{v}": (c, st, v) for c in ("pp", "cl") for st in ("kinematic", "msnn")
          for v in ("raceline", "fbga")}


def array_sha256(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(str(a.dtype).encode())
    h.update(str(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def bundle_arrays(ref, params, cfg) -> dict:
    """The arrays of a stack (float64): raceline, profile, look-ahead, vehicle, MS-NN, ggv."""
    f = lambda a: np.asarray(a, dtype=np.float64)
    line = ref.line
    la, g = params.lookahead, params.ggv
    out = {
        "line_coef_x": f(line.coef_x), "line_coef_y": f(line.coef_y),
        "line_kappa": f(line.kappa), "line_w_left": f(line.w_left),
        "line_w_right": f(line.w_right), "line_length": f(line.length),
        "profile_v": f(ref.v), "profile_ax": f(ref.ax),
        "lookahead": f([la.l_min, la.l_max, la.v_low, la.v_high]),
        "vehicle": f([params.wheelbase, params.vehicle.delta_max, params.vehicle.v_max,
                      params.steer_preview, params.speed_preview, params.speed_scale]),
        "ggv_v_grid": f(g.v_grid), "ggv_ax_max": f(g.ax_max), "ggv_ax_min": f(g.ax_min),
        "ggv_ay_max": f(g.ay_max),
        "ggv_scalars": f([g.p_acc, g.p_brk, g.grip, g.ax_scale, g.ay_scale, g.v_max]),
    }
    if cfg.steering == "msnn":
        out.update(msnn_hd=f(params.msnn.hd), msnn_taps=f(params.msnn.taps),
                   msnn_centres=f(params.msnn.centres))
    return out


def stack_description(cfg) -> dict:
    d = {"controller": cfg.controller, "steering": cfg.steering, "velocity": cfg.velocity,
         "horizon_m": cfg.horizon_m, "horizon_nodes": cfg.horizon_nodes, "dt": cfg.dt,
         "cl_preview_share": cfg.cl_preview_share}
    if cfg.steering == "msnn":
        m = cfg.msnn
        d["msnn"] = {"kind": m.kind, "n": m.n, "w": m.w, "ts": m.ts, "wheelbase": m.wheelbase}
    return d


def write_bundle(out, ref, params, cfg, meta: dict | None = None) -> dict:
    import rrjax

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays = bundle_arrays(ref, params, cfg)
    manifest = {
        "schema_version": SCHEMA_VERSION, "rrjax_version": rrjax.__version__,
        "units": {"length": "m", "angle": "rad", "speed": "m/s", "acceleration": "m/s^2",
                  "time": "s", "heading": "0 = +x, counter-clockwise"},
        "stack": stack_description(cfg),
        "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype), "sha256": array_sha256(v)}
                   for k, v in sorted(arrays.items())},
        **(meta or {}),
    }
    np.savez(out / "arrays.npz", **arrays)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return manifest


def export(out, track: str = "B", stack: str = "pp-msnn-raceline", from_dir=None,
           ggv: str = "nominal", progress: bool = True) -> dict:
    """Build the stack (raceline, envelope, MS-NN) and write its bundle.

    ``from_dir``: a ``rrjax reproduce`` output (its nominal envelope and MS-NN), a
    ``rrjax tune`` output (its track, raceline envelope, tuned envelope scales, look-ahead and
    MS-NN), or a ``rrjax msnn train`` output (its MS-NN); otherwise the built-in data are used
    and the default MS-NN is trained on the virtual car.
    """
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from rrjax.control import LookaheadSchedule
    from rrjax.dynamics import preset
    from rrjax.stack import StackConfig, make_params
    from rrjax.stack.envelopes import load_envelope
    from rrjax.stack.loop import cast_floats, newton_steps_for
    from rrjax.stack.reference import cached_reference
    from rrjax.train.msnn_fit import load_params

    if stack not in STACKS:
        raise ValueError(f"unknown stack {stack!r}; expected one of {sorted(STACKS)}")
    controller, steering, velocity = STACKS[stack]
    msnn = None
    from rrjax.scenario import track_label

    meta = {"track": track_label(track), "source": str(from_dir) if from_dir else "built-in"}
    env, key, tuned = None, ggv, None
    say = (lambda m: print(m, flush=True)) if progress else (lambda m: None)
    if from_dir is not None:
        src = Path(from_dir)
        if (src / "tune.json").exists():
            tuned = _read_tune(src / "tune.json")
            if tuned["track"] != track_label(track):
                say(f"the tune run is on Track {tuned['track']}: exporting that track")
                meta["track"] = track = tuned["track"]
            env, key = load_envelope(tuned["ggv"]), tuned["ggv"]
            meta.update(envelope=tuned["ggv"], tuned=tuned["final"],
                        tuned_stack=tuned["stack"])
            if tuned["stack"] != stack:
                say(f"note: the tune run tuned {tuned['stack']}; its parameters are exported "
                    f"into {stack}")
            if steering == "msnn" and (src / "msnn" / "params.json").exists():
                msnn = load_params(src / "msnn")
                if "msnn" in tuned["final"]:
                    hd = jnp.asarray(tuned["final"]["msnn"]["hd"], jnp.float32)
                    taps = jnp.asarray(tuned["final"]["msnn"]["taps"], jnp.float32)
                    if hd.shape != msnn[0].hd.shape or taps.shape != msnn[0].taps.shape:
                        raise ValueError(f"{src / 'tune.json'}: final.msnn shapes {hd.shape}, "
                                         f"{taps.shape} do not match {src / 'msnn'}")
                    msnn = (msnn[0].replace(hd=hd, taps=taps), msnn[1])
        elif (src / "stages" / "envelopes.json").exists():
            from rrjax.experiments.reproduce import envelope_at

            doc = json.loads((src / "stages" / "envelopes.json").read_text())
            env, key = envelope_at(doc["nominal_scale"]), f"scale{doc['nominal_scale']:.4f}"
            meta["envelope"] = doc["nominal"]
            if steering == "msnn":
                msnn = load_params(src / "msnn" / "extended_n1_w9")
        elif (src / "params.json").exists():
            msnn = load_params(src)
        else:
            raise FileNotFoundError(f"{src}: neither a reproduce output (stages/envelopes.json), "
                                    "a tune output (tune.json) nor an MS-NN fit (params.json)")
    if env is None:
        env = load_envelope(ggv)
        meta["envelope"] = ggv
    if steering == "msnn" and msnn is None:
        from rrjax.train.msnn_data import default_msnn
        from rrjax.train.msnn_fit import FitConfig

        say("training the default MS-NN on closed-loop logs of the virtual car ...")
        msnn = default_msnn(Path(out) / "msnn_fit", progress=False, recipe=FitConfig.paper())
    say(f"raceline ({key}) on {track_label(track)} ...")
    ref = cached_reference(track, env, key).astype(jnp.float64)
    vp, vc = preset("paper")
    cfg = StackConfig(controller=controller, steering=steering, velocity=velocity, vehicle=vc,
                      fbga_newton_steps=newton_steps_for(env),
                      msnn=msnn[1] if msnn is not None else StackConfig().msnn)
    la = LookaheadSchedule.cl_paper() if controller == "cl" else LookaheadSchedule.pp_paper()
    if tuned is not None and "lookahead" in tuned["final"]:
        t = tuned["final"]["lookahead"]
        la = la.replace(l_min=jnp.asarray(float(t["l_min"])), l_max=jnp.asarray(float(t["l_max"])))
    if tuned is not None and "ggv" in tuned["final"]:
        t = tuned["final"]["ggv"]
        env = env.replace(ax_scale=jnp.asarray(float(t["ax_scale"])),
                          ay_scale=jnp.asarray(float(t["ay_scale"])))
    p = cast_floats(make_params(vp, env, la, msnn[0] if msnn is not None else None, cfg),
                    jnp.float64)
    return write_bundle(out, ref, p, cfg, meta)


def _read_tune(path: Path) -> dict:
    """The stack and tuned values of a ``rrjax tune`` run, checked field by field."""
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
    try:
        st, final = doc["settings"], doc["final"]
        names = tuple(st["params"])
        track, ggv = str(st["track"]).upper(), str(st["ggv"])
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: missing field {e} (expected settings.track, settings.ggv, "
                         "settings.params and final from rrjax tune)") from None
    for name, fields in (("ggv", ("ax_scale", "ay_scale")), ("lookahead", ("l_min", "l_max"))):
        if name in names:
            for f in fields:
                v = final.get(name, {}).get(f)
                if not isinstance(v, (int, float)) or not v > 0:
                    raise ValueError(f"{path}: final.{name}.{f} must be a positive number, "
                                     f"got {v!r}")
    steering = "msnn" if "msnn" in names else "kinematic"
    return {"track": track, "ggv": ggv, "final": final, "stack": f"pp-{steering}-fbga"}
