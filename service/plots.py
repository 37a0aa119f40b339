"""Figures a person would rather look at: the Pareto front and joint profiles (PNG, matplotlib Agg)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from service.trajectory import Trajectory  # noqa: E402


def pareto(path: Path, F: np.ndarray, marks: dict, others: dict | None = None, title: str = "") -> Path:
    """Three projections of the front F (K, 3); ``marks`` name chosen rows, ``others`` extra labelled points."""
    fig = plt.figure(figsize=(15, 4.6))
    pairs = ((0, 1), (0, 2), (1, 2))
    labels = ("execution time [s]", "jerk F2 [deg/s³]", "energy F3 [J]")
    for k, (a, b) in enumerate(pairs):
        ax = fig.add_subplot(1, 4, k + 1)
        sc = ax.scatter(F[:, a], F[:, b], c=F[:, 3 - a - b], cmap="viridis", s=18, label="our front")
        for name, i in marks.items():
            ax.scatter(F[i, a], F[i, b], s=90, facecolors="none", edgecolors="red")
            ax.annotate(name, (F[i, a], F[i, b]), textcoords="offset points", xytext=(5, 5), fontsize=8, color="red")
        for name, p in (others or {}).items():
            ax.scatter(p[a], p[b], marker="x", s=50, color="black")
            ax.annotate(name, (p[a], p[b]), textcoords="offset points", xytext=(5, -10), fontsize=8)
        ax.set_xlabel(labels[a])
        ax.set_ylabel(labels[b])
        ax.grid(alpha=0.3)
        fig.colorbar(sc, ax=ax, label=labels[3 - a - b], fraction=0.046)
    ax = fig.add_subplot(1, 4, 4, projection="3d")
    ax.scatter(F[:, 0], F[:, 1], F[:, 2], c=F[:, 0], cmap="viridis", s=12)
    for name, p in (others or {}).items():
        ax.scatter(*p, marker="x", s=40, color="black")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("jerk [deg/s³]")
    ax.set_zlabel("energy [J]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def joint_profiles(path: Path, traj: Trajectory, limits, title: str = "", knots: np.ndarray | None = None) -> Path:
    """Position, velocity, acceleration and jerk of every joint (degrees), with the limits dashed."""
    t = traj.times(min(0.01, traj.duration_s / 500))
    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    names = ("position [deg]", "velocity [deg/s]", "acceleration [deg/s²]", "jerk [deg/s³]")
    lims = (None, limits.velocity_rad_s, limits.acceleration_rad_s2, limits.jerk_rad_s3)
    for r, ax in enumerate(axes):
        y = np.degrees(traj.evaluate(t, r))
        for j in range(y.shape[1]):
            ax.plot(t, y[:, j], label=f"joint{j + 1}", lw=1.2)
        if lims[r] is not None:
            m = np.degrees(np.max(lims[r]))
            ax.axhline(m, ls="--", color="grey", lw=0.8)
            ax.axhline(-m, ls="--", color="grey", lw=0.8)
        if knots is not None:
            for k in knots:
                ax.axvline(k, color="k", alpha=0.08, lw=0.8)
        ax.set_ylabel(names[r])
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=6, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 1.25))
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
