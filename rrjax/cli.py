"""The ``rrjax`` command line.

    rrjax track show A --out track_a.png     bounds, centreline and curvature of a track
    rrjax track export A --out a.csv         the TUM centreline CSV of a track
    rrjax track info A                       length, widths and curvature range
    rrjax plant report --preset paper --out DIR   what the virtual car can do (JSON, ggv.csv)
    rrjax raceline --track A --ggv cautious --out DIR   offline minimum-time raceline
    rrjax msnn train --train T.csv --val V.csv --model extended --n 1 --w 9 --out DIR
    rrjax msnn grid --train T.csv --val V.csv --out DIR   the n x w AIC grid
    rrjax simulate --track A --controller pp --steering kinematic --velocity raceline
                   --ggv cautious --laps 3 --out DIR   one closed-loop run, per-lap metrics
    rrjax sweep CONFIG.yaml --out DIR      a batched ablation grid into SQLite (resumable)
    rrjax reproduce [--quick] --out DIR    the paper's experiments end to end -> report.md
    rrjax tune --track B --params ggv,lookahead [--quick] --out DIR   gradient tuning
    rrjax export --track B --stack pp-msnn-raceline [--from DIR] --out BUNDLE   deploy bundle
    rrjax identify --logs LOG.csv... [--val V.csv] [--lut LUT.csv] --preset paper --out DIR

Exit status: 0 done, 1 ``raceline`` wrote a line that is not feasible or that the car does not
lap, 2 bad input or a failed run (one ``rrjax: error:`` line), 3 ``simulate`` finished and
wrote its files but the car crashed, 130 interrupted.

Heavy imports (jax, matplotlib) happen inside the commands, so ``rrjax --help`` is instant.
This module is the vocabulary (the options every command shares, their checks, rounded
printing, the parser); the commands themselves are in :mod:`rrjax.commands`.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
from pathlib import Path

from rrjax.cli_checks import check_laps, check_out, inspect_map
from rrjax.components.registry import entry, names


def _add_fit_options(p):
    p.add_argument("--train", required=True, help="training log: CSV, folder of CSVs, ROS 2 bag")
    p.add_argument("--val", required=True, help="validation log(s), as --train")
    p.add_argument("--model", default="extended", choices=["extended", "baseline"])
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--epochs", type=int, default=6000, help="max epochs (paper: 6000)")
    p.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (paper: 1e-4)")
    p.add_argument("--batch", type=int, default=200, help="batch size (paper: 200)")
    p.add_argument("--patience", type=int, default=400,
                   help="early-stopping patience in epochs, 0 = off (paper: 400)")
    p.add_argument("--paper", action="store_true",
                   help="exactly the paper's recipe: no least-squares warm start")
    p.add_argument("--ts", type=float, default=0.05, help="window sampling time [s]")
    p.add_argument("--wheelbase", type=float, default=0.33, help="L [m]")
    p.add_argument("--target", default="commanded", choices=["commanded", "measured"],
                   help="the steering the MS-NN learns: steer_cmd (default) or steer_meas "
                        "(the servo's angle; the paper's loss names the 'measured' angle, and "
                        "rrjax reproduce reports both)")
    p.add_argument("--quiet", action="store_true", help="no progress output")


TRACK_HELP = ("A, B, a TUM centreline CSV, a ForzaETH global_waypoints.json or a ROS map.yaml "
              "(+ image)")
ENVELOPE_HELP = ("cautious, nominal, extended (ellipses from the paper's Table IV "
                 "accelerations), reproduce-nominal, reproduce-extended (the envelopes the "
                 "last full rrjax reproduce found) or a TUM ggv.csv")


def _add_map_args(p) -> None:
    p.add_argument("--direction", default=None, choices=["ccw", "cw"],
                   help="map.yaml imports: driving direction (default ccw)")
    p.add_argument("--start", default=None, metavar="X,Y",
                   help="map.yaml imports: start near this point [m] (default the map origin)")
    p.add_argument("--smoothing", type=float, default=None, metavar="M",
                   help="RMS smoothing of the centre line [m] (default: interpolate; maps: "
                        "a tenth of a pixel after a 3-pixel low-pass)")
    p.add_argument("--inspect", default=None, metavar="PNG",
                   help="map.yaml imports: draw the extracted corridor and centre line over "
                        "the map image to this PNG (to check the extraction)")


def _add_scenario_args(p, track_default, ggv_default) -> None:
    """--track (+ map options), --ggv, --preset, --v-max: one vocabulary in every command."""
    if track_default is None:
        p.add_argument("--track", required=True, help=TRACK_HELP)
    else:
        p.add_argument("--track", default=track_default, help=TRACK_HELP)
    _add_map_args(p)
    p.add_argument("--no-cache", dest="no_cache", action="store_true",
                   help="solve the raceline again instead of reading it from the reference "
                        "cache (~/.cache/rrjax/references; RRJAX_REFERENCE_CACHE moves it)")
    p.add_argument("--ggv", default=ggv_default, help=ENVELOPE_HELP)
    p.add_argument("--preset", default="paper",
                   help="vehicle preset: paper, forzaeth, f1tenth_gym")
    p.add_argument("--v-max", dest="v_max", type=float, default=None,
                   help="envelope top speed [m/s] (default: 0.96 x the preset car's)")


def _sweep_schema() -> str:
    """The sweep YAML schema, from :mod:`rrjax.experiments.sweep`'s docstring (read, not imported:
    ``--help`` stays instant)."""
    import ast
    import importlib.util

    spec = importlib.util.find_spec("rrjax.experiments.sweep")
    doc = ast.get_docstring(ast.parse(Path(spec.origin).read_text())) or ""
    block = doc.split("Config (YAML)::", 1)[-1].split("\n\n")[1] if "Config (YAML)::" in doc \
        else ""
    return "sweep YAML (every key optional):\n\n" + block if block else ""


class _Help(argparse.RawDescriptionHelpFormatter):
    """Every option's default after its help (unless the help says it, or there is none);
    descriptions and epilogs printed as written."""

    def _get_help_string(self, action):
        text = action.help or ""
        if (action.default not in (None, False, argparse.SUPPRESS) and "default" not in text
                and action.option_strings):
            text += " (default: %(default)s)"
        return text


def _labels(slot: str) -> str:
    """The registered choices of ``slot`` as help text (``pp`` = PP, ...)."""
    return ", ".join(f"{n} ({entry(slot, n).label})" for n in names(slot))


def _sub(subparsers, name, **kw):
    kw.setdefault("formatter_class", _Help)
    if "help" in kw and "description" not in kw:
        kw["description"] = kw["help"]
    return subparsers.add_parser(name, **kw)


def build_parser() -> argparse.ArgumentParser:
    from rrjax import commands as C
    parser = argparse.ArgumentParser(
        prog="rrjax",
        description="Differentiable planning and control near the handling limits (RoboRacer).",
        epilog="your own components: --plugin MODULE_OR_FILE.py (anywhere on the line, "
               f"repeatable; or {PLUGIN_ENV}=a,b) imports a module that registers trackers, "
               "steering laws, speed sources or plant models (docs/components.md); they are "
               "then choices of every command",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    track = _sub(sub, "track", help="built-in tracks and track files")
    tsub = track.add_subparsers(dest="track_command", metavar="ACTION")
    tsub.required = True
    show = _sub(tsub, "show", help="plot bounds, centreline and curvature to a PNG")
    show.add_argument("track", help=TRACK_HELP)
    _add_map_args(show)
    show.add_argument("--out", default="track.png", help="output image (PNG)")
    show.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    show.set_defaults(func=C._cmd_track_show)
    export = _sub(tsub, "export", help="write the TUM centreline CSV")
    export.add_argument("track", help=TRACK_HELP)
    _add_map_args(export)
    export.add_argument("--out", required=True, help="output CSV")
    export.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    export.set_defaults(func=C._cmd_track_export)
    info = _sub(tsub, "info", help="print length, widths and curvature range as JSON")
    info.add_argument("track", help=TRACK_HELP)
    _add_map_args(info)
    info.set_defaults(func=C._cmd_track_info)
    rl = _sub(sub, "raceline", help="offline minimum-time raceline (point mass, g-g-v)")
    _add_scenario_args(rl, track_default=None, ggv_default="cautious")
    rl.add_argument("--quiet", action="store_true", help="no progress output")
    rl.add_argument("--no-drive-check", action="store_true",
                    help="write the OCP's line without driving it (default: PP + FBGA drive it "
                         "2 laps on the preset car, and where it crashes the line is solved "
                         "again on a track narrowed there)")
    rl.add_argument("--out", required=True, help="output directory")
    rl.set_defaults(func=C._cmd_raceline)

    msnn = _sub(sub, "msnn", help="MS-NN steering: train, AIC grid")
    msub = msnn.add_subparsers(dest="msnn_command", metavar="ACTION")
    msub.required = True
    mt = _sub(msub, "train", help="fit one MS-NN; writes metrics.json and the parameters")
    _add_fit_options(mt)
    mt.add_argument("--n", type=int, default=1, help="speed gates (paper best: 1)")
    mt.add_argument("--w", type=int, default=9, help="window holds w + 1 samples (paper: 9)")
    mt.set_defaults(func=C._cmd_msnn_train)
    mg = _sub(msub, "grid", help="n in {1,2,3} x w in {9,14}, ranked by validation AIC")
    _add_fit_options(mg)
    mg.set_defaults(func=C._cmd_msnn_grid)

    sim = _sub(sub, "simulate", help="one closed-loop run of the stack on the virtual car",
               epilog="exit status: 0 the car lapped, 3 it crashed (the files are written), "
                      "2 bad input, 130 interrupted")
    _add_scenario_args(sim, track_default="A", ggv_default="cautious")
    sim.add_argument("--controller", default="pp", choices=names("controller"),
                     help="path tracking: " + _labels("controller"))
    sim.add_argument("--steering", default="kinematic", choices=names("steering"),
                     help="steering: the tracker's own law (PP, CL: atan(rho L)) or the MS-NN")
    sim.add_argument("--velocity", default="raceline", choices=names("velocity"),
                     help="speed: the offline profile or FBGA re-planned every tick")
    sim.add_argument("--laps", type=int, default=3, help="laps to drive (>= 1)")
    sim.add_argument("--no-drive-check", action="store_true",
                     help="drive the OCP's line even if the car crashes on it (default: a "
                          "crash re-solves the line on a track narrowed where it crashed, "
                          "then drives again)")
    sim.add_argument("--msnn", default=None,
                     help="MS-NN params.json (rrjax msnn train); default: train one")
    sim.add_argument("--plant", default=None, choices=names("plant"),
                     help="vehicle model (default: the preset's; mjx = the MuJoCo multibody "
                          "car, needs the mjx extra)")
    sim.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    sim.add_argument("--device", default="auto", choices=["auto", "cpu", "default"],
                     help="where the one car runs: auto (default) and cpu run the command "
                          "on the CPU alone (JAX_PLATFORMS=cpu unless set: one car runs "
                          "faster there, and faster still with no GPU backend started), "
                          "default: JAX's default device")
    sim.add_argument("--quiet", action="store_true", help="no progress output")
    sim.add_argument("--out", required=True, help="output directory")
    sim.set_defaults(func=C._cmd_simulate)

    rp = _sub(sub, "reproduce", help="the paper's experimental section on the virtual "
                        "car: envelopes, MS-NN, Tables II-IV, compute times -> report.md")
    rp.add_argument("--out", default="reproduce", help="output directory (default: reproduce)")
    rp.add_argument("--quick", action="store_true",
                    help="shorter training and coarser searches (< 10 min on 2 cores)")
    rp.add_argument("--preset", default="paper",
                    help="the virtual car: a preset name or a preset.json (rrjax identify)")
    rp.add_argument("--detail", action="append", default=[], metavar="NAME=VALUE",
                    help="a detail the paper leaves open, for every stack (repeatable): "
                         "fbga_curvature=tracker+raceline|tracker|raceline, "
                         "msnn_curvature=tracker+raceline|tracker, "
                         "fbga_start=measured|plan, "
                         "fbga_end=free|raceline, speed_command=preview|preview+ff, "
                         "raceline_speed=preview|position, "
                         "horizon_m=M, horizon_nodes=N")
    rp.add_argument("--msnn-target", default="commanded", choices=["commanded", "measured"],
                    help="what the MS-NN learns: the commanded steering angle or the angle the "
                         "servo reached (default: commanded; the report also trains the "
                         "other and drives Table III with it)")
    rp.add_argument("--quiet", action="store_true", help="no progress output")
    rp.set_defaults(func=C._cmd_reproduce)

    tn = _sub(sub, "tune", help="tune g-g-v scales (or limits at speed knots), look-ahead, MS-NN and speed preview by "
                        "gradient through the closed loop over randomised plants, against "
                        "CMA-ES and dense random search at the same wall clock")
    _add_scenario_args(tn, track_default="B", ggv_default="reproduce")
    tn.add_argument("--params", default="ggv,lookahead,msnn,preview",
                    help="comma list of ggv, ggv_knots, lookahead, msnn, preview, a "
                         "component's name (the stack's tracker, steering law or speed "
                         "source: all its tunable fields, e.g. stanley, mpc) or NAME.FIELD "
                         "(e.g. map.m_l1) (default: ggv,lookahead,msnn,preview)")
    tn.add_argument("--controller", default="pp", choices=names("controller"),
                    help="the tuned stack's path tracker (default pp)")
    tn.add_argument("--ggv-knots", dest="ggv_knots", type=int, default=None,
                    help="speed knots of the ggv_knots group, 0 to the top speed (default 3)")
    tn.add_argument("--steering", default="msnn", choices=names("steering"),
                    help="the tuned stack's steering law (default msnn)")
    tn.add_argument("--velocity", default="fbga", choices=names("velocity"),
                    help="the tuned stack's speed source (default fbga)")
    tn.add_argument("--reference", default="",
                    help="a rrjax reproduce directory: its extended envelope is the reference "
                         "(and --ggv reproduce's start); default the recorded full run's")
    tn.add_argument("--w-risk", dest="w_risk", type=float, default=None,
                    help="weight of the CVaR risk term (default 1)")
    tn.add_argument("--risk-alpha", dest="risk_alpha", type=float, default=None,
                    help="the worst share of the plants the CVaR averages (default 0.25)")
    tn.add_argument("--baselines", default=None,
                    help="comma list of cmaes, random_dense, or 'none' (default both)")
    tn.add_argument("--steps", type=int, default=None, help="optimiser steps")
    tn.add_argument("--batch", type=int, default=None,
                    help="randomised plants per step (default 8, --quick 4; >= 1024 on a GPU)")
    tn.add_argument("--quick", action="store_true", help="fewer steps and plants")
    tn.add_argument("--quiet", action="store_true", help="no progress output")
    tn.add_argument("--out", required=True, help="output directory")
    tn.set_defaults(func=C._cmd_tune, extra_envelopes=("reproduce",))   # tune's own name

    ex = _sub(sub, "export", help="write a deploy bundle for export/rrdeploy")
    _add_scenario_args(ex, track_default="B", ggv_default="nominal")
    ex.add_argument("--stack", default="pp-msnn-raceline",
                    help="controller-steering-velocity: " + ", ".join(names("controller")) + " x kinematic, msnn x raceline, fbga")
    ex.add_argument("--from", dest="from_dir", default=None,
                    help="a rrjax reproduce, rrjax tune or rrjax msnn train output (its "
                         "envelope replaces --ggv)")
    ex.add_argument("--quiet", action="store_true", help="no progress output")
    ex.add_argument("--out", required=True, help="bundle directory")
    ex.set_defaults(func=C._cmd_export)

    sw = _sub(sub, "sweep", epilog=_sweep_schema(),
              help="a batched grid of stack choices x envelopes x "
                        "look-aheads x plants (SQLite, resumable)")
    sw.add_argument("config", help="sweep YAML (see rrjax.experiments.sweep)")
    sw.add_argument("--out", required=True, help="output directory")
    sw.add_argument("--distributed", action="store_true",
                    help="multi-host: jax.distributed.initialize() from the environment")
    sw.add_argument("--quiet", action="store_true", help="no progress output")
    sw.set_defaults(func=C._cmd_sweep)

    idn = _sub(sub, "identify", help="fit the plant to driving logs (multiple shooting, "
               "Levenberg-Marquardt) and/or a steering lookup table -> a preset")
    idn.add_argument("--logs", nargs="*", default=[],
                     help="training logs: CSVs (the driving-log schema with v_cmd), folders of "
                          "CSVs, ROS 2 bags")
    idn.add_argument("--val", nargs="*", default=None,
                     help="validation logs (default: the last 25 %% of each training log)")
    idn.add_argument("--lut", default=None,
                     help="a steady-state steering lookup table (ForzaETH format): fit the tyres")
    idn.add_argument("--preset", default="paper",
                     help="the start: a preset name or a preset.json")
    idn.add_argument("--params", default=None,
                     help="comma list of parameters to fit (default mu,B_f,B_r,steer_tau,"
                          "speed_kp,accel_tau; with --lut alone B_f,C_f,B_r,C_r)")
    idn.add_argument("--window", type=float, default=0.5, help="training window [s]")
    idn.add_argument("--max-delay", dest="max_delay", type=int, default=16,
                     help="dead-time search range [ticks]")
    idn.add_argument("--speed-topic", dest="speed_topic", default=None,
                     help="ROS 2 bags: the AckermannDriveStamped topic of the speed command "
                          "(default: the drive topic)")
    idn.add_argument("--quiet", action="store_true", help="no progress output")
    idn.add_argument("--out", required=True, help="output directory")
    idn.set_defaults(func=C._cmd_identify)

    plant = _sub(sub, "plant", help="the virtual car")
    psub = plant.add_subparsers(dest="plant_command", metavar="ACTION")
    psub.required = True
    rep = _sub(psub, "report", help="identify max ay/ax, braking, steering-step t63, g-g-v")
    rep.add_argument("--preset", default="paper", help="paper (default), forzaeth, f1tenth_gym")
    rep.add_argument("--plant", default=None, choices=names("plant"),
                     help="vehicle model (default: the preset's)")
    rep.add_argument("--out", required=True, help="output directory")
    rep.set_defaults(func=C._cmd_plant_report)
    return parser


def _cpu_devices():
    """``RRJAX_CPU_DEVICES=N``: N CPU devices, so batched closed-loop runs split their batch
    over them (:mod:`rrjax.stack.batch`; ~2x on two cores, each car's numbers then round as
    at a smaller batch). Set before jax starts; unset: one device, XLA's default."""
    raw = os.environ.get("RRJAX_CPU_DEVICES", "").strip()
    if not raw:
        return
    if not raw.isdigit() or int(raw) < 1:
        raise ValueError(f"RRJAX_CPU_DEVICES={raw!r}: expected a device count >= 1")
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", int(raw))
    except RuntimeError as e:        # jax already started in this process
        raise RuntimeError(f"RRJAX_CPU_DEVICES={raw}: {e}") from None


