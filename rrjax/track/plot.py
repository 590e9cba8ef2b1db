"""Track figures (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_track(track, out, map_yaml=None) -> None:
    """Bounds and centreline (left) and curvature over arc length (right), saved to ``out``;
    over the occupancy map's image when ``map_yaml`` names the map it was extracted from (to
    check the extraction: the bounds should run along the walls)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = np.linspace(0.0, float(track.length), 2000, endpoint=False)
    p = track.evaluate(s)
    (lx, ly), (rx, ry) = track.bounds(s)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [1.3, 1]})
    close = lambda a: np.append(np.asarray(a), np.asarray(a)[0])
    if map_yaml is not None:
        from PIL import Image

        from rrjax.track.occupancy import read_map_yaml

        meta = read_map_yaml(map_yaml)
        img = np.asarray(Image.open(meta["image"]).convert("L"))
        res, (ox, oy, _) = meta["resolution"], meta["origin"]
        ax0.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest",
                   extent=[ox, ox + img.shape[1] * res, oy, oy + img.shape[0] * res])
        pad = 0.05 * float(max(np.ptp(lx), np.ptp(ly)))
        ax0.set_xlim(min(np.min(lx), np.min(rx)) - pad, max(np.max(lx), np.max(rx)) + pad)
        ax0.set_ylim(min(np.min(ly), np.min(ry)) - pad, max(np.max(ly), np.max(ry)) + pad)
    bound = "tab:orange" if map_yaml is not None else "k"
    ax0.plot(close(lx), close(ly), "-", color=bound, lw=1.2, label="bounds")
    ax0.plot(close(rx), close(ry), "-", color=bound, lw=1.2)
    ax0.plot(close(p.x), close(p.y), "--", color="tab:blue", lw=1, label="centreline")
    ax0.annotate("", xy=(float(p.x[40]), float(p.y[40])), xytext=(float(p.x[0]), float(p.y[0])),
                 arrowprops=dict(arrowstyle="->", color="tab:red", lw=2))
    ax0.plot([float(p.x[0])], [float(p.y[0])], "o", color="tab:red", label="start (s = 0)")
    ax0.set_aspect("equal")
    ax0.set_xlabel("x [m]")
    ax0.set_ylabel("y [m]")
    ax0.set_title(f"{track.name}: {float(track.length):.2f} m")
    ax0.legend(loc="upper right", fontsize=8)
    ax1.plot(s, np.asarray(p.kappa), color="tab:blue")
    ax1.axhline(0.0, color="k", lw=0.5)
    ax1.set_xlabel("s [m]")
    ax1.set_ylabel("curvature [1/m]")
    ax1.grid(alpha=0.3)
    ax2 = ax1.twinx()
    wl, wr = track.bounds_width(s)
    ax2.plot(s, np.asarray(wl) + np.asarray(wr), color="tab:gray", lw=1)
    ax2.set_ylabel("width [m]", color="tab:gray")
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
