"""MS-NN models, gates, windows, logs, metrics and fitting against independent numpy code."""

import math

import numpy as np
import pytest

import jax.numpy as jnp

from rrjax.msnn import (
    DriveLog, MSNNConfig, MSNNParams, aic, fvu, gates, make_windows, predict, read_log_csv,
    report, rmse, write_log_csv,
)
from rrjax.msnn.synthetic import synthetic_log
from rrjax.track.io import FileFormatError
from rrjax.train.msnn_fit import FitConfig, evaluate, fit, least_squares_start


def _np_gate(v, c):
    """Triangular membership written from the definition, one scalar at a time."""
    n = len(c)
    out = np.zeros(n)
    if n == 1:
        return np.ones(1)
    for i in range(n):
        if i == 0:
            out[i] = 1.0 if v <= c[0] else max(0.0, (c[1] - v) / (c[1] - c[0]))
        elif i == n - 1:
            out[i] = 1.0 if v >= c[-1] else max(0.0, (v - c[-2]) / (c[-1] - c[-2]))
        elif c[i - 1] <= v <= c[i]:
            out[i] = (v - c[i - 1]) / (c[i] - c[i - 1])
        elif c[i] < v <= c[i + 1]:
            out[i] = (c[i + 1] - v) / (c[i + 1] - c[i])
    return out


@pytest.mark.parametrize("c", [[2.0], [1.0, 3.0], [1.0, 2.0, 4.5], [0.5, 1.0, 2.0, 3.0]])
def test_gates_match_definition_and_sum_to_one(c):
    v = np.linspace(-1.0, 6.0, 301)
    g = np.asarray(gates(jnp.asarray(v), jnp.asarray(c)))
    ref = np.stack([_np_gate(x, c) for x in v])
    np.testing.assert_allclose(g, ref, atol=1e-12)
    np.testing.assert_allclose(g.sum(axis=-1), 1.0, atol=1e-12)
    assert g.min() >= 0.0


def _np_predict(kind, hd, taps, c, L, rho, v, ay, ax):
    out = np.zeros(rho.shape[0])
    for k in range(rho.shape[0]):
        for i in range(taps.shape[0]):
            for j in range(taps.shape[1]):
                if kind == "extended":
                    q = hd[0] + hd[1] * v[k, j] + hd[2] * ax[k, j]
                    s = hd[3] + hd[4] * v[k, j] + hd[5] * ax[k, j]
                    phi = rho[k, j] * L + q * ay[k, j] + s * ay[k, j] ** 2
                    out[k] += taps[i, j] * _np_gate(v[k, j], c)[i] * phi
                else:
                    phi = rho[k, j] * L + hd[0] * ay[k, j]
                    out[k] += taps[i, j] * _np_gate(v[k, 0], c)[i] * phi
    return out


@pytest.mark.parametrize("kind,n,w", [("extended", 1, 4), ("extended", 3, 6), ("baseline", 2, 5)])
def test_forward_matches_numpy(kind, n, w):
    rng = np.random.default_rng(3)
    N = 13
    rho, ay, ax = (rng.normal(size=(N, w + 1)) for _ in range(3))
    v = rng.uniform(0.5, 5.0, (N, w + 1))
    hd = rng.normal(size=6 if kind == "extended" else 1)
    taps = rng.normal(size=(n, w + 1))
    c = np.linspace(1.0, 4.0, n) if n > 1 else np.array([2.0])
    cfg = MSNNConfig(kind, n, w, wheelbase=0.33)
    ours = predict(MSNNParams(jnp.asarray(hd), jnp.asarray(taps), jnp.asarray(c)), cfg,
                   jnp.asarray(rho), jnp.asarray(v), jnp.asarray(ay), jnp.asarray(ax))
    np.testing.assert_allclose(ours, _np_predict(kind, hd, taps, c, 0.33, rho, v, ay, ax),
                               rtol=1e-12, atol=1e-12)


def test_config_validation():
    with pytest.raises(ValueError, match="kind"):
        MSNNConfig("deep")
    with pytest.raises(ValueError, match="n >= 1"):
        MSNNConfig(n=0)
    assert MSNNConfig("extended", 2, 9).n_params == 6 + 20
    assert MSNNConfig("baseline", 1, 14).n_params == 1 + 15