def _os_error(e: OSError) -> str:
    """One line for an OSError: the path(s) and what the system said."""
    where = " -> ".join(str(f) for f in (e.filename, e.filename2) if f is not None)
    what = e.strerror or str(e)
    hint = {errno.ENOSPC: " (the disk is full)", errno.EROFS: " (a read-only file system)",
            errno.EACCES: " (no permission)"}.get(e.errno, "")
    return f"{where}: {what}{hint}" if where else f"{what}{hint}"


VALUE_OPTIONS = ("--start",)    # options whose value may begin with a minus (map coordinates)


def _negative_values(argv: list) -> list:
    """``--start -4.5,-2.7`` as ``--start=-4.5,-2.7``: argparse reads a value that begins with
    a minus and is not a plain number as an option (most ROS maps have negative coordinates)."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a in VALUE_OPTIONS and i + 1 < len(argv) and argv[i + 1][:1] == "-" \
                and argv[i + 1][1:2] in "0123456789.":
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


# where the command keeps its compiled programs between runs (JAX's persistent compilation
# cache): RRJAX_COMPILATION_CACHE names a directory, or "off"; unset, the user's cache folder
COMPILE_CACHE_MIN_S = 0.3      # programs that compile faster than this are not kept


def _compilation_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache for this command (a second `rrjax
    raceline` or `simulate` on the same inputs then skips most of its compiles), unless the
    user set JAX's own or ``RRJAX_COMPILATION_CACHE=off``; a folder that cannot be made
    means no cache. Returns the folder, or None."""
    env = os.environ.get("RRJAX_COMPILATION_CACHE")
    if env is not None and env.strip().lower() in ("", "0", "off", "none", "no"):
        return None
    import jax

    if jax.config.jax_compilation_cache_dir:          # the user's (JAX_COMPILATION_CACHE_DIR)
        return Path(jax.config.jax_compilation_cache_dir)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    path = Path(env) if env else Path(base) / "rrjax" / "jax"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", COMPILE_CACHE_MIN_S)
    return path


