"""What a tuning run is: its settings (:class:`TuneSettings`, fingerprinted for resume), the
tuned quantities by name (:class:`Tunables`, in the optimiser's coordinates, read back from a
``tune.json`` by :meth:`Tunables.from_final`), the randomisation spreads and the envelopes it
starts from."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from flax import struct

from rrjax.components import registry
from rrjax.scenario import Stack
from rrjax.stack.envelopes import REPRODUCE_SCALES, search_envelope

from rrjax.train import search


FWD_MAX = 32


KNOWN = ("ggv", "ggv_knots", "lookahead", "msnn", "preview")


# The tuning's domain randomisation (log-normal relative spreads, see
# :mod:`rrjax.dynamics.randomize`), wide enough to hold the MuJoCo multibody car within about
# 2 sigma of the preset. The multibody car has no single-track parameters of its own; what it
# behaves like was measured (``python benchmarks/identify.py --plant mjx``, RESULTS.md): its
# single-track equivalent has +15 % / +21 % front / rear cornering stiffness (mu B_f, mu B_r),
# +9.6 % lateral limit (``rrjax plant report --plant mjx``), a steering dead time 3 ticks
# (20 ms) longer, steering lag +2 %, speed gain +7 %, acceleration lag -10 %. The dead time is
# a static ring buffer and cannot be randomised under ``vmap``; the spread of the steering lag
# carries it (20 ms more lag is +22 %, 1.1 sigma at 0.2).
ROBUST_SPREADS = {"mu": 0.06, "m": 0.05, "Iz": 0.10, "steer_tau": 0.20, "B_f": 0.12,
                  "B_r": 0.12, "speed_kp": 0.10, "accel_tau": 0.10}


SPREADS = {"robust": ROBUST_SPREADS, "default": None}


# settings that neither the compiled objective nor the plants depend on
OUTSIDE_PROBLEM = ("steps", "baselines", "baseline_budget_s", "es_std", "search_radius",
                   "held_out_track", "eval_chunk", "mjx_seeds", "grid_ggv", "grid_lookahead")


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    track: str = "B"
    params: tuple = ("ggv", "lookahead", "msnn", "preview")
    steering: str = "msnn"        # the stack is <controller> + <steering> + <velocity>
    controller: str = "pp"        # a registered path tracker (rrjax.components.registry)
    ggv: str = "reproduce"        # the raceline's envelope and the starting FBGA envelope:
                                  # a name, a TUM ggv.csv, or "reproduce" (the reference's)
    reference: str = ""           # a rrjax reproduce directory (its extended envelope) or ""
    steps: int = 40
    lr: float = 0.03
    batch: int = 8                # training plants per step
    held_out: int = 16
    horizon_s: float = 7.0        # T of the objective [s] (longer than a lap: every corner)
    w_dev: float = 20.0
    w_bar: float = 200.0
    w_risk: float = 1.0           # weight of the CVaR term
    risk_alpha: float = 0.25      # the worst share of the cars the CVaR averages
    spreads: str = "robust"       # the plants' randomisation (:data:`SPREADS`)
    baselines: tuple = search.METHODS
    baseline_budget_s: float | None = None   # each baseline's wall clock (None: the gradient's)
    es_std: float = 0.1           # CMA-ES initial step in normalised coordinates
    search_radius: float = 0.3    # dense random search box in normalised coordinates
    grid_ggv: tuple = (0.8, 0.9, 1.0, 1.1, 1.2, 1.3)
    grid_lookahead: tuple = (0.8, 1.0, 1.2)
    eval_laps: int = 2
    # full-lap evaluations per compiled batch; None: 32 on a CPU, 4096 on a GPU (where a
    # small batch costs what its kernel launches cost: the 12 x 1024 grid of tune --quick
    # --batch 1024 did not finish in 230 s on an H200 in chunks of 32)
    eval_chunk: int | None = None
    held_out_track: str = "auto"  # "auto": A when tuned on B, B when on A; "" none
    mjx_seeds: int = 2            # held-out laps on the MuJoCo car (sensor seeds; 0 none)
    seed: int = 0
    preset: str = "paper"         # the car the stack is tuned on (and its plants around it)
    v_max: float | None = None    # envelope top speed (default 0.96 x the preset car's)
    track_options: tuple = ()     # map options of the track ((name, value) pairs)
    ggv_knots: int = 3            # speed knots of the ggv_knots group (0 to the top speed)
    velocity: str = "fbga"        # a registered speed source

    @classmethod
    def make(cls, quick: bool, **kw) -> "TuneSettings":
        if quick:
            base = dict(steps=15, batch=4, held_out=8, horizon_s=5.5,
                        grid_ggv=(0.9, 1.0, 1.1, 1.2), grid_lookahead=(0.8, 1.0, 1.2))
            base.update(kw)
            return cls(**base)
        return cls(**kw)

    def check(self) -> None:
        for slot in ("controller", "steering", "velocity"):
            if getattr(self, slot) not in registry.names(slot):
                raise ValueError(f"tune: {slot} must be one of {registry.names(slot)}, got "
                                 f"{getattr(self, slot)!r}")
        own = self.own_components()
        groups = KNOWN + tuple(own)
        bad = [n for n in self.params if n.split(".")[0] not in groups]
        if bad or not self.params:
            raise ValueError(f"tune: --params must be a comma list of {KNOWN}, a component's "
                             f"name (all its tunable fields; this stack's: "
                             f"{ {n: tunable_fields(*own[n]) for n in own} }) or NAME.FIELD, "
                             f"got {','.join(self.params)}")
        for n in self.params:
            head, dot, field = n.partition(".")
            if head in KNOWN:
                continue
            if not tunable_fields(*own[head]):
                raise ValueError(f"tune: {own[head][0]} {head} declares no tunable fields")
            if dot and field not in tunable_fields(*own[head]):
                raise ValueError(f"tune: {n}: {head}'s tunable fields are "
                                 f"{tunable_fields(*own[head])}")
        if "lookahead" in self.params and self.controller not in ("pp", "cl"):
            raise ValueError("tune: lookahead is PP's and CL's look-ahead schedule; "
                             f"{self.controller}'s own numbers are --params {self.controller}")
        if self.steering == "msnn" and not registry.component(
                "controller", self.controller).msnn:
            raise ValueError(f"tune: {self.controller} steers by its own law (no MS-NN): "
                             "use --steering kinematic")
        if {"ggv", "ggv_knots"} & set(self.params) and self.velocity != "fbga":
            raise ValueError(f"tune: ggv and ggv_knots are FBGA's envelope; the {self.velocity} "
                             f"speed source's own numbers are --params {self.velocity}")
        if "ggv_knots" in self.params and self.ggv_knots < 2:
            raise ValueError(f"tune: ggv_knots needs >= 2 speed knots, got {self.ggv_knots}")
        if "msnn" in self.params and self.steering != "msnn":
            raise ValueError("tune: msnn in --params needs steering 'msnn'")
        if self.spreads not in SPREADS:
            raise ValueError(f"tune: spreads must be one of {tuple(SPREADS)}, got "
                             f"{self.spreads!r}")
        if not 0.0 < self.risk_alpha <= 1.0 or self.w_risk < 0:
            raise ValueError("tune: risk_alpha must be in (0, 1] and w_risk >= 0, got "
                             f"{self.risk_alpha}, {self.w_risk}")
        bad = [b for b in self.baselines if b not in search.METHODS]
        if bad:
            raise ValueError(f"tune: unknown baseline(s) {bad}, expected {search.METHODS}")

    def stack(self) -> Stack:
        return Stack(self.controller, self.steering, self.velocity)

    def own_components(self) -> dict:
        """``{name: (slot, name)}`` of the stack's three components (a name in two slots is
        refused: ``--params NAME`` could not say which)."""
        out = {}
        for slot in ("controller", "steering", "velocity"):
            name = getattr(self, slot)
            if name in out:
                raise ValueError(f"tune: {name!r} names both the {out[name][0]} and the {slot}"
                                 "; rename one of them to tune its fields")
            out[name] = (slot, name)
        return out

    def component_fields(self) -> dict:
        """``{component key: fields}``: the components' fields tuned (``--params NAME`` all
        of its ``tunable``, ``NAME.FIELD`` one), keyed as :attr:`StackParams.components`
        keys them (:func:`rrjax.stack.config.component_key`)."""
        from rrjax.stack.config import component_key

        own, out = self.own_components(), {}
        for n in self.params:
            head, _, field = n.partition(".")
            if head in own and head not in KNOWN:
                slot, name = own[head]
                got = out.setdefault(component_key(slot, name), [])
                got += [field] if field else list(tunable_fields(slot, name))
        return {k: tuple(dict.fromkeys(v)) for k, v in out.items()}

    def fingerprint(self) -> str:
        """Identifies the optimisation problem (``steps``, the baselines and the held-out
        evaluation excluded: a longer run resumes a shorter one)."""
        d = dataclasses.asdict(self)
        for k in OUTSIDE_PROBLEM + ("held_out",):
            d.pop(k)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def tunable_fields(slot: str, name: str) -> tuple:
    return tuple(registry.component(slot, name).tunable)


@struct.dataclass
class Tunables:
    """The tuned quantities by name, in the optimiser's coordinates: positive ones as logs.

    ``ggv``: ``{"ax_scale", "ay_scale"}`` (logs); ``ggv_knots``: ``{"ax_max", "ax_min",
    "ay_max"}`` (logs of the limits' sizes at the envelope's speed knots); ``lookahead``: ``{"l_min", "l_max"}`` (logs,
    ``l_min`` clipped to ``l_max`` when applied); ``msnn``: ``{"hd", "taps"}`` (the weights
    themselves); ``preview``: ``{"speed_preview"}`` (log). A field not tuned is ``None``.
    ``jax.flatten_util.ravel_pytree`` turns it into the flat vector the optimiser and
    forward-mode gradients work on, and back.
    """

    ggv: dict | None = None
    ggv_knots: dict | None = None
    lookahead: dict | None = None
    msnn: dict | None = None
    preview: dict | None = None
    components: dict | None = None     # {component key: {field: log value}}

    @classmethod
    def of(cls, p, names, fields: dict | None = None) -> "Tunables":
        """The current values of ``names`` (a subset of :data:`KNOWN`) and of the components'
        ``fields`` (``{component key: fields}``) in ``p``."""
        f32 = lambda a: jnp.asarray(a, jnp.float32)
        return cls(
            ggv={"ax_scale": jnp.log(f32(p.ggv.ax_scale)),
                 "ay_scale": jnp.log(f32(p.ggv.ay_scale))} if "ggv" in names else None,
            ggv_knots={"ax_max": jnp.log(f32(p.ggv.ax_max)),
                       "ax_min": jnp.log(-f32(p.ggv.ax_min)),
                       "ay_max": jnp.log(f32(p.ggv.ay_max))} if "ggv_knots" in names else None,
            lookahead={"l_min": jnp.log(f32(p.lookahead.l_min)),
                       "l_max": jnp.log(f32(p.lookahead.l_max))} if "lookahead" in names
            else None,
            msnn={"hd": f32(p.msnn.hd), "taps": f32(p.msnn.taps)} if "msnn" in names else None,
            preview={"speed_preview": jnp.log(f32(p.speed_preview))} if "preview" in names
            else None,
            components=component_logs(p, fields) if fields else None)

    @classmethod
    def from_final(cls, final: dict, names, keys: tuple = ()) -> "Tunables":
        """The values a ``tune.json`` records as ``final`` (:func:`describe`: natural units)
        back in these coordinates (float64 logs where x64 is on, so ``apply`` gives the
        recorded numbers to ~1e-16), for the groups ``names`` and the components' own fields
        under ``final[key]`` for each component key of ``keys`` there. With ``ggv_knots`` the parameters must already hold a
        speed table of the recorded length (:func:`rrjax.train.tune.problem.speed_knots`)."""
        def log(group, key):
            v = np.asarray(final[group][key], dtype=float)
            return jnp.asarray(np.log(np.abs(v)))
        pick = lambda group, keys: {k: log(group, k) for k in keys} if group in names else None
        own = {k: final[k] for k in keys if final.get(k)}
        return cls(ggv=pick("ggv", ("ax_scale", "ay_scale")),
                   ggv_knots=pick("ggv_knots", ("ax_max", "ax_min", "ay_max")),
                   lookahead=pick("lookahead", ("l_min", "l_max")),
                   msnn={k: jnp.asarray(np.asarray(final["msnn"][k], dtype=float))
                         for k in ("hd", "taps")} if "msnn" in names else None,
                   preview=pick("preview", ("speed_preview",)),
                   components={c: {k: jnp.asarray(np.log(float(v))) for k, v in f.items()}
                               for c, f in own.items()} if own else None)

    def apply(self, p):
        """``p`` with these values."""
        if self.ggv is not None:
            p = p.replace(ggv=p.ggv.replace(ax_scale=jnp.exp(self.ggv["ax_scale"]),
                                            ay_scale=jnp.exp(self.ggv["ay_scale"])))
        if self.ggv_knots is not None:
            k = self.ggv_knots
            p = p.replace(ggv=p.ggv.replace(ax_max=jnp.exp(k["ax_max"]),
                                            ax_min=-jnp.exp(k["ax_min"]),
                                            ay_max=jnp.exp(k["ay_max"])))
        if self.lookahead is not None:
            lo, hi = jnp.exp(self.lookahead["l_min"]), jnp.exp(self.lookahead["l_max"])
            p = p.replace(lookahead=p.lookahead.replace(l_min=jnp.minimum(lo, hi), l_max=hi))
        if self.msnn is not None:
            p = p.replace(msnn=p.msnn.replace(hd=self.msnn["hd"], taps=self.msnn["taps"]))
        if self.preview is not None:
            p = p.replace(speed_preview=jnp.exp(self.preview["speed_preview"]))
        if self.components is not None:
            comps = dict(p.components)
            for name, vals in self.components.items():
                own = comps[name]
                comps[name] = own.replace(**{k: jnp.exp(v).astype(jnp.asarray(
                    getattr(own, k)).dtype) for k, v in vals.items()})
            p = p.replace(components=comps)
        return p

    def step_scale(self) -> "Tunables":
        """The optimiser's unit step of each value: 1 in log space; MS-NN weights move at
        5 % of their own size (fine-tuning)."""
        ones = lambda d: jax.tree_util.tree_map(jnp.ones_like, d)
        return Tunables(
            ggv=ones(self.ggv), ggv_knots=ones(self.ggv_knots), lookahead=ones(self.lookahead),
            preview=ones(self.preview), components=ones(self.components),
            msnn=jax.tree_util.tree_map(lambda w: 0.05 * (jnp.abs(w) + 0.01), self.msnn))

    def names(self) -> list:
        """One name per scalar, in ``ravel_pytree`` order (``ggv.ax_scale``, ``msnn.hd[0]``)."""
        out = []
        for field in ("ggv", "ggv_knots", "lookahead", "msnn", "preview"):
            d = getattr(self, field)
            for k in sorted(d or {}):
                size = int(np.size(d[k]))
                out += [f"{field}.{k}"] if field in ("ggv", "lookahead", "preview") else \
                    [f"{field}.{k}[{i}]" for i in range(size)]
        for name in sorted(self.components or {}):
            out += [f"{name}.{k}" for k in sorted(self.components[name])]
        return out


def component_logs(p, fields: dict) -> dict:
    """The logs of the components' tuned fields (``{key: fields}``; each must be > 0:
    tuned in log space)."""
    out = {}
    for key, names in fields.items():
        own, vals = p.components.get(key), {}
        for k in names:
            v = float(np.asarray(getattr(own, k)))
            if not v > 0:
                raise ValueError(f"tune: {key}.{k} is {v:g}; tuned fields are moved in log "
                                 "space and must start > 0")
            vals[k] = jnp.log(jnp.asarray(v, jnp.float32))
        out[key] = vals
    return out


def describe(p, names, fields: dict | None = None) -> dict:
    out = {}
    for key, names_k in (fields or {}).items():
        own = p.components[key]
        out[key] = {k: float(np.asarray(getattr(own, k))) for k in names_k}
    if "ggv" in names:
        out["ggv"] = {"ax_scale": float(p.ggv.ax_scale), "ay_scale": float(p.ggv.ay_scale)}
    if "ggv_knots" in names:
        out["ggv_knots"] = {k: np.asarray(getattr(p.ggv, k)).tolist() for k in
                            ("v_grid", "ax_max", "ax_min", "ay_max")}
    if "lookahead" in names:
        out["lookahead"] = {"l_min": float(p.lookahead.l_min), "l_max": float(p.lookahead.l_max)}
    if "msnn" in names:
        out["msnn"] = {"hd": np.asarray(p.msnn.hd).tolist(),
                       "taps": np.asarray(p.msnn.taps).tolist()}
    if "preview" in names:
        out["preview"] = {"speed_preview": float(p.speed_preview)}
    return out


def step_key(st: TuneSettings, step: int):
    """The key of step (or generation) ``step``: the plants' start states and noise."""
    return jax.random.PRNGKey(st.seed * 1000 + step)


def tuning_envelope(st: TuneSettings):
    """The tuning's raceline and starting FBGA envelope."""
    if st.ggv == "reproduce":
        return reference_envelope(st)
    return st.ggv


def reference_envelope(st: TuneSettings):
    """The hand-found extended envelope of ``rrjax reproduce``: from ``st.reference`` (a
    reproduce directory) or the full run's (``reproduce-extended``:
    :data:`rrjax.stack.envelopes.REPRODUCE_SCALES`)."""
    scale = REPRODUCE_SCALES["extended"]
    if st.reference:
        path = Path(st.reference) / "stages" / "envelopes.json"
        try:
            scale = float(json.loads(path.read_text())["extended_scale"])
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"tune: reference {st.reference}: expected a rrjax reproduce "
                             f"directory with stages/envelopes.json (extended_scale): {e}") \
                from None
    return search_envelope(scale)