def test_metrics_definitions():
    rng = np.random.default_rng(0)
    y = rng.normal(size=500)
    yh = y + 0.1 * rng.normal(size=500)
    e = y - yh
    assert rmse(y, yh) == pytest.approx(math.sqrt(np.mean(e ** 2)))
    f = fvu(y, yh)
    assert f["fvu_y"] == pytest.approx(np.var(e) / np.var(y))
    assert f["fvu_yhat"] == pytest.approx(np.var(e) / np.var(yh))
    assert f["fvu"] == pytest.approx(0.5 * (f["fvu_y"] + f["fvu_yhat"]))
    # AIC = -2 log L(sigma_mle) + 2k, with the Gaussian log-likelihood summed directly
    s2 = np.mean(e ** 2)
    loglik = np.sum(-0.5 * np.log(2 * np.pi * s2) - e ** 2 / (2 * s2))
    assert aic(y, yh, 7) == pytest.approx(-2 * loglik + 14)
    with pytest.raises(ValueError, match="differ"):
        rmse(y, yh[:-1])


# synthetic logs from a known steering law -------------------------------------------------

L = 0.33


def _drive(rng, **kw):
    return synthetic_log(rng, wheelbase=L, **kw)


def test_recovery_to_noise_floor_and_extended_beats_baseline():
    rng = np.random.default_rng(11)
    log = _drive(rng, T=24.0, noise=0.004)
    trn, val = log.slice_time(0, 18), log.slice_time(18, 24)
    w = 9
    out = {}
    for kind in ("extended", "baseline"):
        cfg = MSNNConfig(kind, 1, w, wheelbase=L)
        res = fit(cfg, make_windows(trn, w), make_windows(val, w),
                  recipe=FitConfig(epochs=1500), progress=False)
        vw = make_windows(val, w)
        out[kind] = report(vw.target, evaluate(res.params, cfg, vw), cfg.n_params)
        out[kind]["taps"] = np.asarray(res.params.taps)[0]
    # resampling to 20 Hz and the 0.2 s lag move the optimum a little above the pure noise
    assert out["extended"]["rmse"] < 1.6 * 0.004
    assert out["baseline"]["rmse"] > 1.5 * out["extended"]["rmse"]
    assert out["extended"]["aic"] < out["baseline"]["aic"]
    # the FIR peak finds the 0.2 s lead: tap 4 at Ts = 0.05 s
    assert int(np.argmax(out["extended"]["taps"])) == 4


def test_least_squares_start_solves_a_noise_free_problem():
    rng = np.random.default_rng(2)
    log = _drive(rng, T=12.0, noise=0.0)
    w = 9
    cfg = MSNNConfig("extended", 2, w, wheelbase=L)
    win = make_windows(log, w)
    from rrjax.msnn import init_params
    p0 = init_params(cfg, (1.4, 4.0), jnp.float64)
    p = least_squares_start(cfg, p0, win, iters=30)
    assert rmse(win.target, evaluate(p, cfg, win)) < 5e-4


def test_windows_never_cross_logs_and_resample():
    rng = np.random.default_rng(0)
    a, b = _drive(rng, T=2.0), _drive(rng, T=3.0)
    w = 9
    wa, wb, wab = make_windows(a, w), make_windows(b, w), make_windows([a, b], w)
    assert wab.size == wa.size + wb.size
    assert wa.size == int(round(2.0 / 0.05)) - w            # 40 samples at 20 Hz
    np.testing.assert_array_equal(wab.target[wa.size:], wb.target)
    # sample k's target with inputs k..k+w, from the 20 Hz resampling
    ra = a.resample(0.05)
    np.testing.assert_allclose(wa.v[5], ra.v[5:5 + w + 1])
    assert wa.target[5] == ra.steer_cmd[5]
    with pytest.raises(ValueError, match="fewer than a window"):
        make_windows(a.slice_time(0, 0.3), w)


def test_rho_guarded_at_standstill():
    t = np.linspace(0, 2, 100)
    z = np.zeros_like(t)
    log = DriveLog(t=t, x=z, y=z, psi=z, v=z, r=z + 0.3, ax=z, ay=z, steer_cmd=z)
    win = make_windows(log, 9)
    assert np.all(np.isfinite(win.rho)) and np.allclose(win.rho, 0.3 / 0.5)


