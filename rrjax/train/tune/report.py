"""What a tuning run reports beside its own curve: the held-out evaluations (other plants,
another track, the MuJoCo car), the hand-found reference stack, the MS-NN's gain, and the
figures."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np

from jax.flatten_util import ravel_pytree

from rrjax.scenario import Stack, build
from rrjax.train.tune.problem import Problem, tuning_scenario
from rrjax.train.tune.settings import reference_envelope


def ellipse_limits(g) -> dict:
    return {"ax_max": float(g.ax_max[0]), "ax_min": float(g.ax_min[0]),
            "ay_max": float(g.ay_max[0]), "v_max": float(g.v_max),
            "ax_scale": float(g.ax_scale), "ay_scale": float(g.ay_scale)}


def reference_scenario(prob: Problem, track=None, plant: str | None = None):
    """The hand-found extended stack (the tuned controller + MS-NN + speed source, the
    reproduce envelope, the paper's look-ahead or the controller's defaults, the supervised
    MS-NN) on ``track`` (default the tuning's) with ``plant``; None where it is the start."""
    st = prob.st
    if st.ggv == "reproduce" and st.steering == "msnn":
        return None
    return build(prob.track if track is None else track,
                 Stack(st.controller, "msnn" if prob.msnn is not None else "kinematic",
                       st.velocity),
                 reference_envelope(st), st.preset, prob.msnn, plant=plant,
                 laps=st.eval_laps, v_max=st.v_max)


def msnn_gain(prob: Problem, theta, tuned: dict, say) -> dict:
    """The tuned stack with its MS-NN weights put back to the supervised fit, on the
    held-out plants: what the MS-NN tuning itself bought."""
    say("MS-NN gain: the tuned stack with the supervised MS-NN weights ...")
    t = prob.unravel(jnp.asarray(theta))
    t = t.replace(msnn=prob.t0.msnn)
    sup = prob.evaluate([np.asarray(ravel_pytree(t)[0])], prob.held_cars)[0]
    return {"tuned_msnn": tuned, "supervised_msnn": sup}


def held_out(prob: Problem, finals: dict, cars, track=None, plant: str | None = None) -> dict:
    """Every method's final point (the grid's aside) and the reference on ``track`` (default
    the tuning's) with ``plant``, on ``cars`` (an int: that many copies of the scenario's
    nominal car): the first method's figures, and all under ``methods``."""
    st = prob.st
    sc = tuning_scenario(st, prob.track if track is None else track, prob.envelope,
                         prob.msnn, plant)
    if isinstance(cars, int):
        cars = jax.tree_util.tree_map(lambda a: jnp.stack([a] * cars), sc.params.vehicle)
    keys = [k for k in finals if k != "grid"]
    res = prob.evaluate([finals[k] for k in keys], cars, sc)
    out = {**res[0], "methods": dict(zip(keys, res))}
    ref_sc = reference_scenario(prob, track, plant)
    out["methods"]["reference_extended"] = out["methods"]["initial"] if ref_sc is None \
        else prob.evaluate([None], cars, ref_sc)[0]
    return out


def held_out_track(prob: Problem, track: str, finals: dict, say) -> dict:
    say(f"held-out track {track}: the tuned stack, the baselines and the reference ...")
    from rrjax.scenario import resolve_track

    return {"track": track, **held_out(prob, finals, prob.held_cars, resolve_track(track))}


def held_out_mjx(prob: Problem, finals: dict, say) -> dict:
    """Laps on the MuJoCo multibody car (the preset, ``mjx_seeds`` sensor-noise seeds)."""
    st = prob.st
    try:
        from rrjax.dynamics.mjx_car import require_mjx

        require_mjx()
    except ImportError as e:
        say(f"held-out MJX car skipped: {e}")
        return {"skipped": str(e)}
    say(f"held-out MuJoCo multibody car ({st.mjx_seeds} sensor seeds) ...")
    return held_out(prob, finals, st.mjx_seeds, plant="mjx")


def plot_curve(path, hist):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(8, 3))
    steps = [h["step"] + 1 for h in hist]
    ax[0].plot(steps, [h["objective"] for h in hist], "o-", ms=3)
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("objective J")
    ax[1].plot(steps, [h["progress_laps"] for h in hist], "o-", ms=3)
    ax[1].set_xlabel("step")
    ax[1].set_ylabel("progress in T [laps]")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_vs_wall(path, curve: dict, reference: dict):
    """Held-out lap time and crash rate of each method's best point against wall clock."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    for m, pts in curve.items():
        w = [p["wall_s"] for p in pts]
        lt = [np.nan if p["lap_time_s"] is None else p["lap_time_s"] for p in pts]
        ax[0].plot(w, lt, "o-", ms=4, label=m)
        ax[1].plot(w, [p["crash_rate"] for p in pts], "o-", ms=4, label=m)
    if reference.get("lap_time_s") is not None:
        ax[0].axhline(reference["lap_time_s"], color="k", ls="--", lw=1,
                      label="hand-found extended")
    ax[1].axhline(reference["crash_rate"], color="k", ls="--", lw=1)
    ax[0].set_ylabel("held-out lap time [s]")
    ax[1].set_ylabel("held-out crash rate")
    for a in ax:
        a.set_xlabel("wall clock [s]")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)

