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
