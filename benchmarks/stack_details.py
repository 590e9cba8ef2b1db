"""The stack's open details (issue 18): lap times of PP and CL + MS-NN with and
without FBGA on Track B at the nominal envelope of rrjax reproduce, per switch variant of
``StackConfig`` (3 sensor-noise seeds, 3 laps each).

    python benchmarks/stack_details.py REPRODUCE_DIR     # a finished rrjax reproduce output
    python benchmarks/stack_details.py REPRODUCE_DIR --side raceline
    python benchmarks/stack_details.py REPRODUCE_DIR --side gain

``--side raceline`` switches the details of the stack *without* replanning instead (its speed
read, ``raceline_speed``) against the default FBGA stack; ``--side gain`` scales the car's
speed-loop gain (``speed_kp`` and ``speed_ki``, 0.5x-4x) under both stacks.
"""
import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax; jax.config.update("jax_enable_x64", True)
import dataclasses, json, sys, numpy as np, jax.numpy as jnp
from rrjax.stack.envelopes import search_envelope
from rrjax.msnn.io import load
from rrjax.scenario import build
from rrjax.stack.batch import batched_runner, stack_params
from rrjax.experiments.reproduce.runs import _flying_max  # laps after the spawn lap
src = sys.argv[1]
side = sys.argv[sys.argv.index("--side") + 1] if "--side" in sys.argv else "fbga"
if side not in ("fbga", "raceline", "gain"):
    raise SystemExit(f"--side must be fbga, raceline or gain, got {side!r}")
env_doc = json.load(open(f"{src}/stages/envelopes.json"))
env = search_envelope(env_doc["nominal_scale"])
msnn = load(f"{src}/msnn/extended_n1_w9")
variants = {"default": {}, "start=plan": {"fbga_start": "plan"},
            "curvature=tracker": {"fbga_curvature": "tracker"},
            "end=raceline": {"fbga_end": "raceline"},
            "command=preview+ff": {"speed_command": "preview+ff"},
            "tracker+plan": {"fbga_curvature": "tracker", "fbga_start": "plan"},
            "curvature=raceline": {"fbga_curvature": "raceline"},
            "raceline+plan": {"fbga_curvature": "raceline", "fbga_start": "plan"}}
if side == "raceline":
    variants = {"default": {}, "speed read at the car": {"raceline_speed": "position"}}
GAINS = (0.5, 1.0, 2.0, 4.0)
if side == "gain":
    variants = {f"speed-loop gain x{g:g}": g for g in GAINS}


def with_gain(sc, g):
    """The scenario on a car whose speed loop's kp and ki are g times the preset's."""
    v = sc.params.vehicle
    return dataclasses.replace(sc, params=sc.params.replace(
        vehicle=v.replace(speed_kp=v.speed_kp * g, speed_ki=v.speed_ki * g)))
seeds = 3


def laps(sc):
    """(mean lap time of the finished laps or None, crash rate, top speed after lap 1)."""
    P = stack_params([sc.params] * seeds)
    K = jnp.stack([jax.random.PRNGKey(1000 + k) for k in range(seeds)])
    m, _ = batched_runner(sc.config, sc.n_ticks())(sc.ref, P, K, sc.s0)
    lt = np.asarray(m["lap_time_s"]); done = np.asarray(m["completed"])
    return float(np.mean(lt[done])) if done.any() else None, float(np.mean(np.asarray(m["crashed_any"]))), _flying_max(m["max_v"], m["completed"])


rows = []
for ctrl in ("pp", "cl"):
    def scenario(velocity, **kw):
        return build("B", f"{ctrl}-msnn-{velocity}", env, msnn=msnn, laps=3, n_knots=400, **kw)
    # the side that no variant changes is run once
    if side == "fbga":
        none = laps(scenario("raceline"))
    elif side == "raceline":
        fb = laps(scenario("fbga"))
    for name, kw in variants.items():
        if side == "gain":
            none = laps(with_gain(scenario("raceline"), kw))
            fb = laps(with_gain(scenario("fbga"), kw))
        elif side == "fbga":
            fb = laps(scenario("fbga", **kw))
        else:
            none = laps(scenario("raceline", **kw))
        (t0, c0, v0), (t, c, v) = none, fb
        rows.append((ctrl.upper(), name, t0, t,
                     None if t is None or t0 is None else 100 * (t / t0 - 1),
                     c, c0, v0, v))
        print(rows[-1], flush=True)
kind = {"fbga": "FBGA variant", "raceline": "no-replanning variant", "gain": "car"}[side]
print(f"\n| stack | {kind} | lap, no replanning [s] | lap, FBGA [s] | FBGA vs none | crash rate FBGA / none | max v none / FBGA |")
print("|---|---|---:|---:|---:|---:|---:|")
for r in rows:
    print(f"| {r[0]} + MS-NN | {r[1]} | {'-' if r[2] is None else f'{r[2]:.3f}'} | {'-' if r[3] is None else f'{r[3]:.3f}'} | {'-' if r[4] is None else f'{r[4]:+.1f} %'} | {r[5]:.2f} / {r[6]:.2f} | {r[7]:.2f} / {r[8]:.2f} |")
