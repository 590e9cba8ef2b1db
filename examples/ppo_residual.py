"""A steering residual on Pure Pursuit, learnt by PPO on randomised cars (rrjax.env + rejax).

    pip install -e ".[rl]"
    python examples/ppo_residual.py --out runs/ppo_residual [--timesteps 3000000]

The environment is :class:`rrjax.env.RoboRacerEnv` on Track B: the base stack is Pure
Pursuit with kinematic steering at the raceline's speeds, the action a steering correction of
at most ``--residual`` rad, held for ``--repeat`` ticks (a 50 Hz policy by default), on a
randomised car from a random start each episode; the reward is progress along the raceline
with the crash and steering-rate terms (``rrjax.env.core``). rejax's PPO (Gaussian policy,
two 64-unit layers, normalised observations) trains it in chunks; after each chunk the
policy and the optimiser state are saved (``--out``: ``checkpoint.pkl``; a second run
resumes from it) and the learning curve printed.

Then PP and PP + residual are driven for two laps from the standard start on held-out cars
(seeds the training never drew), on Track A (a track the policy never saw) and on the MJX
multibody car, and compared by lap time, mean deviation, RMS steering rate and crash rate
(``results.json``, a markdown table on stdout).
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from pathlib import Path

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--out", default="runs/ppo_residual")
p.add_argument("--timesteps", type=float, default=3e6, help="policy steps in all")
p.add_argument("--chunk", type=float, default=2.5e5, help="policy steps per saved chunk")
p.add_argument("--num-envs", type=int, default=64)
p.add_argument("--num-steps", type=int, default=128, help="steps per env per PPO update")
p.add_argument("--repeat", type=int, default=3, help="ticks per policy step")
p.add_argument("--residual", type=float, default=0.1, help="largest correction [rad]")
p.add_argument("--lr", type=float, default=3e-4)
p.add_argument("--rate-weight", type=float, default=0.02,
               help="reward's steering-rate weight (rrjax.env default 0.02)")
p.add_argument("--crash-penalty", type=float, default=10.0)
p.add_argument("--seed", type=int, default=0)
p.add_argument("--eval-cars", type=int, default=64)
p.add_argument("--msnn", default=None,
               help="an MS-NN (directory or params.json, e.g. reproduce/msnn/extended_n1_w9): "
                    "PP + MS-NN joins the comparison")
ARGS = p.parse_args()

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

try:
    import rejax
except ImportError:
    sys.exit("examples/ppo_residual.py needs rejax: pip install -e \".[rl]\"")

from rrjax.env import RoboRacerEnv  # noqa: E402
from rrjax.deploy.bundle import drive_bundle, residual_arrays, write_bundle  # noqa: E402
from rrjax.scenario import build, offline_precision  # noqa: E402

offline_precision()
OUT = Path(ARGS.out)
OUT.mkdir(parents=True, exist_ok=True)
STACK = "pp-kinematic-raceline"


def make_env(track="B", plant=None, stack=STACK, **kw):
    msnn = ARGS.msnn if "msnn" in stack else None
    sc = build(track, stack, "nominal", "paper", laps=2, plant=plant, msnn=msnn)
    return RoboRacerEnv(scenario=sc, action="steer_residual", residual_max=(ARGS.residual,),
                        repeat=ARGS.repeat, rate_weight=ARGS.rate_weight,
                        crash_penalty=ARGS.crash_penalty, **kw)


env = make_env()
EVAL_ENVS = {"Track B, held-out cars": ("B", None, 10_000),
             "Track A (unseen), held-out cars": ("A", None, 10_001),
             "Track B, MJX multibody car": ("B", "mjx", 10_002)}
EVAL_ENVS = {name: (make_env(t, pl), make_env(t, pl, "pp-msnn-raceline") if ARGS.msnn
                    else None, seed) for name, (t, pl, seed) in EVAL_ENVS.items()}
# the references are solved (float64); the loop runs in float32, and so does rejax
jax.config.update("jax_enable_x64", False)
params = env.default_params
chunk = int(ARGS.chunk)
algo = rejax.PPO.create(
    env=env, env_params=params, total_timesteps=chunk, eval_freq=chunk,
    skip_initial_evaluation=True, num_envs=ARGS.num_envs, num_steps=ARGS.num_steps,
    num_epochs=4, num_minibatches=8, learning_rate=ARGS.lr, gamma=0.99, gae_lambda=0.95,
    clip_eps=0.2, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5,
    normalize_observations=True, agent_kwargs={"hidden_layer_sizes": (64, 64),
                                               "activation": "tanh"})
train = jax.jit(lambda ts: algo.train(train_state=ts))
ckpt = OUT / "checkpoint.pkl"
if ckpt.exists():
    with open(ckpt, "rb") as f:
        saved = pickle.load(f)
    # the train state's class is made at run time: its leaves are saved, its structure rebuilt
    tree = jax.tree_util.tree_structure(algo.init_state(jax.random.PRNGKey(ARGS.seed)))
    ts = jax.tree_util.tree_unflatten(tree, [jnp.asarray(x) for x in saved["leaves"]])
    curve = saved["curve"]
    print(f"resuming from {ckpt} at {curve[-1]['steps']:.0f} steps", flush=True)
else:
    ts, curve = algo.init_state(jax.random.PRNGKey(ARGS.seed)), []
t0 = time.time()
wall0 = curve[-1]["wall_s"] if curve else 0.0
while not curve or curve[-1]["steps"] < ARGS.timesteps:
    ts, (lengths, returns) = train(ts)
    steps = int(ts.global_step)
    curve.append({"steps": steps, "wall_s": wall0 + time.time() - t0,
                  "eval_return": float(jnp.mean(returns)),
                  "eval_length": float(jnp.mean(lengths))})
    tmp = ckpt.with_suffix(".tmp")          # written whole, then renamed: never half a file
    with open(tmp, "wb") as f:
        pickle.dump({"leaves": [np.asarray(x) for x in jax.tree_util.tree_leaves(ts)],
                     "curve": curve}, f)
    tmp.replace(ckpt)
    print(f"  {steps:>9d} steps  {curve[-1]['wall_s']:7.1f} s  eval return "
          f"{curve[-1]['eval_return']:7.2f}  length {curve[-1]['eval_length']:6.1f}",
          flush=True)
train_s = curve[-1]["wall_s"]


def policy_fn(ts):
    """The deterministic policy: the Gaussian's mean on the normalised observation."""
    rms = ts.obs_rms_state

    def act(obs):
        x = (obs - rms.mean) / jnp.sqrt(rms.var + 1e-8)
        dist = algo.actor.apply(ts.actor_ts.params, x[None], method="_action_dist")
        return jnp.clip(dist.mean()[0], -1.0, 1.0)
    return act


