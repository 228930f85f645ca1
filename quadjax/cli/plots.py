"""The figures behind every subcommand's ``--plot`` (matplotlib, the ``plot`` extra), usable from scripts:
fleets, optimised trajectories, identification and evaluation results, diagnoses, designed manoeuvres."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "plot_design",
    "plot_diagnosis",
    "plot_dispersion",
    "plot_evaluation",
    "plot_fleet",
    "plot_identification",
    "plot_trajectory",
    "pyplot",
    "save_figure",
]


def pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - depends on the install
        raise SystemExit("--plot needs matplotlib: pip install 'quadjax[plot]'") from e
    return plt


def save_figure(fig: Any, path: Path, dpi: int = 120) -> None:
    """Lay the figure out, write it (creating the folder) and close it."""
    plt = pyplot()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def plot_fleet(
    path: Path,
    t: np.ndarray,
    pos: np.ndarray,
    err: np.ndarray,
    setpoint: np.ndarray,
    title: str = "",
    tolerance: float | None = None,
) -> None:
    """3-D paths of up to 48 vehicles and the distance to the set-point over time (percentiles of all of
    them), with the ``tolerance`` (m) the run is judged by as a labelled line."""
    plt = pyplot()
    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for i in range(min(48, pos.shape[0])):  # more paths than this are a blur
        ax.plot(pos[i, :, 0], pos[i, :, 1], pos[i, :, 2], lw=0.8, alpha=0.8)
        ax.scatter(*pos[i, 0], s=6, color="k")
    ax.scatter(*setpoint, s=60, marker="*", color="r", label="set-point")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m] (up)")
    drawn = min(48, pos.shape[0])
    ax.set_title(
        f"paths of {drawn} of {pos.shape[0]} vehicles (dots: starts)"
        if drawn < pos.shape[0]
        else "paths (dots: starts)"
    )
    ax.legend(loc="upper left")
    ax2 = fig.add_subplot(1, 2, 2)
    for q, style in [(50, "-"), (95, "--"), (100, ":")]:
        ax2.semilogy(
            t, np.maximum(np.percentile(err, q, axis=0), 1e-6), style, label=f"{q}th percentile" if q < 100 else "max"
        )
    if tolerance is not None:
        ax2.axhline(tolerance, color="gray", lw=0.8, label=f"tolerance {tolerance:g} m")
    ax2.set_xlabel("time [s]"), ax2.set_ylabel("distance to set-point [m]")
    ax2.set_title(f"all {pos.shape[0]} vehicles")
    ax2.legend()
    ax2.grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    save_figure(fig, path, dpi=110)


def plot_dispersion(path: Path, t: np.ndarray, pos: np.ndarray, title: str = "") -> None:
    """Where sets drawn from an identification end against the identified vehicle (``pos[0]``): their final
    positions relative to its, seen from above and from the side, and the distance from its path over time
    (percentiles of the drawn sets)."""
    plt = pyplot()
    rel = pos[1:] - pos[:1]  # (n, T, 3) from the identified vehicle's path
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.5))
    for ax, (i, j), name in zip(axes[:2], [(0, 1), (0, 2)], ("from above", "from the side")):
        ax.scatter(1e3 * rel[:, -1, i], 1e3 * rel[:, -1, j], s=6, alpha=0.6)
        ax.scatter([0.0], [0.0], s=60, marker="*", color="r", label="identified vehicle")
        ax.set_xlabel(f"{'xyz'[i]} [mm]"), ax.set_ylabel(f"{'xyz'[j]} [mm]")
        ax.set_title(f"final positions, {name}")
        ax.axis("equal")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    dist = np.linalg.norm(rel, axis=-1)
    for q, style in [(50, "-"), (95, "--"), (100, ":")]:
        axes[2].plot(t, 1e3 * np.nanpercentile(dist, q, axis=0), style, label=f"{q}th percentile" if q < 100 else "max")
    axes[2].set_xlabel("time [s]"), axes[2].set_ylabel("distance from the identified vehicle [mm]")
    axes[2].set_title(f"{rel.shape[0]} drawn sets")
    axes[2].legend()
    axes[2].grid(True, alpha=0.3)
    fig.suptitle(title)
    save_figure(fig, path, dpi=110)


def plot_trajectory(
    path: Path,
    xs: np.ndarray,
    us: np.ndarray,
    dt: float,
    title: str = "",
    waypoints: Any = None,
    command_unit: str = "",
) -> None:
    """3-D path, attitude (unwrapped roll/pitch/yaw) and rotor commands (in ``command_unit``) over time."""
    import quadjax.rotations as rot

    plt = pyplot()
    t = dt * np.arange(xs.shape[0])
    eul = np.unwrap(np.asarray(rot.quat_to_euler(xs[:, 6:10])), axis=0)
    fig = plt.figure(figsize=(13, 4.2))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot(xs[:, 0], xs[:, 1], xs[:, 2], lw=1.5)
    step = max(1, len(t) // 15)
    for k in range(0, len(t), step):  # body z axis along the path
        zb = np.asarray(rot.quat_rotate(xs[k, 6:10], np.array([0.0, 0.0, 0.08])))
        ax.plot([xs[k, 0], xs[k, 0] + zb[0]], [xs[k, 1], xs[k, 1] + zb[1]], [xs[k, 2], xs[k, 2] + zb[2]], "r-", lw=0.8)
    if waypoints is not None and len(waypoints):
        ax.scatter(*np.asarray(waypoints).T, color="k", s=20, label="waypoints")
        ax.legend(loc="upper left", fontsize=7)
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title("path (red: body z axis)", fontsize=9)
    ax2 = fig.add_subplot(1, 3, 2)
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax2.plot(t, np.degrees(eul[:, i]), label=name)
    ax2.set_xlabel("time [s]"), ax2.set_ylabel("attitude [deg] (unwrapped ZYX)")
    ax2.legend(fontsize=8), ax2.grid(alpha=0.3)
    ax3 = fig.add_subplot(1, 3, 3)
    for i in range(us.shape[1]):
        ax3.step(t[:-1], us[:, i], where="post", lw=1, label=f"M{i + 1}")
    (
        ax3.set_xlabel("time [s]"),
        ax3.set_ylabel(f"rotor command [{command_unit}]" if command_unit else "rotor command"),
        ax3.legend(fontsize=8),
        ax3.grid(alpha=0.3),
    )
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path, dpi=110)


def plot_identification(path: Path, report: Any) -> None:
    """Measured vs simulated (fitted and starting parameters) signals in a few held-out windows."""
    plt = pyplot()
    tr = report.traces
    sigs = [s for s in ("gyro", "accel", "pos", "vel") if s in tr]
    k = tr["time"].shape[0]
    fig, axes = plt.subplots(len(sigs), k, figsize=(3.6 * k, 2.6 * len(sigs)), squeeze=False)
    labels = {
        "gyro": "body rate [rad/s]",
        "accel": "specific force [m/s²]",
        "pos": "position [m]",
        "vel": "velocity [m/s]",
    }
    colors = ("tab:red", "tab:green", "tab:blue")
    for i, s in enumerate(sigs):
        for j in range(k):
            ax = axes[i, j]
            t = tr["time"][j]
            for c in range(3):
                ax.plot(t, tr[s]["measured"][j, :, c], ".", ms=2, color=colors[c], alpha=0.5)
                ax.plot(
                    t,
                    tr[s]["fitted"][j, :, c],
                    "-",
                    lw=1.2,
                    color=colors[c],
                    label=f"{'xyz'[c]} fitted" if c == 0 else None,
                )
                ax.plot(
                    t,
                    tr[s]["start"][j, :, c],
                    "--",
                    lw=0.8,
                    color=colors[c],
                    alpha=0.7,
                    label="start" if c == 0 else None,
                )
            if j == 0:
                ax.set_ylabel(labels[s])
            if i == 0:
                ax.set_title(f"held-out window at {t[0]:.2f} s", fontsize=9)
            if i == len(sigs) - 1:
                ax.set_xlabel("log time [s]")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("dots: measured (x red, y green, z blue); solid: identified; dashed: starting parameters", fontsize=9)
    save_figure(fig, path, dpi=110)


def plot_evaluation(path: Path, report: Any) -> None:
    """RMSE against horizon length, one panel per metric, one line per set (the baselines black: persistence
    dashed, zero rates dotted)."""
    from quadjax.sysid.evaluation import METRICS, PERSISTENCE, ZERO_RATES

    plt = pyplot()
    keys = [k for k in METRICS if report.sets[PERSISTENCE][k] is not None]
    fig, axes = plt.subplots(1, len(keys), figsize=(3.8 * len(keys), 3.4), squeeze=False)
    t = np.asarray(report.curve["time"])
    for ax, k in zip(axes[0], keys):
        for label in report.sets:
            y = np.asarray(report.curve[label][k])
            style = {PERSISTENCE: dict(color="k", ls="--", lw=1.5), ZERO_RATES: dict(color="k", ls=":", lw=1.5)}
            style = style.get(label, dict(lw=1.2))
            ax.plot(t, y, label=label + (" (best)" if label == report.best else ""), **style)
        ax.set_xlabel("horizon [s]")
        ax.set_ylabel(f"{k} [{METRICS[k][0]}]")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("open-loop prediction error from the measured state", fontsize=10)
    save_figure(fig, path, dpi=110)


def plot_diagnosis(path: Path, result: Any, arm_length: float) -> None:
    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    m = result.motors
    x = np.arange(len(m))
    change = np.array([r["change"] for r in m]) * 100
    a.bar(
        x,
        change,
        yerr=3 * np.array([r["std"] for r in m]) * 100,
        capsize=4,
        color=["tab:red" if r["significant"] and r["change"] < 0 else "tab:blue" for r in m],
    )
    a.axhline(0, color="k", lw=0.8)
    a.set_xticks(x, [f"M{r['motor']}\n{r['position']}" for r in m])
    a.set(ylabel="change of thrust per command² [%]", title="per rotor, against the reference (bars: 3 sigma)")
    c = result.com_shift
    b.scatter([0], [0], c="k", marker="+")
    b.annotate("", xy=(1000 * c["x"], 1000 * c["y"]), xytext=(0, 0), arrowprops=dict(arrowstyle="->", color="tab:red"))
    circle = plt.Circle((1000 * c["x"], 1000 * c["y"]), 3000 * c["std"], fill=False, ls="--", color="tab:red")
    b.add_patch(circle)
    lim = max(3.0, 1.5 * 1000 * (c["distance"] + 3 * c["std"]))
    b.set(
        xlim=(-lim, lim),
        ylim=(-lim, lim),
        aspect="equal",
        xlabel="x [mm] (forward)",
        ylabel="y [mm] (left)",
        title="centre-of-mass shift if the motors are unchanged",
    )
    save_figure(fig, path)


def plot_design(path: Path, result: Any) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    axes[0].plot(result.pos[:, 0], result.pos[:, 1], lw=0.8)
    axes[0].set(xlabel="x [m]", ylabel="y [m]", title="designed path (top view)", aspect="equal")
    for i, c in enumerate("xyz"):
        axes[1].plot(result.t, result.pos[:, i], lw=0.8, label=c)
    axes[1].set(xlabel="t [s]", ylabel="position [m]", title="position")
    axes[1].legend()
    axes[2].plot(result.t, result.yaw, lw=0.8, label="yaw [rad]")
    axes[2].plot(result.t, result.yaw_rate, lw=0.8, label="yaw rate [rad/s]")
    axes[2].set(xlabel="t [s]", title="heading")
    axes[2].legend()
    save_figure(fig, path)