def test_log_csv_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    log = _drive(rng, T=1.0)
    p = tmp_path / "log.csv"
    write_log_csv(log, p)
    back = read_log_csv(p)
    np.testing.assert_array_equal(back.steer_cmd, log.steer_cmd)
    lines = p.read_text().splitlines()

    bad = tmp_path / "missing.csv"
    bad.write_text(lines[0].replace(",steer_cmd", "") + "\n" + "\n".join(
        ",".join(l.split(",")[:-1]) for l in lines[1:5]))
    with pytest.raises(FileFormatError, match=r"missing.csv:1: .*steer_cmd"):
        read_log_csv(bad)

    nan = tmp_path / "nan.csv"
    rows = lines[:]
    f = rows[4].split(",")
    f[5] = "nan"
    rows[4] = ",".join(f)
    nan.write_text("\n".join(rows))
    with pytest.raises(FileFormatError, match=r"nan.csv:5: column 'r'"):
        read_log_csv(nan)

    mono = tmp_path / "time.csv"
    rows = lines[:]
    rows[6], rows[7] = rows[7], rows[6]
    mono.write_text("\n".join(rows))
    with pytest.raises(FileFormatError, match=r"time.csv:8: time"):
        read_log_csv(mono)

    text = tmp_path / "text.csv"
    rows = lines[:]
    rows[3] = rows[3].replace(rows[3].split(",")[2], "abc", 1)
    text.write_text("\n".join(rows))
    with pytest.raises(FileFormatError, match=r"text.csv:4: column 'y': 'abc'"):
        read_log_csv(text)


def test_rosbag_import(tmp_path):
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Writer

    from rrjax.msnn.logs import _typestore, read_rosbag

    rng = np.random.default_rng(4)
    log = _drive(rng, T=1.0, rate=100.0)
    store = _typestore()
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    Odom = store.types["nav_msgs/msg/Odometry"]
    Imu = store.types["sensor_msgs/msg/Imu"]
    Ack = store.types["ackermann_msgs/msg/AckermannDriveStamped"]
    Drive = store.types["ackermann_msgs/msg/AckermannDrive"]
    g = store.types
    P = g["geometry_msgs/msg/Point"]
    Q = g["geometry_msgs/msg/Quaternion"]
    V3 = g["geometry_msgs/msg/Vector3"]
    cov36, cov9 = np.zeros(36), np.zeros(9)
    bag = tmp_path / "bag"
    with Writer(bag, version=8) as wr:
        co = wr.add_connection("/car/odom", Odom.__msgtype__, typestore=store)
        ci = wr.add_connection("/car/imu", Imu.__msgtype__, typestore=store)
        cd = wr.add_connection("/car/drive", Ack.__msgtype__, typestore=store)
        cs = wr.add_connection("/car/speed_cmd", Ack.__msgtype__, typestore=store)
        for k, t in enumerate(log.t):
            sec, nsec = int(t), int(round((t - int(t)) * 1e9))
            hdr = Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="map")
            ns = int(t * 1e9)
            q = Q(x=0.0, y=0.0, z=math.sin(log.psi[k] / 2), w=math.cos(log.psi[k] / 2))
            pose = g["geometry_msgs/msg/PoseWithCovariance"](
                pose=g["geometry_msgs/msg/Pose"](position=P(x=log.x[k], y=log.y[k], z=0.0),
                                                 orientation=q), covariance=cov36)
            tw = g["geometry_msgs/msg/TwistWithCovariance"](
                twist=g["geometry_msgs/msg/Twist"](linear=V3(x=log.v[k], y=0.0, z=0.0),
                                                   angular=V3(x=0.0, y=0.0, z=log.r[k])),
                covariance=cov36)
            wr.write(co, ns, store.serialize_cdr(
                Odom(header=hdr, child_frame_id="base", pose=pose, twist=tw), Odom.__msgtype__))
            imu = Imu(header=hdr, orientation=q, orientation_covariance=cov9,
                      angular_velocity=V3(x=0.0, y=0.0, z=log.r[k]),
                      angular_velocity_covariance=cov9,
                      linear_acceleration=V3(x=log.ax[k], y=log.ay[k], z=9.81),
                      linear_acceleration_covariance=cov9)
            wr.write(ci, ns, store.serialize_cdr(imu, Imu.__msgtype__))
            d = Ack(header=hdr, drive=Drive(steering_angle=log.steer_cmd[k],
                                            steering_angle_velocity=0.0, speed=log.v[k],
                                            acceleration=0.0, jerk=0.0))
            wr.write(cd, ns, store.serialize_cdr(d, Ack.__msgtype__))
            sc = Ack(header=hdr, drive=Drive(steering_angle=0.0, steering_angle_velocity=0.0,
                                             speed=2.0 + 0.5 * log.t[k], acceleration=0.0,
                                             jerk=0.0))
            wr.write(cs, ns, store.serialize_cdr(sc, Ack.__msgtype__))
    topics = {"odom": "/car/odom", "imu": "/car/imu", "drive": "/car/drive"}
    got = read_rosbag(bag, topics)
    # the speed command: the drive topic's speed by default, a topic of its own if named
    np.testing.assert_allclose(got.v_cmd, log.v, atol=1e-6)
    other = read_rosbag(bag, {**topics, "speed_cmd": "/car/speed_cmd"})
    np.testing.assert_allclose(other.v_cmd, 2.0 + 0.5 * log.t, atol=1e-5)
    np.testing.assert_allclose(got.t, log.t, atol=1e-8)
    np.testing.assert_allclose(got.v, log.v, atol=1e-12)
    np.testing.assert_allclose(got.psi, log.psi, atol=1e-9)
    np.testing.assert_allclose(got.steer_cmd, log.steer_cmd, atol=1e-6)   # float32 field
    with pytest.raises(FileFormatError, match="not in the bag"):
        read_rosbag(bag)                          # the default topic names are absent


