"""``rrjax export``: the deploy bundle (the only contract between rrjax and export/rrdeploy).

A directory with ``manifest.json`` (schema version, rrjax version, units, the stack
configuration, each array's name, shape, dtype and sha256) and ``arrays.npz``, the arrays
named as :mod:`rrdeploy.schema` defines them. The schema, the units and the sha256 (over an
array's dtype, shape and bytes) are rrdeploy's own: rrjax imports them, so writer and reader
cannot drift (rrjax depends on rrdeploy, never the reverse).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np



def bundle_arrays(ref, params, cfg, residual: dict | None = None) -> dict:
    """The arrays of a stack by their schema names (:mod:`rrdeploy.schema`; float64):
    raceline, profile, look-ahead, vehicle, the envelope / MS-NN where the stack uses them
    and each component's own (its ``bundle_arrays``: its twin's in rrdeploy); ``residual``:
    a learnt steering residual (:func:`residual_arrays`). Checked against the schema before
    anything is written."""
    schema = _schema()
    f = lambda a: np.asarray(a, dtype=np.float64)
    line = ref.line
    la, g, veh = params.lookahead, params.ggv, params.vehicle
    out = {
        "line_coef_x": f(line.coef_x), "line_coef_y": f(line.coef_y),
        "line_kappa": f(line.kappa), "line_w_left": f(line.w_left),
        "line_w_right": f(line.w_right), "line_length": f(line.length),
        "profile_v": f(ref.v), "profile_ax": f(ref.ax),
        "lookahead_l_min": f(la.l_min), "lookahead_l_max": f(la.l_max),
        "lookahead_v_low": f(la.v_low), "lookahead_v_high": f(la.v_high),
        "wheelbase": f(params.wheelbase), "delta_max": f(veh.delta_max), "v_top": f(veh.v_max),
        "steer_preview": f(params.steer_preview), "speed_preview": f(params.speed_preview),
        "speed_scale": f(params.speed_scale),
    }
    if cfg.velocity == "fbga":
        out.update({f"ggv_{k}": f(getattr(g, k)) for k in
                    ("v_grid", "ax_max", "ax_min", "ay_max", "p_acc", "p_brk", "grip",
                     "ax_scale", "ay_scale", "v_max")})
    if cfg.steering == "msnn":
        out.update(msnn_hd=f(params.msnn.hd), msnn_taps=f(params.msnn.taps),
                   msnn_centres=f(params.msnn.centres))
    from rrjax.components import registry
    from rrjax.stack.config import component_key

    for slot in ("controller", "velocity", "steering"):     # each component's own numbers
        name = getattr(cfg, slot)
        if isinstance(name, str):
            own = params.components.get(component_key(slot, name))
            out.update({k: f(v) for k, v in
                        registry.component(slot, name).bundle_arrays(own).items()})
    if residual is not None:
        out.update({k: np.asarray(v, dtype=np.float64) for k, v in residual["arrays"].items()})
    schema.check(out, stack_description(cfg, residual), "bundle writer")
    return out


def residual_arrays(actor_params, obs_mean, obs_var, residual_max: float,
                    repeat: int = 1) -> dict:
    """A steering residual for :func:`write_bundle` from a Gaussian policy's parameters as
    rejax's PPO keeps them (two tanh layers ``features/Dense_0``, ``Dense_1``, the mean
    ``action_mean``) and its observation normalisation; ``residual_max`` [rad] at action 1,
    held ``repeat`` cycles (the env's ``repeat``)."""
    p = actor_params.get("params", actor_params)
    f, m = p["features"], p["action_mean"]
    arrays = {"residual_w0": f["Dense_0"]["kernel"], "residual_b0": f["Dense_0"]["bias"],
              "residual_w1": f["Dense_1"]["kernel"], "residual_b1": f["Dense_1"]["bias"],
              "residual_w2": m["kernel"], "residual_b2": m["bias"],
              "residual_obs_mean": obs_mean, "residual_obs_var": obs_var,
              "residual_max": residual_max}
    return {"arrays": {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()},
            "repeat": int(repeat)}


def _schema():
    """:mod:`rrdeploy.schema` (rrjax writes what rrdeploy reads; never the reverse)."""
    try:
        from rrdeploy import schema
    except ImportError:
        raise RuntimeError("rrjax export needs the rrdeploy package for the bundle schema: "
                           "pip install -e ./export") from None
    return schema


def stack_description(cfg, residual: dict | None = None) -> dict:
    d = {"controller": cfg.controller, "steering": cfg.steering, "velocity": cfg.velocity,
         "horizon_m": cfg.horizon_m, "horizon_nodes": cfg.horizon_nodes, "dt": cfg.dt,
         "cl_preview_share": cfg.cl_preview_share, "fbga_curvature": cfg.fbga_curvature,
         "fbga_start": cfg.fbga_start, "fbga_end": cfg.fbga_end,
         "speed_command": cfg.speed_command, "msnn_curvature": cfg.msnn_curvature,
         "raceline_speed": cfg.raceline_speed}
    if cfg.steering == "msnn":
        m = cfg.msnn
        d["msnn"] = {"kind": m.kind, "n": m.n, "w": m.w, "ts": m.ts, "wheelbase": m.wheelbase}
    if residual is not None:
        d.update(residual="mlp", residual_repeat=int(residual.get("repeat", 1)))
    return d


def write_bundle(out, ref, params, cfg, meta: dict | None = None,
                 residual: dict | None = None) -> dict:
    import rrjax

    schema = _schema()
    from rrdeploy.bundle import array_sha256, manifest_sha256
    from rrdeploy.controller import DETAILS, HOLD_LIMIT_S

    for k, allowed in DETAILS.items():
        if getattr(cfg, k) not in allowed:
            raise ValueError(f"rrdeploy runs {k} = {allowed[0]!r} only; this stack has "
                             f"{getattr(cfg, k)!r}")

    out = Path(out)
    arrays = bundle_arrays(ref, params, cfg, residual)
    out.mkdir(parents=True, exist_ok=True)
    manifest = {
        "schema_version": schema.SCHEMA_VERSION, "rrjax_version": rrjax.__version__,
        "units": schema.UNITS,
        "stack": {**stack_description(cfg, residual), "hold_limit_s": HOLD_LIMIT_S},
        "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype), "sha256": array_sha256(v)}
                   for k, v in sorted(arrays.items())},
        **(meta or {}),
    }
    schema.check_stack(manifest["stack"], "bundle writer")
    # the manifest as it will be read back (JSON), then its own hash over all of it
    manifest = json.loads(json.dumps(manifest))
    manifest["manifest_sha256"] = manifest_sha256(manifest)
    np.savez(out / "arrays.npz", **arrays)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return manifest


