"""The figures of ``rrjax reproduce`` (matplotlib, Agg)."""

from __future__ import annotations

import numpy as np

from rrjax.experiments.reproduce.runs import MAX_DEV_M


def figure(path: str, caption: str) -> str:
    """A figure as Markdown renders it: ``![caption](figures/x.png)``, caption below."""
    return f"![{caption}]({path})\n\n*{caption}* (`{path}`)\n"


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_search(ctx, doc):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    for key, mark in (("data_stack", "o"), ("nominal", "s"), ("extended", "^")):
        rows = doc["search"][key]
        x = [r["ay_max"] for r in rows]
        y = [r["max_dev_cm"] for r in rows]
        c = ["tab:green" if r["healthy"] else "tab:red" for r in rows]
        ax.scatter(x, y, c=c, marker=mark, label=key.replace("_", " "))
        ax.plot(x, y, color="0.7", lw=0.8)
    ax.axhline(100 * MAX_DEV_M, color="0.4", ls="--", lw=1)
    ax.set_xlabel("envelope ay_max [m/s^2]")
    ax.set_ylabel("max path deviation [cm]")
    ax.set_title("envelope search on Track B (green: healthy, red: failed)", fontsize=9)
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(ctx.out / "figures" / "envelope_search.png", dpi=130)
    plt.close(fig)


def plot_table3(ctx, logs, rows):
    plt = pyplot()
    names = list(logs)
    dev = [100 * np.abs(logs[k]["n"]) for k in names]
    verr = [logs[k]["v"] - logs[k]["v_ref"] for k in names]
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    axes[0].boxplot(dev)
    axes[0].set_xticks(range(1, 5), names, fontsize=7)
    axes[0].set_ylabel("path deviation [cm]")
    axes[1].boxplot(verr)
    axes[1].set_xticks(range(1, 5), names, fontsize=7)
    axes[1].set_ylabel("velocity deviation [m/s]")
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle("Track A, cautious raceline, no replanning", fontsize=9)
    fig.tight_layout()
    fig.savefig(ctx.out / "figures" / "table3_boxplots.png", dpi=130)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for k in names:
        lt = rows[k]["lap_times_s"]
        t = logs[k]["t"]
        t1 = lt[0] if lt and lt[0] else t[-1]
        m = t <= t1 + (lt[1] if len(lt) > 1 and lt[1] else 0)
        m &= t > t1
        ax.plot(t[m] - t1, logs[k]["steer"][m], lw=1, label=k)
    ax.set_xlabel("t [s] (second lap)")
    ax.set_ylabel("steering command [rad]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(ctx.out / "figures" / "table3_steering.png", dpi=130)
    plt.close(fig)


def plot_table4(ctx, rows, logs, refs):
    from rrjax.experiments.simulate import plot_trajectory

    plt = pyplot()
    fig, axes = plt.subplots(2, 4, figsize=(11, 5.5), sharex=True, sharey=True)
    for ax, ((name, rep, env), log) in zip(axes.ravel(), logs.items()):
        ok = ~log["crashed"].astype(bool)
        ax.scatter(log["ay"][ok], log["ax"][ok], s=1, alpha=0.4)
        ax.set_title(f"{name}, {rep}, {env}", fontsize=7)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("ay [m/s^2]")
    for ax in axes[:, 0]:
        ax.set_ylabel("ax [m/s^2]")
    fig.suptitle("executed accelerations, Track B", fontsize=9)
    fig.tight_layout()
    fig.savefig(ctx.out / "figures" / "table4_gg.png", dpi=130)
    plt.close(fig)
    done = [r for r in rows if r["lap_time_s"] is not None and not r["crashed"]]
    if not done:
        return
    best = min(done, key=lambda r: r["lap_time_s"])
    crash = next((r for r in rows if r["crashed"]), None)
    other = crash or next(r for r in rows if r["replanning"] == "no" and r["ggv"] == "nominal"
                          and r["controller"] == best["controller"])
    k = lambda r: (r["controller"], r["replanning"], r["ggv"])
    ref = refs[("nominal", "extended").index(best["ggv"])]
    plot_trajectory(ctx.out / "figures" / "table4_trajectory.png", ref,
                    [(logs[k(best)], f"best: {' + '.join(k(best))}"),
                     (logs[k(other)], ("crash: " if crash else "") + " + ".join(k(other)))],
                    title="Track B: the fastest configuration, coloured by speed")
