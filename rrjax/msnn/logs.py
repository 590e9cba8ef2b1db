"""Driving logs for MS-NN training: a documented CSV schema, ROS 2 bags, and windows.

CSV schema (one header row naming the columns, any order, extra columns ignored, lines
starting with ``#`` are comments, comma separated, SI units):

    ==========  =======  ===========================================================
    column      unit     meaning
    ==========  =======  ===========================================================
    t           s        time stamp, strictly increasing (any rate; resampled to Ts)
    x, y        m        position (mocap), world frame
    psi         rad      heading, 0 = +x, counter-clockwise positive
    v           m/s      longitudinal speed
    r           rad/s    yaw rate (IMU); derived when absent (below)
    ax, ay      m/s^2    longitudinal and lateral acceleration (IMU, body frame); derived
                         when absent
    steer_cmd   rad      commanded steering angle (the MS-NN's target)
    v_cmd       m/s      optional: commanded speed (needed by ``rrjax identify``)
    steer_meas  rad      optional: measured steering angle (servo feedback)
    ==========  =======  ===========================================================

Logs of cars without an IMU in the log (pose, speed, commands only) may leave out ``r``, ``ax``
and ``ay``: they are derived (:func:`derive_rates`) by a Savitzky-Golay filter of
:data:`DERIVE_WINDOW_S` (quadratic) over the log resampled to its median rate: ``r = dpsi/dt``
(heading unwrapped), ``ax = dv/dt``, ``ay = v r``. Measured columns are always preferred;
``DriveLog.derived`` names the derived ones.

Windows (as the paper and nnodely align them): the log is resampled to ``Ts`` by linear
interpolation; sample ``k`` gives the target ``steer_cmd_k`` and the inputs at ``k .. k+w``;
windows never cross the boundary between two logs. The curvature input is measured,
``rho = r / max(v, v_min)`` (guarded at low speed).
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from rrjax.track.io import FileFormatError

COLUMNS = ("t", "x", "y", "psi", "v", "r", "ax", "ay", "steer_cmd")
OPTIONAL = ("v_cmd", "steer_meas")
DERIVABLE = ("r", "ax", "ay")     # derived from pose and speed when a log lacks them
DERIVE_WINDOW_S = 0.2             # the Savitzky-Golay window of derived rates [s]


def derive_rates(t, psi, v, window_s: float = DERIVE_WINDOW_S) -> dict:
    """``{"r", "ax", "ay"}`` from time stamps, heading and speed (any rate): Savitzky-Golay
    derivatives (quadratic, ``window_s`` wide, at least 5 samples) on the log resampled to its
    median rate, read back at the log's own times; ``ay = v r``."""
    from scipy.signal import savgol_filter

    t, v = np.asarray(t, float), np.asarray(v, float)
    psi = np.unwrap(np.asarray(psi, float))
    h = float(np.median(np.diff(t)))
    n = int(math.floor((t[-1] - t[0]) / h + 1e-9)) + 1
    tu = t[0] + h * np.arange(n)
    win = max(5, int(round(window_s / h)) | 1)
    if win > n:
        win = n if n % 2 else n - 1
    order = min(2, win - 1)
    d = lambda y: np.interp(t, tu, savgol_filter(np.interp(tu, t, y), win, order, deriv=1,
                                                 delta=h, mode="interp"))
    r = d(psi)
    return {"r": r, "ax": d(v), "ay": v * r}