def export(out, track: str = "B", stack: str = "pp-msnn-raceline", from_dir=None,
           ggv: str = "nominal", progress: bool = True, preset: str = "paper",
           v_max: float | None = None, track_options: dict | None = None) -> dict:
    """Build the stack (raceline, envelope, MS-NN) and write its bundle.

    ``from_dir``: a ``rrjax reproduce`` output (its nominal envelope and MS-NN), a
    ``rrjax tune`` output (its track, raceline envelope, tuned envelope scales, look-ahead and
    MS-NN), or a ``rrjax msnn train`` output (its MS-NN); otherwise the built-in data are used
    and the default MS-NN is trained on the virtual car. ``preset``, ``v_max`` and
    ``track_options`` (map options, :func:`rrjax.scenario.resolve_track`) as everywhere.
    """
    import jax.numpy as jnp

    from rrjax.msnn.io import load as load_msnn
    from rrjax.scenario import (Stack, build, paper_lookahead, resolve_envelope, resolve_track,
                                track_label)

    stack = Stack.parse(stack)
    controller, steering = stack.controller, stack.steering
    msnn = None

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
                track_options = None            # the map options were for the other track
            if (tuned["preset"], tuned["v_max"]) != (preset, v_max):
                say(f"the tune run tuned the {tuned['preset']} car: exporting for it")
                preset, v_max = tuned["preset"], tuned["v_max"]
            env, key = resolve_envelope(tuned["envelope"], v_max=v_max, preset=preset), \
                tuned["ggv"]
            meta.update(envelope=tuned["ggv"], tuned=tuned["final"],
                        tuned_stack=tuned["stack"])
            if tuned["stack"] != stack.name:
                say(f"note: the tune run tuned {tuned['stack']}; its parameters are exported "
                    f"into {stack.name}")
            if steering == "msnn" and (src / "msnn" / "params.json").exists():
                msnn = load_msnn(src / "msnn")
                if "msnn" in tuned["final"]:
                    msnn = msnn.with_weights(np.asarray(tuned["final"]["msnn"]["hd"]),
                                             np.asarray(tuned["final"]["msnn"]["taps"]),
                                             source=f"{src / 'tune.json'} final.msnn vs "
                                                    f"{src / 'msnn'}")
        elif (src / "stages" / "envelopes.json").exists():
            from rrjax.stack.envelopes import search_envelope

            doc = json.loads((src / "stages" / "envelopes.json").read_text())
            env, key = search_envelope(doc["nominal_scale"]), f"scale{doc['nominal_scale']:.4f}"
            meta["envelope"] = doc["nominal"]
            if steering == "msnn":
                msnn = load_msnn(src / "msnn" / "extended_n1_w9")
        elif (src / "params.json").exists():
            msnn = load_msnn(src)
        else:
            raise FileNotFoundError(f"{src}: neither a reproduce output (stages/envelopes.json), "
                                    "a tune output (tune.json) nor an MS-NN fit (params.json)")
    if env is None:
        env = resolve_envelope(ggv, v_max=v_max, preset=preset)
        meta["envelope"] = ggv
    if steering == "msnn" and msnn is None:
        from rrjax.experiments.msnn_data import paper_msnn

        say("training the default MS-NN on closed-loop logs of the virtual car ...")
        msnn = paper_msnn(Path(out) / "msnn_fit")
    say(f"raceline ({key}) on {track_label(track)} ...")
    if track_options:
        track = resolve_track(track, **track_options)
    sc = build(track, stack, env, preset, msnn, dtype=jnp.float64,
               lookahead=paper_lookahead(controller), v_max=v_max)
    p = sc.params
    if tuned is not None:
        # the tuned values as rrjax tune recorded them, put back by the tuning's own
        # coordinates (the MS-NN's weights went in above, checked against its structure)
        from rrjax.train.tune import Tunables, speed_knots

        groups = tuple(g for g in tuned["params"] if g != "msnn")
        if "ggv_knots" in groups:
            # FBGA's tuned speed table (the raceline keeps the envelope it was tuned on); its
            # scales and exponents are the envelope's, as in the tuned loop
            v_grid = np.asarray(tuned["final"]["ggv_knots"]["v_grid"], dtype=float)
            table = speed_knots(p.ggv, v_grid.size)     # its speeds as recorded (float32 runs)
            p = p.replace(ggv=table.replace(v_grid=jnp.asarray(v_grid, table.v_grid.dtype)))
        keys = tuple(k for k in tuned["own"] if k in p.components)   # this stack's components
        p = Tunables.from_final(tuned["final"], groups, keys).apply(p)
    return write_bundle(out, sc.ref, p, sc.config, meta)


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
    for name, fields in (("ggv", ("ax_scale", "ay_scale")), ("lookahead", ("l_min", "l_max")),
                         ("preview", ("speed_preview",))):
        if name in names:
            for f in fields:
                v = final.get(name, {}).get(f)
                if not isinstance(v, (int, float)) or not v > 0:
                    raise ValueError(f"{path}: final.{name}.{f} must be a positive number, "
                                     f"got {v!r}")
    if "ggv_knots" in names:
        from rrjax.fbga_jax import GGV

        t = final.get("ggv_knots", {})
        try:
            cols = [np.asarray(t[f], dtype=float) for f in ("v_grid", "ax_max", "ax_min",
                                                            "ay_max")]
            if len({c.shape for c in cols}) != 1 or cols[0].ndim != 1 or cols[0].size < 2:
                raise ValueError("v_grid, ax_max, ax_min and ay_max must be lists of one "
                                 f"length >= 2, got shapes {[c.shape for c in cols]}")
            GGV.table(cols[0], cols[1], cols[3], ax_min=cols[2])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: final.ggv_knots (v_grid, ax_max, ax_min, ay_max of the "
                             f"tuned speed table): {e}") from None
    steering = str(st.get("steering", "msnn" if "msnn" in names else "kinematic"))
    controller = str(st.get("controller", "pp"))
    velocity = str(st.get("velocity", "fbga"))
    from rrjax.train.tune.settings import KNOWN

    own = {k: v for k, v in final.items() if k not in KNOWN}    # the components' own fields
    for key, fields in own.items():
        if not isinstance(fields, dict):
            raise ValueError(f"{path}: final.{key} must be a mapping of its tuned fields")
        for f, v in fields.items():
            if not isinstance(v, (int, float)) or not np.isfinite(v) or not v > 0:
                raise ValueError(f"{path}: final.{key}.{f} must be a positive number, "
                                 f"got {v!r}")
    envelope = ggv
    if ggv == "reproduce":              # the reproduce envelope the run resolved, as written
        from rrjax.fbga_jax import GGV

        try:
            e = doc["raceline_envelope"]
            envelope = GGV.ellipse(float(e["ax_max"]), float(e["ax_min"]), float(e["ay_max"]),
                                   v_max=float(e["v_max"]))
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{path}: raceline_envelope (ax_max, ax_min, ay_max, v_max) is "
                             f"needed with settings.ggv 'reproduce': {err}") from None
    return {"track": track, "ggv": ggv, "envelope": envelope, "final": final, "params": names,
            "stack": f"{controller}-{steering}-{velocity}", "own": own,
            "preset": str(st.get("preset", "paper")), "v_max": st.get("v_max")}


