"""Figures of planned rolls (headless: the Agg backend unless one is chosen).

One figure, four panels: the path in the floor plane with the robot drawn at a few instants
(the shell seen from above, its centre, the four masses projected on the floor), the torques
with their limit, the mass positions with the planning range, and the centre's velocity.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle

from sphererobot import SphereRobot
from sphererobot.plotting import plot_rail_positions

from .planning import Plan

__all__ = ["centre_velocity", "plan_figure", "plot_plan_masses", "plot_plan_path",
           "plot_plan_torques", "plot_plan_velocity", "save_plan_figure"]

_MASS_COLOURS = ("C0", "C1", "C2", "C3")


def _robot(plan: Plan, robot: SphereRobot | None) -> SphereRobot:
    return robot if robot is not None else SphereRobot(plan.robot_params, plan.orientation)


def centre_velocity(plan: Plan, robot: SphereRobot | None = None) -> np.ndarray:
    """The centre's velocity ``(xdot, ydot)`` at the nodes, (N+1, 2) [m/s].

    From the rolling constraint, eqs. (24)-(25): ``v = R (w_y, -w_x)`` of the world angular
    velocity, for the quaternion form; by central differences of ``x, y`` for the Euler form.
    """
    r = plan.result
    names = r.state_names
    if "wx" in names:
        robot = _robot(plan, robot)
        iw = names.index("wx")
        R = plan.robot_params.radius
        v = np.empty((r.x.shape[0], 2))
        for k, xk in enumerate(r.x):
            w = np.asarray(robot.rotation(xk)) @ xk[iw:iw + 3]
            v[k] = R * w[1], -R * w[0]
        return v
    pos = r.x[:, [names.index("x"), names.index("y")]]
    return np.gradient(pos, r.t, axis=0)


def plot_plan_path(plan: Plan, ax=None, *, robot: SphereRobot | None = None,
                   instants: int = 5):
    """The centre's path, with the robot drawn from above at ``instants`` node times."""
    ax = ax or plt.figure(figsize=(6, 5)).add_subplot()
    robot = _robot(plan, robot)
    r = plan.result
    ix, iy = r.state_names.index("x"), r.state_names.index("y")
    pos = r.x[:, [ix, iy]]
    R = plan.robot_params.radius
    nodes = np.unique(np.linspace(0, len(r.t) - 1, max(instants, 2)).round().astype(int))
    for j, k in enumerate(nodes):
        alpha = 0.25 + 0.6 * j / max(len(nodes) - 1, 1)
        c = pos[k]
        ax.add_patch(Circle(c, R, fill=False, color="0.4", lw=1.0, alpha=alpha))
        masses = np.asarray(robot.mass_positions(r.x[k]))  # 3 x 4, world [m]
        for i in range(4):
            ax.plot([c[0], masses[0, i]], [c[1], masses[1, i]], color=_MASS_COLOURS[i],
                    lw=0.8, alpha=alpha)
            ax.plot(masses[0, i], masses[1, i], "o", color=_MASS_COLOURS[i], ms=4,
                    alpha=alpha, label=f"mass {i + 1}" if j == 0 else None)
        ax.plot(*c, "k+", ms=6, alpha=alpha)
        ax.annotate(f"{r.t[k]:.2g} s", c, textcoords="offset points", xytext=(3, 3),
                    fontsize=7, alpha=alpha)
    ax.plot(pos[:, 0], pos[:, 1], "k-", lw=1.5, label="centre")
    ax.plot(*pos[0], "go", ms=6, label="start")
    ax.plot(*plan.task.end_point, "r*", ms=11, label="target")
    if plan.task.waypoints:
        w = np.asarray(plan.task.waypoints)
        ax.plot(w[:, 0], w[:, 1], "mx", ms=8, mew=2, label="waypoints")
    end = plan.verify.get("end_m") if plan.verify else None
    if end is not None:
        ax.plot(*end, "bs", ms=5, mfc="none", label="replayed end")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Path of the centre (robot seen from above)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=7)
    return ax


def _torque_limit(plan: Plan) -> float:
    return plan.task.torque_limit if plan.task.torque_limit is not None else \
        plan.robot_params.torque_limit


def plot_plan_torques(plan: Plan, ax=None):
    """The motor torques, held over each interval, with the ``+-`` limit dashed."""
    ax = ax or plt.figure(figsize=(6, 3.5)).add_subplot()
    r = plan.result
    u = np.vstack([r.u, r.u[-1:]]) if len(r.u) else np.zeros((len(r.t), 4))
    for i in range(u.shape[1]):
        ax.step(r.t, u[:, i], where="post", color=_MASS_COLOURS[i], label=f"tau{i + 1}")
    tl = _torque_limit(plan)
    for v in (tl, -tl):
        ax.axhline(v, color="k", ls="--", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("motor torque [N m]")
    ax.set_title(f"Torques (|tau| <= {tl:g} N m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=4)
    return ax


def plot_plan_masses(plan: Plan, ax=None):
    """Distances of the masses along their rails, with the planning range and the rail ends."""
    ax = ax or plt.figure(figsize=(6, 3.5)).add_subplot()
    r, p = plan.result, plan.robot_params
    d = r.x[:, [r.state_names.index(f"d{i + 1}") for i in range(4)]]
    return plot_rail_positions(ax, r.t, d, rail_min=p.rail_min, rail_max=p.rail_max,
                               band=plan.task.rail_range or (p.rail_min, p.rail_max),
                               title="Mass positions (dotted: rail ends)")


def plot_plan_velocity(plan: Plan, ax=None, *, robot: SphereRobot | None = None):
    """The centre's velocity components and speed."""
    ax = ax or plt.figure(figsize=(6, 3.5)).add_subplot()
    r = plan.result
    v = centre_velocity(plan, robot)
    ax.plot(r.t, v[:, 0], label="xdot")
    ax.plot(r.t, v[:, 1], label="ydot")
    ax.plot(r.t, np.linalg.norm(v, axis=1), "k--", label="speed")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("centre velocity [m/s]")
    ax.set_title("Velocity of the centre (rolling, eqs. (24)-(25))")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    return ax


def plan_figure(plan: Plan, *, robot: SphereRobot | None = None):
    """The four panels of a plan in one figure."""
    robot = _robot(plan, robot)
    fig = plt.figure(figsize=(13, 8.5))
    grid = fig.add_gridspec(3, 2, width_ratios=(1.1, 1.0))
    plot_plan_path(plan, fig.add_subplot(grid[:, 0]), robot=robot)
    plot_plan_torques(plan, fig.add_subplot(grid[0, 1]))
    plot_plan_masses(plan, fig.add_subplot(grid[1, 1]))
    plot_plan_velocity(plan, fig.add_subplot(grid[2, 1]), robot=robot)
    r = plan.result
    fig.suptitle(f"Plan to ({plan.task.end_point[0]:g}, {plan.task.end_point[1]:g}) m in "
                 f"{r.horizon:.3g} s: {'success' if r.success else 'FAILED'} ({r.status}), "
                 f"objective {r.cost:.4g}")
    fig.tight_layout()
    return fig


def save_plan_figure(plan: Plan, path: str | Path, *, robot: SphereRobot | None = None,
                     dpi: int = 110) -> Path:
    """Write :func:`plan_figure` as a PNG file."""
    path = Path(path)
    fig = plan_figure(plan, robot=robot)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