def test_checkpoint_resume_equals_uninterrupted(tmp_path):
    rng = np.random.default_rng(5)
    log = _drive(rng, T=10.0)
    w = 9
    cfg = MSNNConfig("extended", 2, w, wheelbase=L)
    trn, val = make_windows(log.slice_time(0, 7), w), make_windows(log.slice_time(7, 10), w)
    recipe = FitConfig(epochs=300, chunk=100, warm_start=False, patience=None)
    full = fit(cfg, trn, val, recipe=recipe, progress=False)
    ck = tmp_path / "fit.npz"
    # an "interrupted" run: only the first 100 epochs, then a resumed run to 300
    part = fit(cfg, trn, val, recipe=FitConfig(epochs=100, chunk=100, warm_start=False,
                                                  patience=None), checkpoint=ck, progress=False)
    assert part.epochs_run == 100 and ck.exists()
    # a checkpoint of another recipe is not picked up ...
    import shutil
    other = tmp_path / "other.npz"
    shutil.copy(ck, other)
    res = fit(cfg, trn, val, recipe=recipe, checkpoint=other, progress=False)
    np.testing.assert_array_equal(res.params.taps, full.params.taps)
    # ... but the same problem's is (recipes equal but for epochs: write it as that problem)
    ck2 = tmp_path / "fit2.npz"
    stop_after = {"n": 0}

    import rrjax.train.msnn_fit as mf
    real = mf._save_checkpoint

    def interrupt(*a, **k):
        real(*a, **k)
        stop_after["n"] += 1
        if stop_after["n"] == 1:
            raise KeyboardInterrupt

    mf._save_checkpoint = interrupt
    try:
        with pytest.raises(KeyboardInterrupt):
            fit(cfg, trn, val, recipe=recipe, checkpoint=ck2, progress=False)
    finally:
        mf._save_checkpoint = real
    resumed = fit(cfg, trn, val, recipe=recipe, checkpoint=ck2, progress=False)
    np.testing.assert_allclose(resumed.params.taps, full.params.taps, rtol=0, atol=0)
    np.testing.assert_allclose(resumed.val_loss, full.val_loss)
    assert resumed.epochs_run == 300


def test_fit_rejects_mismatched_windows():
    rng = np.random.default_rng(0)
    win = make_windows(_drive(rng, T=3.0), 9)
    with pytest.raises(ValueError, match="w \\+ 1 = 15"):
        fit(MSNNConfig("extended", 1, 14), win, progress=False)


def test_default_msnn_takes_the_wheelbase_of_the_car_its_logs_come_from():
    from rrjax.dynamics import preset
    from rrjax.experiments.msnn_data import default_msnn

    log = synthetic_log(np.random.default_rng(0), T=24.0, wheelbase=0.307)
    for name in ("paper", "forzaeth"):
        m = default_msnn(None, progress=False, log=log, recipe=FitConfig.paper(epochs=20),
                         preset=name)
        assert m.config.wheelbase == pytest.approx(float(preset(name)[0].wheelbase))
