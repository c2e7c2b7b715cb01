"""A picture of an arm's collision geometry over its meshes (matplotlib, headless).

``capsule_picture(arm, "docs/img/envelope_hrm7.png")``: the meshes of ``hydroarm.meshes`` at
the home configuration in grey, every capsule as a translucent surface coloured by body, the
base's fixed parts as outlines; two views. ``python -m hydroarm.envelope picture``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..robot import Robot


def _capsule_surface(a: np.ndarray, b: np.ndarray, r: float, n: int = 16):
    """Points (3, m, n) of a capsule's surface: a cylinder and two hemispheres."""
    axis = b - a
    L = float(np.linalg.norm(axis))
    w = axis / L if L > 1e-9 else np.array([0.0, 0.0, 1.0])
    u = np.cross(w, [1.0, 0.0, 0.0])
    if np.linalg.norm(u) < 1e-6:
        u = np.cross(w, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    phi = np.linspace(0, 2 * np.pi, n)
    out = []
    for th in np.linspace(-np.pi / 2, 0, 5):
        c, s = np.cos(th), np.sin(th)
        out.append(a[:, None] + r * (c * (np.cos(phi) * u[:, None] + np.sin(phi) * v[:, None])
                                     + s * w[:, None]))
    for th in np.linspace(0, np.pi / 2, 5):
        c, s = np.cos(th), np.sin(th)
        out.append(b[:, None] + r * (c * (np.cos(phi) * u[:, None] + np.sin(phi) * v[:, None])
                                     + s * w[:, None]))
    return np.stack(out, axis=1)  # (3, 10, n)


def capsule_picture(arm: Robot, path: str | Path, q: np.ndarray | None = None) -> Path:
    """Draw the capsules over the meshes at q (default home) and save a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from ..meshes import posed_meshes
    from .kernel import Envelope

    q = arm.home if q is None else np.asarray(q, dtype=float)
    env = Envelope(arm)
    A, E = env.capsules(q)
    meshes = posed_meshes(arm, q)
    cmap = plt.get_cmap("tab20")
    fig = plt.figure(figsize=(12, 6.5), dpi=110)
    for v, (elev, azim) in enumerate(((18, -60), (12, 30))):
        ax = fig.add_subplot(1, 2, v + 1, projection="3d")
        for m in meshes:
            tris = m.vertices[m.faces]
            ax.add_collection3d(Poly3DCollection(tris, facecolor=(0.55, 0.55, 0.55, 0.35),
                                                 edgecolor="none"))
        for c in range(env.n_capsules):
            X, Y, Z = _capsule_surface(A[c], E[c], float(env.radius[c]))
            color = cmap(int(env.capsule_body[c]) % 20)
            ax.plot_surface(X, Y, Z, color=color, alpha=0.35, linewidth=0.3,
                            edgecolor=color, shade=False)
        for part in env.spec.base:
            c = np.asarray(part.center)
            if part.shape == "cylinder":
                t = np.linspace(0, 2 * np.pi, 40)
                for dz in (-0.5 * part.height, 0.5 * part.height):
                    ax.plot(c[0] + part.radius * np.cos(t), c[1] + part.radius * np.sin(t),
                            np.full_like(t, c[2] + dz), color="k", lw=0.8)
            else:
                h = 0.5 * np.asarray(part.size)
                for dz in (-h[2], h[2]):
                    xs = c[0] + h[0] * np.array([-1, 1, 1, -1, -1])
                    ys = c[1] + h[1] * np.array([-1, -1, 1, 1, -1])
                    ax.plot(xs, ys, np.full(5, c[2] + dz), color="k", lw=0.8)
        pts = np.concatenate([A, E])
        lo, hi = pts.min(axis=0) - 0.15, pts.max(axis=0) + 0.15
        span = float(np.max(hi - lo))
        mid = 0.5 * (lo + hi)
        ax.set_xlim(mid[0] - span / 2, mid[0] + span / 2)
        ax.set_ylim(mid[1] - span / 2, mid[1] + span / 2)
        ax.set_zlim(max(mid[2] - span / 2, -0.05), max(mid[2] - span / 2, -0.05) + span)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
    fig.suptitle(f"{arm.id}: {env.n_capsules} collision capsules (colour per body) over the "
                 "meshes (grey), home configuration; base parts outlined")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
