"""Plots of an episode: the TCP path over the scene, seen from the side of the motion."""

from __future__ import annotations

import numpy as np

from btmg_oc.sim.episode import Trace
from btmg_oc.sim.scene import Box, Scene


def plot_side_view(scene: Scene, trace: Trace, ax=None, setpoints: bool = True, label: str = "TCP"):
    """Draw the TCP path (and set points) in the vertical plane through its start and end,
    with the props' boxes cut by that plane and the table top; returns the axes.

    Horizontal axis: distance (m) from the path's start along the start-to-end direction;
    vertical axis: height z (m) in `world`.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    if ax is None:
        _, ax = plt.subplots(figsize=(7, 3.5))
    p = trace.tcp_position
    d = p[-1, :2] - p[0, :2]
    u = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-9 else np.array([1.0, 0.0])
    s = (p[:, :2] - p[0, :2]) @ u
    ax.plot(s, p[:, 2], lw=2, label=label)
    if setpoints:
        sp = trace.setpoint_position
        ax.plot((sp[:, :2] - p[0, :2]) @ u, sp[:, 2], "--", lw=1, alpha=0.7, label="set point")
    for prop in scene.props:
        if not isinstance(prop.shape, Box):
            continue
        # Extent of an axis-aligned (about z) box along u: project its footprint corners.
        yaw = prop.rpy[2]
        R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        half = 0.5 * np.array(prop.shape.size[:2])
        corners = np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * half @ R.T + np.asarray(prop.position[:2])
        along = (corners - p[0, :2]) @ u
        z0 = prop.position[2] - 0.5 * prop.shape.size[2]
        ax.add_patch(
            Rectangle(
                (along.min(), z0), np.ptp(along), prop.shape.size[2], color=prop.color[:3], alpha=0.6, label=prop.name
            )
        )
    ax.axhline(0.0, color="saddlebrown", lw=2, label="table")
    ax.scatter([s[0], s[-1]], [p[0, 2], p[-1, 2]], c=["green", "red"], zorder=3, s=25)
    ax.set_xlabel("along the motion (m)")
    ax.set_ylabel("height z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper right", fontsize=8)
    return ax
