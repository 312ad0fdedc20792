"""Figures of simulations (headless: the Agg backend unless one is chosen)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .simulation import SimulationResult  # noqa: E402

__all__ = ["plot_energy", "plot_masses", "plot_path", "plot_rail_positions", "plot_residual",
           "save_simulation_figures"]


def plot_path(result: SimulationResult, ax=None, label: str | None = None):
    """Path of the centre in the floor plane (Figure 4a)."""
    ax = ax or plt.figure(figsize=(5, 5)).add_subplot()
    pos = result.position
    ax.plot(pos[:, 0], pos[:, 1], lw=1.5, label=label)
    ax.plot(*pos[0], "go", ms=6, label="start")
    ax.plot(*pos[-1], "rs", ms=6, label="end")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Path of the centre")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return ax


def plot_energy(result: SimulationResult, ax=None):
    """Total energy ``K + U`` over time (Figure 4b)."""
    ax = ax or plt.figure(figsize=(6, 3.5)).add_subplot()
    ax.plot(result.t, result.energy)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("energy K + U [J]")
    ax.set_title(f"Total energy (relative drift {result.energy_drift:.2e})")
    ax.ticklabel_format(axis="y", useOffset=False)
    ax.grid(True, alpha=0.3)
    return ax


def plot_residual(result: SimulationResult, ax=None):
    """The rolling constraints of eqs. (24)-(25) over time (Figure 4c)."""
    ax = ax or plt.figure(figsize=(6, 3.5)).add_subplot()
    ax.plot(result.t, result.rolling_residual[:, 0], label="eq. (24): xdot - R w_y")
    ax.plot(result.t, result.rolling_residual[:, 1], label="eq. (25): ydot + R w_x")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("residual [m/s]")
    ax.set_title(f"Rolling constraints (max |residual| {result.max_rolling_residual:.1e})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def plot_rail_positions(ax, t, d, *, rail_min=None, rail_max=None, band=None,
                        title: str = "Mass positions"):
    """Distances ``d`` (T, 4) of the masses along their rails over ``t`` [s].

    The rail ends are dotted; ``band`` (lo, hi) shades a planning range.
    """
    for i in range(4):
        ax.plot(t, d[:, i], lw=1.2, color=f"C{i}", label=f"d{i + 1}")
    if band is not None:
        ax.axhspan(band[0], band[1], color="g", alpha=0.08, label="planning range")
    for v in (rail_min, rail_max):
        if v is not None:
            ax.axhline(v, color="k", ls=":", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance along rail [m]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=5 if band is not None else 4)
    return ax


def plot_masses(result: SimulationResult, ax=None):
    """Distances of the four masses along their rails over time."""
    ax = ax or plt.figure(figsize=(6, 3.5)).add_subplot()
    d = np.column_stack([result.column(f"d{i + 1}") for i in range(4)])
    return plot_rail_positions(ax, result.t, d, rail_min=result.params.get("rail_min"),
                               rail_max=result.params.get("rail_max"))


def save_simulation_figures(result: SimulationResult, out: str | Path,
                            prefix: str = "") -> list[Path]:
    """Write the path, energy, residual and mass figures as PNG files in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fn in (("path", plot_path), ("energy", plot_energy),
                     ("residual", plot_residual), ("masses", plot_masses)):
        ax = fn(result)
        path = out / f"{prefix}{name}.png"
        ax.figure.tight_layout()
        ax.figure.savefig(path, dpi=120)
        plt.close(ax.figure)
        written.append(path)
    return written

