"""The command line: help, track show/export/info, and clear errors."""

import json

import numpy as np
import pytest

from rrjax import cli, commands
from rrjax.track import io


def test_help_lists_commands(capsys):
    try:
        cli.main(["--help"])
    except SystemExit as e:
        assert e.code == 0
    assert "track" in capsys.readouterr().out


def test_track_show_writes_a_png(tmp_path, capsys):
    out = tmp_path / "a.png"
    assert cli.main(["track", "show", "A", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Track A" in capsys.readouterr().out


def test_track_export_then_info_from_the_file(tmp_path, capsys):
    out = tmp_path / "b.csv"
    assert cli.main(["track", "export", "B", "--out", str(out)]) == 0
    data = io.read_centerline_csv(out)
    assert len(data.x) > 100
    capsys.readouterr()
    assert cli.main(["track", "info", str(out)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert 19 < info["length_m"] < 23 and info["kappa_sign_changes"] >= 2
    assert np.isclose(info["width_min_m"], 1.6, atol=1e-3)


def test_malformed_track_file_is_reported_not_raised(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0,1,1\n1,x,1,1\n")
    assert cli.main(["track", "info", str(bad)]) == 2
    assert "bad.csv:2" in capsys.readouterr().err


def test_raceline_command_writes_csv_json_and_plot(tmp_path, capsys):
    out = tmp_path / "rl"
    assert cli.main(["raceline", "--track", "A", "--ggv", "cautious", "--out", str(out)]) == 0
    info = json.loads((out / "raceline.json").read_text())
    assert info["solver_status"] == "Solve_Succeeded" and info["lap_time_s"] > 0
    # driven by default: PP + FBGA lap the written line (the OCP's 5-cm line on Track A does
    # not lap: re-solved where the car ran out of margin)
    chk = info["drive_check"]
    assert chk["laps"] and not chk["tries"][-1]["crashed"] and chk["tries"][-1]["min_margin_m"] > 0
    line = io.read_raceline_csv(out / "raceline.csv")
    assert abs(line.length - info["length_m"]) < 1e-9
    assert (out / "raceline.png").read_bytes()[:4] == b"\x89PNG"


def test_unknown_envelope_and_track_are_reported_before_any_work(tmp_path, capsys):
    # every command checks --ggv and --track first, with the same words
    for cmd in (["raceline", "--track", "A"], ["simulate"], ["export"], ["tune"]):
        assert cli.main(cmd + ["--ggv", "nope", "--out", str(tmp_path / "x")]) == 2, cmd
        assert "unknown envelope 'nope'" in capsys.readouterr().err
        assert cli.main(cmd + ["--preset", "kart", "--out", str(tmp_path / "x")]) == 2, cmd
        assert "kart" in capsys.readouterr().err
    # the same scenario words parse to the same fields in every command that runs a stack
    parser = cli.build_parser()
    for cmd in (["raceline", "--track", "B"], ["simulate"], ["export"], ["tune"]):
        a = parser.parse_args(cmd + ["--ggv", "extended", "--preset", "forzaeth", "--v-max", "3",
                                     "--direction", "cw", "--start", "1,2", "--out", "o"])
        assert (a.ggv, a.preset, a.v_max, a.direction, a.start) == \
            ("extended", "forzaeth", 3.0, "cw", "1,2"), cmd
    for cmd in (["raceline"], ["simulate"], ["export"], ["tune"]):
        assert cli.main(cmd + ["--track", "Q", "--out", str(tmp_path / "x")]) == 2, cmd
        assert "unknown track 'Q'" in capsys.readouterr().err
        assert cli.main(cmd + ["--track", str(tmp_path / "no.csv"),
                               "--out", str(tmp_path / "x")]) == 2, cmd
        assert "no such track file" in capsys.readouterr().err
    assert cli.main(["simulate", "--laps", "0", "--out", str(tmp_path / "x")]) == 2
    assert "--laps must be 1 to 1000" in capsys.readouterr().err
    assert cli.main(["raceline", "--track", "A", "--v-max", "-1", "--out",
                     str(tmp_path / "x")]) == 2
    assert "--v-max" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_msnn_train_writes_metrics_and_grid_ranks(tmp_path, capsys):
    from rrjax.msnn import write_log_csv
    from rrjax.msnn.synthetic import synthetic_log

    log = synthetic_log(np.random.default_rng(3), T=16.0, noise=0.004)
    write_log_csv(log.slice_time(0, 12), tmp_path / "t.csv")
    write_log_csv(log.slice_time(12, 16), tmp_path / "v.csv")
    out = tmp_path / "fit"
    assert cli.main(["msnn", "train", "--train", str(tmp_path / "t.csv"), "--val",
                     str(tmp_path / "v.csv"), "--model", "extended", "--n", "1", "--w", "9",
                     "--epochs", "400", "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for part in ("train", "val"):
        assert {"rmse", "fvu", "aic"} <= set(m[part])
    assert m["n_params"] == 16
    assert m["val"]["rmse"] < 0.008                       # noise 0.004 rad
    p = json.loads((out / "params.json").read_text())
    assert p["fir_peak_s"] == 0.2                         # the 0.2 s steering lead
    assert (out / "fir_taps.png").exists() and (out / "params.npz").exists()
    g = tmp_path / "grid"
    assert cli.main(["msnn", "grid", "--train", str(tmp_path / "t.csv"), "--val",
                     str(tmp_path / "v.csv"), "--epochs", "200", "--out", str(g),
                     "--quiet"]) == 0
    rows = json.loads((g / "aic_grid.json").read_text())
    assert len(rows) == 6 and rows[0]["rank"] == 1
    assert [r["val_aic"] for r in rows] == sorted(r["val_aic"] for r in rows)
    assert "best by validation AIC" in capsys.readouterr().out


def test_msnn_train_bad_log_names_file_and_line(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,psi,v,r,ax,ay,steer_cmd\n0,0,0,0,1,0,0,0,0\n0.1,0,0,0,nan,0,0,0,0\n")
    assert cli.main(["msnn", "train", "--train", str(bad), "--val", str(bad), "--out",
                     str(tmp_path / "o")]) == 2
    assert "bad.csv:3: column 'v'" in capsys.readouterr().err


def test_export_writes_a_bundle_rrdeploy_loads(tmp_path, capsys):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "export"))
    import rrdeploy

    out = tmp_path / "bundle"
    assert cli.main(["export", "--track", "A", "--stack", "pp-kinematic-raceline", "--ggv",
                     "cautious", "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["stack"]["controller"] == "pp" and m["schema_version"] == 3
    ctrl = rrdeploy.load(out)
    x, y, psi, k = ctrl.line.evaluate(2.0)
    cmd = ctrl.step((float(x), float(y), float(psi), 2.5, 0.0, 0.0, 0.0))
    assert 0 < cmd.speed <= ctrl.v_top and not cmd.diagnostics["held"]
    # the clothoid controller exports too; an unknown stack is refused
    assert cli.main(["export", "--track", "A", "--stack", "cl-kinematic-raceline", "--ggv",
                     "cautious", "--out", str(tmp_path / "cl"), "--quiet"]) == 0
    cl = rrdeploy.load(tmp_path / "cl")
    assert cl.stack["controller"] == "cl"
    cmd = cl.step((float(x), float(y), float(psi), 2.5, 2.5 * float(k), 0.0, 0.0))
    assert not cmd.diagnostics["held"] and "clothoid_length_m" in cmd.diagnostics
    assert cli.main(["export", "--stack", "lqr-msnn-fbga", "--out", str(tmp_path / "x")]) == 2
    assert "unknown stack" in capsys.readouterr().err


def test_simulate_writes_per_lap_metrics_and_plot(tmp_path, capsys):
    out = tmp_path / "sim"
    assert cli.main(["simulate", "--track", "A", "--controller", "pp", "--steering",
                     "kinematic", "--velocity", "raceline", "--ggv", "cautious", "--laps", "2",
                     "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert len(doc["laps"]) == 2 and not doc["crashed"]
    for lap in doc["laps"]:
        for key in ("lap_time_s", "mean_dev_cm", "max_dev_cm", "rms_steer_rate", "max_v",
                    "max_ax", "max_ay", "crashed"):
            assert key in lap
        assert lap["mean_dev_cm"] < 15
        assert abs(lap["lap_time_s"] - doc["raceline_lap_time_s"]) < 0.1 * doc["raceline_lap_time_s"]
    assert (out / "trajectory.png").read_bytes()[:4] == b"\x89PNG"
    assert cli.main(["simulate", "--ggv", "steep", "--out", str(tmp_path / "x")]) == 2
    assert "unknown envelope" in capsys.readouterr().err


def test_out_help_interrupt_and_printing_speak_one_vocabulary(tmp_path, capsys, monkeypatch):
    f = tmp_path / "file.txt"
    f.write_text("x")
    assert cli.main(["simulate", "--out", str(f)]) == 2
    assert "is a file; expected a directory" in capsys.readouterr().err
    assert cli.main(["raceline", "--track", "A", "--out", str(tmp_path / "no" / "deep")]) == 2
    assert "does not exist (rrjax creates only the output itself)" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()
    assert cli.main(["track", "show", "A", "--out", str(tmp_path)]) == 2
    assert "is a directory; expected a file" in capsys.readouterr().err
    # defaults in every --help, and the sweep YAML schema in its own
    for cmd in (["simulate"], ["raceline"], ["sweep"]):
        try:
            cli.main(cmd + ["--help"])
        except SystemExit:
            pass
        text = capsys.readouterr().out
        assert "(default: " in text, cmd
    assert "lookahead_scale" in text and "plants:" in text
    # Ctrl-C: one line, exit status 130
    monkeypatch.setattr(commands, "_cmd_track_info", lambda args: (_ for _ in ()).throw(
        KeyboardInterrupt()))
    assert cli.main(["track", "info", "A"]) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "interrupted" in err
    # printed numbers are rounded (the files keep full precision)
    from rrjax.cli_checks import rounded

    assert rounded({"a": [7.3500000000000005, 1]}) == {"a": [7.35, 1]}


def test_a_corrupted_bundle_is_a_bundle_error(tmp_path):
    import sys
    from pathlib import Path

    import pytest

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "export"))
    import rrdeploy
    from rrdeploy.bundle import BundleError

    out = tmp_path / "bundle"
    assert cli.main(["export", "--track", "A", "--stack", "pp-kinematic-raceline", "--ggv",
                     "cautious", "--out", str(out), "--quiet"]) == 0
    raw = bytearray((out / "arrays.npz").read_bytes())
    for i in range(0, len(raw), 97):                   # flip bytes all over the archive
        raw[i] ^= 0xFF
    (out / "arrays.npz").write_bytes(bytes(raw))
    with pytest.raises(BundleError, match="arrays.npz"):
        rrdeploy.load(out)


def test_reproduce_details_are_checked_and_a_rerun_with_other_settings_is_refused(tmp_path,
                                                                                 capsys):
    from rrjax.experiments.reproduce.runs import Context, Settings

    out = tmp_path / "rep"
    for bad, word in ((["fbga_curvature=arc"], "fbga_curvature"), (["nodes=3"], "NAME=VALUE"),
                      (["horizon_nodes=many"], "horizon_nodes must be a int")):
        args = ["reproduce", "--quick", "--out", str(out), "--quiet"]
        assert cli.main(args + [x for d in bad for x in ("--detail", d)]) == 2, bad
        assert word in capsys.readouterr().err
    assert not out.exists()
    a = cli.build_parser().parse_args(["reproduce", "--msnn-target", "measured", "--detail",
                                       "msnn_curvature=tracker"])
    assert (a.msnn_target, a.detail) == ("measured", ["msnn_curvature=tracker"])
    # the settings of a run are kept; the same settings resume, others are refused
    Context(out, Settings.make(True, details=(("fbga_curvature", "tracker"),)),
            progress=False).check_settings()
    Context(out, Settings.make(True, details=(("fbga_curvature", "tracker"),)),
            progress=False).check_settings()
    with pytest.raises(ValueError, match="other settings .*details"):
        Context(out, Settings.make(True), progress=False).check_settings()


def _one_error_line(capsys, *words):
    err = capsys.readouterr().err
    assert err.startswith("rrjax: error:") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)
    return err


def test_file_system_errors_are_one_line_naming_the_path(tmp_path, capsys, monkeypatch):
    # a folder nothing may write to, even root (/sys), checked before any work
    assert cli.main(["simulate", "--track", "A", "--out", "/sys/rrjax-test-out"]) == 2
    _one_error_line(capsys, "/sys/rrjax-test-out")
    assert not (tmp_path / "x").exists()
    # a full disk (or any OSError) during the command: one line with the path
    import errno

    def full(args):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "t.csv"))
    monkeypatch.setattr(commands, "_cmd_track_info", full)
    assert cli.main(["track", "info", "A"]) == 2
    _one_error_line(capsys, "t.csv", "No space left on device", "disk is full")

    def denied(args):
        raise PermissionError(errno.EACCES, "Permission denied", "/root/secret")
    monkeypatch.setattr(commands, "_cmd_track_info", denied)
    assert cli.main(["track", "info", "A"]) == 2
    _one_error_line(capsys, "/root/secret", "Permission denied")


def test_no_silent_overwrite_and_laps_checked_first(tmp_path, capsys):
    out = tmp_path / "a.csv"
    out.write_text("precious")
    assert cli.main(["track", "export", "A", "--out", str(out)]) == 2
    _one_error_line(capsys, "exists", "--force")
    assert out.read_text() == "precious"
    assert cli.main(["track", "export", "A", "--out", str(out), "--force"]) == 0
    assert out.read_text() != "precious"
    png = tmp_path / "a.png"
    png.write_bytes(b"x")
    assert cli.main(["track", "show", "A", "--out", str(png)]) == 2
    _one_error_line(capsys, "exists")
    # an absurd lap count is refused before the raceline, not by XLA's allocator
    assert cli.main(["simulate", "--laps", "1000000000", "--out", str(tmp_path / "s")]) == 2
    _one_error_line(capsys, "--laps must be 1 to 1000")
    assert not (tmp_path / "s").exists()


def test_bad_track_inputs_name_the_file(tmp_path, capsys):
    junk = tmp_path / "junk.csv"
    junk.write_bytes(bytes(range(256)) * 8)
    for name in ("junk.csv", "junk.json", "junk.yaml"):
        f = tmp_path / name
        f.write_bytes(junk.read_bytes())
        assert cli.main(["track", "info", str(f)]) == 2
        _one_error_line(capsys, str(f), "not text")
    assert cli.main(["track", "info", str(tmp_path)]) == 2
    _one_error_line(capsys, str(tmp_path), "is a directory")


def test_a_self_intersecting_centre_line_is_refused_with_where(tmp_path, capsys):
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    x, y = 10 * np.sin(t), 5 * np.sin(2 * t)            # a figure 8, crossing at (0, 0)
    f = tmp_path / "eight.csv"
    io.write_centerline_csv(f, x, y, np.full(400, 0.5), np.full(400, 0.5))
    assert cli.main(["track", "info", str(f)]) == 2
    _one_error_line(capsys, "crosses itself at (0.00, 0.00)", "s = ")
    # an oval whose widths make its two straights' corridors overlap
    ox, oy = 6 * np.cos(t), 1.0 * np.sin(t)
    f = tmp_path / "overlap.csv"
    io.write_centerline_csv(f, ox, oy, np.full(400, 0.3), np.full(400, 2.5))
    assert cli.main(["track", "info", str(f)]) == 2
    _one_error_line(capsys, "lies inside the track's left half", "overlap")


def test_track_size_is_limited_and_memory_linear(tmp_path, capsys, monkeypatch):

    monkeypatch.setattr(io, "MAX_ROWS", 1000)
    t = np.linspace(0, 2 * np.pi, 1001, endpoint=False)
    f = tmp_path / "many.csv"
    io.write_centerline_csv(f, 20 * np.cos(t), 10 * np.sin(t), np.ones(1001), np.ones(1001))
    assert cli.main(["track", "info", str(f)]) == 2
    _one_error_line(capsys, "many.csv", "more than 1,000 data rows")
    # a 1e6-point centre line (the limit) loads in well under 2 GB (a subprocess's peak RSS)
    import subprocess
    import sys

    n = 1_000_000
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    big = tmp_path / "big.csv"
    io.write_centerline_csv(big, 30 * np.cos(t), 20 * np.sin(t), np.ones(n), np.ones(n))
    # the child's own peak (VmHWM: a new address space at exec; ru_maxrss would carry the
    # forking test process's peak over)
    code = ("import sys, rrjax; from rrjax.track.load import resolve_track; "
            "tr = resolve_track(sys.argv[1]); "
            "hwm = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')]; "
            "print(float(tr.length), hwm[0])")
    r = subprocess.run([sys.executable, "-c", code, str(big)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    length, rss_kb = r.stdout.split()
    assert abs(float(length) - 158.654) < 0.01            # Ramanujan: the ellipse's perimeter
    assert int(rss_kb) < 2 * 1024 ** 2, rss_kb


def test_ctrl_c_inside_ipopt_exits_130_with_one_line(tmp_path):
    """SIGINT while IPOPT runs (CasADi reports a failed solve) is an interrupt, not a solver
    failure: exit 130, one line."""
    import subprocess
    import sys

    code = f"""
import os, signal, sys, threading
import casadi
solve = casadi.Opti.solve
def late_interrupt(self):
    threading.Timer(0.05, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
    return solve(self)
casadi.Opti.solve = late_interrupt
from rrjax import cli
sys.exit(cli.main(["raceline", "--track", "B", "--quiet", "--out", {str(tmp_path / 'rl')!r}]))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 130, (r.returncode, r.stderr[-2000:])
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("rrjax:")]
    assert lines and "interrupted" in lines[-1] and "Traceback" not in r.stderr, r.stderr


def test_the_command_keeps_its_compiled_programs_in_a_folder(tmp_path):
    """The CLI turns on JAX's persistent compilation cache (RRJAX_COMPILATION_CACHE names the
    folder, "off" none): a second process that compiles the same program reads it from
    there. Checked in subprocesses (the setting is process-wide)."""
    import os
    import subprocess
    import sys

    code = ("import os, jax, jax.numpy as jnp\n"
            "from rrjax import cli\n"
            "print(cli._compilation_cache())\n"
            "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0.0)\n"
            "f = jax.jit(lambda x: jnp.cumsum(jnp.sin(x)) @ x)\n"
            "print(float(f(jnp.arange(64.0))))\n")
    env = {**os.environ, "RRJAX_COMPILATION_CACHE": str(tmp_path / "cc")}
    run = lambda e: subprocess.run([sys.executable, "-c", code], env=e, capture_output=True,
                                   text=True, timeout=120)
    a = run(env)
    assert a.returncode == 0, a.stderr
    assert a.stdout.splitlines()[0] == str(tmp_path / "cc")
    files = sorted(p.name for p in (tmp_path / "cc").iterdir())
    assert files                                   # the program was written
    b = run(env)
    assert b.stdout.splitlines()[1] == a.stdout.splitlines()[1]
    assert sorted(p.name for p in (tmp_path / "cc").iterdir()) == files   # read, not added
    off = run({**os.environ, "RRJAX_COMPILATION_CACHE": "off"})
    assert off.stdout.splitlines()[0] == "None"


PLUGIN = '''
import jax.numpy as jnp
from rrjax.components import registry
from rrjax.components.speed import Plan, SpeedSource, plan_times
from rrjax.dynamics.vehicle import ChassisModel, chassis_rates, register_model


class Cruise(SpeedSource):
    name, replans = "cruise_p", False

    def plan(self, ctx):
        s = ctx.horizon.s                   # 90 % of the offline profile
        v = 0.9 * ctx.ref.speed(ctx.s_est + s)
        return Plan(s, ctx.horizon.kappa, v, 0.81 * ctx.ref.accel(ctx.s_est + s),
                    plan_times(s, v))


class Kin(ChassisModel):        # the kinematic car, as a team's own model
    name = "kin_p"

    def rates(self, p, q, delta, ax):
        return chassis_rates(p, "kinematic", q, delta, ax)


registry.register("velocity", "cruise_p", f"{__name__}:Cruise")
register_model("kin_p", f"{__name__}:Kin")
'''


def test_a_plugin_file_registers_a_speed_source_and_a_plant_for_the_cli(tmp_path, capsys):
    import sys

    from rrjax.components import registry

    plug = tmp_path / "team_plugin.py"
    plug.write_text(PLUGIN)
    out = tmp_path / "sim"
    try:
        rc = cli.main(["simulate", "--track", "A", "--ggv", "cautious", "--laps", "1",
                       "--velocity", "cruise_p", "--plant", "kin_p", "--quiet",
                       "--plugin", str(plug), "--out", str(out)])
        assert rc == 0, capsys.readouterr().err
        doc = json.loads((out / "metrics.json").read_text())
        lap = doc["laps"][0]
        assert not doc["crashed"] and doc["plant"] == "kin_p"
        # the plugin's 90 % of the offline speed: a lap ~1 / 0.9 of the raceline's
        assert lap["lap_time_s"] / doc["raceline_lap_time_s"] == pytest.approx(1 / 0.9,
                                                                                rel=0.04)
    finally:
        for slot, name in (("velocity", "cruise_p"), ("plant", "kin_p")):
            if name in registry.names(slot):
                registry.unregister(slot, name)
        sys.modules.pop("rrjax_plugin_team_plugin", None)
    # a plugin that fails to import: one line naming it, exit 2
    bad = tmp_path / "broken.py"
    bad.write_text("import not_a_module_anywhere\n")
    assert cli.main(["track", "info", "A", f"--plugin={bad}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.py" in err[0] and "not_a_module_anywhere" in err[0], err