def drive_bundle(bundle, preset: str = "paper", laps: int = 1, seed: int = 0,
                 margin: float = 1.35) -> dict:
    """Lap the virtual car (``preset``'s plant, its sensors and actuators) with ``rrdeploy``
    driving from ``bundle``: the car's runtime, not rrjax's loop. Starts on the line's
    straightest point at the profile's speed. Returns ``{lap_time_s (None if no lap),
    laps_done, max_dev_m, crashed, ticks}``; a crash is the car's centre closer to a bound
    than half its width."""
    import jax
    import jax.numpy as jnp

    import rrdeploy
    from rrjax.dynamics import plant
    from rrjax.dynamics import preset as vehicle_preset

    ctrl = rrdeploy.load(bundle)
    line = ctrl.line
    vp, vc = vehicle_preset(preset)
    k = np.abs(line.kappa)
    n = max(1, int(round(1.0 / line.ds)))
    smooth = np.convolve(np.r_[k[-n:], k, k[:n]], np.ones(2 * n + 1) / (2 * n + 1), "valid")
    s0 = float(np.argmin(smooth) * line.ds)
    x, y, psi, _ = line.point(s0)
    v0 = float(line.v[int(np.argmin(smooth))])
    ps = plant.init(vp, jnp.array([x, y, psi, v0]), vc)
    step = jax.jit(lambda ps, c: plant.step(vp, ps, plant.Command(c[0], c[1]), None, vc))
    observe = jax.jit(lambda ps, k: plant.observe(vp, ps, k, vc))
    key = jax.random.PRNGKey(seed)
    ctrl.reset(s0)
    half = 0.5 * float(vp.width)
    progress, s_prev, times, max_dev, crashed = 0.0, s0, [], 0.0, False
    lap_ticks = float(np.sum(line.ds / np.maximum(line.v, 0.1))) / vc.dt
    ticks = int(laps * lap_ticks * margin) + 1
    for i in range(ticks):
        key, kk = jax.random.split(key)
        cmd = ctrl.step(tuple(float(a) for a in observe(ps, kk)))
        ps = step(ps, jnp.array([cmd.steer, cmd.speed]))
        q = np.asarray(ps.q)
        s, d = line.project_near(float(q[0]), float(q[1]), s_prev)
        progress += (s - s_prev + 0.5 * line.length) % line.length - 0.5 * line.length
        s_prev = s
        wl, wr = line.width(s)
        max_dev = max(max_dev, abs(d))
        if d > wl - half or -d > wr - half:
            crashed = True
            break
        if progress >= (len(times) + 1) * line.length:
            times.append((i + 1) * vc.dt)
            if len(times) == laps:
                break
    laps_t = np.diff([0.0] + times)
    return {"lap_time_s": float(np.mean(laps_t)) if len(times) else None,
            "laps_done": len(times), "max_dev_m": max_dev, "crashed": crashed, "ticks": i + 1}


ESTIMATES = ("est_x", "est_y", "est_psi", "est_v", "est_r", "est_ax", "est_ay")


def replay(ctrl, log, s0: float, n: int | None = None):
    """The car runtime's commands on a rollout's logged estimates: ``ctrl`` (an
    ``rrdeploy.Controller``) computes each tick of ``log`` (a :class:`~rrjax.stack.TickLog`
    logged every tick) from the estimate rrjax's stack saw, its foot point carried from its
    own last projection, from ``s0``. Returns ``(steer (n,), speed (n,), infos)``: what to
    compare with ``log.steer`` and ``log.v_cmd`` (a twin's parity check; no guards, no
    timing)."""
    est = [np.asarray(getattr(log, k), dtype=float) for k in ESTIMATES]
    n = est[0].shape[0] if n is None else n
    ctrl.reset(s0)
    steer, speed, infos = np.empty(n), np.empty(n), []
    for i in range(n):
        steer[i], speed[i], info = ctrl.compute(*(float(e[i]) for e in est))
        ctrl.s_est = info["s"]
        infos.append(info)
    return steer, speed, infos
