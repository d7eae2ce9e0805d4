"""Matplotlib figures of a flight (like the report's: rates, altitude, angles; plus motors and
battery), drawn from a :class:`gcs_tools.recording.FlightLog`."""
from __future__ import annotations


def flight_figure(log, path: str, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(5, 1, figsize=(10, 13), sharex=True)

    def plot(a, path_, label, **kw):
        if path_ in log.scalars:
            ts, vs = log.scalars[path_]
            a.plot(ts, vs, label=label, **kw)

    for axis, c in (("roll", "tab:blue"), ("pitch", "tab:orange"), ("yaw", "tab:green")):
        plot(ax[0], f"/rates/{axis}/measured", f"{axis} rate", color=c)
        plot(ax[0], f"/rates/{axis}/setpoint", f"{axis} setpoint", color=c, ls="--", lw=0.8)
        plot(ax[2], f"/attitude/{axis}/true", axis, color=c)
    ax[0].set_ylabel("body rate [deg/s]")
    plot(ax[1], "/altitude/true", "altitude (true)")
    plot(ax[1], "/altitude/estimate", "altitude (estimate)", lw=0.8)
    plot(ax[1], "/altitude/setpoint", "setpoint", ls="--")
    ax[1].set_ylabel("altitude [m]")
    ax[2].set_ylabel("attitude [deg]")
    for i in range(1, 5):
        plot(ax[3], f"/motors/{i}/command", f"motor {i}", lw=0.8)
    plot(ax[3], "/mixer/saturated", "mixer saturated", color="k", lw=0.6)
    ax[3].set_ylabel("command [0..1]")
    plot(ax[4], "/battery/voltage", "voltage [V]")
    plot(ax[4], "/battery/current", "current [A]")
    ax[4].set_ylabel("battery")
    ax[4].set_xlabel("simulated time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        if a.lines:
            a.legend(loc="upper right", fontsize=7, ncol=3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def track_figure(log, plan_ned, fence, path: str, title: str = "") -> None:
    """Top-down view (east right, north up) of the true track (``/world/vehicle``, m from home),
    the plan's waypoints in order (``plan_ned``: (north, east, alt) m) and the fence (``fence``:
    ("circle", north, east, radius) or ("polygon", [(north, east), ...]))."""
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    ts, ps, _ = log.poses.get("/world/vehicle", ([], [], []))
    if ps:
        ax.plot([p[1] for p in ps], [p[0] for p in ps], lw=1.0, label="track (true)")
    if plan_ned:
        ax.plot([p[1] for p in plan_ned], [p[0] for p in plan_ned], "o--", color="tab:orange", lw=0.8, ms=6,
                label="plan")
        for k, p in enumerate(plan_ned):
            ax.annotate(str(k + 1), (p[1], p[0]), textcoords="offset points", xytext=(6, 6), fontsize=8)
    for f in fence:
        if f[0] == "circle":
            _, n, e, r = f
            a = [2 * math.pi * k / 128 for k in range(129)]
            ax.plot([e + r * math.sin(x) for x in a], [n + r * math.cos(x) for x in a], color="tab:green",
                    label="fence")
        else:
            pts = list(f[1]) + [f[1][0]]
            ax.plot([p[1] for p in pts], [p[0] for p in pts], color="tab:green", label="fence")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    if ax.lines:
        ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
