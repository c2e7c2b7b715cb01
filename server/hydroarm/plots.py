"""Pictures of the kinematics: the wrist's yaw limits over pitch (Cheng et al. Fig. 8) and
workspace cross-sections (Fig. 11), written to PNG. matplotlib with the Agg backend, no display.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .robot import Robot

DEG = np.pi / 180


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_wrist_limits(arm: Robot, path: Path, current: tuple[float, float] | None = None) -> Path:
    """Yaw range vs pitch allowed by the two wrist cylinders, with the singular yaw curves."""
    wrist = arm.wrist()
    if wrist is None:
        raise ValueError(f"{arm.id} has no RPY wrist")
    plt = _pyplot()
    lo, hi = wrist.pitch_range()
    theta = np.linspace(lo, hi, 600)
    yaw = wrist.yaw_range(theta) / DEG
    th_deg = theta / DEG
    fig, ax = plt.subplots(figsize=(7, 5), dpi=120)
    ax.fill_between(th_deg, yaw[:, 0], yaw[:, 1], color="#7fb3d5", alpha=0.45,
                    label="reachable (both strokes inside limits)")
    ax.plot(th_deg, yaw[:, 0], color="#1f618d", lw=2, label="yaw limit: yaw cylinder retracted")
    ax.plot(th_deg, yaw[:, 1], color="#b03a2e", lw=2, label="yaw limit: yaw cylinder extended")
    wide = np.linspace(-90, 90, 400) * DEG
    sing = wrist.singular_yaw(wide) / DEG
    for k in range(2):
        ax.plot(wide / DEG, sing[:, k], "k--", lw=1, label="singular yaw, Eq. (15)" if k == 0
                else None)
    for t in wrist.singular_pitch() / DEG:
        if -90 <= t <= 90:
            ax.axvline(t, color="k", ls=":", lw=1, label="singular pitch, Eq. (14)")
    ax.axvline(lo / DEG, color="grey", lw=1)
    ax.axvline(hi / DEG, color="grey", lw=1)
    i0 = np.argmin(np.abs(theta))
    ax.annotate(f"[{yaw[i0, 0]:.2f}, {yaw[i0, 1]:.2f}] at 0", (0, yaw[i0, 1]),
                textcoords="offset points", xytext=(5, 8), fontsize=8)
    ax.annotate(f"[{yaw[0, 0]:.2f}, {yaw[0, 1]:.2f}] at {lo / DEG:.2f}", (lo / DEG, yaw[0, 0]),
                textcoords="offset points", xytext=(5, -14), fontsize=8)
    if current is not None:
        ax.plot(current[0] / DEG, current[1] / DEG, "o", color="#f39c12", ms=9, label="current")
    ax.set_xlim(-90, 90)
    ax.set_ylim(-100, 100)
    ax.set_xlabel("pitch θ = q5 (deg)")
    ax.set_ylabel("yaw ψ = q6 (deg)")
    ax.set_title(f"{arm.id}: RPY wrist yaw limits over pitch "
                 f"(pitch range [{lo / DEG:.2f}, {hi / DEG:.2f}] deg)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def plot_workspace(arm: Robot, path: Path, samples: int = 400_000, seed: int = 0) -> Path:
    """Monte Carlo workspace of the tool point: XZ cross-sections at four Y planes."""
    plt = _pyplot()
    rng = np.random.default_rng(seed)
    lo, hi = arm.joint_limits.T
    Q = rng.uniform(lo, hi, (samples, arm.dof))
    Q = Q[arm.within_limits(Q)]
    P = arm.fk(Q)[:, :3, 3]
    y_span = np.quantile(P[:, 1], [0.1, 0.9])
    planes = np.linspace(*y_span, 4)
    tol = 0.02
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.6), dpi=110, sharex=True, sharey=True)
    colors = ["#1f618d", "#117a65", "#b9770e", "#943126"]
    for ax, y, c in zip(axes, planes, colors, strict=True):
        sel = np.abs(P[:, 1] - y) < tol
        ax.scatter(P[sel, 0], P[sel, 2], s=0.5, color=c, alpha=0.35, rasterized=True)
        ax.set_title(f"Y = {y:.2f} m (±{tol * 100:.0f} cm), {sel.sum()} pts", fontsize=9)
        ax.set_xlabel("X (m)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("Z (m)")
    fig.suptitle(f"{arm.id}: tool-point workspace, {len(Q)} random in-limit configurations "
                 "(joint and stroke limits)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)
