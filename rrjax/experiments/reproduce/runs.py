"""Settings, the shared context and the batched runs of ``rrjax reproduce``: one rollout per
group of scenarios, the health test and the envelope-scale search."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rrjax.dynamics import preset as vehicle_preset
from rrjax.fbga_jax import GGV
from rrjax.scenario import Stack, build
from rrjax.stack.batch import batched_runner, stack_params
from rrjax.stack.envelopes import envelope_limits, search_envelope
from rrjax.stack.metrics import NON_FINITE
from rrjax.stack.reference import stack_references


MAX_DEV_M = 0.20
MAX_RMS_V_ERR = 0.5
N_KNOTS = 400

# The paper's closed-loop feasibility indicators (Sec. V-A: an envelope grows "until
# closed-loop instability occurs, defined by excessive path or velocity errors, track bounds
# violations, or loss of control"); the paper gives no thresholds. Name -> (threshold, unit,
# where the value comes from). A run breaks an indicator when it is past its threshold.
INDICATORS = {
    "path error": (100 * MAX_DEV_M, "cm", "rrjax: max deviation from the raceline; about "
                   "twice the largest the paper reports on a lapped run (9.2 cm, Table III, "
                   "CL)"),
    "velocity error": (MAX_RMS_V_ERR, "m/s", "rrjax: RMS speed error over a lap; about 10 % "
                       "of the top speeds the paper reaches (4.0-4.5 m/s, Table IV)"),
    "track bounds violation": (0.0, "", "the car's footprint outside the track's bounds (the "
                               "paper's crash)"),
    "loss of control": (0.0, "", "a lap not finished in the run's time (a spin or a stop; a "
                        "slip-angle test is not modelled) or the plant's numbers not finite"),
}


def indicators_broken(m) -> list:
    """The :data:`INDICATORS` a run breaks, by name: ``m`` is a rollout's metrics (arrays,
    ``crashed_any``) or a :func:`lap_summary` row (one without a path or speed error, as the
    paper's rows, is not tested on those). A crash that left the bounds counts as a bounds
    violation; the laps it never drove are not also a loss of control."""
    if "crashed_any" in m:
        crashed, done = bool(np.any(m["crashed_any"])), bool(np.all(m["completed"]))
    else:
        crashed = bool(m["crashed"])
        done = m.get("lap_time_s") is not None and all(
            x is not None for x in m.get("lap_times_s", [m.get("lap_time_s")]))
    out = []
    for name, key in (("path error", "max_dev_cm"), ("velocity error", "rms_v_err")):
        if m.get(key) is not None and float(np.max(m[key])) > INDICATORS[name][0]:
            out.append(name)
    blew_up = "crash_reason" in m and bool(np.any(np.asarray(m["crash_reason"]) == NON_FINITE))
    if crashed and not blew_up:
        out.append("track bounds violation")
    elif not done or blew_up:
        out.append("loss of control")
    return out


@dataclasses.dataclass(frozen=True)
class Settings:
    quick: bool = False
    nominal_scales: tuple = tuple(np.round(np.arange(1.0, 2.41, 0.05), 3))
    extended_factors: tuple = tuple(np.round(np.arange(1.0, 1.81, 0.025), 4))
    search_laps: int = 3
    search_seeds: int = 3
    laps: int = 3
    # the paper's recipe (Adam 1e-4, batch 200, patience 400) with a budget that lets early
    # stopping end the fits (its 6000 epochs end most of ours before they converge)
    msnn_epochs: int = 30000
    grid_epochs: int = 30000
    timing_calls: int = 300
    sim_seeds: int = 3            # sensor-noise seeds per stack on the MJX car
    preset: str = "paper"         # the virtual car (a preset name or an identified preset.json)
    msnn_target: str = "commanded"  # the MS-NN learns the commanded (or measured) steering
    details: tuple = ()           # ((StackConfig field, value), ...) for every stack
    # the sensitivity study's factors (rrjax.experiments.reproduce.sensitivity.FACTORS and
    # DETAILS); None: all (the quick run too: they share one compiled batch)
    sensitivity_factors: tuple | None = None

    @classmethod
    def make(cls, quick: bool, preset: str = "paper", details: tuple = (),
             msnn_target: str = "commanded") -> "Settings":
        common = {"preset": preset, "details": tuple(details), "msnn_target": msnn_target}
        if not quick:
            return cls(**common)
        return cls(quick=True, nominal_scales=tuple(np.round(np.arange(1.0, 2.41, 0.2), 3)),
                   extended_factors=tuple(np.round(np.arange(1.0, 1.61, 0.1), 3)),
                   search_laps=2, search_seeds=2, laps=2, msnn_epochs=6000, grid_epochs=2000,
                   timing_calls=100, sim_seeds=1, **common)


def base_envelope() -> GGV:
    """The conservative starting point of the search (:data:`rrjax.stack.envelopes.
    SEARCH_BASE`: an ellipse ``ay 3.5, ax +1.2/-1.3``), top speed ``TOP_SPEED``."""
    return search_envelope(1.0)


class Context:
    """What the stages share: output folder, settings, the car, the trained MS-NN."""

    def __init__(self, out, settings: Settings, progress=True):
        self.out = Path(out)
        self.settings = settings
        self.progress = progress
        self.vp, self.vc = vehicle_preset(settings.preset)
        self.msnn = None
        (self.out / "stages").mkdir(parents=True, exist_ok=True)
        (self.out / "figures").mkdir(parents=True, exist_ok=True)
        self.t0 = time.perf_counter()

    def say(self, msg):
        if self.progress:
            print(f"[{time.perf_counter() - self.t0:6.0f} s] {msg}", file=sys.stderr, flush=True)

    def check_settings(self):
        """A rerun reuses finished stages only with the same settings: ``DIR/stages/
        settings.json`` holds them; other settings are refused (nothing is overwritten)."""
        p = self.out / "stages" / "settings.json"
        mine = json.loads(json.dumps(dataclasses.asdict(self.settings), default=json_default))
        if p.exists():
            theirs = json.loads(p.read_text())
            diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
            if diff:
                raise ValueError(f"{self.out} holds a reproduction with other settings "
                                 f"({', '.join(diff)}); use another --out, or delete it")
        else:
            p.write_text(json.dumps(mine, indent=1))

    def stage(self, name):
        p = self.out / "stages" / f"{name}.json"
        return json.loads(p.read_text()) if p.exists() else None

    def save(self, name, doc):
        p = self.out / "stages" / f"{name}.json"
        tmp = p.with_suffix(".tmp")
        tmp.write_text(json.dumps(doc, indent=2, default=json_default))
        tmp.replace(p)
        return doc

    def scenario(self, track, env: GGV, stacks, laps, log_every=0, plant=None,
                 n_knots: int | None = N_KNOTS):
        """The paper car on ``track`` with envelope ``env``, holding ``stacks``."""
        return build(track, [Stack.parse(s) for s in stacks], env, self.settings.preset,
                     self.msnn, plant,
                     jnp.float32, laps=laps, log_every=log_every, n_knots=n_knots,
                     **dict(self.settings.details))


def json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def run_batch(ctx: Context, scenarios, seeds=(0,), vehicles=(None,), details=None):
    """Run the stacks of each scenario (one per envelope; all holding the same stacks, laps
    and plant) for every seed and plant ``vehicles`` (``None``: the scenario's car), as one
    batched rollout. ``details`` (beside ``vehicles``, one each): the values of the
    config's ``"switch"`` details that variant runs. Returns a list of ``{"ref": i,
    "stack": j, "seed": k, "vehicle": v, "metrics": {...}, "log": {...}}``."""
    details = (None,) * len(vehicles) if details is None else tuple(details)
    if len(details) != len(vehicles):
        raise ValueError(f"run_batch: {len(details)} details for {len(vehicles)} vehicles")
    cfg = scenarios[0].config
    jobs, params, refs_b, keys, s0s = [], [], [], [], []
    for i, sc in enumerate(scenarios):
        for j, stack in enumerate(sc.stacks):
            for v, vehicle in enumerate(vehicles):
                for k in seeds:
                    jobs.append({"ref": i, "stack": j, "seed": k, "vehicle": v})
                    params.append(sc.params_for(stack, vehicle=vehicle, details=details[v]))
                    refs_b.append(sc.ref)
                    keys.append(jax.random.PRNGKey(1000 + k))
                    s0s.append(sc.s0)
    n_ticks = max(sc.n_ticks(cfg) for sc in scenarios)
    batched = len(scenarios) > 1
    R = stack_references(refs_b) if batched else scenarios[0].ref
    s0 = jnp.asarray(s0s, jnp.float32) if batched else s0s[0]
    m, logs = batched_runner(cfg, n_ticks, batched)(R, stack_params(params), jnp.stack(keys), s0)
    m = {k: np.asarray(v) for k, v in m.items()}
    logs = {k: np.asarray(v) for k, v in logs._asdict().items()} if logs is not None else None
    for b, job in enumerate(jobs):
        job["metrics"] = {k: v[b] for k, v in m.items()}
        job["log"] = {k: v[b] for k, v in logs.items()} if logs is not None else None
    return jobs


def search(ctx: Context, scales, stacks, label: str):
    """The largest scale of ``scales`` (increasing) at which every stack and seed is healthy,
    with all smaller scales healthy too. Returns ``(scale, rows)``."""
    envs = [search_envelope(float(s)) for s in scales]
    ctx.say(f"{label}: {len(scales)} racelines (Track B) ...")
    scs = [ctx.scenario("B", e, stacks, ctx.settings.search_laps) for e in envs]
    refs = [sc.ref64 for sc in scs]
    seeds = tuple(range(ctx.settings.search_seeds))
    ctx.say(f"{label}: {len(scales) * len(stacks) * len(seeds)} closed-loop runs, one batch ...")
    jobs = run_batch(ctx, scs, seeds)
    rows, best = [], None
    ok_so_far = True
    for i, s in enumerate(scales):
        mine = [j for j in jobs if j["ref"] == i]
        broken = sorted({b for j in mine for b in indicators_broken(j["metrics"])})
        ok = not broken                     # healthy: no run broke an indicator
        worst = max(float(np.max(j["metrics"]["max_dev_cm"])) for j in mine)
        lt = [float(np.nanmean(j["metrics"]["lap_time_s"])) for j in mine
              if j["metrics"]["completed"].any()]
        rows.append({"scale": float(s), **envelope_limits(envs[i]), "healthy": ok,
                     "broken": broken,
                     "crashed": any(bool(j["metrics"]["crashed_any"]) for j in mine),
                     "max_dev_cm": worst, "raceline_lap_time_s": float(refs[i].lap_time),
                     "lap_time_s": float(np.mean(lt)) if lt else None})
        ok_so_far = ok_so_far and ok
        if ok_so_far:
            best = float(s)
    if best is None:
        best = float(scales[0])
        ctx.say(f"{label}: even the smallest scale failed; using it")
    ctx.say(f"{label}: scale {best:g} ({envelope_limits(search_envelope(best))})")
    return best, rows


def _flying_max(per_lap, completed) -> float:
    """The largest value over the laps after the first (``per_lap``: laps on the last axis,
    ``completed`` the same shape, whether each lap was finished). The first lap begins at the
    spawn, at the raceline's speed on its straightest point, so its top speed is that spawn
    speed for every stack alike. It counts only when no later lap was finished (a crash in
    the first or second lap, or a one-lap run): a run that crashed shortly after its first
    lap then reports the maxima of all it drove, as the paper's crashed rows do, not those
    of the few ticks before the crash; the first lap's maxima skip the spawn itself
    (:data:`rrjax.stack.metrics.SPAWN_SETTLE_S`). Each run (leading index) is read apart."""
    x = np.asarray(per_lap, dtype=float)
    x = x.reshape(-1, x.shape[-1])
    done = np.asarray(completed, dtype=bool).reshape(x.shape)
    best = [float(np.max(row[1:] if done_[1:].any() else row)) for row, done_ in zip(x, done)]
    return max(best)


def lap_summary(m, log=None) -> dict:
    done = m["completed"]
    lt = m["lap_time_s"][done]
    return {"lap_time_s": float(np.mean(lt)) if lt.size else None,
            "lap_times_s": [float(x) if c else None for x, c in zip(m["lap_time_s"], done)],
            "mean_dev_cm": float(np.mean(m["mean_dev_cm"][done])) if done.any() else
            float(m["mean_dev_cm"][0]),
            "max_dev_cm": float(np.max(m["max_dev_cm"])),
            "rms_steer_rate": float(np.sqrt(np.mean(m["rms_steer_rate"][done] ** 2)))
            if done.any() else float(m["rms_steer_rate"][0]),
            "rms_steer_rate_5hz": float(np.sqrt(np.mean(m["rms_steer_rate_5hz"][done] ** 2)))
            if done.any() else float(m["rms_steer_rate_5hz"][0]),
            **{k: _flying_max(m[k], done) for k in ("max_v", "max_ax", "max_ay")},
            "rms_v_err": float(np.sqrt(np.mean(m["rms_v_err"][done] ** 2))) if done.any()
            else float(m["rms_v_err"][0]),
            "mean_v_err": float(np.mean(m["mean_v_err"][done])) if done.any()
            else float(m["mean_v_err"][0]),
            "crashed": bool(m["crashed_any"]),
            "crash_time_s": float(m["crash_time"]) if bool(m["crashed_any"]) else None}
