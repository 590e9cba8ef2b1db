"""Interpretation plots: the learned FIR taps and measured vs predicted steering."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_taps(params_list, labels, ts: float, out) -> None:
    """FIR taps against look-ahead time ``j Ts``; the peak (steering delay) is marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2))
    for p, lab in zip(params_list, labels):
        taps = np.asarray(p.taps, dtype=float)
        for i, h in enumerate(taps):
            t = ts * np.arange(h.size)
            name = lab if taps.shape[0] == 1 else f"{lab}, gate {i}"
            (line,) = ax.plot(t, h, "o-", ms=3, label=name)
        k = int(np.argmax(np.abs(taps).sum(axis=0)))
        ax.axvline(k * ts, color=line.get_color(), ls=":", lw=1)
        ax.annotate(f"peak {k * ts:.2f} s", (k * ts, float(taps[:, k].max())),
                    textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("look-ahead j Ts [s]")
    ax.set_ylabel("FIR tap h_j [-]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)


def plot_steering(series: dict, ts: float, out) -> None:
    """``series``: ``{panel title: (measured (N,), {label: predicted (N,)})}``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(series), 1, figsize=(7, 2.4 * len(series)), squeeze=False)
    for ax, (title, (y, preds)) in zip(axes[:, 0], series.items()):
        t = ts * np.arange(len(y))
        ax.plot(t, y, "k-", lw=1.4, label="measured")
        for lab, yh in preds.items():
            ax.plot(t, yh, lw=1, label=lab)
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("steering [rad]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)