PLUGIN_ENV = "RRJAX_PLUGINS"


def load_plugin(spec: str):
    """Import a plugin: a module name (``my_team.components``) or a ``.py`` file. Importing it
    runs its ``register(...)`` calls (:mod:`rrjax.components.registry`), so its trackers,
    steering laws, speed sources and plant models are choices of every command."""
    import importlib
    import importlib.util

    path = Path(spec)
    try:
        if spec.endswith(".py") or path.is_file():
            if not path.is_file():
                raise FileNotFoundError(f"no such file: {path}")
            name = f"rrjax_plugin_{path.stem}"
            if name in sys.modules:
                return sys.modules[name]
            mod_spec = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(mod_spec)
            sys.modules[name] = module
            try:
                mod_spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[name]
                raise
            return module
        return importlib.import_module(spec)
    except KeyboardInterrupt:
        raise
    except Exception as e:          # the plugin's own failure, named with the plugin
        raise ValueError(f"plugin {spec!r}: {type(e).__name__}: {e}") from None


def _plugins(argv: list) -> list:
    """Load the plugins named by ``--plugin X`` / ``--plugin=X`` (anywhere on the command line,
    repeatable) and by :data:`PLUGIN_ENV` (comma-separated), before the parser reads the
    registered choices; returns ``argv`` without them."""
    specs = [s.strip() for s in os.environ.get(PLUGIN_ENV, "").split(",") if s.strip()]
    rest, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--plugin":
            if i + 1 >= len(argv):
                raise ValueError("--plugin needs a module name or a .py file")
            specs.append(argv[i + 1])
            i += 2
            continue
        if a.startswith("--plugin="):
            specs.append(a.split("=", 1)[1])
        else:
            rest.append(a)
        i += 1
    for spec in specs:
        load_plugin(spec)
    return rest