act = policy_fn(ts)
results = {"train_s": train_s, "curve": curve, "args": vars(ARGS), "eval": {}}
for name, (e, e_msnn, seed) in EVAL_ENVS.items():
    n = ARGS.eval_cars if "MJX" not in name else min(ARGS.eval_cars, 16)
    results["eval"][name] = {"PP": e.drive(None, n, seed),
                             "PP + PPO residual": e.drive(act, n, seed)}
    if e_msnn is not None:
        results["eval"][name]["PP + MS-NN"] = e_msnn.drive(None, n, seed)
    (OUT / "results.json").write_text(json.dumps(results, indent=1))
    print(f"  evaluated {name}", flush=True)

with open(OUT / "policy.pkl", "wb") as f:
    pickle.dump({"actor": jax.tree_util.tree_map(np.asarray, ts.actor_ts.params),
                 "obs_mean": np.asarray(ts.obs_rms_state.mean),
                 "obs_var": np.asarray(ts.obs_rms_state.var),
                 "residual_max": ARGS.residual, "repeat": ARGS.repeat}, f)

# the deploy bundles: PP alone and PP + the residual, each lapped by rrdeploy on the car
sc = env.scenario
res = residual_arrays(jax.tree_util.tree_map(np.asarray, ts.actor_ts.params),
                      ts.obs_rms_state.mean, ts.obs_rms_state.var, ARGS.residual, ARGS.repeat)
results["rrdeploy"] = {}
for name, r in (("PP", None), ("PP + PPO residual", res)):
    path = OUT / ("bundle_pp" if r is None else "bundle_pp_residual")
    write_bundle(path, sc.ref64, sc.params, sc.config, residual=r)
    results["rrdeploy"][name] = drive_bundle(path, laps=2)
(OUT / "results.json").write_text(json.dumps(results, indent=1))
print(f"\ntrained {curve[-1]['steps']} policy steps ({curve[-1]['steps'] * ARGS.repeat} ticks) "
      f"in {train_s:.0f} s\n")
print("| case | stack | crash rate | lap time [s] | mean dev [cm] | RMS steer rate [rad/s] |")
print("|---|---|---:|---:|---:|---:|")
fmt = lambda v, f: "-" if v is None else format(v, f)
for name, rows in results["eval"].items():
    for stack, r in rows.items():
        print(f"| {name} ({r['cars']}) | {stack} | {r['crash_rate']:.3f} | "
              f"{fmt(r['lap_time_s'], '.3f')} | {fmt(r['mean_dev_cm'], '.2f')} | "
              f"{fmt(r['rms_steer_rate'], '.3f')} |")
print("\n| rrdeploy driving the bundle (nominal car, 2 laps) | laps | lap time [s] | max dev [cm] "
      "| crashed |")
print("|---|---:|---:|---:|---|")
for name, r in results["rrdeploy"].items():
    print(f"| {name} | {r['laps_done']} | {fmt(r['lap_time_s'], '.3f')} | "
          f"{100 * r['max_dev_m']:.1f} | {r['crashed']} |")
