"""Figures of single runs (the panels of the paper's Figure 5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_run(ts, title: str, path: str | Path) -> Path:
    """Six panels from a decimated time-series DataFrame: positions, payload path, tracking
    error, swing angles, arm angles and applied joint torques."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = ts["t"].to_numpy()
    fig, ax = plt.subplots(2, 3, figsize=(15, 8.5), constrained_layout=True)
    colors = ("tab:blue", "tab:orange", "tab:green")
    a = ax[0, 0]
    for c, k in zip(colors, ("x0", "y0", "z0")):
        a.plot(t, ts[k], color=c, label=f"{k[0]}")
        a.plot(t, ts[f"{k[0]}_ref"], color=c, ls="--", lw=1, label=f"{k[0]} ref")
    a.set(xlabel="time [s]", ylabel="UAV position [m]", title="(a) positions")
    a.legend(ncol=2, fontsize=8)
    a = ax[0, 1]
    a.plot(ts["x_ref"], ts["y_ref"], "k--", lw=1, label="reference")
    a.plot(ts["x0"], ts["y0"], color="tab:blue", label="UAV")
    a.plot(ts["x_payload"], ts["y_payload"], color="tab:red", lw=1, label="payload")
    a.set(xlabel="x [m]", ylabel="y [m]", title="(b) UAV and payload paths (top view)")
    a.set_aspect("equal", adjustable="datalim")
    a.legend(fontsize=8)
    a = ax[0, 2]
    err = np.sqrt((ts["x0"] - ts["x_ref"]) ** 2 + (ts["y0"] - ts["y_ref"]) ** 2 + (ts["z0"] - ts["z_ref"]) ** 2)
    a.plot(t, err, color="tab:blue")
    a.set(xlabel="time [s]", ylabel="|p0 - p0,d| [m]", title="(c) tracking error")
    a = ax[1, 0]
    a.plot(t, np.degrees(ts["theta_x"]), label="theta_x")
    a.plot(t, np.degrees(ts["theta_y"]), label="theta_y")
    a.plot(t, ts["swing_deg"], color="k", lw=1, label="total swing")
    a.set(xlabel="time [s]", ylabel="angle [deg]", title="(d) swing angles")
    a.legend(fontsize=8)
    a = ax[1, 1]
    a.plot(t, np.degrees(ts["alpha1"]), label="alpha1")
    a.plot(t, np.degrees(ts["alpha2"]), label="alpha2")
    a.set(xlabel="time [s]", ylabel="joint angle [deg]", title="(e) arm joint angles")
    a.legend(fontsize=8)
    a = ax[1, 2]
    a.plot(t, ts["tau_a1_applied"], label="joint 1")
    a.plot(t, ts["tau_a2_applied"], label="joint 2")
    a.set(xlabel="time [s]", ylabel="torque [N m]", title="(f) applied joint torques")
    a.legend(fontsize=8)
    for a in ax.flat:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