@dataclasses.dataclass
class DriveLog:
    """One driving log: arrays ``(T,)`` named as :data:`COLUMNS`, plus where it came from."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    v: np.ndarray
    r: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    steer_cmd: np.ndarray
    source: str = "<memory>"
    v_cmd: np.ndarray | None = None
    steer_meas: np.ndarray | None = None
    lines: np.ndarray | None = None     # file line of each sample (logs read from a CSV)
    derived: tuple = ()                 # the columns derived from pose and speed (DERIVABLE)

    @property
    def columns(self) -> tuple:
        """The columns this log holds: :data:`COLUMNS` and the optional ones present."""
        return COLUMNS + tuple(c for c in OPTIONAL if getattr(self, c) is not None)

    def where(self, i: int) -> str:
        """``file:N`` (its line; or ``file sample i``) of sample ``i``, for error messages."""
        if self.lines is not None and 0 <= i < len(self.lines):
            return f"{self.source}:{int(self.lines[i])}"
        return f"{self.source} sample {i}"

    def __post_init__(self):
        for c in self.columns:
            setattr(self, c, np.asarray(getattr(self, c), dtype=float).reshape(-1))
        n = {c: getattr(self, c).shape[0] for c in self.columns}
        if len(set(n.values())) != 1:
            raise ValueError(f"{self.source}: log columns differ in length: {n}")
        if n["t"] < 2:
            raise ValueError(f"{self.source}: a log needs at least 2 samples, got {n['t']}")
        for c in self.columns:
            bad = np.flatnonzero(~np.isfinite(getattr(self, c)))
            if bad.size:
                raise ValueError(f"{self.source}: column {c!r} is not finite at sample {bad[0]}")
        dt = np.diff(self.t)
        bad = np.flatnonzero(dt <= 0)
        if bad.size:
            raise ValueError(f"{self.source}: time is not strictly increasing at sample "
                             f"{bad[0] + 1} (t = {self.t[bad[0]]} then {self.t[bad[0] + 1]})")

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def slice_time(self, t0: float, t1: float) -> "DriveLog":
        """The part with ``t0 <= t < t1`` [s]."""
        m = (self.t >= t0) & (self.t < t1)
        return DriveLog(**{c: getattr(self, c)[m] for c in self.columns},
                        source=f"{self.source}[{t0:g}:{t1:g} s]",
                        lines=None if self.lines is None else self.lines[m],
                        derived=self.derived)

    def resample(self, ts: float) -> "DriveLog":
        """Linear interpolation on ``t0 + k ts`` (heading unwrapped first)."""
        n = int(math.floor(self.duration / ts + 1e-9)) + 1
        t = self.t[0] + ts * np.arange(n)
        cols = {}
        for c in self.columns[1:]:
            y = np.unwrap(self.psi) if c == "psi" else getattr(self, c)
            cols[c] = np.interp(t, self.t, y)
        cols["psi"] = np.angle(np.exp(1j * cols["psi"]))
        return DriveLog(t=t, **cols, source=self.source, derived=self.derived)


def read_log_csv(path) -> DriveLog:
    """Read a driving log CSV (schema in the module docstring); errors name file and line."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such driving log")
    rows, header, header_line = [], None, 0
    with open(path, newline="") as f:
        for lineno, line in enumerate(f, start=1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            fields = [p.strip() for p in next(csv.reader([s]))]
            if header is None:
                header, header_line = fields, lineno
                missing = [c for c in COLUMNS if c not in header and c not in DERIVABLE]
                dup = sorted({c for c in header if header.count(c) > 1})
                if dup:
                    raise FileFormatError(path, lineno, f"driving log header repeats {dup}")
                if missing:
                    raise FileFormatError(path, lineno, f"driving log header lacks column(s) {missing}; "
                        f"expected at least "
                        f"{', '.join(c for c in COLUMNS if c not in DERIVABLE)} "
                        f"({', '.join(DERIVABLE)} are derived when absent)")
                continue
            if len(fields) != len(header):
                raise FileFormatError(path, lineno, f"expected {len(header)} fields "
                                      f"(as the header on line {header_line}), got {len(fields)}")
            vals = []
            for name, p in zip(header, fields):
                if name not in COLUMNS + OPTIONAL:
                    continue
                try:
                    x = float(p)
                except ValueError:
                    raise FileFormatError(path, lineno, f"column {name!r}: {p!r} is not a "
                                          "number") from None
                if not math.isfinite(x):
                    raise FileFormatError(path, lineno, f"column {name!r} is {p!r}; "
                                          "expected a finite number")
                vals.append(x)
            rows.append((lineno, vals))
    if header is None:
        raise FileFormatError(path, None, "empty driving log (no header row)")
    if len(rows) < 2:
        raise FileFormatError(path, None, f"a driving log needs at least 2 rows, got {len(rows)}")
    names = [c for c in header if c in COLUMNS + OPTIONAL]
    data = np.array([v for _, v in rows])
    t = data[:, names.index("t")]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = bad[0] + 1
        raise FileFormatError(path, rows[i][0], f"time t = {t[i]} is not after the previous "
                              f"row's {t[i - 1]}; t must increase strictly")
    cols = {c: data[:, names.index(c)] for c in names}
    derived = tuple(c for c in DERIVABLE if c not in cols)
    if derived:
        if len(t) < 5:
            raise FileFormatError(path, None, f"{', '.join(derived)} are not in the log and "
                                  f"need at least 5 rows to be derived, got {len(t)}")
        got = derive_rates(t, cols["psi"], cols["v"])
        cols.update({c: got[c] for c in derived})
    return DriveLog(**cols, source=str(path), lines=np.array([ln for ln, _ in rows]),
                    derived=derived)


def write_log_csv(log: DriveLog, path) -> None:
    """Write a log in the documented schema (``%.17g``: round trips exactly)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = log.columns
    data = np.stack([getattr(log, c) for c in cols], axis=1)
    np.savetxt(path, data, delimiter=",", header=",".join(cols), comments="", fmt="%.17g")


# ROS 2 bags --------------------------------------------------------------------------------

ACKERMANN_MSG = """
std_msgs/Header header
ackermann_msgs/AckermannDrive drive
"""
ACKERMANN_DRIVE_MSG = """
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk
"""
DEFAULT_TOPICS = {"odom": "/odom", "imu": "/imu", "drive": "/drive"}
# the commanded speed: ``drive.speed`` of an AckermannDriveStamped topic (default: the drive
# topic itself; a stack that publishes its speed command elsewhere names that topic)


def _typestore():
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    store = get_typestore(Stores.ROS2_HUMBLE)
    add = {}
    add.update(get_types_from_msg(ACKERMANN_DRIVE_MSG, "ackermann_msgs/msg/AckermannDrive"))
    add.update(get_types_from_msg(ACKERMANN_MSG, "ackermann_msgs/msg/AckermannDriveStamped"))
    store.register(add)
    return store


def read_rosbag(path, topics: dict | None = None) -> DriveLog:
    """A driving log from a ROS 2 bag (read with the pure-Python ``rosbags``).

    topics: ``{"odom": nav_msgs/Odometry (pose, twist.linear.x = v), "imu": sensor_msgs/Imu
    (angular_velocity.z = r, linear_acceleration.x/y = ax, ay), "drive":
    ackermann_msgs/AckermannDriveStamped (drive.steering_angle), "speed_cmd": an
    AckermannDriveStamped topic whose drive.speed is the commanded speed (default: the drive
    topic)}``; defaults :data:`DEFAULT_TOPICS`. Signals are interpolated onto the IMU's time
    stamps (header time); the log's ``v_cmd`` is the speed command.
    """
    from rosbags.highlevel import AnyReader

    topics = {**DEFAULT_TOPICS, **(topics or {})}
    speed_topic = topics.pop("speed_cmd", topics["drive"])
    if speed_topic != topics["drive"]:
        topics["speed_cmd"] = speed_topic
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such ROS 2 bag")
    store = _typestore()
    got: dict[str, list] = {k: [] for k in topics}
    with AnyReader([path], default_typestore=store) as reader:
        present = {c.topic for c in reader.connections}
        missing = [f"{k}={v}" for k, v in topics.items() if v not in present]
        if missing:
            raise FileFormatError(path, None, f"topic(s) {missing} not in the bag (it has "
                                  f"{sorted(present)}); pass topics={{...}} to choose others")
        by_topic = {v: k for k, v in topics.items()}
        conns = [c for c in reader.connections if c.topic in by_topic]
        for conn, stamp, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            key = by_topic[conn.topic]
            hdr = msg.header.stamp
            t = hdr.sec + 1e-9 * hdr.nanosec
            if key == "odom":
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                psi = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
                got[key].append((t, p.x, p.y, psi, msg.twist.twist.linear.x))
            elif key == "imu":
                got[key].append((t, msg.angular_velocity.z, msg.linear_acceleration.x,
                                 msg.linear_acceleration.y))
            else:                       # drive / speed_cmd: AckermannDriveStamped
                got[key].append((t, msg.drive.steering_angle, msg.drive.speed))
    arr = {}
    for k, rows in got.items():
        if len(rows) < 2:
            raise FileFormatError(path, None, f"topic {topics[k]!r} has {len(rows)} message(s); "
                                  "need at least 2")
        a = np.array(sorted(rows))
        arr[k] = a
    t = arr["imu"][:, 0]
    lo = max(arr["odom"][0, 0], arr["drive"][0, 0])
    hi = min(arr["odom"][-1, 0], arr["drive"][-1, 0])
    m = (t >= lo) & (t <= hi)
    t = t[m]
    interp = lambda k, i: np.interp(t, arr[k][:, 0], arr[k][:, i])
    psi = np.angle(np.exp(1j * np.interp(t, arr["odom"][:, 0], np.unwrap(arr["odom"][:, 3]))))
    v_cmd = interp("speed_cmd" if "speed_cmd" in arr else "drive", 2)
    return DriveLog(t=t, x=interp("odom", 1), y=interp("odom", 2), psi=psi,
                    v=interp("odom", 4), r=arr["imu"][m, 1], ax=arr["imu"][m, 2],
                    ay=arr["imu"][m, 3], steer_cmd=interp("drive", 1), v_cmd=v_cmd,
                    source=str(path))


# Windows -----------------------------------------------------------------------------------

class Windows(NamedTuple):
    """Training windows: inputs ``(N, w + 1)`` and target ``(N,)``."""

    rho: np.ndarray
    v: np.ndarray
    ay: np.ndarray
    ax: np.ndarray
    target: np.ndarray

    @property
    def size(self) -> int:
        return int(self.target.shape[0])

    def astype(self, dtype) -> "Windows":
        return Windows(*(np.asarray(a, dtype) for a in self))


def measured_rho(r, v, v_min=0.5):
    """``rho = r / max(v, v_min)`` [1/m] (the floor is applied before dividing)."""
    return np.asarray(r) / np.maximum(np.asarray(v), v_min)


def windows_from_signals(rho, v, ay, ax, target, w: int) -> Windows:
    """Windows of one uniformly sampled sequence ``(T,)`` each: window ``k`` holds samples
    ``k .. k+w`` of the inputs and ``target[k]``; ``T - w`` windows."""
    sig = [np.asarray(a, dtype=float).reshape(-1) for a in (rho, v, ay, ax, target)]
    n = sig[0].shape[0] - w
    if n < 1 or any(a.shape != sig[0].shape for a in sig):
        raise ValueError(f"windows_from_signals: need equal-length signals longer than w = {w}")
    idx = np.arange(n)[:, None] + np.arange(w + 1)[None, :]
    return Windows(sig[0][idx], sig[1][idx], sig[2][idx], sig[3][idx], sig[4][:n])


TARGETS = ("commanded", "measured")


def make_windows(logs, w: int, ts: float = 0.05, v_min: float = 0.5, reserve: int = 0,
                 target: str = "commanded") -> Windows:
    """Windows of ``w + 1`` future samples from one or more logs (never across logs).

    ``reserve``: end each log's windows as if the window were ``max(w, reserve) + 1`` long, so
    models with different ``w`` are scored on the same targets (the AIC grid does this).
    ``target``: the steering the MS-NN learns, ``commanded`` (``steer_cmd``) or ``measured``
    (``steer_meas``, the servo's angle; the paper trains on the measured one).
    """
    if target not in TARGETS:
        raise ValueError(f"MS-NN target must be one of {TARGETS}, got {target!r}")
    if isinstance(logs, DriveLog):
        logs = [logs]
    parts = []
    for log in logs:
        r = log.resample(ts)
        n = r.t.shape[0] - max(w, reserve)
        if n < 1:
            raise ValueError(f"{log.source}: {log.duration:.3f} s gives {r.t.shape[0]} samples "
                             f"at Ts = {ts} s, fewer than a window of w + 1 = {w + 1}")
        if target == "measured" and r.steer_meas is None:
            raise ValueError(f"{log.source}: no steer_meas column (the measured steering "
                             "angle) for MS-NN target 'measured'")
        y = r.steer_cmd if target == "commanded" else r.steer_meas
        win = windows_from_signals(measured_rho(r.r, r.v, v_min), r.v, r.ay, r.ax, y, w)
        parts.append(Windows(*(a[:n] for a in win)))
    if not parts:
        raise ValueError("make_windows needs at least one log")
    return Windows(*(np.concatenate(c, axis=0) for c in zip(*parts)))
