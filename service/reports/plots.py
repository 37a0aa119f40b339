"""Figures a person would rather look at: the Pareto front, joint and tcp profiles, the tcp path over the
part and the coverage map (PNG, matplotlib Agg)."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from scancell.cell.motion.trajectory import Trajectory  # noqa: E402

if TYPE_CHECKING:
    from scancell.cell.model import CellModel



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
        ax.scatter(*p, marker="x", s=40, color="black", label=name)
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
        lim = lims[r]
        if lim is not None:
            m = np.degrees(np.max(lim))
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


def tcp_profile(path: Path, traj: Trajectory, cell: CellModel, windows_s=(), max_speed_m_s: float | None = None,
                title: str = "", passes=()) -> Path:
    """TCP position and speed over time; scan passes shaded, the scan-speed limit dashed and, for each
    pass (service.verify.PassSpec), its speed plateau with the tolerance band."""
    from scancell.cell.kinematics import fk_batch, tcp_speed

    t = traj.times(min(0.01, traj.duration_s / 1000))
    q, qd = traj.evaluate(t), traj.evaluate(t, 1)
    _, X_WT = fk_batch(cell, q)
    v = tcp_speed(cell, q, qd)
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    for k, name in enumerate("xyz"):
        axes[0].plot(t, X_WT[:, k, 3], label=f"tcp {name}")
    axes[0].set_ylabel("position in world [m]")
    axes[0].legend(ncol=3, fontsize=8)
    axes[1].plot(t, v, color="k", lw=1.0, label="tcp speed")
    if max_speed_m_s is not None:
        axes[1].axhline(max_speed_m_s, ls="--", color="red", lw=0.9, label="scan-speed limit")
    for a, b in windows_s:
        for ax in axes:
            ax.axvspan(a, b, color="tab:green", alpha=0.10)
    for k, ps in enumerate(passes):
        a, b = ps.window_s
        lo, hi = ps.speed_m_s * (1 - ps.speed_tolerance), ps.speed_m_s * (1 + ps.speed_tolerance)
        axes[1].fill_between([a, b], lo, hi, color="tab:orange", alpha=0.35, lw=0,
                             label="pass speed ± tolerance" if k == 0 else None)
        axes[1].hlines(ps.speed_m_s, a, b, color="tab:orange", lw=1.2)
    axes[1].set_ylabel("speed [m/s]")
    axes[1].set_xlabel("t [s] (measured sections shaded)")
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


COVERAGE_COLOURS = {"covered": "tab:green", "occluded": "dimgrey", "fixture": "tab:brown", "reach": "tab:red",
                    "collision": "tab:purple", "incidence": "tab:orange", "range": "gold", "tracking": "tab:pink",
                    "gap": "tab:blue"}


def coverage_map(path: Path, cell: CellModel, region, state: np.ndarray, title: str = "") -> Path:
    """The scan region seen from above in the workpiece frame, each area sample coloured by whether it
    is covered and, if not, why (service.coverage.REASONS). A region of several face groups gets
    :func:`coverage_views`: the part in 3-D and each group seen along its own normal."""
    from scancell.cell.geometry.coverage import REASONS

    if len(region.groups) > 1:
        return coverage_views(path, cell, region, state, title)
    P = (region.points - cell.X_WP[:3, 3]) @ cell.X_WP[:3, :3]
    colours = COVERAGE_COLOURS
    fig, ax = plt.subplots(figsize=(8, 7))
    total = max(len(state), 1)
    for k, name in enumerate(REASONS):
        m = state == k
        if m.any():
            ax.scatter(P[m, 0], P[m, 1], s=1.5, color=colours[name], label=f"{name} {m.sum() / total:.1%}")
    ax.set_aspect("equal")
    ax.set_xlabel("x in workpiece [m]")
    ax.set_ylabel("y in workpiece [m]")
    ax.legend(markerscale=6, fontsize=8, loc="best")
    ax.set_title(title or "coverage of the scan region")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def path_3d(path: Path, traj: Trajectory, cell: CellModel, windows_s=(), title: str = "") -> Path:
    """The tcp path in 3-D over the workpiece and fixtures; scan passes in green, transitions grey."""
    from scancell.cell.kinematics import fk_batch

    t = traj.times(min(0.01, traj.duration_s / 2000))
    _, X_WT = fk_batch(cell, traj.evaluate(t))
    p = X_WT[:, :3, 3]
    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(projection="3d")
    wp = cell.workpiece
    V = wp.transformed(cell.X_WP)
    step = max(1, len(wp.triangles) // 3000)
    ax.plot_trisurf(V[:, 0], V[:, 1], V[:, 2], triangles=np.asarray(wp.triangles)[::step], color="lightsteelblue",
                    alpha=0.5, linewidth=0)
    for f in cell.config.fixtures:
        c, s = np.asarray(f.center), np.asarray(f.size) / 2
        for dx in (-1, 1):
            for dy in (-1, 1):
                ax.plot([c[0] + dx * s[0]] * 2, [c[1] + dy * s[1]] * 2, [c[2] - s[2], c[2] + s[2]], color="sienna")
        for dz in (-1, 1):
            xs = c[0] + s[0] * np.array([-1, 1, 1, -1, -1])
            ys = c[1] + s[1] * np.array([-1, -1, 1, 1, -1])
            ax.plot(xs, ys, np.full(5, c[2] + dz * s[2]), color="sienna")
    scan = np.zeros(len(t), dtype=bool)
    for a, b in windows_s:
        scan |= (t >= a) & (t <= b)
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="grey", lw=0.8, label="transitions")
    pts = np.where(scan[:, None], p, np.nan)
    ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color="tab:green", lw=2.0, label="scan passes")
    ax.scatter(*p[0], color="k", s=20, label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    lo = np.minimum(np.nanmin(p, axis=0), V.min(axis=0))
    hi = np.maximum(np.nanmax(p, axis=0), V.max(axis=0))
    ax.set_box_aspect(hi - lo)                      # equal axes: a metre is a metre in every direction
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def coverage_views(path: Path, cell: CellModel, region, state: np.ndarray, title: str = "") -> Path:
    """Coverage of a region of several face groups: the part in 3-D (workpiece frame), then one panel
    per face group seen along its own normal (its view frame), samples coloured by state with the
    group's covered fraction and its largest uncovered cause."""
    from scancell.cell.geometry.coverage import REASONS, fractions

    n = len(region.groups) + 1
    cols = min(4, n)
    rows = int(np.ceil(n / cols))
    fig = plt.figure(figsize=(4.2 * cols, 3.9 * rows))
    P = (region.points - cell.X_WP[:3, 3]) @ cell.X_WP[:3, :3]
    ax3 = fig.add_subplot(rows, cols, 1, projection="3d")
    total = max(len(state), 1)
    for k, name in enumerate(REASONS):
        m = state == k
        if m.any():
            sub = np.flatnonzero(m)[::max(1, int(m.sum() // 6000))]
            ax3.scatter(P[sub, 0], P[sub, 1], P[sub, 2], s=0.6, color=COVERAGE_COLOURS[name],
                        label=f"{name} {m.sum() / total:.1%}")
    lo, hi = P.min(axis=0), P.max(axis=0)
    ax3.set_box_aspect(tuple(np.maximum(hi - lo, 1e-3)))
    ax3.view_init(elev=28, azim=-60)
    ax3.set_title("whole region", fontsize=9)
    ax3.legend(markerscale=8, fontsize=7, loc="upper left")
    for g, fg in enumerate(region.groups):
        ax = fig.add_subplot(rows, cols, g + 2)
        m = region.of_group(g)
        R = fg.views[0].R_WV
        Q = (region.points[m] - cell.X_WP[:3, 3]) @ R
        st = state[m]
        for k, name in enumerate(REASONS):
            mk = st == k
            if mk.any():
                ax.scatter(Q[mk, 0], Q[mk, 1], s=1.0, color=COVERAGE_COLOURS[name])
        fr = fractions(region, state, m)
        worst = max((r for r in REASONS[1:]), key=lambda r: fr[r])
        ax.set_title(f"{fg.name}: {fr['covered']:.1%} covered" + (f", {worst} {fr[worst]:.1%}" if fr[worst] > 0 else ""),
                     fontsize=9)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(title or "coverage of the scan region")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def deviation_map(path: Path, points_W: np.ndarray, deviation_m: np.ndarray, tolerance_m: float,
                  defects: list[dict], not_inspected: list[dict], title: str = "") -> Path:
    """The inspected cloud from above coloured by its signed deviation from the nominal part (mm, a
    diverging scale saturated at three tolerances, the tolerance band marked on the colour bar),
    each defect circled and labelled with its kind and depth, the largest areas not inspected
    outlined."""
    from matplotlib.patches import Circle, Rectangle

    ok = np.isfinite(deviation_m)
    P, d = points_W[ok], deviation_m[ok] * 1e3
    lim = 3.0 * tolerance_m * 1e3
    fig, ax = plt.subplots(figsize=(10, 7.5))
    sc = ax.scatter(P[:, 0], P[:, 1], c=d, cmap="RdBu_r", vmin=-lim, vmax=lim, s=0.4, linewidths=0)
    bar = fig.colorbar(sc, ax=ax, label="deviation from nominal [mm] (+: material above the surface)")
    for v in (-tolerance_m * 1e3, tolerance_m * 1e3):
        bar.ax.axhline(v, color="black", lw=0.8)
    for k, f in enumerate(defects):
        c = f["center_W"]
        r = max(max(f["extent_m"]) * 0.75, 0.004)
        ax.add_patch(Circle((c[0], c[1]), r, fill=False, color="black", lw=1.4))
        ax.annotate(f"{k + 1}: {f['kind']} {abs(f['peak_deviation_m']) * 1e3:.2f} mm", (c[0] + r, c[1] + r),
                    fontsize=9)
    for a in not_inspected[:5]:
        c, e = a["center_W"], a["extent_m"]
        ax.add_patch(Rectangle((c[0] - e[0] / 2, c[1] - e[1] / 2), e[0], e[1], fill=False, ls="--", color="grey"))
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (world)")
    ax.set_ylabel("y [m]")
    ax.set_title(title or "deviation map (dashed: not inspected)")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