def main(argv: list[str] | None = None) -> int:
    """The CLI: exit 0 on success, 2 with one ``rrjax: error:`` line for bad input or a
    failed run (a file system error names the path), 3 when ``simulate``'s car crashed
    (:data:`~rrjax.cli_checks.EXIT_CRASHED`), 130 on Ctrl-C, anywhere."""
    import rrjax

    rrjax.use_fast_cpu_reductions()     # the command's XLA setting (a library import has none)
    try:
        argv = _plugins(sys.argv[1:] if argv is None else list(argv))
        args = build_parser().parse_args(_negative_values(argv))
        check_out(args)
        check_laps(args)
        if getattr(args, "no_cache", False):
            os.environ["RRJAX_REFERENCE_CACHE"] = "off"
        _cpu_devices()
        import jax                  # (not rrjax.scenario.offline_precision: importing the
                                    # scenario package costs 2 s a `track info` never needs)
        jax.config.update("jax_enable_x64", True)    # offline work (tracks, racelines) in float64
        if getattr(args, "device", None) in ("auto", "cpu"):       # simulate: one car
            from rrjax.stack.drive import cpu_only_process

            cpu_only_process()
        _compilation_cache()
        inspect_map(args)
        return args.func(args)
    except KeyboardInterrupt:
        print("rrjax: interrupted (finished stages and files are kept; run again to resume "
              "where the command supports it)", file=sys.stderr)
        return 130
    except FileNotFoundError as e:      # rrjax's own say which file; the system's name it
        print(f"rrjax: error: {e if e.filename is None else _os_error(e)}", file=sys.stderr)
        return 2
    except OSError as e:                # read-only, full disk, permission, ...
        print(f"rrjax: error: {_os_error(e)}", file=sys.stderr)
        return 2
    except (ValueError, RuntimeError) as e:
        print(f"rrjax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
